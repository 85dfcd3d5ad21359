"""Does the live dashboard keep up? `run --watch` at 500 Hz and 1 kHz, its page open in headless
Chromium, measured in the browser.

    python -m hil.bench.watch_keeps_up [--rates 500 1000] [--duration 10] [--screenshot FILE]

Per run (the default scenario, real time on udp_multicast):

- updates/s: how many times a second an update of the page landed in the browser (the page
  clock's stream, the last of each update, hooked in BokehJS), over the run, and the fewest in
  any whole second of it;
- behind: at each update, the browser's clock minus the bus time of the newest frame it
  brought (the frame's own timestamp, t = 0 plus t), the clocks' offset taken out: median,
  95th percentile and worst;
- frames: what the page's table counts per message at the end against bus.log (the frames the
  boards sent, merged from their journals): the watcher lost none when they are equal.

``--screenshot FILE`` saves the page at the end of the first run (the README's picture).
Needs the [watch] and [test] extras (Bokeh, selenium) and Debian's chromium and
chromium-driver.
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
import time
from collections import Counter
from pathlib import Path

import can

import can_dbc
from hil.bench import browser as chromium
from hil.bench.realtime_holds import fresh_bus
from hil.evidence.recorder import frame_counts

URL = re.compile(r"live view: (http://127\.0\.0\.1:\d+/\?token=[\w-]+)")  # with its token
GOALS = "goals: at least 10 updates/s, at most 200 ms behind, no frame lost"


class Run:
    """`escooter-sil run --watch` in a subprocess; its stderr collected by a thread."""

    def __init__(self, out: Path, rate: int, duration_s: float, *extra: str):
        cmd = [sys.executable, "-m", "hil.cli.main", "run", "--bus", fresh_bus(), "--out",
               str(out), "--scenario", "default", "--rate", str(rate), "--duration",
               str(duration_s), "--watch", *extra]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True)
        self.lines: list[str] = []
        stderr = self.proc.stderr
        assert stderr is not None  # stderr=PIPE
        self._pump = threading.Thread(target=lambda: self.lines.extend(stderr), daemon=True)
        self._pump.start()

    def wait_for(self, text: str, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not any(text in line for line in list(self.lines)):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError(f"run --watch never said {text!r}: " + "".join(self.lines)[-2000:])
            time.sleep(0.05)

    def url(self, timeout_s: float = 120.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.proc.poll() is None:
            for line in list(self.lines):
                if (match := URL.search(line)) is not None:
                    return match.group(1)
            time.sleep(0.05)
        raise RuntimeError("run --watch printed no URL: " + "".join(self.lines)[-2000:])

    def wait(self, timeout_s: float = 600.0) -> int:
        try:
            return self.proc.wait(timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()


def page_counts(text: str, names) -> Counter:
    """The page's Messages table: frames per message name."""
    counts: Counter = Counter()
    for name in names:
        match = re.search(rf"^{re.escape(name)} (\d+) ", text, re.M)
        if match:
            counts[name] = int(match.group(1))
    return counts


def bus_log_counts(path: Path, names: dict[int, str]) -> Counter:
    with can.LogReader(path) as reader:
        return Counter(frame_counts(names, Counter(m.arbitration_id for m in reader)))


