"""Pitch angle / gyro bias Kalman filter of equations.md section 6, on filterpy.

x = [angle, bias], x' = A x + B u with u the gyro rate, z = the accelerometer's tilt angle.

A tuning's Q and R are written per step at ``REFERENCE_PERIOD_S`` (500 Hz, the default rate)
and discretised for the control period: Q x dt/2 ms (a random walk's variance grows with time),
R x 2 ms/dt (the same noise density over a shorter sample). So the filter's bandwidth is the
tuning's at every control rate; with Q and R per step whatever the period, the same values
made a filter 4 times as fast at 1000 Hz as at 250 Hz (measured: the default ride at 1000 Hz
never settled).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class KalmanTuning:
    q_angle: float
    q_bias: float
    r: float
    p0_angle: float = 0.5
    p0_bias: float = 0.5

    def __post_init__(self) -> None:
        if min(self.q_angle, self.q_bias, self.p0_angle, self.p0_bias) < 0 or self.r <= 0:
            raise ValueError("Kalman Q and P0 must be >= 0 and R > 0")


REFERENCE_PERIOD_S = 0.002  # the period a tuning's Q and R are written for

# The values of the paper's extraction: Q = diag(1e-5, 0.1), R = 0.03, P0 = diag(0.5, 0.5).
PAPER_TUNING = KalmanTuning(q_angle=1e-5, q_bias=0.1, r=0.03)
# The firmware's default, gyro-dominant (equations.md section 8): a bias random walk 1e5 times
# smaller than the paper's, so the bias state cannot soak up the accelerometer's acceleration
# error, and R = 10 instead of 0.03, so the angle follows the accelerometer over about a second
# instead of 0.1 s. With R = 0.03 what the acceleration compensation leaves of the tilt's
# error while the wheels accelerate (its correction 24 ms late) entered the loop and rang it at
# 1.3 Hz: pitch RMS 0.495 deg on the default ride, push recovery 2.43 s; with R = 10, 0.300 deg
# and 0.80 s (python -m hil.bench.rough_ride; docs/model.md, "Why our master rode rougher").
FIRMWARE_TUNING = KalmanTuning(q_angle=1e-5, q_bias=1e-6, r=10.0)


class PitchKalman:
    """Angle/bias filter. ``step(dt, gyro_rate, accel_angle)`` runs one predict + update."""

    def __init__(self, dt: float, tuning: KalmanTuning = FIRMWARE_TUNING, angle0: float = 0.0):
        # Imported here: filterpy pulls in scipy.stats (over 1 s; far more in an emulated VM),
        # and only the master board needs it, not every board process.
        from filterpy.kalman import KalmanFilter

        self.tuning = tuning
        kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
        kf.x = np.array([[angle0], [0.0]])
        kf.H = np.array([[1.0, 0.0]])
        kf.P = np.diag([tuning.p0_angle, tuning.p0_bias])
        # S is 1x1: a reciprocal instead of numpy's general inverse (about 20 us less per step).
        kf.inv = np.reciprocal
        self._kf = kf
        self._z = np.zeros((1, 1))
        self._u = np.zeros((1, 1))
        self._dt: float | None = None
        self._set_dt(dt)

    def retune(self, tuning: KalmanTuning) -> None:
        """New noise values (a calibration write): Q and R change, the state and P stay."""
        self.tuning = tuning
        self._discretise_noise()

    def _set_dt(self, dt: float) -> None:
        if dt != self._dt:
            self._kf.F = np.array([[1.0, -dt], [0.0, 1.0]])
            self._kf.B = np.array([[dt], [0.0]])
            self._dt = dt
            self._discretise_noise()

    def _discretise_noise(self) -> None:
        """Q and R for this period from the tuning's, written for REFERENCE_PERIOD_S."""
        assert self._dt is not None
        ratio = self._dt / REFERENCE_PERIOD_S  # exactly 1.0 at 500 Hz
        t = self.tuning
        self._kf.Q = np.diag([t.q_angle * ratio, t.q_bias * ratio])
        self._kf.R = np.array([[t.r / ratio]])

    def predict(self, dt: float, gyro_rate: float) -> float:
        """Time update only: no measurement came this period."""
        self._set_dt(dt)
        self._u[0, 0] = gyro_rate
        self._kf.predict(u=self._u)
        return float(self._kf.x[0, 0])

    def reopen_angle(self) -> None:
        """Forget what the angle was: its variance back to the power-up value, uncorrelated
        with the bias, so the next measurements set it (after a time the estimate could not
        follow). The bias and its variance are kept: the gyro did not change."""
        p = self._kf.P
        p[0, 0], p[0, 1], p[1, 0] = self.tuning.p0_angle, 0.0, 0.0

    def step(self, dt: float, gyro_rate: float, accel_angle: float) -> float:
        self._set_dt(dt)
        self._u[0, 0] = gyro_rate
        self._z[0, 0] = accel_angle
        kf = self._kf
        kf.predict(u=self._u)
        kf.update(self._z, H=kf.H)
        return float(kf.x[0, 0])

    @property
    def angle(self) -> float:
        return float(self._kf.x[0, 0])

    @property
    def bias(self) -> float:
        return float(self._kf.x[1, 0])

    @property
    def covariance(self) -> np.ndarray:
        return self._kf.P.copy()
