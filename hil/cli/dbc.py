"""Print the CAN matrix and its nominal bus load (worst-case bit stuffing).

Control-loop frames (DBC attribute SilControlLoop) follow the control rate; the others keep
their GenMsgCycleTime. Exits 1 when the load is above --max-load.
"""

from __future__ import annotations

import argparse

from firmware.config import DEFAULT_CONTROL_RATE_HZ, check_control_rate
from hil.busload import bus_load
from hil.cli.common import add_dbc_argument, load_dbc
from hil.errors import EscooterError

NAME = "dbc"
HELP = "print the CAN matrix and the nominal bus load"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_dbc_argument(p)
    p.add_argument("--rate", type=float, default=DEFAULT_CONTROL_RATE_HZ, metavar="HZ",
                   help=f"control rate for the control-loop frames (default: {DEFAULT_CONTROL_RATE_HZ:g})")
    p.add_argument("--bitrate", type=int, default=1_000_000,
                   help="bus bitrate in bit/s (default: 1000000)")
    p.add_argument("--max-load", type=float, default=50.0, metavar="PERCENT",
                   help="load above which the command exits 1 (default: 50)")


def main(args: argparse.Namespace) -> int:
    try:
        check_control_rate(args.rate)
    except ValueError as exc:
        raise EscooterError(f"--rate: {exc}") from None
    db = load_dbc(args.dbc, for_boards=False)
    rows, load = bus_load(db, args.rate, args.bitrate)
    print(f"{'ID':>5}  {'message':<20} {'sender':<8} {'receivers':<27} {'DLC':>3} {'cycle ms':>8} "
          f"{'frames/s':>8} {'bits':>5} {'load %':>7}  E2E")
    for r in rows:
        m = r.msg
        e2e = "CRC8+ctr" if {"Counter", "CRC"} <= {s.name for s in m.signals} else ""
        cycle = f"{r.period_s * 1e3:g}" if r.period_s else "-"
        print(f"0x{m.frame_id:03X}  {m.name:<20} {','.join(m.senders):<8} "
              f"{','.join(sorted(m.receivers)):<27} {m.length:>3} {cycle:>8} {r.frames_per_s:>8.0f} "
              f"{r.bits:>5} {100 * r.bits_per_s / args.bitrate:>7.2f}  {e2e}")
    frames = sum(r.frames_per_s for r in rows)
    verdict = "OK" if 100 * load <= args.max_load else "ABOVE LIMIT"
    print(f"\n{len(rows)} messages, {frames:.0f} frames/s at a {args.rate:g} Hz control rate: "
          f"bus load {100 * load:.1f} % of {args.bitrate / 1e6:g} Mbit/s with worst-case bit "
          f"stuffing (limit {args.max_load:g} %: {verdict})")
    return 0 if verdict == "OK" else 1
