"""Run a scenario and record bus.log, states.csv and summary.json.

With --lockstep the five boards run in one process on a simulated clock, as fast as the CPU
allows, bit-identical for one seed. A scenario with a [sweep] runs once per combination, each
into its own sub-folder of --out.

The last line printed is the verdict, and the exit status tells them apart: 0 stayed up, 1 fell,
3 host overrun (a board process was not scheduled for longer than a timeout on its frames
allows: the firmware cannot be judged), 4 stopped (the run could not complete), 5 evidence
incomplete (the scooter stayed up, but bus.log lacks frames the boards sent), 2 bad input,
130 / 143 interrupted by SIGINT / SIGTERM (the summary is written all the same). A sweep exits
with its worst verdict.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from firmware.app.laws.catalogue import PITCH_LAWS
from firmware.config import CONTROL_RATE_RANGE_HZ, DEFAULT_CONTROL_RATE_HZ
from hil import scenarios as scenario_mod
from hil.cli.common import add_dbc_argument
from hil.errors import BusError, EscooterError, Terminated
from hil.evidence import run_folder
from hil.evidence.recorder import check_record, check_record_outside, record_suffixes
from hil.evidence.run_folder import SUMMARY_JSON, logs_dir, new_run_dir
from hil.evidence.summary import format_table
from hil.evidence.verdict import EXIT_SIGINT, EXIT_SIGTERM, EXIT_STATUS, describe, worst
from hil.extras import require
from hil.faults.rules import DIRECTIONS
from hil.faults.rules import KEYS as FAULT_KEYS
from hil.faults.rules import KINDS as FAULT_KINDS
from hil.running.boards import BOARD_NAMES, load_dbc
from hil.running.plan import RunPlan
from hil.running.progress import Progress

if TYPE_CHECKING:
    from hil.transport.spec import BusSpec

BUS_MODELS = ("can", "ideal")  # hil.scenarios.schema's [bus] model, without importing it for --help
EXTERNAL_TIMEOUT_S = 30.0  # hil.running.realtime.external.DEFAULT_TIMEOUT_S, without importing it for --help
NAME = "run"
HELP = "run a scenario (real time, or --lockstep on a simulated clock)"


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """--scenario and the overrides, shared with `node`."""
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario TOML file, or the name of a shipped one: "
                        f"{', '.join(scenario_mod.shipped_names())} (default: default, a short ride)")
    p.add_argument("--seed", type=int, default=None,
                   help="override the scenario's seed (default: the scenario's)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="override the simulated time after release, s (default: the scenario's)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="override the control rate, {:g}-{:g} Hz (default: the scenario's, {:g})"
                        .format(*CONTROL_RATE_RANGE_HZ, DEFAULT_CONTROL_RATE_HZ))
    p.add_argument("--law", default=None, metavar="NAME",
                   help="the master's balance law: " + ", ".join(PITCH_LAWS) + ", or "
                        "package.module:factory, your own (default: the scenario's [controller] law; "
                        "its [controller.params] go with it)")
    p.add_argument("--fault", action="append", default=[], metavar='"KIND key=value ..."',
                   help="a fault rule, after the scenario's [[fault]] tables; repeatable. KIND: "
                        f"{', '.join(FAULT_KINDS)}; keys: {_fault_keys_help()} "
                        "(e.g. \"drop message=PLANT_SENSORS p=0.1\"; default: none)")


def _fault_keys_help() -> str:
    """The keys a --fault rule takes, the direction's choices beside it."""
    return ", ".join(f"{k} ({'|'.join(DIRECTIONS)})" if k == "direction" else k
                     for k in FAULT_KEYS if k != "kind")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--lockstep", action="store_true",
                   help="run all boards in one process on a simulated clock (default: off: one "
                        "real-time process per board on a CAN bus)")
    p.add_argument("--bus-model", choices=BUS_MODELS, default=None,
                   help="lockstep's bus: can = arbitration, exact frame lengths and error "
                        "confinement at the bitrate; ideal = every frame at its receivers at "
                        "once, for comparison (default: the scenario's, can); a real-time run's "
                        "bus is its transport's own")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder, new or empty (default: a new folder under runs/)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run in --out: clear what an earlier run wrote there; a "
                        "folder holding anything else is refused, nothing deleted (default: "
                        "refuse a folder that holds a run)")
    p.add_argument("--plot", action="store_true",
                   help="also draw states.png in the output folder (default: off; see `plot`)")
    p.add_argument("--record", metavar="FILE", type=Path, default=None,
                   help="also record the bus to FILE, a new file (a path like any other, e.g. "
                        "--out R --record R/run.blf; a sweep writes FILE's name in each variant's "
                        "folder); its suffix picks python-can's writer: "
                        f"{record_suffixes()}; .log is candump (default: only bus.log)")
    p.add_argument("--watch", action="store_true",
                   help="serve the live dashboard (escooter-sil watch) beside the run, fed by its "
                        "own tap, on 127.0.0.1 at a free port; its URL is printed (default: off; "
                        "needs the [watch] extra)")
    p.add_argument("--external", action="append", default=[], metavar="BOARD",
                   choices=list(BOARD_NAMES),
                   help="leave this board's seat to the user's own (a real ECU, or another "
                        "program) on the same bus: the run prints what it must send and "
                        f"receive, and waits for its first valid frame; repeatable; BOARD: "
                        f"{', '.join(BOARD_NAMES)} (default: every board emulated)")
    p.add_argument("--external-timeout", type=float, default=EXTERNAL_TIMEOUT_S, metavar="S",
                   help="how long to wait for the external boards' first valid frame, s "
                        f"(default: {EXTERNAL_TIMEOUT_S:g})")
    p.add_argument("--nvm", metavar="DIR", type=Path, default=None,
                   help="keep the ECUs' non-volatile memory (their DTCs) in DIR, one <board>.nvm "
                        "each, across runs: the next run starts with what this one left, one "
                        "operation cycle older; made if missing; a corrupted file is refused "
                        "(default: a fresh memory per run)")
    add_dbc_argument(p)
    from hil.running.realtime.host import add_scheduling_argument
    from hil.transport.spec import add_bus_arguments

    add_scheduling_argument(p)

    add_bus_arguments(p)


