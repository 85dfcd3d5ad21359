"""The plant and the firmware's algorithms coupled directly, without boards or CAN: the
algorithms' testbench, where a control law is judged before any frame is in its way.

Ideal sensors (the controller reads the true state) or the full ADC path (sensors -> counts ->
calibration -> Kalman), one control period per step, zero transport delay; torques applied as
commanded, or through the motor slaves' control law and the plant's hub motors. The boards and
the bus (``hil.running.lockstep``) add CAN on top; ``hil.bench.kalman_choices`` and the closed-loop
tests compare the two.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from firmware.app.master_control import MasterControl
from firmware.app.motor_control import MotorControl, MotorControlConfig
from firmware.config import MasterConfig
from firmware.hal import calibration as cal
from plant.drivetrain import SIDES, Drivetrain, HubMotorParams
from plant.dynamics import wheel_speeds
from plant.integrator import Plant
from plant.params import ScooterParams
from plant.profiles import Profile
from plant.sensors import SensorConfig, SensorSuite

TRACE_COLUMNS = ("t", "theta", "theta_dot", "x", "x_dot", "delta", "delta_dot",
                 "C_L", "C_R", "theta_hat", "g1_hat", "tau_hat")


@dataclass
class Trace:
    """Per-period samples after release (t = 0 at release), plus the fall report."""

    columns: dict[str, np.ndarray]
    fell: bool
    fall_time_s: float | None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]


@dataclass
class DirectSetup:
    params: ScooterParams = field(default_factory=ScooterParams)
    master: MasterConfig = field(default_factory=MasterConfig)
    sensors: SensorConfig | None = None  # None: ideal sensors, the controller reads the truth
    motor: HubMotorParams | None = None  # None: torques applied as commanded
    motor_control: MotorControlConfig = field(default_factory=MotorControlConfig)
    theta0: float = 0.0
    duration_s: float = 2.0
    seed: int = 0
    handlebar: Profile = field(default_factory=lambda: Profile.constant(0.0))  # rad


def run_direct(setup: DirectSetup) -> Trace:
    return _DirectRun(setup).run()


class _DirectRun:
    """One run: the plant, the master's algorithms as the master board runs them, and the
    motor slaves' control law where the plant has hub motors."""

    def __init__(self, setup: DirectSetup):
        self.setup, self.cfg, self.dt = setup, setup.master, setup.master.period_s
        self.plant = Plant(setup.params, (setup.theta0, 0, 0, 0, 0, 0))
        self.control = MasterControl(self.cfg)
        self.suite = SensorSuite(setup.sensors, setup.seed, setup.params.gravity) if setup.sensors else None
        self.drivetrain = Drivetrain(setup.motor) if setup.motor else None
        self.slaves = {side: MotorControl(setup.motor_control) for side in SIDES}
        self.u = (0.0, 0.0)

    def _adc_sample(self, suite: SensorSuite) -> cal.ImuSample:
        plant = self.plant
        raw = suite.sample(plant.x, plant.derivative(self.u), self.setup.handlebar(plant.t))
        return cal.imu_sample(raw.accel_fwd, raw.accel_up, raw.gyro, raw.handlebar)

    def _command(self):
        """This period's torque command and the pitch the controller used."""
        x, suite, controller = self.plant.x, self.suite, self.control.controller
        if suite is None:  # ideal sensors: the control law reads the truth
            delta_ref = self.cfg.handlebar_yaw_gain * self.setup.handlebar(self.plant.t)
            return controller.step(self.dt, x[0], x[1], x[4], x[5], delta_ref), x[0]
        w_l, w_r = (cal.HALL.to_si(suite.hall_counts(w)) for w in wheel_speeds(x, self.setup.params))
        return self.control.step(self.dt, self._adc_sample(suite), w_l, w_r), self.control.theta

    def _calibrate(self, suite: SensorSuite) -> None:
        """Held still while the gyro offset is averaged and the filter converges (CALIBRATE)."""
        plant = self.plant
        plant.held = True
        plant.t = -self.cfg.calibration_s
        while plant.t < -1e-9:
            self.control.calibrate(self.dt, self._adc_sample(suite))
            plant.advance(self.u, self.dt)
        plant.t = 0.0
        plant.held = False
        self.control.start()

    def _torques(self, cmd) -> tuple[float, float]:
        """The torques acting this period: as commanded, or the motors' at t (the slaves'
        setpoints act at once)."""
        drivetrain = self.drivetrain
        if drivetrain is None:
            return cmd.c_left, cmd.c_right
        u = drivetrain.torques
        speeds = wheel_speeds(self.plant.x, self.setup.params)
        for side, c, w in zip(SIDES, (cmd.c_left, cmd.c_right), speeds):
            out = self.slaves[side].step(self.dt, c, True, False, False, w,
                                         drivetrain.motors[side].temperature_c)
            drivetrain.command(side, drivetrain.t, out.setpoint_a, out.gate_on)
        return u

    def run(self) -> Trace:
        plant, controller = self.plant, self.control.controller
        if self.suite is not None:
            self._calibrate(self.suite)
        n = int(round(self.setup.duration_s / self.dt))
        rows = np.zeros((n, len(TRACE_COLUMNS)))
        for k in range(n):
            cmd, th = self._command()
            self.u = self._torques(cmd)
            rows[k, 0] = plant.t
            rows[k, 1:7] = plant.x
            rows[k, 7:9] = self.u
            adapted = controller.estimates()  # NaN: a law without the estimate
            rows[k, 9:] = (th, adapted.get("g1_hat", np.nan), adapted.get("tau_hat", np.nan))
            if self.drivetrain is None:
                plant.advance(self.u, self.dt)
            else:
                self.drivetrain.advance(plant, self.drivetrain.t + self.dt)
            if plant.fall.fell:
                rows = rows[: k + 1]
                break
        columns = {name: rows[:, i] for i, name in enumerate(TRACE_COLUMNS)}
        return Trace(columns, plant.fall.fell, plant.fall.time_s)
