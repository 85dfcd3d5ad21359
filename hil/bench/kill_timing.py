"""Kill faults in real time: how late a board's power is cut, how soon a restarted one is back.

    python -m hil.bench.kill_timing [--runs 4] [--rates 500 1000]

Per control rate, --runs real-time runs of rest_10s (10 s after release), each with five kills:
the HMI at 1, 3, 5 and 7 s, back 0.5 s later, and the right motor slave at 9 s, back at 9.2 s
(four runs: 20 kills, 20 restarts). Kill lateness is the power cut's board time against
release + start_s; restart latency the replacement's first frame against release +
restart_at_s, which includes the wait for the board's first period from then (up to 100 ms for
the 10 Hz HMI, one control period for a motor slave). Medians and maxima per board, and the
runs' verdicts: a host that does not run a board on time (a host overrun) cuts its power late.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from hil.transport.spec import default_udp_spec

KILLS = ("kill board=hmi start_s=1 restart_at_s=1.5", "kill board=hmi start_s=3 restart_at_s=3.5",
         "kill board=hmi start_s=5 restart_at_s=5.5", "kill board=hmi start_s=7 restart_at_s=7.5",
         "kill board=motor-right start_s=9 restart_at_s=9.2")


def one_run(out: Path, rate: float) -> dict:
    faults = [word for rule in KILLS for word in ("--fault", rule)]
    subprocess.run([sys.executable, "-m", "hil.cli.main", "run", "--bus",
                    str(default_udp_spec(fresh=True)), "--scenario", "rest_10s", "--rate", f"{rate:g}",
                    "--out", str(out), *faults], capture_output=True, timeout=600)
    return json.loads((out / "summary.json").read_text())


def figures(summaries: list[dict]) -> dict[str, list[float]]:
    """Kill lateness and restart latency per board, in ms."""
    out: dict[str, list[float]] = {}
    for s in summaries:
        release = s["release_time_s"]
        for k in s["injected_faults"]:
            out.setdefault(f"{k['kill']} kill lateness", []).append(
                1e3 * (k["at_s"] - release - k["t_s"]))
            if k.get("restarted_at_s") is not None:
                out.setdefault(f"{k['kill']} restart latency", []).append(
                    1e3 * (k["restarted_at_s"] - release - k["restart_at_s"]))
    return dict(sorted(out.items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=4, help="runs per rate, five kills each (default 4)")
    ap.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0],
                    help="control rates, Hz (default 500 1000)")
    args = ap.parse_args()
    print("| rate | what | n | median | max |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="escooter-kills-") as tmp:
        for rate in args.rates:
            summaries = [one_run(Path(tmp) / f"{rate:g}-{i}", rate) for i in range(args.runs)]
            verdicts = ", ".join(s["verdict"] for s in summaries)
            for what, values in figures(summaries).items():
                print(f"| {rate:g} Hz | {what} | {len(values)} | {statistics.median(values):.3f} ms "
                      f"| {max(values):.3f} ms |", flush=True)
            print(f"| {rate:g} Hz | verdicts | {len(summaries)} | {verdicts} | |", flush=True)


if __name__ == "__main__":
    main()
