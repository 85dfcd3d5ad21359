"""Closed loop, plant + firmware algorithms without CAN, against the paper's figures.

Criteria (issue "Scooter physics..."): from theta0 = 0.1 and -0.15 rad (Fig. 7-10), |theta| <
10 % of |theta0| by 0.5 s and < 0.5 deg from 1 s on; g1_hat, tau_hat bounded. Physical
accelerometer (equations.md section 8): rest RMS < 0.15 deg (Fig. 18), starts from -3 and 2.3 deg settle
within 0.5 deg within 2 s (Fig. 20-21). Yaw (Fig. 11). Riders 0-120 kg (the paper's claim).
"""

import math

import numpy as np
import pytest

from firmware.app.kalman import FIRMWARE_TUNING, PAPER_TUNING
from firmware.config import MasterConfig
from hil.evidence.metrics import max_abs_after, rms, settle_time, value_at
from hil.running.direct import DirectSetup, run_direct
from plant.drivetrain import HubMotorParams
from plant.params import ScooterParams
from plant.profiles import Profile
from plant.sensors import SensorConfig

HALF_DEG = math.radians(0.5)
GRAVITY_ACCEL = SensorConfig(accel_model="gravity")  # noise 0.01 g, gyro 0.005 rad/s, bias 0.02
# The paper's simulation firmware: nothing to compensate on a gravity-only accelerometer.
PAPER_FIRMWARE = MasterConfig(kalman=PAPER_TUNING, accel_compensation=False)


def assert_paper_recovery(trace, theta0, converged=True):
    t, th = trace["t"], trace["theta"]
    assert not trace.fell
    assert abs(value_at(t, th, 0.5)) < 0.1 * abs(theta0)
    assert max_abs_after(t, th, 1.0) < HALF_DEG
    # Bounded adaptation: g1_hat stays negative and of the order of the true g1 (-2 to -4 here),
    # far from the projection bounds (-50, -0.1); tau_hat stays small (k4 = 0.001 is slow).
    assert -10 < trace["g1_hat"].min() and trace["g1_hat"].max() < -1
    assert np.abs(trace["tau_hat"]).max() < 0.01
    if converged:  # noise-free: no drift over the last second (Fig. 8, 10)
        late = t >= t[-1] - 1.0
        assert np.ptp(trace["g1_hat"][late]) < 0.01


@pytest.fixture(scope="module")
def ideal():
    return {th0: run_direct(DirectSetup(theta0=th0, duration_s=3.0)) for th0 in (0.1, -0.15)}


@pytest.mark.parametrize("theta0", [0.1, -0.15])
def test_ideal_sensors_reproduce_fig7_to_10(ideal, theta0):
    assert_paper_recovery(ideal[theta0], theta0)
    # Pitch and C_theta converge "within well under one second" (Fig. 7-10).
    tr = ideal[theta0]
    assert settle_time(tr["t"], tr["theta"]) < 0.5
    c_theta = tr["C_L"] + tr["C_R"]
    assert max_abs_after(tr["t"], c_theta, 1.0) < 1.0


@pytest.mark.parametrize("theta0", [0.1, -0.15])
@pytest.mark.parametrize(
    "firmware,tol",
    # Deviation from the ideal-sensor trajectory, measured over seeds 0-2: paper tuning
    # 5.0-6.7 mrad (its loose bias state follows the noise), firmware tuning 6.5-7.9 mrad (its
    # angle follows the accelerometer over about a second, so the start's estimate error and
    # the gyro bias take longer to leave it; 1.7-2.7 mrad with R = 0.03, which rang on the
    # physical sensor). 10 mrad leaves a quarter over the worst seed.
    [(PAPER_FIRMWARE, 0.010), (MasterConfig(accel_compensation=False), 0.010)],
    ids=["paper-kalman", "firmware-kalman"],
)
def test_adc_kalman_path_gravity_accel_meets_same_criteria(ideal, theta0, firmware, tol):
    tr = run_direct(DirectSetup(theta0=theta0, duration_s=3.0, sensors=GRAVITY_ACCEL, master=firmware))
    # With noise, k5 (eps + tau_hat) e2 has a noise-squared mean, so g1_hat creeps (by 0.08/s
    # with the paper's noisy bias estimate): bounded by projection, not converged.
    assert_paper_recovery(tr, theta0, converged=False)
    assert np.max(np.abs(tr["theta"] - ideal[theta0]["theta"])) < tol


def physical(theta0, duration, firmware=MasterConfig(), **kw):
    return run_direct(DirectSetup(theta0=theta0, duration_s=duration, sensors=SensorConfig(),
                                  motor=HubMotorParams(), master=firmware, **kw))


def test_specific_force_rest_rms_below_fig18():
    tr = physical(0.0, 10.0)
    assert not tr.fell
    assert math.degrees(rms(tr["theta"])) < 0.15


@pytest.mark.parametrize("theta0_deg", [-3.0, 2.3])
def test_specific_force_starts_settle_like_fig20_21(theta0_deg):
    tr = physical(math.radians(theta0_deg), 4.0)
    st = settle_time(tr["t"], tr["theta"])
    # measured 0.37-0.41 s (-3 deg) and 0.20-0.41 s (2.3 deg) over noise seeds 0-3; the paper's
    # Fig. 20-21 show about 1 s: 0.6 s leaves half again the worst seed
    assert st is not None and st <= 0.6


