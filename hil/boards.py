"""Builds each board from a scenario: the one place that wires configuration to board code.

Lockstep (one process) and real-time nodes (one process per board) both build boards here, so
the code that runs is the same in both modes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TextIO

from firmware.boards.base import Board
from firmware.boards.hmi import HmiBoard
from firmware.boards.master import MasterBoard
from firmware.boards.motor import MotorBoard
from firmware.hal.display import Display
from plant.board import PlantBoard
from hil.scenario import BOARD_NAMES, Scenario


def build_board(name: str, scenario: Scenario, db, on_state: Callable[[tuple], None] | None = None,
                display: Display | None = None, log: TextIO | None = None) -> Board:
    """One board; ``log`` is its debug port (state transitions with cause and evidence)."""
    master_cfg = scenario.master_config()
    period = master_cfg.period_s
    if name == "plant":
        return PlantBoard(db, period, scenario.scooter_params(), (scenario.theta0, 0, 0, 0, 0, 0),
                          scenario.sensor_config(), scenario.seed, scenario.handlebar_profile(),
                          scenario.duration_s, on_state, motor=scenario.hub_motor_params(), log=log)
    if name == "master":
        return MasterBoard(db, master_cfg, log=log)
    if name in ("motor-left", "motor-right"):
        return MotorBoard(db, "L" if name == "motor-left" else "R", period,
                          scenario.motor_control_config(), log=log)
    if name == "hmi":
        return HmiBoard(db, display=display, log=log)
    raise ValueError(f"unknown board {name!r}; boards: {', '.join(BOARD_NAMES)}")
