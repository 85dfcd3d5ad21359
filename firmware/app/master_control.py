"""Everything the master computes from SI inputs, without I/O: gyro calibration, the pitch
estimate, yaw odometry and the control law. The master board adds CAN and the state machine;
the direct testbench (``hil.running.direct``) drives the same object without CAN.
"""

from __future__ import annotations

from firmware.app.balance import BalanceController, TorqueCommand
from firmware.app.pitch_estimator import GyroCalibrator, PitchEstimator
from firmware.app.yaw_pd import YawOdometry
from firmware.config import TRACK_WIDTH_M, WHEEL_RADIUS_M, MasterConfig
from firmware.hal.calibration import ImuSample


class MasterControl:
    def __init__(self, config: MasterConfig):
        self.config = config
        self.estimator = PitchEstimator(config.period_s, config.kalman, config.accel_compensation,
                                        config.imu_height_m, WHEEL_RADIUS_M, config.accel_comp_filter_s)
        self.odometry = YawOdometry(WHEEL_RADIUS_M, TRACK_WIDTH_M)
        self.calibrator = GyroCalibrator()
        self.controller = BalanceController(config)
        self._handlebar = 0.0
        self._holding = False  # hold_step: the estimate held since the last sample
        self._held = (0.0, 0.0)

    def calibrate(self, dt: float, s: ImuSample) -> None:
        """While held still: average the gyro offset, and let the filter converge."""
        if self.config.gyro_calibration:
            self.calibrator.add(s.gyro_rate)
            self.estimator.gyro_offset = self.calibrator.offset
        self.estimator.step(dt, s.f_fwd, s.f_up, s.gyro_rate)

    def start(self) -> None:
        """Leaving calibration: the control law starts from its initial estimates."""
        self.controller.reset()

    def step(self, dt: float, s: ImuSample, wheel_left: float, wheel_right: float) -> TorqueCommand:
        theta, theta_dot = self.estimator.step(dt, s.f_fwd, s.f_up, s.gyro_rate,
                                               0.5 * (wheel_left + wheel_right))
        self._handlebar = s.handlebar
        self._holding = False
        return self._control(dt, theta, theta_dot, wheel_left, wheel_right)

    def predict_step(self, dt: float, wheel_left: float, wheel_right: float) -> TorqueCommand:
        """A period without a sensor sample: balance on the filter's prediction (the last gyro
        rate held, no accelerometer correction) and the last handlebar reading."""
        theta, theta_dot = self.estimator.predict(dt)
        return self._control(dt, theta, theta_dot, wheel_left, wheel_right)

    def hold_step(self, dt: float, wheel_left: float, wheel_right: float) -> TorqueCommand:
        """A period without a sensor sample, balancing on the estimate of the last sample held
        (the filter predicts underneath, to meet the samples when they come back)."""
        theta, theta_dot = self.estimator.theta, self.estimator.theta_dot
        if not self._holding:
            self._held = (theta, theta_dot)
            self._holding = True
        self.estimator.predict(dt)
        return self._control(dt, *self._held, wheel_left, wheel_right)

    def coast_step(self, dt: float, wheel_left: float, wheel_right: float) -> None:
        """A period with the torque off while the sensors are silent: the estimate predicted
        (for the HMI), the yaw followed from the wheels, the control law not stepped (its
        integrator and adaptation would wind up on a torque that is not applied)."""
        self.estimator.predict(dt)
        self.odometry.step(dt, wheel_left, wheel_right)

    def _control(self, dt, theta, theta_dot, wheel_left, wheel_right) -> TorqueCommand:
        delta, delta_dot = self.odometry.step(dt, wheel_left, wheel_right)
        return self.controller.step(dt, theta, theta_dot, delta, delta_dot, self.delta_ref)

    @property
    def theta(self) -> float:
        return self.estimator.theta

    @property
    def delta_ref(self) -> float:
        """The yaw reference: the handlebar's angle times the yaw gain."""
        return self.config.handlebar_yaw_gain * self._handlebar
