"""How the lockstep's cost grows: wall time per simulated second against the control rate and
against the run's length, and the peak memory of each run.

    python -m hil.bench.lockstep_scaling [--rates 100 250 500 1000] [--durations 10 60 600]

Each run is rest_10s (a rider standing still) in a fresh process, so that its peak resident
memory (ru_maxrss) is its own; the wall time is the simulation loop's (the summary's
wall_time_s, start-up not counted). A run that held its states or frames in memory would grow
with the duration; the recorder streams both to disk, so the peak should stay flat.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile

ONE_RUN = """
import json, resource, sys, tempfile
from pathlib import Path
import can_dbc
from hil import scenarios as scenario_mod
from hil.running.lockstep import run_lockstep
from hil.running.plan import RunPlan
rate, duration = float(sys.argv[1]), float(sys.argv[2])
sc = scenario_mod.load("rest_10s").with_overrides(control_rate_hz=rate, duration_s=duration)
with tempfile.TemporaryDirectory() as tmp:
    s = run_lockstep(RunPlan.build(sc, can_dbc.default_database()), Path(tmp))
print(json.dumps({"sim_s": s["total_sim_time_s"], "wall_s": s["wall_time_s"],
                  "frames": sum(s["frames_by_message"].values()),
                  "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def one_run(rate: float, duration: float) -> dict:
    res = subprocess.run([sys.executable, "-c", ONE_RUN, str(rate), str(duration)],
                         capture_output=True, text=True, timeout=duration * 20 + 120,
                         cwd=tempfile.gettempdir())
    if res.returncode:
        raise RuntimeError(res.stderr[-2000:])
    return json.loads(res.stdout)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="*", default=[100, 250, 500, 1000])
    ap.add_argument("--durations", type=float, nargs="*", default=[10, 60, 600])
    args = ap.parse_args(argv)
    print("rest_10s in lockstep, one process per run")
    print(f"{'rate Hz':>8} {'duration s':>10} {'wall s':>8} {'wall per sim s':>15} "
          f"{'us per period':>14} {'frames':>9} {'peak RSS MB':>12}")
    for rate, duration in [(r, 10.0) for r in args.rates] + [(500.0, d) for d in args.durations if d != 10]:
        r = one_run(rate, duration)
        per_s = r["wall_s"] / r["sim_s"]
        print(f"{rate:>8g} {duration:>10g} {r['wall_s']:>8.2f} {per_s:>13.3f} s "
              f"{1e6 * per_s / rate:>14.0f} {r['frames']:>9} {r['max_rss_mb']:>12.1f}", flush=True)


if __name__ == "__main__":
    main()
