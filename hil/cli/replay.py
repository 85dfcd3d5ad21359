"""Play a recorded log onto a bus, at the recorded pace (or --fast), like canplayer.

  escooter-sil replay runs/RUN/bus.log --bus udp_multicast:[ff01::e5c0:77:1]:45001
  escooter-sil replay candump-2024-01-01.log 100:7FE --fast     # only the torque commands
  escooter-sil replay bus.log --skip-ids 700:7F8 -n 1000          # no heartbeats, 1000 frames

LOG is any format python-can reads, picked by its suffix: .log (candump -l / -L, a run's
bus.log), .asc, .blf, .csv, .db, .trc, also gzipped. The selected frames are read once before
the bus opens, so a missing or garbled log is refused before anything is sent. FILTERs and
--skip-ids use candump's syntax, as in ``escooter-sil dump``: ID:MASK passes when
frame_id & MASK == ID & MASK, ID~MASK when it differs, several OR'ed. Error frames are not sent.

A frame is sent as written or not at all: a line that is no CAN frame as written (``080#F8979``,
an odd number of data digits; nine data bytes; an 11-bit ID above 7FF) refuses the whole log,
naming the file and the line, exit 2, before anything is sent. To test a board's receive checks
with malformed frames, write them as the CAN frames they are: a wrong length for the message
(``080#F897``), a bad CRC, an ID not in the DBC, a remote frame are sent exactly as written.
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import can

from hil.cli.dump import positive_int
from hil.errors import BusError, LogReadError
from hil.evidence.recorder import record_suffixes
from hil.tools.replay import check_log_path, read_log
from hil.transport.filters import parse_filters, passes
from hil.transport.spec import add_bus_arguments, open_bus, spec_from_args

NAME = "replay"
HELP = "play a recorded log (bus.log, candump -l, .asc, .blf...) onto a bus, every frame as written"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG", type=Path,
                   help=f"the recorded log; its suffix picks python-can's reader: "
                        f"{record_suffixes('reads')}, also gzipped (.log.gz)")
    p.add_argument("filters", nargs="*", metavar="FILTER",
                   help="send only frames these candump filters pass, OR'ed; write them right "
                        "after LOG (default: all)")
    p.add_argument("--skip-ids", nargs="+", action="extend", default=[], metavar="FILTER",
                   help="leave out the frames these candump filters pass, e.g. 700:7F8 "
                        "(default: none)")
    p.add_argument("--fast", action="store_true",
                   help="send as fast as possible (default: at the recorded pace)")
    p.add_argument("-n", dest="count", type=positive_int, default=None, metavar="COUNT",
                   help="stop after COUNT frames sent (default: the whole log)")
    add_bus_arguments(p)


def selection(frames, keep, skip, count):
    """The frames to send, in log order: data and remote frames the filters pass."""
    chosen = (m for m in frames if not m.is_error_frame and passes(m, keep)
              and not (skip and passes(m, skip)))
    return itertools.islice(chosen, count)


def outgoing(msg: can.Message) -> can.Message:
    """The frame as sent: ID, flags, DLC and data kept; direction and channel left to the bus."""
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                       is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator, dlc=msg.dlc,
                       data=msg.data, is_rx=False, channel=None)


def main(args: argparse.Namespace) -> int:
    keep, skip = parse_filters(args.filters), parse_filters(args.skip_ids)
    spec = spec_from_args(args)
    path = check_log_path(args.log)
    # A dry pass through the whole log: a garbled line anywhere fails here, before the bus opens.
    try:
        total = sum(1 for _ in selection(read_log(path), keep, skip, None))
    except LogReadError as exc:
        raise LogReadError(f"{exc}; nothing was sent") from None
    total = min(total, args.count) if args.count is not None else total
    sent = 0
    t0 = time.perf_counter()
    with open_bus(spec) as bus:
        frames = selection(read_log(path), keep, skip, args.count)
        for msg in can.MessageSync(frames, timestamps=not args.fast, gap=0.0):
            try:
                bus.send(outgoing(msg))
            except can.CanError as exc:
                raise BusError(f"{spec}: send failed after {sent} of {total} frames ({exc})") from None
            sent += 1
    print(f"replayed {sent} frames from {path} onto {spec} in {time.perf_counter() - t0:.2f} s")
    return 0
