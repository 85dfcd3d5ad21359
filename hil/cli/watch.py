"""Watch a bus live in the browser: the balance signals plotted, each board's state, the faults,
EMERGENCY, frames and load per message, E2E rejections, all decoded from the frames with the
DBC (nothing else is needed, so it works on a real scooter's CAN too).

  escooter-sil watch                               # the default bus, as for dump
  escooter-sil watch --bus socketcan:can0 --dbc scooter.dbc
  escooter-sil watch --log runs/RUN/bus.log        # a recorded run, at its own pace
  escooter-sil watch --log bus.log --speed 0       # as fast as possible

The page is served on 127.0.0.1 only; its URL is printed on stderr, one line
(http://127.0.0.1:PORT/?token=TOKEN): without that token, a new one each time, the server
refuses (403), so only who started it gets in. --log reads any format python-can reads,
picked by the suffix (bus.log is candump -L); silences longer than a second are shortened to
one. A log in a run's folder shows the run's fault rules too, with what each did over the
whole run (summary.json).
Ctrl-C or SIGTERM stop cleanly (exit 0). Needs the [watch] extra (Bokeh).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from collections.abc import Callable
from pathlib import Path

from hil.cli.common import add_dbc_argument
from hil.errors import EscooterError
from hil.evidence.recorder import record_suffixes
from hil.evidence.run_folder import SUMMARY_JSON
from hil.extras import require
from hil.running.boards import load_dbc
from hil.signals import StopSignals
from hil.tools.replay import read_log
from hil.transport.spec import add_bus_arguments, spec_from_args

NAME = "watch"
HELP = "a live dashboard in the browser: signals, board states, faults, bus load, E2E rejections"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--log", metavar="FILE", type=Path, default=None,
                   help="replay a recorded log instead of listening on a bus; its suffix picks "
                        f"python-can's reader: {record_suffixes('reads')} (default: a bus)")
    p.add_argument("--speed", metavar="X", type=float, default=1.0,
                   help="with --log: X times the recorded pace, 0 as fast as possible "
                        "(default: 1)")
    p.add_argument("--port", metavar="N", type=int, default=0,
                   help="the port on 127.0.0.1, 1..65535, or 0 for a free one the OS picks; the "
                        "URL printed names it (default: 0)")
    p.add_argument("--duration", metavar="S", type=float, default=None,
                   help="stop after serving S seconds (default: until Ctrl-C or SIGTERM)")
    add_dbc_argument(p)
    add_bus_arguments(p)


def check_arguments(args: argparse.Namespace) -> None:
    """Everything the user typed, before anything opens."""
    if not (math.isfinite(args.speed) and args.speed >= 0):
        raise EscooterError(f"--speed {args.speed:g}: give a factor >= 0 (0: as fast as possible)")
    if args.speed != 1.0 and args.log is None:
        raise EscooterError("--speed paces a replay: it needs --log")
    if not 0 <= args.port <= 65535:
        raise EscooterError(f"--port {args.port}: give 1 .. 65535, or 0 for a free port")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise EscooterError(f"--duration {args.duration:g}: give a time > 0 s")
    if args.log is not None and (args.bus or getattr(args, "interface", None)):
        raise EscooterError("give either --log or a bus (--bus, -i/--interface), not both")


def main(args: argparse.Namespace) -> int:
    require("watch", "watch")  # before anything else: without Bokeh, one line naming the extra
    check_arguments(args)
    db = load_dbc(args.dbc, for_boards=False)  # any DBC: a signal it lacks is simply not shown
    frames = None
    if args.log is not None:
        frames = read_log(args.log)
        # The first frame now: an empty or garbled log is refused before the page is served.
        frames = itertools.chain([next(frames)], frames)

    from hil.watch.faults import RecordedFaults
    from hil.watch.live import LiveView  # Bokeh only now that the input is known to be good
    from hil.watch.page import make_application
    from hil.watch.server import BusFeed, LogFeed, serve

    live = LiveView(db)
    faults = None
    done_line: Callable[[LogFeed], str] | None = None  # a bus never ends
    if frames is not None:
        faults = RecordedFaults(args.log.parent / SUMMARY_JSON)  # a run folder's, if it is one
        title = f"replay of {args.log}" + (f" at {args.speed:g}x" if args.speed else ", fast")

        def end_of_log(feed: LogFeed) -> str:
            return f"escooter-sil watch: end of {args.log}, {feed.fed} frames"
        done_line = end_of_log
    else:
        spec = spec_from_args(args)
        title = f"bus {spec}"
    with StopSignals() as stop:  # before the bus opens: a signal from now on ends cleanly
        feed = LogFeed(frames, live, args.speed) if frames is not None else BusFeed(spec, live)
        serve(make_application(live, title, faults=faults), feed, args.port, args.duration,
              stop, stream=sys.stderr, done_line=done_line)
    return 0