def load_scenario(args: argparse.Namespace) -> scenario_mod.Scenario:
    sc = scenario_mod.load(args.scenario) if args.scenario else scenario_mod.default()
    sc = sc.with_overrides(seed=args.seed, duration_s=args.duration, control_rate_hz=args.rate)
    if getattr(args, "law", None) is not None:
        sc = sc.with_law(args.law, "--law")
    # python-can's -b/--bitrate (the interface's, with -i) is the bus's bitrate in lockstep too
    bus = {("bus", "model"): getattr(args, "bus_model", None),
           ("bus", "bitrate"): getattr(args, "bitrate", None)}
    sc = sc.with_values({k: v for k, v in bus.items() if v is not None}, "command line")
    return sc.with_faults(args.fault)


def _record_name(record: Path | None, out: str | Path, sweep: bool) -> str | None:
    """--record checked before anything runs; its name when it goes into the run's folder (a
    file of the run, which a later --overwrite may replace), None when it goes elsewhere (then
    it must be a new file: it may be the user's)."""
    if record is None:
        return None
    check_record(record)
    if sweep or (str(out).strip() and record.resolve().parent == Path(out).resolve()):
        return record.name
    check_record_outside(record)
    return None


def _served_page(plan: RunPlan):
    """run --watch: the dashboard served beside the run, its LiveView (which the run makes one
    of its tap's listeners: one receiver for both, which on two cores beside five real-time
    boards and a browser is what keeps the page in time), its LiveFaults (pointed at each
    variant's logs in turn) and its RunControl (the panel's: attached to each variant's run in
    turn); one page for the whole invocation (a sweep's variants follow)."""
    from hil.drive.control import RunControl
    from hil.watch.faults import LiveFaults
    from hil.watch.live import LiveView
    from hil.watch.page import make_application
    from hil.watch.server import ServedBeside

    live, faults, control = LiveView(plan.db), LiveFaults(), RunControl()
    page = ServedBeside(make_application(live, f"{plan.scenario.name}, real time on {plan.bus}",
                                         faults=faults, control=control))
    print(f"live view: {page.start()}", file=sys.stderr, flush=True)
    print("  only this URL (its token) drives the run; the page listens on 127.0.0.1 only",
          file=sys.stderr, flush=True)
    return page, live, faults, control


def main(args: argparse.Namespace) -> int:
    # Validate everything before anything runs or any folder is made.
    sc = load_scenario(args)
    db = load_dbc(args.dbc)
    _refuse_impossible(args)
    plans = [RunPlan.build(v, db, args.dbc, external=args.external, scheduling=args.scheduling,
                           nvm=args.nvm)
             for v in sc.variants()]  # every rule placed, every variant's: refused now
    spec = _bus_spec(args)
    if spec is not None:
        plans = [plan.on(spec) for plan in plans]
    out_path = args.out if args.out is not None else new_run_dir("runs", sc.name)
    record_name = _record_name(args.record, out_path, len(plans) > 1)
    if args.plot:
        require("plot", "--plot")
    if len(plans) == 1:
        also = (record_name,) if record_name else ()
        out = run_folder.claim(out_path, run_folder.RUN, args.overwrite, also=also,
                               command=args.command_line)
    else:
        out = run_folder.claim(out_path, run_folder.SWEEP, args.overwrite, command=args.command_line)
    summaries, interrupted = _run_variants(args, plans, out, record_name)
    if len(plans) > 1:
        (out / SUMMARY_JSON).write_text(json.dumps({"scenario": sc.name, "variants": summaries},
                                                   indent=2) + "\n", encoding="utf-8")
    if args.plot and interrupted is None and not summaries[-1].get("external_missing"):
        from hil.evidence.plot import draw

        print(f"wrote {draw(out)}")
    _print_verdicts([plan.scenario for plan in plans], summaries)
    if interrupted is not None:
        return EXIT_SIGTERM if isinstance(interrupted, Terminated) else EXIT_SIGINT
    return EXIT_STATUS[worst(s["verdict"] for s in summaries)]


