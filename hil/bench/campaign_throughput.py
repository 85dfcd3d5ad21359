"""Campaign throughput: scenario-seconds simulated per wall second, N Dask workers against one
process running the same runs in a row, in one run of this benchmark.

    python -m hil.bench.campaign_throughput [--runs 12] [--duration 5] [--workers N]

The runs are one cell of drop_sweep's kind (rest_10s, 10 % PLANT_SENSORS loss) over --runs
seeds, each --duration s after release (+0.5 s calibration hold). Each run writes its folder
as a campaign run does. Both sides are warm: the serial process and each worker first do one
short run (imports, filterpy's scipy), which is not counted. Parallel efficiency = speedup / N.
The cluster's start-up is timed apart and also shown folded in (what a short campaign pays).
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import tempfile
import time
from pathlib import Path

import can_dbc
from hil import scenarios as scenario_mod
from hil.campaign import engine, job
from hil.campaign.matrix import Run
from hil.extras import ExtraMissing, require
from hil.running.plan import RunPlan

CALIBRATION_S = 0.5  # the rest_10s hold before release, simulated too


def _runs(n: int, duration: float, first_index: int = 0) -> list[Run]:
    base = scenario_mod.load("rest_10s").with_overrides(duration_s=duration)
    base = base.with_faults(["drop message=PLANT_SENSORS p=0.1"])
    db = can_dbc.default_database()
    return [Run(first_index + i, f"bench,duration_s={duration:g}", (), seed,
                RunPlan.build(base.with_overrides(seed=seed), db)) for i, seed in enumerate(range(n))]


def _warm_up(root: str) -> None:
    job.execute(_runs(1, 0.2, first_index=10_000)[0], root)


def measure(n_runs: int = 12, duration: float = 5.0, workers: int | None = None) -> dict:
    """Serial against ``workers`` Dask workers over the same runs, both warm; ``ExtraMissing``
    before any run when Dask is not installed."""
    require("campaign", "the campaign benchmark")
    workers = workers or engine.default_workers()
    runs = _runs(n_runs, duration)
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        serial_root = str(Path(tmp) / "serial")
        _warm_up(serial_root)
        t0 = time.perf_counter()
        serial_walls = [job.execute(r, serial_root)["wall_s"] for r in runs]
        serial_s = time.perf_counter() - t0

        parallel_root = str(Path(tmp) / "parallel")
        t0 = time.perf_counter()
        with engine.cluster(workers) as client:
            start_s = time.perf_counter() - t0
            client.run(_warm_up, parallel_root)  # on every worker
            t1 = time.perf_counter()
            rows = [row for _, row, error in engine.completed(
                client, functools.partial(job.execute, root=parallel_root), runs)
                if error is None and row is not None and not row["error"]]
            parallel_s = time.perf_counter() - t1
    if len(rows) != len(runs):
        raise RuntimeError("a parallel run failed")
    sim_s = n_runs * (duration + CALIBRATION_S)
    speedup = serial_s / parallel_s
    return {"runs": n_runs, "run_sim_s": duration + CALIBRATION_S, "workers": workers,
            "cores": engine.default_workers(), "serial_s": serial_s, "parallel_s": parallel_s,
            "serial_sim_s_per_s": sim_s / serial_s, "parallel_sim_s_per_s": sim_s / parallel_s,
            "serial_median_run_s": statistics.median(serial_walls),
            "parallel_median_run_s": statistics.median(r["wall_s"] for r in rows),
            "speedup": speedup, "efficiency": speedup / workers, "cluster_start_s": start_s,
            "efficiency_with_start": serial_s / (parallel_s + start_s) / workers}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated s after release per run")
    ap.add_argument("--workers", type=int, default=engine.default_workers())
    args = ap.parse_args(argv)
    try:
        m = measure(args.runs, args.duration, args.workers)
    except ExtraMissing as exc:
        sys.exit(f"campaign_throughput: {exc}")
    print(f"{m['runs']} runs x {m['run_sim_s']:g} s simulated, rest_10s with 10 % "
          f"PLANT_SENSORS loss; {m['workers']} workers on {m['cores']} cores")
    print(f"  one process, in a row : {m['serial_s']:7.2f} s wall  {m['serial_sim_s_per_s']:6.2f} "
          f"scenario-s per s (median run {m['serial_median_run_s']:.2f} s)")
    print(f"  {m['workers']} Dask workers        : {m['parallel_s']:7.2f} s wall  "
          f"{m['parallel_sim_s_per_s']:6.2f} scenario-s per s (median run "
          f"{m['parallel_median_run_s']:.2f} s)")
    print(f"  speedup {m['speedup']:.2f}x, parallel efficiency {m['efficiency']:.0%} (goal >= 80 %)")
    print(f"  cluster start {m['cluster_start_s']:.2f} s; with it folded in: efficiency "
          f"{m['efficiency_with_start']:.0%}")


if __name__ == "__main__":
    main()
