"""Run every benchmark and print one table to paste into an issue (--json: the same figures,
machine-readable).

    escooter-sil bench            # about 2 minutes
    escooter-sil bench --quick    # shorter runs, about a minute: a first look
    escooter-sil bench --json > bench.json

Parts (each also a module of hil/bench/ with its own options and detail, run as
`python -m hil.bench.NAME`):
- lockstep (hil.bench.lockstep_rtf): wall time per simulated 500 Hz period of paper_fig12, against
  the library floor (the cantools encodes and decodes, the candump writes and the filterpy step
  the frames and the filter cannot avoid), measured in the same run, and what those calls cost
  inside the run (more than in their tight loops); beside it
  (hil.bench.control_period) what the plant, the sensors and the controller cost on their own, the
  work the emulation needs besides those library calls;
- realtime (hil.bench.realtime_holds): one rest_10s run in real time on udp_multicast, the control
  boards' release lateness and deadline misses; where cyclictest (Debian package rt-tests) is
  installed, cyclictest with as many threads at the same period and policy, right after our run
  (beside it, each would load the other's two cores): the lateness the host itself allows;
- dump (hil.bench.dump_rate): the highest frame rate `dump` follows without loss;
- campaign (hil.bench.campaign_throughput): scenario-seconds per wall second on a LocalCluster
  against one process, the parallel efficiency; it needs the campaign extra (Dask): without
  it the other parts run and this row says how to install it;
- machine: cores, Python, and a reference loop, so figures of two machines can be compared.
Speed figures are printed, never asserted: these machines are noisy.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

NAME = "bench"
HELP = "run every benchmark; one table (or --json) to paste into an issue"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the figures as JSON (default: a table)")
    p.add_argument("--quick", action="store_true",
                   help="shorter runs and fewer repeats: a first look, noisier (default: off)")


def measure(quick: bool, say) -> dict:
    from hil.bench import campaign_throughput, control_period, dump_rate, lockstep_rtf, realtime_holds
    from hil.campaign.engine import default_workers
    from hil.extras import ExtraMissing

    say("lockstep: timed runs and one profiled run of paper_fig12 ...")
    lock = lockstep_rtf.measure("paper_fig12", 500.0, repeats=1 if quick else 3)
    parts = control_period.measure(500.0, 2000 if quick else 5000, 3 if quick else 7)
    model_us = parts["plant"] + parts["sensors"] + parts["controller"]  # the filter is in the floor
    say("realtime: a rest_10s run in real time, then cyclictest ...")
    with tempfile.TemporaryDirectory(prefix="escooter-bench-") as tmp:
        rt = realtime_holds.floor_figures(500.0, 4.0 if quick else 10.0, "fifo", Path(tmp))
    say("dump: frame rates without loss ...")
    rates = [2000, 7400] if quick else [2000, 4000, 7400, 9000, 15000, 30000]
    lossless = dump_rate.measure(rates, 1.0 if quick else 2.0, 1 if quick else 3)
    say("campaign: one process against a LocalCluster ...")
    try:
        camp = campaign_throughput.measure(4 if quick else 12, 1.0 if quick else 5.0)
    except ExtraMissing as exc:  # no Dask: the row says how to install it
        campaign = {"not_measured": str(exc)}
    else:
        campaign = {"workers": camp["workers"], "serial_sim_s_per_s": camp["serial_sim_s_per_s"],
                    "parallel_sim_s_per_s": camp["parallel_sim_s_per_s"],
                    "speedup": camp["speedup"], "efficiency": camp["efficiency"],
                    "cluster_start_s": camp["cluster_start_s"]}
    host = rt["host"]
    return {
        "machine": {"date": _dt.date.today().isoformat(), "platform": platform.platform(),
                    "python": platform.python_version(), "cores": default_workers(),
                    "cpu_count": os.cpu_count(), "reference_loop_us": lock["reference_loop_us"],
                    "quick": quick},
        "lockstep": {"scenario": lock["scenario"], "rate_hz": lock["rate_hz"],
                     "period_us": lock["period_us"], "library_floor_us": lock["library_floor_us"],
                     "period_over_floor": lock["period_us"] / lock["library_floor_us"],
                     "library_in_run_us": lock["library_in_run_us"], "model_us": model_us,
                     "realtime_factor": lock["realtime_factor"],
                     "ideal_bus_period_us": lock["ideal_period_us"]},
        "realtime": {"rate_hz": rt["rate_hz"], "verdict": rt["verdict"], "scheduling": rt["scheduling"],
                     "lateness_p99_ms": rt["lateness_p99_ms"], "lateness_max_ms": rt["lateness_max_ms"],
                     "misses_per_10k": rt["misses_per_10k"],
                     "late_wakeups_per_10k": rt["late_wakeups_per_10k"],
                     "host": None if host is None else {
                         "tool": "cyclictest", "lateness_p99_ms": host["p99_ms"],
                         "lateness_max_ms": host["max_ms"], "late_wakeups_per_10k": host["per_10k"],
                         "samples": host["samples"]}},
        "dump": {"lossless_fps": lossless, "rates_tried": rates},
        "campaign": campaign,
    }


def table(f: dict) -> str:
    m, lock, rt, dump, camp = (f[k] for k in ("machine", "lockstep", "realtime", "dump", "campaign"))
    host = rt["host"]
    rows = [
        ("lockstep", f"wall per simulated {lock['rate_hz']:g} Hz period", f"{lock['period_us']:.0f} us"),
        ("lockstep", "library floor (cantools, candump writer, filterpy)",
         f"{lock['library_floor_us']:.0f} us (period / floor {lock['period_over_floor']:.2f})"),
        ("lockstep", "the same library calls inside the run",
         f"{lock['library_in_run_us']:.0f} us "
         f"({lock['library_in_run_us'] / lock['library_floor_us']:.2f}x the floor)"),
        ("lockstep", "plant, sensors, controller on their own",
         f"{lock['model_us']:.0f} us (floor + these {lock['library_floor_us'] + lock['model_us']:.0f} us)"),
        ("lockstep", f"real-time factor ({lock['scenario']})", f"{lock['realtime_factor']:.2f}x"),
        ("lockstep", "the CAN bus model against --bus-model ideal",
         f"{lock['period_us'] / lock['ideal_bus_period_us']:.2f}x "
         f"({lock['ideal_bus_period_us']:.0f} us per period on the ideal bus)"),
        ("realtime", f"release lateness p99 / max, {rt['rate_hz']:g} Hz",
         f"{rt['lateness_p99_ms']:.3f} / {rt['lateness_max_ms']:.3f} ms"
         + (f"; host {host['lateness_p99_ms']:.3f} / {host['lateness_max_ms']:.3f} ms (cyclictest)"
            if host else "; host: no cyclictest (apt-get install rt-tests)")),
        ("realtime", "deadline misses per 10k periods", f"{rt['misses_per_10k']:.1f}"),
        ("realtime", "late wake-ups per 10k periods", f"{rt['late_wakeups_per_10k']:.1f}"
         + (f"; host {host['late_wakeups_per_10k']:.1f}" if host else "")),
        ("realtime", "verdict, scheduling", f"{rt['verdict']}, {', '.join(rt['scheduling'])}"),
        ("dump", "highest rate without loss",
         f"{dump['lossless_fps']:.0f} frames/s" if dump["lossless_fps"] else "none of the rates tried"),
        ("campaign", "parallel efficiency", f"not measured: {camp['not_measured']}")
        if "not_measured" in camp else
        ("campaign", f"parallel efficiency, {camp['workers']} workers",
         f"{camp['efficiency']:.0%} ({camp['parallel_sim_s_per_s']:.1f} against "
         f"{camp['serial_sim_s_per_s']:.1f} scenario-s per s)"),
        ("machine", "reference loop sum(range(1000))", f"{m['reference_loop_us']:.1f} us"),
    ]
    head = (f"escooter-sil bench{' --quick' if m['quick'] else ''}, {m['date']}: {m['platform']}, "
            f"{m['cores']} cores, Python {m['python']}")
    width = max(len(r[1]) for r in rows)
    lines = [head, ""] + [f"{part:<9} {what:<{width}}  {value}" for part, what, value in rows]
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    figures = measure(args.quick, lambda text: print(text, file=sys.stderr, flush=True))
    print(json.dumps(figures, indent=2) if args.json else table(figures))
    return 0
