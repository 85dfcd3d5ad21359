"""Print the CAN matrix and its nominal bus load (worst-case bit stuffing), or with --timing
every vehicle message's worst-case response time against its deadline.

Control-loop frames (DBC attribute SilControlLoop) follow the control rate; the others keep
their GenMsgCycleTime. Two loads are printed: the vehicle frames (SilRole "vehicle": what the
real scooter's bus carries) and all frames (the emulator's bus also carries the bench I/O frames
that stand for wiring: ADC samples, power-stage outputs, the plant's heartbeat). Exits 1 when
the vehicle load is above --max-load. With --timing (``hil.canbus.timing``): the analysis of
Davis, Burns, Bril and Lukkien (2007) per message, beside the longest response the modelled bus
gives at the critical instant (every message queued together); exits 1 when a message's response
can pass its deadline.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import can_dbc
from firmware.config import DEFAULT_CONTROL_RATE_HZ, check_control_rate
from hil.canbus.busload import bus_load
from hil.cli.common import add_dbc_argument
from hil.errors import EscooterError
from hil.running.boards import load_dbc

NAME = "dbc"
HELP = "print the CAN matrix and the nominal bus load"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_dbc_argument(p)
    p.add_argument("--rate", type=float, default=DEFAULT_CONTROL_RATE_HZ, metavar="HZ",
                   help=f"control rate for the control-loop frames (default: {DEFAULT_CONTROL_RATE_HZ:g})")
    p.add_argument("--bitrate", type=int, default=None,
                   help="bus bitrate in bit/s (default: the DBC's Baudrate attribute)")
    p.add_argument("--max-load", type=float, default=50.0, metavar="PERCENT",
                   help="vehicle-frame load above which the command exits 1 (default: 50)")
    p.add_argument("--timing", action="store_true",
                   help="print every vehicle message's worst-case response time against its "
                        "deadline, and the modelled bus's at the critical instant; exit 1 if one "
                        "can miss its deadline (default: the matrix and its load)")
    p.add_argument("--contract", action="store_true",
                   help="print the board contract (Markdown: every board's frames, timing, the "
                        "E2E scheme; docs/board-contract.md is this at the default rate) "
                        "instead of the matrix")
    p.add_argument("--path", action="store_true",
                   help="only print where the DBC file is (the shipped one lives in the "
                        "installed package), e.g. for cantools decode (default: the matrix)")


def main(args: argparse.Namespace) -> int:
    if args.path:
        db_file = args.dbc if args.dbc is not None else can_dbc.DBC_PATH
        load_dbc(args.dbc, for_boards=False)  # a path that is no DBC is refused, not printed
        print(Path(str(db_file)).resolve())
        return 0
    try:
        check_control_rate(args.rate)
    except ValueError as exc:
        raise EscooterError(f"--rate: {exc}") from None
    if args.bitrate is not None and not 1_000 <= args.bitrate <= 20_000_000:
        raise EscooterError(f"--bitrate {args.bitrate}: give a bus bitrate in 1000 .. 20000000 bit/s")
    db = load_dbc(args.dbc, for_boards=False)
    if args.contract:
        from hil.tools.contract import render

        print(render(db, args.rate), end="")
        return 0
    bitrate = args.bitrate or can_dbc.bitrate(db)
    if args.timing:
        from hil.canbus.report import timing_table

        table, misses = timing_table(db, args.rate, bitrate)
        print(table)
        return 1 if misses else 0
    rows, vehicle_load, total_load = bus_load(db, args.rate, bitrate)
    print(f"{'ID':>5}  {'message':<20} {'role':<7} {'sender':<8} {'receivers':<20} {'DLC':>3} "
          f"{'cycle ms':>8} {'timeout':>7} {'frames/s':>8} {'bits':>5} {'load %':>7}  E2E")
    for r in rows:
        m = r.msg
        e2e = "CRC8+ctr" if {"Counter", "CRC"} <= {s.name for s in m.signals} else ""
        cycle = f"{r.period_s * 1e3:g}" if r.period_s else "-"
        timeout_s = can_dbc.timeout_s(m, args.rate)
        timeout = f"{timeout_s * 1e3:g}" if timeout_s else "-"
        print(f"0x{m.frame_id:03X}  {m.name:<20} {can_dbc.role(m):<7} {','.join(m.senders):<8} "
              f"{','.join(sorted(m.receivers)):<20} {m.length:>3} {cycle:>8} {timeout:>7} "
              f"{r.frames_per_s:>8.0f} {r.bits:>5} {100 * r.bits_per_s / bitrate:>7.2f}  {e2e}")
    vehicle = [r for r in rows if not can_dbc.is_io(r.msg)]
    verdict = "OK" if 100 * vehicle_load <= args.max_load else "ABOVE LIMIT"
    print(f"\nAt a {args.rate:g} Hz control rate, {bitrate / 1e6:g} Mbit/s, worst-case bit stuffing:\n"
          f"  vehicle frames  {len(vehicle):>2} messages {sum(r.frames_per_s for r in vehicle):>6.0f} "
          f"frames/s  bus load {100 * vehicle_load:.1f} % (the real scooter's bus; "
          f"limit {args.max_load:g} %: {verdict})\n"
          f"  all frames      {len(rows):>2} messages {sum(r.frames_per_s for r in rows):>6.0f} "
          f"frames/s  bus load {100 * total_load:.1f} % (the emulator's bus, with the bench I/O)")
    return 0 if verdict == "OK" else 1
