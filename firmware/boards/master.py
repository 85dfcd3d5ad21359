"""The dsPIC master: sensor frames -> ADC to SI -> Kalman -> backstepping + PD -> torque commands.

State machine::

    BOOT --(sensor frames and both motor statuses seen)--> CALIBRATE
    CALIBRATE --(calibration_s of gyro samples, scooter held still)--> BALANCE
    any --(sensor or motor timeout, motor fault, tilt beyond cutoff, gyro moved)--> FAULT

In FAULT the torque commands go out with Enable = 0 and an EMERGENCY frame every 100 ms; the
master stays there until reset (a real scooter needs the rider to step off and on again). The
timeouts are the DBC's (SilTimeoutCycles of PLANT_SENSORS and MOTOR_x_STATUS); every
transition is written to the debug port with its cause and the evidence.
"""

from __future__ import annotations

import math
from enum import IntEnum

import cantools

from firmware.app.master_control import MasterControl
from firmware.boards.base import Board
from firmware.config import WHEEL_RADIUS_M, MasterConfig
from firmware.hal.calibration import imu_sample
from firmware.hal.timer import Every, Timeout

MOTOR_FAULT_MASK = 0x03  # over-speed, over-temperature: the motor can no longer hold torque
CALIBRATION_MAX_RATE = 0.2  # rad/s: a gyro reading above this while "held still" is motion
SENSOR_MESSAGE = "PLANT_SENSORS"
STATUS_MESSAGES = {"L": "MOTOR_L_STATUS", "R": "MOTOR_R_STATUS"}


class MasterState(IntEnum):
    BOOT = 0
    CALIBRATE = 1
    BALANCE = 2
    FAULT = 3


class FaultCode(IntEnum):
    NONE = 0
    SENSOR_TIMEOUT = 1
    MOTOR_TIMEOUT = 2
    MOTOR_FAULT = 3
    TILT_LIMIT = 4
    BAD_FRAMES = 5  # unused: rejected frames do not kick the watchdogs, which then fault
    CALIBRATION_MOVED = 6


