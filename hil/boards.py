"""Builds each board from a scenario: the one place that wires configuration to board code.

Lockstep (one process) and real-time nodes (one process per board) both build boards here, so
the code that runs is the same in both modes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

from firmware.boards.base import Board
from firmware.boards.hmi import HmiBoard
from firmware.boards.master import MasterBoard
from firmware.boards.motor import MotorBoard
from firmware.hal.display import Display
from plant.board import PlantBoard
from hil.scenario import BOARD_NAMES, Scenario


@dataclass
class Peripherals:
    """What the bench gives a board besides the bus: its debug port, and for the boards that
    have them the HMI's display and the plant's states.csv sink. The display and the sink are
    made on demand (``display()``, ``states()``), so only the board that has one opens it."""

    log: TextIO | None = None
    make_display: Callable[[], Display] | None = None
    make_states: Callable[[], Callable[[tuple], None] | None] | None = None

    def display(self) -> Display | None:
        return self.make_display() if self.make_display is not None else None

    def states(self) -> Callable[[tuple], None] | None:
        return self.make_states() if self.make_states is not None else None


def build_board(name: str, scenario: Scenario, db, peripherals: Peripherals | None = None) -> Board:
    """One board of the scenario, wired to its peripherals."""
    io = peripherals or Peripherals()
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
