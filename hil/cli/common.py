"""Helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path

import can_dbc
from hil.errors import DbcError

REQUIRED_MESSAGES = ("PLANT_SENSORS", "PLANT_MOTOR_L_SENSE", "PLANT_MOTOR_R_SENSE", "MASTER_TORQUE_CMD_L",
                     "MASTER_TORQUE_CMD_R", "MOTOR_L_DRIVE", "MOTOR_R_DRIVE", "MOTOR_L_STATUS",
                     "MOTOR_R_STATUS", "MASTER_TELEMETRY",
                     "MASTER_HMI", "EMERGENCY", "MASTER_HEARTBEAT", "MOTOR_L_HEARTBEAT",
                     "MOTOR_R_HEARTBEAT", "HMI_HEARTBEAT", "PLANT_HEARTBEAT")


def add_dbc_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dbc", metavar="FILE", type=Path, default=None,
                        help=f"CAN matrix to use (default: the shipped {can_dbc.DBC_PATH.name})")


def load_dbc(path: Path | None, for_boards: bool = True):
    """Load a DBC strictly; a file cantools rejects, or one lacking the boards' messages, is a
    ``DbcError`` naming the file and the problem."""
    where = str(path or can_dbc.DBC_PATH)
    if path is not None and not Path(path).is_file():
        raise DbcError(f"{where}: no such DBC file")
    try:
        db = can_dbc.default_database() if path is None else can_dbc.load(path, strict=True)
    except Exception as exc:  # cantools raises several types (ParseError, UnsupportedDatabaseFormatError...)
        detail = " ".join(str(exc).split())
        raise DbcError(f"{where}: not a valid DBC ({detail})") from None
    if for_boards:
        names = {m.name for m in db.messages}
        missing = [n for n in REQUIRED_MESSAGES if n not in names]
        if missing:
            raise DbcError(f"{where}: lacks the messages the boards exchange: {', '.join(missing)}")
    return db


class StopSignals:
    """SIGINT and SIGTERM set a flag instead of raising, so that no write is cut in half.

    The handler only assigns an attribute: a handler that takes a lock (``Event.set``) can
    deadlock when a second signal arrives while the first is still being handled."""

    def __init__(self):
        self.stopped = False
        self._previous: dict[int, object] = {}

    def _handler(self, signum, frame) -> None:
        self.stopped = True

    def __enter__(self) -> StopSignals:
        return self.install()

    def install(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