def percentile(values, q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


def measure(rate: int, duration_s: float, screenshot: Path | None) -> dict:
    db = can_dbc.default_database()
    names = can_dbc.frame_names(db)
    with tempfile.TemporaryDirectory(prefix="escooter-watch-bench-") as tmp:
        out = Path(tmp) / "run"
        # The browser first: started beside the five real-time boards it takes seconds.
        with chromium.HeadlessChromium() as browser:
            run = Run(out, rate, duration_s)
            try:
                browser.open(run.url())
                browser.install_probe()
                offset = browser.clock_offset_s()
                if screenshot is not None:  # the page as the run goes, near its end
                    run.wait_for("plant RELEASED")
                    time.sleep(0.8 * duration_s)
                    browser.screenshot(screenshot)
                rc = run.wait()
                time.sleep(0.2)  # the page's last update (it lingers after the run) has landed
                seen, text = browser.updates(), browser.text()
                first = re.search(r"timestamp ([\d.]+)", text)  # the page's t = 0
                if first is None:
                    raise RuntimeError("the page shows no bus time: no frame reached it")
                t0 = float(first.group(1))
            finally:
                run.wait(30)
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        logged = bus_log_counts(out / "bus.log", names)
    shown = page_counts(text, logged)
    # Only while frames flowed: up to the first update that brought the run's last frame.
    last_bus_t = max(t for _, t in seen)
    live = seen[:next(i for i, (_, t) in enumerate(seen) if t == last_bus_t) + 1]
    behind = [w - offset - (t0 + t) for w, t in live]
    per_second = Counter(int(w - live[0][0]) for w, _ in live)
    full_seconds = [per_second[s] for s in range(1, int(live[-1][0] - live[0][0]))]
    lost = {m: n - shown.get(m, 0) for m, n in logged.items() if shown.get(m, 0) != n}
    frames = sum(logged.values())
    return {"rate_hz": rate, "exit": rc, "verdict": summary.get("verdict"),
            "frames_per_s": frames / max(1e-9, summary.get("wall_time_s") or duration_s),
            "updates_per_s": (len(live) - 1) / max(1e-9, live[-1][0] - live[0][0]),
            "worst_second": min(full_seconds) if full_seconds else len(live),
            "behind_median_ms": 1e3 * statistics.median(behind),
            "behind_p95_ms": 1e3 * percentile(behind, 0.95),
            "behind_max_ms": 1e3 * max(behind),
            "frames": frames, "frames_shown": sum(shown.values()), "lost": sum(lost.values())}


ROW = ("{rate:>4} Hz {verdict:<13} {frames_per_s:>8.0f} {updates_per_s:>9.1f} {worst_second:>7.0f} "
       "{behind_median_ms:>11.0f} ms {behind_p95_ms:>6.0f} ms {behind_max_ms:>6.0f} ms "
       "{frames:>8.0f} {frames_shown:>8.0f} {lost:>6.0f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", type=int, nargs="+", default=[500, 1000])
    ap.add_argument("--runs", type=int, default=3, help="runs per rate (default 3)")
    ap.add_argument("--duration", type=float, default=10.0, help="s of each run (default 10)")
    ap.add_argument("--screenshot", type=Path, default=None,
                    help="save the page near the end of the first run (PNG)")
    args = ap.parse_args(argv)
    if (reason := chromium.missing()) is not None:
        print(f"watch_keeps_up: {reason}", file=sys.stderr)
        return 2
    print(f"run --watch, default scenario, {args.duration:g} s, page in headless Chromium; {GOALS}")
    print(f"{'rate':>7} {'verdict':<13} {'frames/s':>8} {'updates/s':>9} {'worst s':>7} "
          f"{'behind: median':>14} {'p95':>9} {'max':>9} {'bus.log':>8} {'page':>8} {'lost':>6}")
    shot = args.screenshot
    for rate in args.rates:
        results = []
        for _ in range(args.runs):
            results.append(measure(rate, args.duration, shot))
            shot = None
            print(ROW.format(**results[-1], rate=rate), flush=True)
        if len(results) > 1:
            med = {k: statistics.median(r[k] for r in results)
                   for k in ("frames_per_s", "updates_per_s", "worst_second", "behind_median_ms",
                             "behind_p95_ms", "behind_max_ms", "frames", "frames_shown", "lost")}
            verdicts = Counter(r["verdict"] for r in results)
            print(ROW.format(**med, rate=rate, verdict="median") +
                  "   (" + ", ".join(f"{n} {v}" for v, n in verdicts.items()) + ")", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
