"""The dsPIC master: sensor frames -> ADC to SI -> Kalman -> backstepping + PD -> torque commands.

State machine::

    BOOT --(sensor frames and both motor statuses seen)--> CALIBRATE
    CALIBRATE --(calibration_s of gyro samples, scooter held still)--> BALANCE
    any --(sensors lost beyond the prediction limit, motor status timeout, motor fault, too
           many bad frames, tilt beyond cutoff, gyro moved, a non-finite result)--> FAULT

Reactions, with the DBC's timeouts (SilTimeoutCycles) as their clock:

- a period without PLANT_SENSORS: the master balances on the Kalman filter's prediction (the
  last gyro rate held, no accelerometer correction). After the message's timeout (10 cycles)
  the HMI shows SENSOR_LOSS and the configured sensor-loss strategy takes over
  (``firmware.app.sensor_loss``: predict, hold the last sample, torque off, or latch); a
  sample back within its limit resumes the balance, and past the limit (at most 0.45 s) the
  loss is permanent: FAULT SENSOR_TIMEOUT.
- a rejected frame (wrong DLC, CRC, counter, or a sensor sample no sensor can give) adds to its
  message's bad-frame score (``firmware.hal.e2e.ErrorScore``); at ``BAD_FRAME_WEIGHT`` x its
  timeout cycles: FAULT BAD_FRAMES. All frames bad: detected within the message's timeout.
- MOTOR_x_STATUS older than its timeout: FAULT MOTOR_TIMEOUT (a wheel whose slave is silent
  may have no torque: both wheels off rather than a one-wheel spin).

In FAULT the torque commands go out with Enable = 0 and an EMERGENCY frame at once and every
100 ms; the master stays there until reset (a real scooter needs the rider to step off and on
again). Every transition is written to the debug port with its cause and the evidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum, IntFlag

import cantools

import can_dbc
from firmware.app.laws import LawFailure
from firmware.app.master_control import MasterControl
from firmware.app.sensor_loss import Action
from firmware.boards.master_diag import CALIBRATION_MAX_RATE, CalibrationRoutine, MasterDiagnostics
from firmware.config import WHEEL_RADIUS_M, MasterConfig
from firmware.hal.calibration import G_STANDARD, ImuSample, imu_sample
from firmware.hal.e2e import BAD_FRAME_WEIGHT
from firmware.hal.timer import Timeout

MOTOR_FAULT_MASK = 0x03  # over-speed, over-temperature: the motor can no longer hold torque
# A sample no part on the board can give: the accelerometer's magnitude far from 1 g (riding
# moves it by well under 1 g), the gyro at its +/-400 deg/s rail.
PLAUSIBLE_ACCEL_G = (0.25, 2.5)
PLAUSIBLE_GYRO_RAD_S = math.radians(380.0)
SENSOR_MESSAGE = "PLANT_SENSORS"
STATUS_MESSAGES = {"L": "MOTOR_L_STATUS", "R": "MOTOR_R_STATUS"}


def implausible(sample: ImuSample) -> str | None:
    """Why no sensor on the board could give this sample, or None."""
    g = math.hypot(sample.f_fwd, sample.f_up) / G_STANDARD
    lo, hi = PLAUSIBLE_ACCEL_G
    if not lo <= g <= hi:
        return f"accelerometer reads {g:.2f} g, plausible {lo:g} to {hi:g} g"
    if abs(sample.gyro_rate) > PLAUSIBLE_GYRO_RAD_S:
        return f"gyro at {math.degrees(sample.gyro_rate):+.0f} deg/s, its rail"
    return None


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
    BAD_FRAMES = 5
    CALIBRATION_MOVED = 6
    NON_FINITE = 7  # the control law produced NaN or infinity, or raised: never sent as a torque


class MasterWarning(IntFlag):
    """What the HMI shows while the master still balances (MASTER_HMI Warnings)."""

    NONE = 0
    SENSOR_LOSS = 0x01  # no PLANT_SENSORS for longer than its timeout: the sensor-loss strategy acts
    FRAMES_REJECTED = 0x02  # frames of a supervised message are being rejected (score > 0)


@dataclass(frozen=True)
class MasterReport:
    """What the master says of itself when it stops."""
    state: str  # its state machine's state
    fault: str  # its latched fault (NONE)


class MasterBoard(MasterDiagnostics):
    node = "MASTER"

    def __init__(self, db: cantools.database.Database, config: MasterConfig = MasterConfig(),
                 phase: float = 0.25, log=None):
        super().__init__(db, config.period_s, phase, log)
        self.config = config
        self.state = MasterState.BOOT
        self.fault = FaultCode.NONE
        self.control = MasterControl(config)
        self._calibration_end: float | None = None
        self._sample: ImuSample | None = None  # the last plausible sensor sample, in SI units
        self._fresh = False  # a new one arrived since the last period
        self._warning_bits = 0  # MasterWarning as a plain int: enum flag arithmetic is slow
        period = config.period_s
        self._sensor_watchdog = Timeout(self.port.rx_timeout_s(SENSOR_MESSAGE, period))
        self.sensor_loss = config.sensor_loss
        self.sensor_limit_s = self.sensor_loss.limit(self._sensor_watchdog.limit_s)
        self._loss_action: Action | None = None  # the sensor-loss reaction now; None: no loss
        self._loss_ended = False  # a loss ended: the next sample restarts the estimate's inputs
        self._torque_was_off = False  # ...and its angle too, after torque off
        self._motor_watchdogs = {side: Timeout(self.port.rx_timeout_s(name, period))
                                 for side, name in STATUS_MESSAGES.items()}
        self._score_limits = {name: BAD_FRAME_WEIGHT * can_dbc.message_attribute(
            db.get_message_by_name(name), "SilTimeoutCycles")
            for name in (SENSOR_MESSAGE, *STATUS_MESSAGES.values())}
        self._wheel_speed = {"L": 0.0, "R": 0.0}
        self._motor_faults = {"L": 0, "R": 0}
        self._telemetry = self.cycle_timer("MASTER_TELEMETRY")
        self._yaw_telemetry = self.cycle_timer("MASTER_YAW_TELEMETRY")
        self._hmi = self.cycle_timer("MASTER_HMI")
        self._emergency = self.cycle_timer("EMERGENCY")
        self._torques = (0.0, 0.0)  # the last commands sent: a DTC's snapshot
        self._routine = CalibrationRoutine()  # the gyro calibration a tester may start (0x31)

    # -- inputs -------------------------------------------------------------------------------
    def on_frame(self, name: str, signals: dict, now: float, stamp: float) -> None:
        if name == SENSOR_MESSAGE:
            sample = imu_sample(signals["AccelFwd"], signals["AccelUp"], signals["Gyro"],
                                signals["Handlebar"])
            why = implausible(sample)
            if why:
                self.port.reject_implausible(name)
                if self.port.stats.implausible == 1:
                    self.log(now, f"rejected an implausible {name} ({why}); further ones are counted")
                return
            self._sample, self._fresh = sample, True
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
        fresh, self._fresh = self._fresh, False
        c_left = c_right = 0.0
        if self._routine.running and self._sample is not None and fresh:
            self._routine.add(now, self._sample.gyro_rate, self)
        try:  # the law raised, or gave no finite number: never sent as a torque
            if self._sample is not None and self.state == MasterState.CALIBRATE and fresh:
                self._calibrate(now, self._sample)
            elif self._sample is not None and self.state == MasterState.BALANCE:
                c_left, c_right = self._balance(now, dt, fresh, self._sample)
                if abs(self.control.theta) > self.config.tilt_cutoff_rad:
                    self._enter_fault(now, FaultCode.TILT_LIMIT,
                                      f"pitch estimate {self.control.theta:+.3f} rad beyond "
                                      f"+/-{self.config.tilt_cutoff_rad:g} rad")
                    c_left = c_right = 0.0
        except LawFailure as exc:  # (so c_left, c_right were not set: 0)
            self._enter_fault(now, FaultCode.NON_FINITE, f"{exc}; torque off")
        enable = int(self.state == MasterState.BALANCE and self._loss_action is not Action.TORQUE_OFF)
        port = self.port
        self._torques = (c_left, c_right)
        out = [
            port.encode("MASTER_TORQUE_CMD_L", {"TorqueCmd": c_left, "Enable": enable}, now),
            port.encode("MASTER_TORQUE_CMD_R", {"TorqueCmd": c_right, "Enable": enable}, now),
        ]
        if self._telemetry.due(now):
            est, adapted = self.control.estimator, self._estimates(now)
            out.append(port.encode("MASTER_TELEMETRY", {  # 0: a law without that estimate
                "ThetaHat": est.theta, "ThetaDotHat": est.theta_dot,
                "G1Hat": adapted.get("g1_hat", 0.0), "TauHat": adapted.get("tau_hat", 0.0)}, now))
        if self._yaw_telemetry.due(now):
            control = self.control
            out.append(port.encode("MASTER_YAW_TELEMETRY", {
                "Yaw": control.odometry.delta, "YawRef": control.delta_ref,
                "YawRate": control.odometry.delta_dot}, now))
        if self._hmi.due(now):
            out.append(port.encode("MASTER_HMI", {
                "Speed": self.speed_m_s, "Pitch": math.degrees(self.control.theta),
                "State": int(self.state), "FaultCode": int(self.fault),
                "Warnings": self._warning_bits}, now))
        if self.state == MasterState.FAULT and self._emergency.due(now):
            out.append(port.encode("EMERGENCY", {"FaultCode": int(self.fault),
                                                 "MasterState": int(self.state)}, now))
        return out

    def _balance(self, now: float, dt: float, fresh: bool, sample: ImuSample) -> tuple[float, float]:
        """This period's torques: from the new sample, or as the sensor-loss reaction says."""
        control, action = self.control, self._loss_action
        w_l, w_r = self._wheel_speed["L"], self._wheel_speed["R"]
        if fresh:
            if self._loss_ended:  # the first sample after a loss: converge again from it
                self._loss_ended = False
                control.estimator.restart_derivatives()  # none across the gap
                if self._torque_was_off:  # the prediction under torque off is worthless
                    control.estimator.kalman.reopen_angle()
                    self._torque_was_off = False
                    self.log(now, "sensor loss over: torque on, the pitch estimate set again "
                                  "from the samples")
            cmd = control.step(dt, sample, w_l, w_r)
        elif action is Action.TORQUE_OFF:
            control.coast_step(dt, w_l, w_r)
            self._torque_was_off = True
            return 0.0, 0.0
        elif action is Action.HOLD:
            cmd = control.hold_step(dt, w_l, w_r)
        else:  # a lost frame, or the predict and latch strategies
            cmd = control.predict_step(dt, w_l, w_r)
        return cmd.c_left, cmd.c_right

    def _estimates(self, now: float) -> dict[str, float]:
        """The law's online estimates; one that cannot say is a failed law, as one that raises."""
        try:
            return self.control.controller.estimates()
        except LawFailure as exc:
            if self.state != MasterState.FAULT:
                self._enter_fault(now, FaultCode.NON_FINITE, str(exc))
            return {}

    def report(self) -> MasterReport:
        return MasterReport(self.state.name, self.fault.name)

    def node_state(self) -> int:
        return int(self.state)

    @property
    def balancing(self) -> bool:
        return self.state == MasterState.BALANCE

    @property
    def fault_code(self) -> int:
        return int(self.fault)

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
            if self._sample is not None and all(w.started for w in self._motor_watchdogs.values()):
                self._calibration_end = now + self.config.calibration_s
                self._transition(now, MasterState.CALIBRATE,
                                 f"{SENSOR_MESSAGE} and both motor statuses received; holding "
                                 f"still for {self.config.calibration_s:g} s")
            return
        if self._supervise_sensors(now):
            return
        for side, watchdog in self._motor_watchdogs.items():
            if watchdog.expired(now):
                self._enter_fault(now, FaultCode.MOTOR_TIMEOUT,
                                  watchdog.missing(now, STATUS_MESSAGES[side]))
                return
        rejecting = False
        for name, limit in self._score_limits.items():
            score = self.port.error_score(name)
            rejecting = rejecting or score > 0
            if score >= limit:
                self._enter_fault(now, FaultCode.BAD_FRAMES,
                                  f"{name}: bad-frame score {score}, limit {limit} (+"
                                  f"{BAD_FRAME_WEIGHT} per rejected frame, -1 per good one)")
                return
        self._warn(now, MasterWarning.FRAMES_REJECTED, rejecting, "frames are being rejected")
        for side, faults in self._motor_faults.items():
            if faults & MOTOR_FAULT_MASK:
                self._enter_fault(now, FaultCode.MOTOR_FAULT,
                                  f"{STATUS_MESSAGES[side]} reports Faults = 0x{faults:X}")
                return

    def _supervise_sensors(self, now: float) -> bool:
        """Sensor loss: a warning and the strategy's reaction after the timeout, FAULT after
        its limit."""
        watchdog = self._sensor_watchdog
        if not watchdog.expired(now):
            self._loss_ended = self._loss_ended or self._loss_action is not None
            self._loss_action = None
            self._warn(now, MasterWarning.SENSOR_LOSS, False, "")
            return False
        assert watchdog.last is not None  # expired: it was fed once
        action = self.sensor_loss.action(now - watchdog.last, watchdog.limit_s)
        if action is Action.FAULT:
            self._loss_action = None
            self._enter_fault(now, FaultCode.SENSOR_TIMEOUT,
                              f"{watchdog.missing(now, SENSOR_MESSAGE)}; sensor-loss strategy "
                              f"{self.sensor_loss.strategy}, limit {self.sensor_limit_s * 1e3:.0f} ms")
            return True
        if action is not self._loss_action and self._loss_action is not None:
            self.log(now, f"sensor loss: {watchdog.missing(now, SENSOR_MESSAGE)}: {action.value}")
        self._loss_action = action
        self._warn(now, MasterWarning.SENSOR_LOSS, True,
                   f"{watchdog.missing(now, SENSOR_MESSAGE)}: {self.sensor_loss.strategy}, "
                   f"{self.sensor_loss.describe(watchdog.limit_s)}")
        return False

    @property
    def warnings(self) -> MasterWarning:
        return MasterWarning(self._warning_bits)

    def _warn(self, now: float, warning: MasterWarning, on: bool, cause: str) -> None:
        bit = warning.value
        if on == bool(self._warning_bits & bit):
            return  # no change (the common case, every period)
        self._warning_bits ^= bit
        self.log(now, f"warning {warning.name}: {cause}" if on else f"warning {warning.name} cleared")

    def _calibrate(self, now: float, sample) -> None:
        if abs(sample.gyro_rate) > CALIBRATION_MAX_RATE:
            self._enter_fault(now, FaultCode.CALIBRATION_MOVED,
                              f"gyro reads {sample.gyro_rate:+.3f} rad/s while held still, "
                              f"limit {CALIBRATION_MAX_RATE:g} rad/s")
            return
        self.control.calibrate(self.period_s, sample)
        assert self._calibration_end is not None  # set on entering CALIBRATE
        if now >= self._calibration_end - 1e-9:
            self.control.start()  # a LawFailure: NON_FINITE (step)
            self._transition(now, MasterState.BALANCE,
                             f"gyro offset {self.control.estimator.gyro_offset:+.5f} rad/s; "
                             "torque enabled")

    def _transition(self, now: float, state: MasterState, cause: str) -> None:
        self.log(now, f"{self.state.name} -> {state.name}: {cause}")
        self.state = state

    def _enter_fault(self, now: float, code: FaultCode, evidence: str) -> None:
        self.fault = code
        self._transition(now, MasterState.FAULT, f"{code.name}: {evidence}")
        self.dtc_failed(code.name, now)
