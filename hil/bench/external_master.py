"""A foreign master beside ours: `run --external master` with examples/external_master.py (python-can
and cantools only, a PD law on a complementary-filtered pitch) against the same scenario
with our own master (Kalman filter, adaptive backstepping), in real time on udp_multicast.

    python -m hil.bench.external_master [--runs 5] [--scenario default] [--sides ours external ...]

Prints, per run, the verdict, pitch RMS and max |pitch| after release, then the medians. Runs
alternate between the sides (ours, theirs, ours, ...) so that a host that gets busier does not
favour one. A side is ``ours`` or ``external[:chrt][@PRIORITY]``: the example is started once
the run has printed what it must do, as a user would, either as the printed block advises (at
normal priority: it raises itself to SCHED_FIFO once set up, to PRIORITY if given, else to its
default) or under ``chrt -f 10`` from its first instruction (``:chrt``, the advice the block
gave before). Each run also says whether its host overruns all came before the external
master's first valid frame (its start-up). It needs a checkout: the example is not part of the
installed package.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from hil.bench.realtime_holds import fresh_bus
from hil.evidence.metrics import max_abs_after
from hil.evidence.run_folder import STATES_CSV
from hil.evidence.states import read_states
from hil.evidence.verdict import overruns_before_joining
from hil.running.realtime.host import RT_PRIORITY

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "external_master.py"
SETTLED_S = 0.5  # s after release
JOIN_TIMEOUT_S = 120  # the example imports numpy and cantools on a busy host
SIDE = re.compile(r"ours|external(?P<chrt>:chrt)?(?:@(?P<priority>\d+))?")


def example_command(side: str, bus: str) -> list[str]:
    """How the example of ``side`` is started (see the module's docstring)."""
    match = SIDE.fullmatch(side)
    assert match is not None and side != "ours", side
    cmd = [sys.executable, str(EXAMPLE), "--bus", bus]
    if match["priority"]:
        cmd += ["--rt-priority", match["priority"]]
    return (["chrt", "-f", str(RT_PRIORITY)] if match["chrt"] else []) + cmd


def run_once(out: Path, scenario: str, side: str) -> dict:
    bus = fresh_bus()
    cmd = [sys.executable, "-m", "hil.cli.main", "run", "--bus", bus, "--out", str(out),
           "--scenario", scenario]
    if side == "ours":
        subprocess.run(cmd, capture_output=True, timeout=600)
        return json.loads((out / "summary.json").read_text())
    run = subprocess.Popen([*cmd, "--external", "master", "--external-timeout", str(JOIN_TIMEOUT_S)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    master = None
    try:
        # As a user does: read the printed block, the other boards now running, then start it.
        assert run.stderr is not None
        for line in run.stderr:
            if line.startswith("waiting up to"):
                break
        threading.Thread(target=run.stderr.read, daemon=True).start()  # never a full pipe
        master = subprocess.Popen(example_command(side, bus), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        run.wait(600)
    finally:
        for proc in (master, run):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                proc.wait(30)
    return json.loads((out / "summary.json").read_text())


def figures(out: Path, summary: dict) -> dict:
    """The verdict and pitch figures; max |pitch| from SETTLED_S on (before it, the scenario's
    own step-on tilt is the maximum of every run); a host overrun's worst gap."""
    rows = read_states(out / STATES_CSV) if (out / STATES_CSV).exists() else []
    t, theta = [r[0] for r in rows], [r[1] for r in rows]
    overrun = (summary.get("host_overruns") or [None])[0]
    return {"verdict": summary["verdict"], "pitch_rms_deg": summary.get("pitch_rms_deg"),
            "max_abs_pitch_deg": math.degrees(max_abs_after(t, theta, SETTLED_S)) if rows else None,
            "overrun": f"{overrun['board']} {overrun['gap_ms']:.0f} ms" if overrun else None,
            "overruns_at_start_up": bool(overrun) and overruns_before_joining(summary) is not None,
            "deadline_misses": sum(n or 0 for n in (summary.get("deadline_misses") or {}).values())}


def measure(runs: int, scenario: str, sides=("ours", "external"), say=lambda text: None
            ) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {side: [] for side in sides}
    with tempfile.TemporaryDirectory(prefix="escooter-bench-ext-") as tmp:
        for i in range(runs):
            for n, side in enumerate(out):
                say(f"run {i + 1}/{runs}: {side} master ...")
                folder = Path(tmp) / f"{n}-{i}"
                out[side].append(figures(folder, run_once(folder, scenario, side)))
    return out


def _median(rows: list[dict], key: str) -> float | None:
    values = [r[key] for r in rows if r[key] is not None]
    return statistics.median(values) if values else None


def format_table(results: dict[str, list[dict]], scenario: str) -> str:
    width = max(10, *(len(side) for side in results))
    lines = [f"{scenario}, real time on udp_multicast: verdict, pitch RMS after release, max |pitch| "
             f"from {SETTLED_S:g} s after release",
             f"{'master':<{width}} {'run':>3}  {'verdict':<14} {'RMS deg':>8} {'max deg':>8}"]
    for side, rows in results.items():
        for i, r in enumerate(rows, 1):
            rms, peak = r["pitch_rms_deg"], r["max_abs_pitch_deg"]
            lines.append(f"{side:<{width}} {i:>3}  {r['verdict']:<14} "
                         f"{'-' if rms is None else format(rms, '8.3f'):>8} "
                         f"{'-' if peak is None else format(peak, '8.2f'):>8}"
                         + (f"  (worst gap: {r['overrun']}"
                            + (", all before its first valid frame" if r["overruns_at_start_up"] else "")
                            + f"; {r['deadline_misses']} deadline misses)" if r["overrun"] else ""))
    for side, rows in results.items():
        verdicts = [r["verdict"] for r in rows]
        counts = ", ".join(f"{verdicts.count(v)} {v}" for v in dict.fromkeys(verdicts))
        rms, peak = _median(rows, "pitch_rms_deg"), _median(rows, "max_abs_pitch_deg")
        lines.append(f"{side:<{width}} median: RMS {'-' if rms is None else format(rms, '.3f')} deg, "
                     f"max {'-' if peak is None else format(peak, '.2f')} deg ({counts})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.bench.external_master",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=5, help="runs per master (default: 5)")
    p.add_argument("--scenario", default="default", help="scenario name or file (default: default)")
    p.add_argument("--sides", nargs="+", default=["ours", "external"], metavar="SIDE",
                   help="who rides in the master's seat, alternating: ours, or external[:chrt][@PRIORITY] "
                        "(see above; default: ours external)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON (default: a table)")
    args = p.parse_args(argv)
    if not EXAMPLE.exists():
        print(f"python -m hil.bench.external_master: {EXAMPLE} not found; run it from a checkout",
              file=sys.stderr)
        return 2
    bad = [side for side in args.sides if not SIDE.fullmatch(side)]
    if bad:
        p.error(f"--sides {bad[0]!r}: write ours or external[:chrt][@PRIORITY]")
    results = measure(args.runs, args.scenario, args.sides,
                      lambda text: print(text, file=sys.stderr, flush=True))
    print(json.dumps(results, indent=2) if args.json else format_table(results, args.scenario))
    return 0


if __name__ == "__main__":
    sys.exit(main())
