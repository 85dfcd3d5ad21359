"""Kalman filter of equations.md section 6: matrices, convergence of angle and bias."""

import random

import numpy as np
import pytest

from firmware.app.kalman import FIRMWARE_TUNING, PAPER_TUNING, PitchKalman


def test_paper_matrices():
    k = PitchKalman(0.002, PAPER_TUNING)
    kf = k._kf
    assert np.array_equal(kf.F, [[1, -0.002], [0, 1]])
    assert np.array_equal(kf.B, [[0.002], [0]])
    assert np.array_equal(kf.H, [[1, 0]])
    assert np.array_equal(kf.Q, np.diag([1e-5, 0.1]))
    assert np.array_equal(kf.R, [[0.03]])
    assert np.array_equal(kf.P, np.diag([0.5, 0.5]))


def test_one_step_matches_hand_computed_update():
    dt, u, z = 0.002, 0.3, 0.05
    k = PitchKalman(dt, PAPER_TUNING)
    k.step(dt, u, z)
    a = np.array([[1, -dt], [0, 1]])
    p_prior = a @ np.diag([0.5, 0.5]) @ a.T + np.diag([1e-5, 0.1])
    x_prior = np.array([dt * u, 0.0])
    gain = p_prior[:, 0] / (p_prior[0, 0] + 0.03)
    x = x_prior + gain * (z - x_prior[0])
    assert k.angle == pytest.approx(x[0], rel=1e-12)
    assert k.bias == pytest.approx(x[1], rel=1e-12)


# Tolerances from runs over several seeds: the firmware tuning's bias estimate has a 5 s spread of
# 0.3 mrad/s and its angle stays within 3.4 mrad; the paper's Q_bias = 0.1 lets the bias estimate
# wander by 40 mrad/s (twice the bias itself), so only its 5 s mean converges, within 0.7 mrad/s,
# and its angle within 9.6 mrad.
@pytest.mark.parametrize(
    "tuning,bias_tol,angle_tol", [(FIRMWARE_TUNING, 0.0005, 0.005), (PAPER_TUNING, 0.002, 0.015)]
)
def test_angle_and_bias_converge_with_constant_gyro_bias(tuning, bias_tol, angle_tol):
    rng = random.Random(11)
    dt, angle, bias = 0.002, 0.05, 0.02
    k = PitchKalman(dt, tuning)
    angles, biases = [], []
    for _ in range(15000):  # 30 s
        gyro = bias + rng.gauss(0, 0.005)  # body still: the gyro reads its bias plus noise
        accel = angle + rng.gauss(0, 0.01)  # 0.01 g accelerometer noise ~ 0.01 rad of tilt
        k.step(dt, gyro, accel)
        angles.append(k.angle)
        biases.append(k.bias)
    last = slice(-2500, None)  # the last 5 s
    assert abs(np.mean(angles[last]) - angle) < 0.001
    assert np.max(np.abs(np.array(angles[last]) - angle)) < angle_tol
    assert abs(np.mean(biases[last]) - bias) < bias_tol
    assert abs(biases[0] - bias) > abs(np.mean(biases[last]) - bias)


@pytest.mark.parametrize("missed", [0, 1, 3])
def test_acceleration_compensation_spans_the_periods_without_a_sample(missed):
    """Level, accelerating at a constant 2 m/s^2: the compensated tilt stays at zero, also right
    after periods without a sample (a derivative over k periods taken over one was k times too
    steep: with 3 missed, a 3.2 deg tilt error from nothing, which made 20 % sensor loss a fall)."""
    import math

    from firmware.app.pitch_estimator import PitchEstimator

    dt, accel, radius, g = 0.002, 2.0, 0.2, 9.80665
    est = PitchEstimator(dt, FIRMWARE_TUNING, accel_compensation=True, imu_height_m=0.3,
                         wheel_radius_m=radius)
    k = 0
    for _ in range(200):  # the derivative filters settle (time constant 20 ms)
        est.step(dt, accel, g, 0.0, accel * k * dt / radius)
        k += 1
    for _ in range(missed):
        est.predict(dt)
        k += 1
    est.step(dt, accel, g, 0.0, accel * k * dt / radius)
    # 0.0012 deg measured with none missed (the filter settling); the bug gave 1.06 and 3.19 deg
    assert abs(math.degrees(est.accel_angle)) < 0.01


def test_q_and_r_are_discretised_for_the_period():
    # The tuning is written per step at 500 Hz: at 1 kHz a step's random walk is half as large,
    # and its sample's noise twice (the same density).
    k = PitchKalman(0.001, PAPER_TUNING)
    assert np.allclose(k._kf.Q, np.diag([0.5e-5, 0.05])) and np.allclose(k._kf.R, [[0.06]])
    assert np.array_equal(PitchKalman(0.002, PAPER_TUNING)._kf.Q, np.diag([1e-5, 0.1]))


@pytest.mark.parametrize("tuning", [FIRMWARE_TUNING, PAPER_TUNING])
def test_the_filters_bandwidth_is_the_same_at_every_control_rate(tuning):
    # Converged (P at its steady state), the angle's answer to a 0.1 rad step of the
    # accelerometer: the time to 63 % must not depend on the rate. With Q and R per step
    # whatever the period, 1 kHz answered 4 times as fast as 250 Hz.
    def rise_time(dt: float) -> float:
        k = PitchKalman(dt, tuning)
        for _ in range(int(20.0 / dt)):
            k.step(dt, 0.0, 0.0)
        n = 0
        while k.angle < 0.063:
            k.step(dt, 0.0, 0.1)
            n += 1
        return n * dt

    fast, slow = rise_time(0.001), rise_time(0.004)
    assert fast == pytest.approx(slow, abs=0.004), (fast, slow)  # within a step at 250 Hz
