"""Motor slave (one code for both wheels, ``side`` = "L" or "R"): torque command -> BLDC -> status.

Reactions: a torque command older than ``COMMAND_TIMEOUT_S`` or an EMERGENCY frame drops the
torque to zero (status fault bit 2 for the timeout); rejected command frames (CRC or counter)
set fault bit 3 for that period. The wheel speed comes from the hub's hall tachometer, sampled by
this board's own ADC and delivered by the plant in PLANT_HALL_<side>.
"""

from __future__ import annotations

from enum import IntEnum

import cantools

from firmware.boards.base import Board
from firmware.hal import calibration as cal
from firmware.hal.motor_drive import BldcDrive, BldcParams
from firmware.hal.timer import Timeout

COMMAND_TIMEOUT_S = 0.02
FAULT_COMMAND_TIMEOUT = 0x04
FAULT_BAD_FRAMES = 0x08


class MotorState(IntEnum):
    INIT = 0
    READY = 1
    RUNNING = 2
    FAULT = 3


class MotorBoard(Board):
    def __init__(self, db: cantools.database.Database, side: str, period_s: float,
                 params: BldcParams = BldcParams(), phase: float = 0.5):
        if side not in ("L", "R"):
            raise ValueError(f"motor side must be 'L' or 'R', got {side!r}")
        self.side = side
        self.node = f"MOTOR_{side}"
        super().__init__(db, period_s, phase)
        self.drive = BldcDrive(params)
        self._cmd_name = f"MASTER_TORQUE_CMD_{side}"
        self._hall_name = f"PLANT_HALL_{side}"
        self._status_name = f"MOTOR_{side}_STATUS"
        self._watchdog = Timeout(COMMAND_TIMEOUT_S)
        self.torque_cmd = 0.0
        self.enabled = False
        self.emergency = False
        self.wheel_speed = 0.0
        self._rejected_seen = 0
        self.flags = 0

    def on_frame(self, name: str, signals: dict, now: float) -> None:
        if name == self._cmd_name:
            self.torque_cmd = signals["TorqueCmd"]
            self.enabled = bool(signals["Enable"])
            self._watchdog.kick(now)
        elif name == self._hall_name:
            self.wheel_speed = cal.HALL.to_si(signals["HallSpeed"])
        elif name == "EMERGENCY":
            self.emergency = True

    def step(self, now: float) -> list:
        flags = 0
        if self._watchdog.expired(now):
            flags |= FAULT_COMMAND_TIMEOUT
        rejected = self.port.stats.rejected
        if rejected != self._rejected_seen:
            flags |= FAULT_BAD_FRAMES
            self._rejected_seen = rejected
        run = self.enabled and not self.emergency and not flags & FAULT_COMMAND_TIMEOUT
        torque = self.drive.step(self.period_s, self.torque_cmd if run else 0.0, self.wheel_speed)
        self.flags = flags | self.drive.faults
        return [self._status(torque, now)]

    def _status(self, torque: float, now: float):
        d = self.drive
        return self.port.encode(self._status_name, {
            "TorqueApplied": torque, "WheelSpeed": self.wheel_speed, "Current": d.current_a,
            "Temperature": d.temperature_c, "Faults": self.flags}, now)

    def node_state(self) -> int:
        if self.flags & ~FAULT_BAD_FRAMES or self.emergency:
            return MotorState.FAULT
        if self.enabled:
            return MotorState.RUNNING
        return MotorState.READY if self._watchdog.started else MotorState.INIT

    def shutdown(self, now: float) -> list:
        """Zero torque first: the stage is switched off and a last status says so."""
        self.enabled = False
        self.torque_cmd = 0.0
        self.drive.torque_nm = 0.0
        return [self._status(0.0, now)]
