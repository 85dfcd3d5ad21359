"""Plant model against equations.md section 3: equilibrium, fall direction, eigenvalues, yaw, RK4 order."""

import math

import numpy as np
import pytest

from plant.dynamics import STATE_NAMES, f, linearise, paper_coefficients, pitch_drive_accelerations
from plant.integrator import Plant, rk4_step
from plant.params import Push, ScooterParams

P = ScooterParams()


def test_state_and_input_names():
    assert STATE_NAMES == ("theta", "theta_dot", "x", "x_dot", "delta", "delta_dot")


@pytest.mark.parametrize("theta,theta_dot,c_theta", [(0.0, 0.0, 0.0), (0.3, -1.2, 17.0), (-0.45, 2.0, -60.0)])
def test_general_mass_matrix_equals_paper_closed_forms(theta, theta_dot, c_theta):
    # With J_B = M_B L^2/3 the 2x2 solve must reproduce eqs. (23)-(24) to rounding error.
    k = paper_coefficients(theta, theta_dot, P)
    th_dd, x_dd = pitch_drive_accelerations(0.0, theta, theta_dot, c_theta, P)
    assert th_dd == pytest.approx((k["B1"] + k["C1"] * c_theta) / k["A"], rel=1e-12, abs=1e-12)
    assert x_dd == pytest.approx((k["B2"] + k["C2"] * c_theta) / k["A"], rel=1e-12, abs=1e-12)


def test_upright_with_zero_torque_stays_upright():
    plant = Plant(P, (0, 0, 0, 0, 0, 0))
    for _ in range(1000):  # 2 s
        plant.advance((0.0, 0.0), 0.002)
    assert plant.x == (0.0,) * 6
    assert not plant.fall.fell


@pytest.mark.parametrize("theta0", [0.01, -0.01])
def test_small_tilt_with_zero_torque_falls_its_own_way(theta0):
    plant = Plant(P, (theta0, 0, 0, 0, 0, 0))
    for _ in range(2000):
        plant.advance((0.0, 0.0), 0.002)
        if plant.fall.fell:
            break
    assert plant.fall.fell
    assert math.copysign(1, plant.fall.theta_rad) == math.copysign(1, theta0)
    assert abs(plant.fall.theta_rad) > P.fall_angle
    # Linear growth theta0*cosh(5.11 t) reaches 0.5 rad after acosh(50)/5.11 = 0.90 s; the
    # nonlinear sin(theta) is slower than linear by a few %, so the fall comes at 0.9-1.0 s.
    assert 0.88 < plant.fall.time_s < 1.0
    # The plant stops integrating at the fall: the scooter lies where it fell, at rest (a
    # gyro on it reads 0, not the rate it fell at), whatever torque comes.
    fell_at, rate = plant.x, plant.x[1]
    assert abs(rate) > 1.0  # it was falling fast
    plant.advance((30.0, 30.0), 0.002)
    assert plant.x == (fell_at[0], 0.0, fell_at[2], 0.0, fell_at[4], 0.0)
    plant.advance((0.0, 0.0), 0.002)
    assert plant.x == (fell_at[0], 0.0, fell_at[2], 0.0, fell_at[4], 0.0)


def test_pitch_eigenvalues_match_hand_calculation():
    # By hand at theta = 0, theta' = 0 (equations.md section 3): theta'' = (B1 + C1 C_th)/A with
    #   A  = (2 M_W + M_B) - 0.75 (M_W R + M_B L)/L = 40 - 0.75*17/0.6 = 18.75
    #   dB1/dtheta = 0.75 g (2 M_W + M_B)/L = 0.75*9.8*40/0.6 = 490
    # so theta'' = (490/18.75) theta = 26.133 theta: eigenvalues +/- sqrt(26.133) = +/-5.112 1/s.
    # x and delta are pure integrators at zero torque: four eigenvalues at 0.
    a_hand = 40 - 0.75 * (7 * 0.2 + 26 * 0.6) / 0.6
    lam = math.sqrt(0.75 * 9.8 * 40 / 0.6 / a_hand)
    a, _ = linearise(P)
    eig = np.sort(np.linalg.eigvals(a).real)
    # Central differences with eps = 1e-6 are accurate to ~1e-8 on these smooth terms.
    assert eig[0] == pytest.approx(-lam, abs=1e-6)
    assert eig[-1] == pytest.approx(lam, abs=1e-6)
    assert np.allclose(eig[1:-1], 0.0, atol=1e-6)
    assert lam == pytest.approx(5.112, abs=1e-3)


