"""Helpers shared by the subcommands."""

from __future__ import annotations

import argparse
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
    if path is not None:
        try:
            head = Path(path).read_bytes()[:65536]
        except OSError as exc:
            raise DbcError(f"{where}: cannot read it ({exc.strerror or exc})") from None
        if b"\0" in head:
            raise DbcError(f"{where}: a binary file, not a DBC (text)")
    try:
        db = can_dbc.default_database() if path is None else can_dbc.load(path, strict=True)
    except Exception as exc:  # cantools raises several types (ParseError, UnsupportedDatabaseFormatError...)
        detail = " ".join(str(exc).split())
        detail = detail if len(detail) <= 160 else detail[:157] + "..."
        raise DbcError(f"{where}: not a valid DBC ({detail})") from None
    if for_boards and path is not None:
        _check_board_signals(db, where)
    return db


def _check_board_signals(db, where: str) -> None:
    """The messages and signals the boards encode and decode, by name (those of the shipped
    DBC): a renamed one would otherwise fail in the middle of a run."""
    names = {m.name: m for m in db.messages}
    missing = [n for n in REQUIRED_MESSAGES if n not in names]
    if missing:
        raise DbcError(f"{where}: lacks the messages the boards exchange: {', '.join(missing)}")
    shipped = can_dbc.default_database()
    for name in REQUIRED_MESSAGES:
        theirs = {sig.name for sig in names[name].signals}
        lacking = [sig.name for sig in shipped.get_message_by_name(name).signals if sig.name not in theirs]
        if lacking:
            raise DbcError(f"{where}: {name} lacks the signal{'s' if len(lacking) > 1 else ''} "
                           f"{', '.join(lacking)} the boards use")

