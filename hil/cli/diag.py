"""A UDS tester on the bus (udsoncan's client over can-isotp): read and clear an ECU's DTCs, read
and write its DIDs, reset it, beside any running scooter.

  escooter-sil diag --bus udp_multicast:[ff01::e5c0:77:1]:45001 hmi read-dtc
  escooter-sil diag master read g1_hat "read software_version"
  escooter-sil diag master "session extended" unlock "write gain_k1 18"
  escooter-sil diag hmi read-dtc clear-dtc read-dtc

Each REQUEST is one of ``hil.diag.requests``' grammar (read-dtc, clear-dtc, read DID, write DID
VALUE, session NAME, unlock, reset, tester-present, routine NAME start|results, raw HEX), sent in
order in one session. A negative response is printed with its NRC and the next request goes on;
the exit status is 1 when any request was refused or went unanswered, 2 for a request or bus
that cannot be used, 0 otherwise. Once set up it raises itself to SCHED_FIFO just below a run's
boards where permitted (``--scheduling normal``: never), as a tool beside a run should.
"""

from __future__ import annotations

import argparse
import json
import sys

from firmware.diag import identifiers as ids
from hil.cli.common import add_dbc_argument
from hil.diag import ECU_NAMES
from hil.diag.bus import TIMEOUT_S, BusTester
from hil.diag.client import DiagError
from hil.diag.requests import OPERATIONS, DiagRequest, perform
from hil.diag.tables import tables
from hil.errors import EscooterError
from hil.running.boards import load_dbc
from hil.running.realtime.host import GUEST_PRIORITY, SCHEDULING_CHOICES, use_scheduling
from hil.signals import StopSignals
from hil.transport.spec import add_bus_arguments, spec_from_args

NAME = "diag"
HELP = "a UDS tester: read and clear an ECU's DTCs, read and write its DIDs, reset it"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("board", nargs="?", choices=list(ECU_NAMES), metavar="BOARD",
                   help=f"the ECU asked: {', '.join(ECU_NAMES)} (the plant is not an ECU)")
    p.add_argument("requests", nargs="*", metavar="REQUEST",
                   help=f"one request per argument, quoted when it has words: {', '.join(OPERATIONS)}; "
                        f"DIDs: {', '.join(d.name for d in ids.DIDS)}")
    p.add_argument("--timeout", type=float, default=TIMEOUT_S, metavar="S",
                   help=f"how long each answer may take, s (default: {TIMEOUT_S:g})")
    p.add_argument("--tables", action="store_true",
                   help="print the DTC and DID tables (Markdown, as docs/diagnostics.md) and exit")
    p.add_argument("--json", action="store_true",
                   help="print each answer as one JSON line (default: text)")
    p.add_argument("--scheduling", choices=SCHEDULING_CHOICES, default="fifo",
                   help=f"fifo = once set up, SCHED_FIFO {GUEST_PRIORITY}, just below a run's "
                        "boards, where permitted: at normal priority a tester beside a run on a "
                        "busy host is starved and misses its answers; normal = never ask "
                        "(default: fifo)")
    add_dbc_argument(p)
    add_bus_arguments(p)


def main(args: argparse.Namespace) -> int:
    if args.tables:
        print(tables(), end="")
        return 0
    if args.board is None or not args.requests:
        raise EscooterError("give a BOARD and at least one REQUEST (e.g. escooter-sil diag hmi read-dtc)")
    requests = [DiagRequest.parse(text) for text in args.requests]  # refused before the bus opens
    db = load_dbc(args.dbc, for_boards=False)
    spec = spec_from_args(args)
    tester = BusTester(spec, db)
    use_scheduling(args.scheduling, GUEST_PRIORITY)  # set-up done: imports and the DBC are loaded
    refused = False
    try:
        with StopSignals():
            print(f"escooter-sil diag: {args.board} on {spec}", file=sys.stderr, flush=True)
            with tester.client(args.board, args.timeout) as client:
                for request in requests:
                    try:
                        answer = perform(client, request)
                    except DiagError as exc:
                        answer = {"request": request.text, "ok": False, "response": f"no answer: {exc}"}
                    refused = refused or not answer["ok"]
                    print(json.dumps(answer) if args.json else shown(args.board, answer), flush=True)
    finally:
        tester.close()
    return 1 if refused else 0


def shown(board: str, answer: dict) -> str:
    lines = [f"{board}: {answer['request']}: {answer['response']}"]
    for d in answer.get("dtcs", ()):
        snap = d["snapshot"] or {}

        def value(key: str, unit: str, fmt: str = ".2f") -> str:
            v = snap.get(key)
            return "-" if v is None else f"{v:{fmt}} {unit}"

        lines.append(f"  {d['dtc']} {d['name']}  status {d['status']} ({' '.join(d['status_bits'])})")
        lines.append(f"    occurrences {d['occurrences']}, aging {d['aging']} cycles; first failed at "
                     f"board time {value('time_s', 's', '.3f')}: pitch {value('pitch_deg', 'deg')}, speed "
                     f"{value('speed_m_s', 'm/s')}, torque {value('torque_nm', 'N m')}")
    return "\n".join(lines)
