"""Print the frames on a bus like candump: the same line formats, on any bus escooter-sil uses.

  escooter-sil dump                      # the default bus: socketcan:vcan0 if up, else udp_multicast
  escooter-sil dump --bus udp_multicast:[ff01::e5c0:77:1]:45001 -L \
      | python -m cantools decode "$(escooter-sil dbc --path)"
  escooter-sil dump 100:7FE --decode     # the two torque commands, decoded with the DBC
  escooter-sil dump 700~700 -n 20        # 20 frames that are not heartbeats

Lines look like candump's ("  vcan0  123   [4]  DE AD BE EF"), or with -L like candump -L
("(1734567890.123456) vcan0 123#DEADBEEF"). On udp_multicast the interface is shown as mcast0.

Filters are candump's, in hex, and a frame passes if any filter passes it:
  ID:MASK   passes when frame_id & MASK == ID & MASK
  ID~MASK   passes when frame_id & MASK != ID & MASK
An 8-digit ID is a 29-bit (extended) one. Ctrl-C or SIGTERM stop cleanly (exit 0), with the
--record file complete.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import can

from hil.cli.common import add_dbc_argument
from hil.errors import EscooterError
from hil.evidence.recorder import check_record, check_record_outside, record_suffixes
from hil.running.boards import load_dbc
from hil.signals import StopSignals
from hil.tools.dump import Decoder, follow
from hil.transport.candump import format_frame, format_log_frame, iface_label
from hil.transport.filters import bus_filters, parse_filters
from hil.transport.spec import add_bus_arguments, open_bus, spec_from_args

NAME = "dump"
HELP = "print the frames on a bus like candump (optionally decoded, recorded, filtered)"

# -- command ------------------------------------------------------------------------------------
def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError("must be >= 1")
    return value


def positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("filters", nargs="*", metavar="FILTER",
                   help="candump filters ID:MASK / ID~MASK in hex, OR'ed; write them side by "
                        "side, before or after the options (default: every frame)")
    p.add_argument("-L", dest="log_format", action="store_true",
                   help="candump -L log lines: (timestamp) iface ID#DATA (default: candump's "
                        "plain lines)")
    p.add_argument("-n", dest="count", type=positive_int, default=None, metavar="COUNT",
                   help="stop after COUNT frames (default: run until interrupted)")
    p.add_argument("--timeout", type=positive_float, default=None, metavar="S",
                   help="stop when no frame has passed the filters for S seconds, like candump "
                        "-T (default: wait forever)")
    p.add_argument("--decode", action="store_true",
                   help="append the DBC decoding: message name, Signal=value unit, choices by "
                        "name (default: off; a decoded -L line no longer parses as candump -L)")
    p.add_argument("--record", metavar="FILE", type=Path, default=None,
                   help="also write every printed frame to FILE, a new file; its suffix picks "
                        f"python-can's writer: {record_suffixes()}; .log is candump "
                        "(default: no file)")
    add_dbc_argument(p)
    add_bus_arguments(p)


def open_record(path: Path) -> can.Listener:
    check_record(path)  # the rules of `run --record`: a suffix python-can writes, a new file
    check_record_outside(path)
    try:
        return can.Logger(path)
    except OSError as exc:
        raise EscooterError(f"--record {path}: cannot write ({exc.strerror or exc})") from None


def main(args: argparse.Namespace) -> int:
    # Everything the user typed is checked before the bus opens.
    filters = parse_filters(args.filters)
    decode = Decoder(load_dbc(args.dbc, for_boards=False)) if args.decode else None
    spec = spec_from_args(args)
    fmt = format_log_frame if args.log_format else format_frame
    iface = iface_label(spec)
    record = open_record(args.record) if args.record is not None else None
    bus = None
    try:
        with StopSignals() as stop:  # before the bus opens: a signal from now on ends cleanly
            bus = open_bus(spec, can_filters=bus_filters(filters))
            print(f"escooter-sil dump: listening on {spec}", file=sys.stderr, flush=True)
            follow(bus, filters, fmt, iface, decode, record, args.count, args.timeout, stop)
    finally:
        if bus is not None:
            bus.shutdown()
        if record is not None:
            record.stop()  # flushes and closes: nothing recorded is lost on any exit path
    return 0