class MasterBoard(Board):
    node = "MASTER"

    def __init__(self, db: cantools.database.Database, config: MasterConfig = MasterConfig(),
                 phase: float = 0.25, log=None):
        super().__init__(db, config.period_s, phase, log)
        self.config = config
        self.state = MasterState.BOOT
        self.fault = FaultCode.NONE
        self.control = MasterControl(config)
        self._calibration_end: float | None = None
        self._raw: dict | None = None
        period = config.period_s
        self._sensor_watchdog = Timeout(self.port.rx_timeout_s(SENSOR_MESSAGE, period))
        self._motor_watchdogs = {side: Timeout(self.port.rx_timeout_s(name, period))
                                 for side, name in STATUS_MESSAGES.items()}
        self._wheel_speed = {"L": 0.0, "R": 0.0}
        self._motor_faults = {"L": 0, "R": 0}
        self._telemetry = Every(0.01)
        self._hmi = Every(0.1)
        self._emergency = Every(0.1)

    # -- inputs -------------------------------------------------------------------------------
    def on_frame(self, name: str, signals: dict, now: float, stamp: float) -> None:
        if name == SENSOR_MESSAGE:
            self._raw = signals
            self._sensor_watchdog.kick(now)
        elif name in ("MOTOR_L_STATUS", "MOTOR_R_STATUS"):
            side = name[6]
            self._wheel_speed[side] = signals["WheelSpeed"]
            self._motor_faults[side] = signals["Faults"]
            self._motor_watchdogs[side].kick(now)

    # -- periodic task ------------------------------------------------------------------------
    def step(self, now: float) -> list:
        dt = self.period_s
        self._supervise(now)
        c_left = c_right = 0.0
        raw = self._raw  # a period without a new sensor frame reuses the last one (watchdog-bounded)
        if raw is not None and self.state in (MasterState.CALIBRATE, MasterState.BALANCE):
            sample = imu_sample(raw["AccelFwd"], raw["AccelUp"], raw["Gyro"], raw["Handlebar"])
            if self.state == MasterState.CALIBRATE:
                self._calibrate(now, sample)
            else:
                cmd = self.control.step(dt, sample, self._wheel_speed["L"], self._wheel_speed["R"])
                c_left, c_right = cmd.c_left, cmd.c_right
                if abs(self.control.theta) > self.config.tilt_cutoff_rad:
                    self._enter_fault(now, FaultCode.TILT_LIMIT,
                                      f"pitch estimate {self.control.theta:+.3f} rad beyond "
                                      f"+/-{self.config.tilt_cutoff_rad:g} rad")
                    c_left = c_right = 0.0
        enable = int(self.state == MasterState.BALANCE)
        port = self.port
        out = [
            port.encode("MASTER_TORQUE_CMD_L", {"TorqueCmd": c_left, "Enable": enable}, now),
            port.encode("MASTER_TORQUE_CMD_R", {"TorqueCmd": c_right, "Enable": enable}, now),
        ]
        if self._telemetry.due(now):
            est, adapt = self.control.estimator, self.control.controller.pitch
            out.append(port.encode("MASTER_TELEMETRY", {
                "ThetaHat": est.theta, "ThetaDotHat": est.theta_dot,
                "G1Hat": adapt.g1_hat, "TauHat": adapt.tau_hat}, now))
        if self._hmi.due(now):
            out.append(port.encode("MASTER_HMI", {
                "Speed": self.speed_m_s, "Pitch": math.degrees(self.control.theta),
                "State": int(self.state), "FaultCode": int(self.fault)}, now))
        if self.state == MasterState.FAULT and self._emergency.due(now):
            out.append(port.encode("EMERGENCY", {"FaultCode": int(self.fault),
                                                 "MasterState": int(self.state)}, now))
        return out

    def node_state(self) -> int:
        return int(self.state)

    @property
    def speed_m_s(self) -> float:
        """Forward speed from the wheels: R * (mean rotor-to-stator speed + body pitch rate)."""
        mean = 0.5 * (self._wheel_speed["L"] + self._wheel_speed["R"])
        return WHEEL_RADIUS_M * (mean + self.control.estimator.theta_dot)

    # -- internals ----------------------------------------------------------------------------
    def _supervise(self, now: float) -> None:
        if self.state == MasterState.FAULT:
            return
        if self.state == MasterState.BOOT:
            if self._raw is not None and all(w.started for w in self._motor_watchdogs.values()):
                self._calibration_end = now + self.config.calibration_s
                self._transition(now, MasterState.CALIBRATE,
                                 f"{SENSOR_MESSAGE} and both motor statuses received; holding "
                                 f"still for {self.config.calibration_s:g} s")
            return
        if self._sensor_watchdog.expired(now):
            self._enter_fault(now, FaultCode.SENSOR_TIMEOUT,
                              self._missing(now, SENSOR_MESSAGE, self._sensor_watchdog))
            return
        for side, watchdog in self._motor_watchdogs.items():
            if watchdog.expired(now):
                self._enter_fault(now, FaultCode.MOTOR_TIMEOUT,
                                  self._missing(now, STATUS_MESSAGES[side], watchdog))
                return
        for side, faults in self._motor_faults.items():
            if faults & MOTOR_FAULT_MASK:
                self._enter_fault(now, FaultCode.MOTOR_FAULT,
                                  f"{STATUS_MESSAGES[side]} reports Faults = 0x{faults:X}")
                return

    @staticmethod
    def _missing(now: float, name: str, watchdog: Timeout) -> str:
        return (f"no {name} for {(now - watchdog.last) * 1e3:.0f} ms, "
                f"limit {watchdog.limit_s * 1e3:.0f} ms")

    def _calibrate(self, now: float, sample) -> None:
        if abs(sample.gyro_rate) > CALIBRATION_MAX_RATE:
            self._enter_fault(now, FaultCode.CALIBRATION_MOVED,
                              f"gyro reads {sample.gyro_rate:+.3f} rad/s while held still, "
                              f"limit {CALIBRATION_MAX_RATE:g} rad/s")
            return
        self.control.calibrate(self.period_s, sample)
        if now >= self._calibration_end - 1e-9:
            self.control.start()
            self._transition(now, MasterState.BALANCE,
                             f"gyro offset {self.control.estimator.gyro_offset:+.5f} rad/s; "
                             "torque enabled")

    def _transition(self, now: float, state: MasterState, cause: str) -> None:
        self.log(now, f"{self.state.name} -> {state.name}: {cause}")
        self.state = state

    def _enter_fault(self, now: float, code: FaultCode, evidence: str) -> None:
        self.fault = code
        self._transition(now, MasterState.FAULT, f"{code.name}: {evidence}")
