"""Pitch and pitch-rate estimate from the IMU: gyro offset, acceleration compensation, Kalman.

The accelerometer's tilt is only right when it feels gravity alone (equations.md section 8). Two remedies
are available, both switchable in ``MasterConfig``:
- the gyro zero-rate offset, measured while held still (``GyroCalibrator``), is subtracted, so the
  Kalman bias state can be kept stiff (small Q_bias) and the filter gyro-dominant;
- acceleration compensation: the axle acceleration is the derivative of the wheel speed the
  motor slaves report; with the IMU's own tangential (h*theta'') and centripetal (h*theta'^2)
  terms it is removed from the specific force before the tilt is taken.
"""

from __future__ import annotations

import math

from firmware.app.kalman import KalmanTuning, PitchKalman
from firmware.hal.calibration import accel_tilt


class GyroCalibrator:
    """Running mean of the gyro while the scooter is held still: its zero-rate offset."""

    def __init__(self) -> None:
        self.n = 0
        self._sum = 0.0

    def add(self, rate: float) -> None:
        self.n += 1
        self._sum += rate

    @property
    def offset(self) -> float:
        return self._sum / self.n if self.n else 0.0


class _LowPassDerivative:
    """d/dt of a sampled signal through a first-order low-pass (time constant tau)."""

    def __init__(self, tau: float) -> None:
        self.tau = tau
        self._prev: float | None = None
        self.value = 0.0

    def restart(self) -> None:
        self._prev = None
        self.value = 0.0

    def step(self, dt: float, signal: float) -> float:
        if self._prev is not None:
            raw = (signal - self._prev) / dt
            self.value += (raw - self.value) * dt / (self.tau + dt)
        self._prev = signal
        return self.value


class PitchEstimator:
    def __init__(
        self,
        dt: float,
        tuning: KalmanTuning,
        accel_compensation: bool = False,
        imu_height_m: float = 0.3,
        wheel_radius_m: float = 0.2,
        comp_filter_s: float = 0.02,
        angle0: float = 0.0,
    ):
        self.kalman = PitchKalman(dt, tuning, angle0)
        self.gyro_offset = 0.0
        self.accel_compensation = accel_compensation
        self.imu_height_m = imu_height_m
        self.wheel_radius_m = wheel_radius_m
        self._axle_accel = _LowPassDerivative(comp_filter_s)
        self._pitch_accel = _LowPassDerivative(comp_filter_s)
        self.theta = angle0
        self.theta_dot = 0.0
        self.accel_angle = angle0
        self._last_rate = 0.0
        self._unsampled_s = 0.0  # time predicted since the last sample (periods without one)

    def step(self, dt: float, f_fwd: float, f_up: float, gyro_rate: float,
             wheel_speed_mean: float | None = None) -> tuple[float, float]:
        """One filter step; returns (theta_hat, theta_dot_hat)."""
        rate = gyro_rate - self.gyro_offset
        # The derivatives span the time since the previous sample: after periods without one,
        # a change over k periods taken over one would be k times too steep (and feed back).
        since_sample, self._unsampled_s = self._unsampled_s + dt, 0.0
        if self.accel_compensation and wheel_speed_mean is not None:
            # Axle speed = R * (rotor-to-stator speed + body rate): the hub stator turns with the body.
            v = self.wheel_radius_m * (wheel_speed_mean + rate)
            a_x = self._axle_accel.step(since_sample, v)
            th_dd = self._pitch_accel.step(since_sample, rate)
            s, c, h = math.sin(self.theta), math.cos(self.theta), self.imu_height_m
            f_fwd = f_fwd - a_x * c - h * th_dd
            f_up = f_up - a_x * s + h * rate * rate
        self.accel_angle = accel_tilt(f_fwd, f_up)
        self.theta = self.kalman.step(dt, rate, self.accel_angle)
        self.theta_dot = rate - self.kalman.bias
        self._last_rate = rate
        return self.theta, self.theta_dot

    def restart_derivatives(self) -> None:
        """After a gap longer than a few lost frames, a derivative taken across it is the mean
        over a time whose dynamics were different (the torque may have been off): the
        differentiated signals start again from the next sample, as at power-up."""
        for derivative in (self._axle_accel, self._pitch_accel):
            derivative.restart()
        self._unsampled_s = 0.0

    def predict(self, dt: float) -> tuple[float, float]:
        """A period without a sample: the filter's time update on the last gyro rate, held."""
        rate = self._last_rate
        self._unsampled_s += dt
        self.theta = self.kalman.predict(dt, rate)
        self.theta_dot = rate - self.kalman.bias
        return self.theta, self.theta_dot
