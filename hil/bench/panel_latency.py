"""How long does an input on the page take to reach the bus? `run --watch`, its page open in
headless Chromium, the panel's Push button clicked again and again.

    python -m hil.bench.panel_latency [--clicks 20] [--after 0] [--duration 70] [--screenshot FILE]

Each click is timed in the browser, on its clock, just before the DOM click; its BENCH_RIDER
frame is the first in bus.log with the click's PushCount (the bench journals each frame as it
sends it). The clicks start ``--after`` seconds after the release (30: once the page's 20 s window is full,
its steady state). Latency = the frame's timestamp minus the click's, the two clocks' offset taken out
(the same machine: microseconds). The click goes over Bokeh's websocket to the server, whose
callback sends the frame at once. Printed: the median, the 90th percentile and the worst, with
the goal (a median under 100 ms on 2 cores). ``--screenshot FILE`` saves the page with the
rider leaning (the README's picture). Needs the [watch] and [test] extras and Debian's chromium
and chromium-driver.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import can

import can_dbc
from hil.bench import browser as chromium
from hil.bench.watch_keeps_up import Run
from plant.rider import MESSAGE

GOAL = "goal: a median under 100 ms on 2 cores"
# Every websocket message the page sends, stamped on the browser's clock (s since the epoch).
WS_PROBE_JS = """
window.__wsSends = [];
const send = WebSocket.prototype.send;
WebSocket.prototype.send = function (data) {
  window.__wsSends.push((performance.timeOrigin + performance.now()) / 1000);
  return send.call(this, data);
};
"""
CLICK_EVERY_S = 0.4  # four BENCH_RIDER cycles apart: a click's frame is never a repetition


def wait_released(browser: chromium.HeadlessChromium, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while "RELEASED" not in browser.text():
        if time.monotonic() > deadline:
            raise RuntimeError("the page never showed the plant RELEASED")
        time.sleep(0.2)


def push_frames(bus_log: Path) -> dict[int, float]:
    """PushCount -> timestamp of the first BENCH_RIDER frame with it."""
    message = can_dbc.default_database().get_message_by_name(MESSAGE)
    first: dict[int, float] = {}
    with can.LogReader(bus_log) as reader:
        for m in reader:
            if m.arbitration_id == message.frame_id:
                first.setdefault(int(message.decode(m.data)["PushCount"]), m.timestamp)
    return first


def measure(clicks: int, duration_s: float, screenshot: Path | None, after_s: float = 0.0) -> list[float]:
    with tempfile.TemporaryDirectory(prefix="escooter-panel-") as tmp, \
            chromium.HeadlessChromium() as browser:
        run = Run(Path(tmp) / "run", 500, duration_s)
        clicked: list[float] = []
        try:
            browser.open(run.url())
            wait_released(browser)
            time.sleep(after_s)
            browser.set_value("push-force", 20)  # a nudge: the scooter stays where it is
            browser.set_value("push-duration", 0.05)
            time.sleep(0.5)
            browser.driver.execute_script(WS_PROBE_JS)
            offset = browser.clock_offset_s()
            for _ in range(clicks):
                clicked.append(browser.click("Push") - offset)
                time.sleep(CLICK_EVERY_S)
            if screenshot is not None:
                browser.set_value("lean", 2.0)
                time.sleep(3.0)
                browser.screenshot(screenshot)
                browser.set_value("lean", 0.0)
        finally:
            run.wait()
            sends = [float(x) - offset for x in browser.driver.execute_script("return window.__wsSends;")]
        frames = push_frames(Path(tmp) / "run" / "bus.log")
        gaps = [min((w for w in sends if w >= at), default=float("nan")) - at for at in clicked]
        print("click -> websocket send, ms:", sorted(round(1e3 * g, 1) for g in gaps))
    missing = [k for k in range(1, clicks + 1) if k not in frames]
    if missing:
        raise RuntimeError(f"no BENCH_RIDER frame for click(s) {missing} in bus.log; the run "
                           "said:\n" + "".join(run.lines)[-1500:])
    return [frames[k] - at for k, at in enumerate(clicked, start=1)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clicks", type=int, default=20)
    ap.add_argument("--duration", type=float, default=70.0, help="the run's (s)")
    ap.add_argument("--after", type=float, default=0.0, help="s after the release the clicks start")
    ap.add_argument("--screenshot", type=Path, default=None, help="the page, as PNG")
    args = ap.parse_args(argv)
    if (reason := chromium.missing()) is not None:
        print(f"panel_latency: {reason}", file=sys.stderr)
        return 2
    latencies = sorted(1e3 * x for x in measure(args.clicks, args.duration, args.screenshot,
                                                           args.after))
    p90 = latencies[min(len(latencies) - 1, round(0.9 * (len(latencies) - 1)))]
    print(f"click to its first frame on the bus, {len(latencies)} clicks from {args.after:g} s "
          f"after the release: median "
          f"{statistics.median(latencies):.1f} ms, 90th percentile {p90:.1f} ms, worst "
          f"{latencies[-1]:.1f} ms ({GOAL})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