def _refuse_impossible(args: argparse.Namespace) -> None:
    """Options that cannot work together."""
    external = set(args.external)
    if external and args.lockstep:
        raise EscooterError("--external needs a real-time run: lockstep's in-process bus has no "
                            "seat another process can take")
    if len(external) == len(BOARD_NAMES):
        raise EscooterError("--external names every board: nothing is left to emulate")
    if args.watch and args.lockstep:
        raise EscooterError("--watch shows a real-time run as it goes; a lockstep run is over in "
                            "moments: replay it with escooter-sil watch --log RUN/bus.log")
    if args.watch:
        require("watch", "--watch")
    if args.plot and "plant" in external:
        raise EscooterError("--plot draws the plant's states.csv, which an external plant "
                            "does not write to this run")
    if args.bus_model is not None and not args.lockstep:
        raise EscooterError(f"--bus-model {args.bus_model}: a real-time run's bus is its transport's "
                            "(udp_multicast and vcan have no timing of their own, a real can0 the "
                            "hardware's); the model is lockstep's (--lockstep)")
    if not args.external_timeout > 0:
        raise EscooterError(f"--external-timeout {args.external_timeout:g}: give a time > 0 s")


def _bus_spec(args: argparse.Namespace) -> BusSpec | None:
    """The real-time run's bus, probed now (a missing interface is found before five nodes
    start); None in lockstep, which takes no bus options."""
    from hil.transport import spec as bus_spec

    if args.lockstep:
        if args.bus or getattr(args, "interface", None) or getattr(args, "channel", None):
            raise BusError("--lockstep runs every board on one in-process bus: it takes no "
                           "--bus, -i or -c")
        return None
    spec = bus_spec.spec_from_args(args, fresh=True)
    bus_spec.check_for_processes(spec, "a real-time run")
    bus_spec.probe(spec)
    return spec


def _run_variants(args: argparse.Namespace, plans: list[RunPlan], out: Path,
                  record_name: str | None) -> tuple[list[dict], BaseException | None]:
    """Each variant into its folder (``out`` itself for one), its table printed as it ends;
    the summaries, and the interrupt that stopped them (None: all ran)."""
    also = (record_name,) if record_name else ()
    summaries: list[dict] = []
    interrupted = None
    page, live, faults, control = (_served_page(plans[0]) if args.watch
                                   else (None, None, None, None))
    try:
        for plan in plans:
            v = plan.scenario
            vdir = out if len(plans) == 1 else run_folder.claim(
                out / v.label.replace(",", "_"), run_folder.RUN, also=also, command=args.command_line)
            record = vdir / record_name if record_name else args.record
            try:
                summary = _run_one(args, plan, vdir, record, live, faults, control)
            except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM: the runner wrote the summary
                if not (vdir / SUMMARY_JSON).exists():
                    raise
                interrupted = exc
                summary = json.loads((vdir / SUMMARY_JSON).read_text(encoding="utf-8"))
            summaries.append(summary)
            if summary.get("external_missing"):  # nothing ran: the verdict's line says it all
                break
            # a stop's reason in full (a dead board's log tail), whatever else the verdict says
            if not summary["completed"] and interrupted is None:
                print(f"escooter-sil run: {summary['stopped_because']}", file=sys.stderr)
            print(f"\n{v.title}: {vdir}")
            print(format_table(summary))
            if interrupted is not None:
                break
    finally:
        if page is not None:
            page.stop()
    return summaries, interrupted


def _run_one(args: argparse.Namespace, plan: RunPlan, vdir: Path, record: Path | None,
             live, faults, control=None) -> dict:
    """One variant: in lockstep, or as five board processes on the plan's bus (fewer:
    --external), fed to the page's live view and fault list when --watch serves one."""
    v = plan.scenario
    if plan.bus is None:
        from hil.running.lockstep import run_lockstep

        return run_lockstep(plan, vdir, record, Progress(v.duration_s, v.title))
    from hil.running.realtime.orchestrator import Orchestrator

    print(f"{v.title}: real time on {plan.bus}, output in {vdir}", file=sys.stderr)
    if control is not None:
        plan = plan.driven()  # the page may add rules: every board gets its fault layer
    orchestrator = Orchestrator(plan, vdir, record, external_timeout_s=args.external_timeout,
                                listeners=[live] if live else (), control=control)
    if faults is not None:
        faults.follow(lambda: orchestrator.sc.faults, logs_dir(vdir), lambda: orchestrator.injected)
    return orchestrator.run()


def _print_verdicts(variants: list[scenario_mod.Scenario], summaries: list[dict]) -> None:
    """The last lines: each variant's verdict, and a sweep's worst with the counts."""
    for v, summary in zip(variants, summaries):
        prefix = f"{v.title}: " if len(variants) > 1 else ""
        print(prefix + describe(summary), flush=True)
    if len(summaries) > 1:
        verdicts = [s["verdict"] for s in summaries]
        counts = ", ".join(f"{verdicts.count(k)} {k}" for k in dict.fromkeys(verdicts))
        print(f"verdict: {worst(verdicts)} ({counts} of {len(variants)} variants)", flush=True)