def test_linearised_torque_input_matches_c1_over_a():
    # B column of theta'': C1/A per N m of either wheel (C_th = C_L + C_R).
    _, b = linearise(P)
    k = paper_coefficients(0.0, 0.0, P)
    assert b[1, 0] == pytest.approx(k["C1"] / k["A"], rel=1e-7)
    assert b[1, 1] == pytest.approx(k["C1"] / k["A"], rel=1e-7)


def test_yaw_obeys_c3_times_c_delta():
    c3 = 6 / ((9 * 7 + 26) * 0.2 * 0.6)  # spec eq. (30) by hand: 0.5618
    assert P.C3 == pytest.approx(c3, rel=1e-12)
    for c_l, c_r in [(1.0, -1.0), (10.0, 3.0), (-4.0, 2.5)]:
        dx = f(0.0, (0.1, 0.2, 0, 0, 0.3, 0.4), (c_l, c_r), P)
        assert dx[5] == pytest.approx(c3 * (c_l - c_r), rel=1e-12)
        assert dx[4] == 0.4


def test_rk4_error_shrinks_at_fourth_order():
    x0 = (0.05, 0.0, 0.0, 0.0, 0.0, 0.1)
    u = (-3.0, -2.0)

    def integrate(h, t_end=0.5):
        x, n = x0, int(round(t_end / h))
        for i in range(n):
            x = rk4_step(f, i * h, x, u, P, h)
        return np.array(x)

    ref = integrate(1e-4)
    errors = [np.max(np.abs(integrate(h) - ref)) for h in (0.02, 0.01, 0.005)]
    ratios = [errors[i] / errors[i + 1] for i in range(2)]
    # A 4th-order method divides the global error by 2^4 = 16 per halving of h; allow 13-19 for
    # the higher-order terms still present at these step sizes.
    assert all(13 < r < 19 for r in ratios), ratios


def test_rider_merges_into_body():
    p = ScooterParams(rider_mass=85, rider_cog_height=0.9)
    assert p.M_B == 111
    assert p.L == pytest.approx((26 * 0.6 + 85 * 0.9) / 111)
    # Parallel axis: both parts' own inertia plus their offsets from the combined CoG.
    j = 26 * 0.36 / 3 + 26 * (0.6 - p.L) ** 2 + 85 * 0.3**2 + 85 * (0.9 - p.L) ** 2
    assert p.J_B == pytest.approx(j)
    with pytest.raises(ValueError, match="rider_mass"):
        ScooterParams(rider_mass=130)


def test_push_tilts_body_the_way_it_pushes():
    p = ScooterParams(pushes=(Push(t_start=0.0, duration=0.1, force_n=100.0),))
    th_dd, _ = pitch_drive_accelerations(0.05, 0.0, 0.0, 0.0, p)
    assert th_dd > 0  # a forward push at the CoG leans the body forward
    assert pitch_drive_accelerations(0.2, 0.0, 0.0, 0.0, p)[0] == 0.0  # push over


def test_rider_lean_forward_acts_like_forward_tilt():
    from plant.profiles import Profile

    p = ScooterParams(rider_mass=80, rider_lean=Profile.constant(0.1))
    assert pitch_drive_accelerations(0.0, 0.0, 0.0, 0.0, p)[0] > 0
    assert pitch_drive_accelerations(0.0, 0.0, 0.0, 0.0, ScooterParams(rider_mass=80))[0] == 0
