"""Direct coupling of plant and firmware algorithms, without boards or CAN.

This is the algorithm testbench of the physics issue: ideal sensors (the controller reads the
true state) or the full ADC path (sensors -> counts -> calibration -> Kalman), one control period
per step, zero transport delay; torques applied as commanded, or through the motor slaves'
control law and the plant's hub motors. The boards and the bus (``hil.running.lockstep``) add CAN on top.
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
    cfg = setup.master
    dt = cfg.period_s
    plant = Plant(setup.params, (setup.theta0, 0, 0, 0, 0, 0))
    control = MasterControl(cfg)  # the master's algorithms, as the master board runs them
    controller = control.controller
    suite = SensorSuite(setup.sensors, setup.seed, setup.params.gravity) if setup.sensors else None
    drivetrain = Drivetrain(setup.motor) if setup.motor else None
    slaves = {side: MotorControl(setup.motor_control) for side in SIDES}
    u = (0.0, 0.0)

    def adc_sample(suite: SensorSuite) -> cal.ImuSample:
        raw = suite.sample(plant.x, plant.derivative(u), setup.handlebar(plant.t))
        return cal.imu_sample(raw.accel_fwd, raw.accel_up, raw.gyro, raw.handlebar)

    def command():
        x = plant.x
        if suite is None:  # ideal sensors: the control law reads the truth
            delta_ref = cfg.handlebar_yaw_gain * setup.handlebar(plant.t)
            return controller.step(dt, x[0], x[1], x[4], x[5], delta_ref), x[0]
        w_l, w_r = (cal.HALL.to_si(suite.hall_counts(w)) for w in wheel_speeds(x, setup.params))
        return control.step(dt, adc_sample(suite), w_l, w_r), control.theta

    if suite is not None:
        # Held still while the gyro offset is averaged and the filter converges (CALIBRATE).
        plant.held = True
        plant.t = -cfg.calibration_s
        while plant.t < -1e-9:
            control.calibrate(dt, adc_sample(suite))
            plant.advance(u, dt)
        plant.t = 0.0
        plant.held = False
        control.start()

    n = int(round(setup.duration_s / dt))
    rows = np.zeros((n, len(TRACE_COLUMNS)))
    for k in range(n):
        cmd, th = command()
        if drivetrain is None:
            u = (cmd.c_left, cmd.c_right)
        else:  # the slaves' setpoints act at once; the recorded torque is the motors' at t
            u = drivetrain.torques
            for side, c, w in zip(SIDES, (cmd.c_left, cmd.c_right), wheel_speeds(plant.x, setup.params)):
                out = slaves[side].step(dt, c, True, False, False, w, drivetrain.motors[side].temperature_c)
                drivetrain.command(side, drivetrain.t, out.setpoint_a, out.gate_on)
        rows[k, 0] = plant.t
        rows[k, 1:7] = plant.x
        rows[k, 7:9] = u
        rows[k, 9:] = (th, controller.pitch.g1_hat, controller.pitch.tau_hat)
        if drivetrain is None:
            plant.advance(u, dt)
        else:
            drivetrain.advance(plant, drivetrain.t + dt)
        if plant.fall.fell:
            rows = rows[: k + 1]
            break
    columns = {name: rows[:, i] for i, name in enumerate(TRACE_COLUMNS)}
    return Trace(columns, plant.fall.fell, plant.fall.time_s)
