"""Motor slave (one code for both wheels, ``side`` = "L" or "R"): a controller, not a motor.

Inputs: the master's torque command and EMERGENCY (vehicle CAN), and the slave's own analog
inputs, which the plant samples into PLANT_MOTOR_<side>_SENSE (hall tachometer, phase current,
winding temperature). Each period the control law (``firmware.app.motor_control``) turns the
command into a phase-current setpoint for the power stage, sent as MOTOR_<side>_DRIVE (the
stage's wiring, bench I/O); the torque the wheel then gets is the plant's business. The status
reports what the slave measures: torque = Kt x measured phase current, speed, current,
temperature, fault bits. A command older than the DBC's timeout of MASTER_TORQUE_CMD_<side>
ramps the setpoint down (fault bit 2); rejected command frames set fault bit 3 for that period.
"""

from __future__ import annotations

from enum import IntEnum

import cantools

from firmware.app.motor_control import (
    FAULT_BAD_FRAMES,
    FAULT_COMMAND_TIMEOUT,
    FAULT_OVERSPEED,
    FAULT_OVERTEMP,
    MotorControl,
    MotorControlConfig,
)
from firmware.boards.base import Board
from firmware.config import WHEEL_RADIUS_M
from firmware.diag import identifiers as dids
from firmware.diag.dtc import Snapshot
from firmware.hal import calibration as cal
from firmware.hal.timer import Timeout

# The fault bits a DTC stands for (bad command frames are counted, not a DTC: the master's
# BAD_FRAMES watches the same frames from its side)
FAULT_DTCS = {FAULT_COMMAND_TIMEOUT: "COMMAND_TIMEOUT", FAULT_OVERTEMP: "OVER_TEMPERATURE",
              FAULT_OVERSPEED: "OVER_SPEED"}
FAULT_NAMES = {FAULT_OVERSPEED: "over-speed", FAULT_OVERTEMP: "over-temperature",
               FAULT_COMMAND_TIMEOUT: "command timeout", FAULT_BAD_FRAMES: "bad command frames"}


class MotorState(IntEnum):
    INIT = 0
    READY = 1
    RUNNING = 2
    FAULT = 3


