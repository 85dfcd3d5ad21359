"""Real time on a busy 2-core host: verdicts of default runs, idle and beside a CPU hog, and
the boards' lateness against the host's own floor (cyclictest, Debian package rt-tests).

    python -m hil.bench.realtime_holds [--idle-runs 20] [--loaded-runs 5] [--rates 500 1000]
                                   [--scheduling fifo|normal] [--floor-s 10]

Part 1 runs `escooter-sil run` (the default scenario, real time, a fresh ff01:: group per run)
--idle-runs times on the idle machine and --loaded-runs times with one
``python3 -c 'while True: pass'`` beside it, and counts the verdicts: the goal is 0 falls and 0
host overruns. It prints the largest scheduling gap, the p99 and max release lateness over all
boards and runs, and the scheduling policy the boards got.

Part 2, per control rate: one rest_10s run of --floor-s seconds, then cyclictest with six
threads (five boards and the recorder) at the same period, policy and priority, as long. Late
wake-ups are releases more than half a period late, per 10 000 periods, counted the same way on
both sides; deadline misses (a tick that ended after the next release) are the boards' own.
cyclictest runs after our run, not beside it: each would load the other's CPUs.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from hil.running.realtime.host import RT_PRIORITY
from hil.transport.spec import default_udp_spec

BOARDS = ("plant", "master", "motor-left", "motor-right", "hmi")
CONTROL_BOARDS = ("plant", "master", "motor-left", "motor-right")  # at the control rate


def fresh_bus() -> str:
    return str(default_udp_spec(fresh=True))


def run_once(out: Path, scheduling: str, *extra: str) -> dict:
    subprocess.run([sys.executable, "-m", "hil.cli.main", "run", "--bus", fresh_bus(), "--out",
                    str(out), "--scheduling", scheduling, *extra], capture_output=True,
                   timeout=600)
    summary = json.loads((out / "summary.json").read_text())
    summary["nodes"] = {n: json.loads((out / f"node-{n}.json").read_text()) for n in BOARDS
                        if (out / f"node-{n}.json").exists()}
    return summary


class CpuHog:
    """One busy loop on the side, ended by its PID."""

    def __enter__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        return self

    def __exit__(self, *exc):
        self.proc.kill()
        self.proc.wait()


def verdict_runs(n: int, scheduling: str, tmp: Path, label: str) -> None:
    summaries = []
    for i in range(n):
        summaries.append(run_once(tmp / f"{label}-{i}", scheduling))
        print(f"  {label} run {i + 1}/{n}: {summaries[-1]['verdict']}", file=sys.stderr, flush=True)
    verdicts = [s["verdict"] for s in summaries]
    gaps = [max(v for k, v in s["longest_gap_ms"].items() if k in CONTROL_BOARDS and v is not None)
            for s in summaries]
    p99 = [max(s["lateness_ms"][b]["p99"] for b in CONTROL_BOARDS) for s in summaries]
    late_max = [max(s["lateness_ms"][b]["max"] for b in CONTROL_BOARDS) for s in summaries]
    policies = {p for s in summaries for p in s["scheduling"].values()}
    counts = ", ".join(f"{verdicts.count(v)} {v}" for v in dict.fromkeys(verdicts))
    print(f"{label:<12} {n:>3} runs: {counts}; longest scheduling gap {max(gaps):.1f} ms "
          f"(median run {statistics.median(gaps):.1f}); release lateness p99 {max(p99):.2f} ms "
          f"(median run {statistics.median(p99):.2f}), max {max(late_max):.2f} ms; "
          f"policy {', '.join(sorted(policies))}")


def cyclictest(period_us: int, seconds: float, scheduling: str) -> dict | None:
    """cyclictest -t 6 at one period: late wake-ups per 10 000, p99 and max latency (us)."""
    if shutil.which("cyclictest") is None:
        return None
    policy = ["--policy=fifo", "-p", str(RT_PRIORITY)] if scheduling == "fifo" else ["--policy=other"]
    hist_max = 2 * period_us
    res = subprocess.run(["cyclictest", "-q", "-t", "6", "-d", "0", "-i", str(period_us),
                          "-D", f"{int(seconds)}", "-h", str(hist_max), *policy],
                         capture_output=True, text=True, timeout=seconds + 60)
    counts: dict[int, int] = {}
    overflows = 0
    max_us = 0
    for line in res.stdout.splitlines():
        if re.fullmatch(r"\d{6}(\s+\d+)+", line.strip()):
            us, *per_thread = (int(v) for v in line.split())
            counts[us] = counts.get(us, 0) + sum(per_thread)
        elif line.startswith("# Histogram Overflows:"):
            overflows = sum(int(v) for v in line.split(":")[1].split())
        elif line.startswith("# Max Latencies:"):
            max_us = max(int(v) for v in line.split(":")[1].split())
    total = sum(counts.values()) + overflows
    if not total:
        return None
    late = overflows + sum(n for us, n in counts.items() if us > period_us / 2)
    seen, p99 = 0, None
    for us in sorted(counts):
        seen += counts[us]
        if seen >= 0.99 * total:
            p99 = us
            break
    return {"per_10k": 1e4 * late / total, "late": late,
            "p99_ms": (p99 if p99 is not None else hist_max) / 1e3,
            "max_ms": max_us / 1e3, "samples": total}


def floor_figures(rate: float, seconds: float, scheduling: str, tmp: Path) -> dict:
    """One rest_10s run at ``rate``, then cyclictest at its period, as long: the boards'
    figures and the host's (``host`` None without cyclictest)."""
    s = run_once(tmp / f"floor-{rate:g}", scheduling, "--scenario", "rest_10s", "--duration",
                 str(seconds), "--rate", str(rate))
    nodes = {n: r for n, r in s["nodes"].items() if n in CONTROL_BOARDS}
    periods = sum(r["periods"] for r in nodes.values())
    late = sum(r["late_wakeups"] for r in nodes.values())
    misses = sum(r["deadline_misses"] for r in nodes.values())
    return {"rate_hz": rate, "verdict": s["verdict"], "periods": periods,
            "late_wakeups": late, "late_wakeups_per_10k": 1e4 * late / periods,
            "deadline_misses": misses, "misses_per_10k": 1e4 * misses / periods,
            "lateness_p99_ms": max(r["lateness_p99_ms"] for r in nodes.values()),
            "lateness_max_ms": max(r["lateness_max_ms"] for r in nodes.values()),
            "scheduling": sorted(set(s["scheduling"].values())),
            "host": cyclictest(int(round(1e6 / rate)), seconds, scheduling)}