def test_paper_kalman_on_specific_force_does_not_settle():
    # The outcome of the paper's literal values on the physical sensor, kept on record (README):
    # the bias state soaks up the acceleration error and ĝ1 runs into its projection bound.
    paper = MasterConfig(kalman=PAPER_TUNING, accel_compensation=False)
    tr = physical(0.0, 10.0, paper)
    assert math.degrees(rms(tr["theta"])) > 1.0  # Fig. 18 shows 0.15 deg
    assert tr["g1_hat"].min() == pytest.approx(paper.gains.g1_hat_min)
    start = physical(math.radians(-3.0), 4.0, paper)
    assert settle_time(start["t"], start["theta"]) is None


def test_firmware_choices_each_help_on_specific_force():
    # The gyro-dominant filter alone does not settle a -3 deg start on the physical sensor (it
    # swings about 0.5 deg: the uncorrected tilt error of the accelerating wheels, weighted over
    # the filter's second); with the acceleration compensation it settles (measured 0.17 s).
    plain = physical(math.radians(-3.0), 4.0, MasterConfig(kalman=FIRMWARE_TUNING, accel_compensation=False))
    comp = physical(math.radians(-3.0), 4.0, MasterConfig(kalman=FIRMWARE_TUNING, accel_compensation=True))
    settled = settle_time(comp["t"], comp["theta"])
    assert settled is not None and settled < 0.6
    assert settle_time(plain["t"], plain["theta"]) is None


def yaw_step(zeta, step=0.3):
    fw = MasterConfig(yaw=MasterConfig().yaw.__class__(zeta=zeta, omega_n=10.0))
    tr = run_direct(DirectSetup(duration_s=2.0, master=fw, handlebar=Profile.constant(step)))
    return tr["t"], tr["delta"] / step


def test_yaw_zeta_1_no_overshoot_settles_in_0p8s():
    # Kd acts on delta' only, so the loop is C3 Kp / (s^2 + 2 zeta wn s + wn^2): critically damped.
    t, y = yaw_step(1.0)
    assert y.max() < 1.02
    outside = np.flatnonzero(np.abs(y - 1) > 0.02)
    assert t[outside[-1] + 1] <= 0.8


def test_yaw_zeta_0p5_overshoots_10_to_25_percent():
    # Second order with zeta = 0.5: exp(-pi zeta / sqrt(1 - zeta^2)) = 16.3 % overshoot.
    _, y = yaw_step(0.5)
    assert 0.10 <= y.max() - 1 <= 0.25
    assert y.max() - 1 == pytest.approx(0.163, abs=0.02)


@pytest.mark.parametrize("rider_kg", [0, 85, 120])
def test_same_gains_recover_riders_0_to_120_kg(rider_kg):
    params = ScooterParams(rider_mass=rider_kg)
    tr = physical(0.1, 4.0, params=params)
    assert not tr.fell
    st = settle_time(tr["t"], tr["theta"])
    # measured 0.46-0.69 s (no rider) and 0.91-1.21 s (85 and 120 kg) over seeds 0-2
    assert st is not None and st < 1.5
    ideal_tr = run_direct(DirectSetup(params=params, theta0=0.1, duration_s=2.0))
    assert not ideal_tr.fell and abs(value_at(ideal_tr["t"], ideal_tr["theta"], 0.5)) < 0.01


@pytest.mark.parametrize("rate", [100, 1000])
def test_control_rate_range_ends_still_balance(rate):
    tr = run_direct(DirectSetup(theta0=0.1, duration_s=2.0, master=MasterConfig(control_rate_hz=rate)))
    assert not tr.fell and max_abs_after(tr["t"], tr["theta"], 1.0) < HALF_DEG


@pytest.mark.parametrize("rate", [99, 1001])
def test_control_rate_outside_100_1000_hz_is_refused(rate):
    with pytest.raises(ValueError, match=r"100, 1000"):
        MasterConfig(control_rate_hz=rate)


def settle_with(g1_hat0: float, rider_kg: float, adapt: bool):
    """Ideal sensors from 0.1 rad; without adaptation the estimates stay where they start
    (k4, k5 at 1e-12: the law's gains must keep their signs)."""
    from firmware.app.laws.backstepping import BacksteppingGains

    gains = (BacksteppingGains(g1_hat0=g1_hat0) if adapt
             else BacksteppingGains(g1_hat0=g1_hat0, k4=1e-12, k5=-1e-12))
    return run_direct(DirectSetup(theta0=0.1, duration_s=4.0, master=MasterConfig(gains=gains),
                                  params=ScooterParams(rider_mass=rider_kg)))


def test_adaptation_is_what_recovers_a_poor_initial_g1_hat():
    """A 120 kg rider and g1_hat starting at -0.5, a seventh of the true g1: the adaptive law
    brings g1_hat to about -3.4 and settles in 0.29 s (measured); the same controller with
    its adaptation gains at zero falls. Catches a fixed-gain controller, which the riders
    test alone let pass."""
    adaptive = settle_with(-0.5, 120, adapt=True)
    fixed = settle_with(-0.5, 120, adapt=False)
    assert not adaptive.fell and settle_time(adaptive["t"], adaptive["theta"]) < 0.4
    assert adaptive["g1_hat"][-1] < -2.5  # moved most of the way from -0.5 (measured -3.38)
    assert fixed.fell


def test_adaptation_shortens_the_settling_of_a_riderless_scooter_with_a_poor_g1_hat():
    # g1_hat0 = -0.3 without a rider: measured 0.25 s adaptive against 0.82 s fixed
    adaptive = settle_with(-0.3, 0, adapt=True)
    fixed = settle_with(-0.3, 0, adapt=False)
    assert 2 * settle_time(adaptive["t"], adaptive["theta"]) < settle_time(fixed["t"], fixed["theta"])