class MotorBoard(Board):
    def __init__(self, db: cantools.database.Database, side: str, period_s: float,
                 config: MotorControlConfig = MotorControlConfig(), phase: float = 0.5, log=None):
        if side not in ("L", "R"):
            raise ValueError(f"motor side must be 'L' or 'R', got {side!r}")
        self.side = side
        self.node = f"MOTOR_{side}"
        super().__init__(db, period_s, phase, log)
        self.control = MotorControl(config)
        self._cmd_name = f"MASTER_TORQUE_CMD_{side}"
        self._sense_name = f"PLANT_MOTOR_{side}_SENSE"
        self._drive_name = f"MOTOR_{side}_DRIVE"
        self._status_name = f"MOTOR_{side}_STATUS"
        self._watchdog = Timeout(self.port.rx_timeout_s(self._cmd_name, period_s))
        self.torque_cmd = 0.0
        self.enabled = False
        self.emergency = False
        self.wheel_speed = 0.0  # what the slave measures
        self.current_a = 0.0
        self.temperature_c = 25.0  # room temperature until the first sample
        self._rejected_seen = 0
        self.flags = 0
        self._state = MotorState.INIT

    def on_frame(self, name: str, signals: dict, now: float, stamp: float) -> None:
        if name == self._cmd_name:
            self.torque_cmd = signals["TorqueCmd"]
            self.enabled = bool(signals["Enable"])
            self._watchdog.kick(now)
        elif name == self._sense_name:
            self.wheel_speed = cal.HALL.to_si(signals["HallSpeed"])
            self.current_a = cal.PHASE_CURRENT.to_si(signals["PhaseCurrent"])
            self.temperature_c = cal.WINDING_TEMP.to_si(signals["WindingTemp"])
        elif name == "EMERGENCY":
            if not self.emergency:
                self.log(now, f"EMERGENCY (fault code {signals['FaultCode']}): gates off")
            self.emergency = True

    def step(self, now: float) -> list:
        stats = self.port.stats
        rejected = stats.rejected + stats.wrong_dlc
        bad_frames = rejected != self._rejected_seen
        self._rejected_seen = rejected
        timed_out = self._watchdog.expired(now)
        out = self.control.step(self.period_s, self.torque_cmd, self.enabled, self.emergency,
                                timed_out, self.wheel_speed, self.temperature_c)
        flags = out.faults | (FAULT_BAD_FRAMES if bad_frames else 0)
        if flags != self.flags:
            self._report_dtcs(now, self.flags, flags)
        self.flags = flags
        self._track_state(now)
        port = self.port
        return [
            port.encode(self._drive_name, {"CurrentSetpoint": out.setpoint_a,
                                           "GateEnable": int(out.gate_on)}, now),
            self._status(self.control.torque_from_current(self.current_a), self.current_a, now),
        ]

    def _status(self, torque: float, current: float, now: float):
        return self.port.encode(self._status_name, {
            "TorqueApplied": torque, "WheelSpeed": self.wheel_speed, "Current": current,
            "Temperature": self.temperature_c, "Faults": self.flags}, now)

    def node_state(self) -> int:
        return self._state

    # -- diagnostics ------------------------------------------------------------------------------
    def _report_dtcs(self, now: float, before: int, after: int) -> None:
        for bit, name in FAULT_DTCS.items():
            if after & bit and not before & bit:
                self.dtc_failed(name, now)
            elif before & bit and not after & bit:
                self.dtc_passed(name)

    def snapshot(self, now: float) -> Snapshot:
        """The slave knows no pitch; its speed is the wheel's, at the rim."""
        return Snapshot(now, None, self.wheel_speed * WHEEL_RADIUS_M,
                        self.control.torque_from_current(self.current_a))

    def read_did(self, did: dids.Did):
        live = {"wheel_speed": lambda: self.wheel_speed, "phase_current": lambda: self.current_a,
                "winding_temperature": lambda: self.temperature_c,
                "torque_command": lambda: self.torque_cmd, "motor_faults": lambda: self.flags}
        return live[did.name]() if did.name in live else super().read_did(did)

    def _track_state(self, now: float) -> None:
        if self.flags & ~FAULT_BAD_FRAMES or self.emergency:
            state = MotorState.FAULT
        elif self.enabled:
            state = MotorState.RUNNING
        else:
            state = MotorState.READY if self._watchdog.started else MotorState.INIT
        if state != self._state:
            self.log(now, f"{self._state.name} -> {state.name}: {self._cause(now)}")
            self._state = state

    def _cause(self, now: float) -> str:
        if self.emergency:
            return "EMERGENCY from the master"
        parts = []
        if self.flags & FAULT_COMMAND_TIMEOUT:
            parts.append(f"{self._watchdog.missing(now, self._cmd_name)}; setpoint ramps down")
        if self.flags & FAULT_OVERTEMP:
            parts.append(f"winding at {self.temperature_c:.0f} degC, limit "
                         f"{self.control.config.overtemp_c:g} degC; gates off")
        if self.flags & FAULT_OVERSPEED:
            parts.append(f"wheel at {self.wheel_speed:.1f} rad/s: back-EMF above "
                         f"{self.control.config.bus_voltage_v:g} V")
        if parts:
            return "; ".join(parts)
        return "torque enabled" if self.enabled else f"{self._cmd_name} received, torque disabled"

    def shutdown(self, now: float) -> list:
        """Gates off first, and a last status that says the wheel has no torque."""
        self.enabled = False
        self.torque_cmd = 0.0
        self.control.setpoint_a, self.control.gate_on = 0.0, False
        return [self.port.encode(self._drive_name, {"CurrentSetpoint": 0.0, "GateEnable": 0}, now),
                self._status(0.0, 0.0, now)]
