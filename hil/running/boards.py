"""Builds each board from a scenario: the one place that wires configuration to board code.

Lockstep (one process) and real-time nodes (one process per board) both build boards here, so
the code that runs is the same in both modes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import can_dbc
from firmware.boards.base import Board
from firmware.boards.hmi import HmiBoard
from firmware.boards.master import MasterBoard
from firmware.boards.motor import MotorBoard
from firmware.diag.nvm import Nvm
from firmware.hal.can_driver import CanController
from firmware.hal.display import Display
from hil.errors import DbcError
from hil.scenarios.scenario import Scenario
from hil.scenarios.schema import BOARD_NAMES
from plant.board import PlantBoard


@dataclass
class Peripherals:
    """What the bench gives a board besides the bus: its debug port, and for the boards that
    have them the HMI's display and the plant's states.csv sink. The display and the sink are
    made on demand (``display()``, ``states()``), so only the board that has one opens it."""

    log: TextIO | None = None
    make_display: Callable[[], Display] | None = None
    make_states: Callable[[], Callable[[tuple], None] | None] | None = None
    controller: CanController | None = None  # its CAN controller (None: an ideal one)
    nvm: Nvm | None = None  # its NVM, kept by the bench across its power cycles (None: blank)

    def display(self) -> Display | None:
        return self.make_display() if self.make_display is not None else None

    def states(self) -> Callable[[tuple], None] | None:
        return self.make_states() if self.make_states is not None else None


def build_board(name: str, scenario: Scenario, db, peripherals: Peripherals | None = None) -> Board:
    """One board of the scenario, wired to its peripherals."""
    io = peripherals or Peripherals()
    board = _board(name, scenario, db, io)
    if io.controller is not None:
        board.connect(io.controller)
    if io.nvm is not None:
        board.connect_nvm(io.nvm)
    return board


def _board(name: str, scenario: Scenario, db, io: Peripherals) -> Board:
    master_cfg = scenario.master_config()
    period = master_cfg.period_s
    if name == "plant":
        return PlantBoard(db, period, scenario.scooter_params(), (scenario.theta0, 0, 0, 0, 0, 0),
                          scenario.sensor_config(), scenario.seed, scenario.handlebar_profile(),
                          scenario.duration_s, io.states(), motor=scenario.hub_motor_params(),
                          log=io.log)
    if name == "master":
        return MasterBoard(db, master_cfg, log=io.log)
    if name in ("motor-left", "motor-right"):
        return MotorBoard(db, "L" if name == "motor-left" else "R", period,
                          scenario.motor_control_config(), log=io.log)
    if name == "hmi":
        return HmiBoard(db, display=io.display(), log=io.log)
    raise ValueError(f"unknown board {name!r}; boards: {', '.join(BOARD_NAMES)}")


REQUIRED_MESSAGES = ("PLANT_SENSORS", "PLANT_MOTOR_L_SENSE", "PLANT_MOTOR_R_SENSE", "MASTER_TORQUE_CMD_L",
                     "MASTER_TORQUE_CMD_R", "MOTOR_L_DRIVE", "MOTOR_R_DRIVE", "MOTOR_L_STATUS",
                     "MOTOR_R_STATUS", "MASTER_TELEMETRY",
                     "MASTER_HMI", "EMERGENCY", "MASTER_HEARTBEAT", "MOTOR_L_HEARTBEAT",
                     "MOTOR_R_HEARTBEAT", "HMI_HEARTBEAT", "PLANT_HEARTBEAT")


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