def ratio_text(ours: float, host: float) -> str:
    if not host:
        return "1.0x" if not ours else "- (host 0)"
    return f"{ours / host:.1f}x"


def floor_comparison(rate: float, seconds: float, scheduling: str, tmp: Path) -> None:
    # The counts are printed beside the rates: a few events per 10 000 periods are a handful
    # in a run, and a ratio of two handfuls is mostly counting noise.
    f = floor_figures(rate, seconds, scheduling, tmp)
    late, host = f["late_wakeups_per_10k"], f["host"]
    print(f"{rate:>6g} Hz  boards: late wake-ups {late:7.2f}/10k ({f['late_wakeups']} of "
          f"{f['periods']}), deadline misses {f['misses_per_10k']:.2f}/10k "
          f"({f['deadline_misses']}), lateness p99 {f['lateness_p99_ms']:.3f} ms max "
          f"{f['lateness_max_ms']:.3f} ms; verdict {f['verdict']}")
    if host is None:
        print("           cyclictest: not installed (apt-get install rt-tests)")
        return
    print(f"{'':>9}  host:   late wake-ups {host['per_10k']:7.2f}/10k ({host['late']} of "
          f"{host['samples']}, cyclictest), lateness p99 {host['p99_ms']:.3f} ms max "
          f"{host['max_ms']:.3f} ms; boards/host: late wake-ups {ratio_text(late, host['per_10k'])}, "
          f"deadline misses {ratio_text(f['misses_per_10k'], host['per_10k'])}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--idle-runs", type=int, default=20, help="default runs on the idle machine (20)")
    ap.add_argument("--loaded-runs", type=int, default=5, help="default runs beside a CPU hog (5)")
    ap.add_argument("--rates", type=float, nargs="*", default=[500.0, 1000.0],
                    help="control rates of the floor comparison (500 1000)")
    ap.add_argument("--floor-s", type=float, default=10.0, help="seconds per floor run (10)")
    ap.add_argument("--scheduling", choices=("fifo", "normal"), default="fifo",
                    help="the boards' policy, and cyclictest's (fifo)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        print(f"scheduling: {args.scheduling}")
        if args.idle_runs:
            verdict_runs(args.idle_runs, args.scheduling, tmp, "idle")
        if args.loaded_runs:
            with CpuHog():
                verdict_runs(args.loaded_runs, args.scheduling, tmp, "one CPU hog")
        for rate in args.rates:
            floor_comparison(rate, args.floor_s, args.scheduling, tmp)


if __name__ == "__main__":
    main()
