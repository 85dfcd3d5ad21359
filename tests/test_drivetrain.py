"""The hub motors and power stages (plant) and the motor slave's control law (firmware)."""

import math

import pytest

from firmware.app.motor_control import (
    FAULT_COMMAND_TIMEOUT,
    FAULT_OVERSPEED,
    FAULT_OVERTEMP,
    MotorControl,
    MotorControlConfig,
)
from firmware.app.torque_split import split_torque
from plant.drivetrain import Drivetrain, HubMotorParams
from plant.dynamics import f, paper_coefficients
from plant.integrator import Plant, rk4_step
from plant.params import ScooterParams

P = HubMotorParams()
T = 0.002  # the default control period


def locked_body(theta0=0.0):
    """A body on its stand: the motors work, nothing moves (wheel speed 0)."""
    body = Plant(ScooterParams(), (theta0, 0, 0, 0, 0, 0))
    body.held = True
    return body


def test_current_follows_the_setpoint_with_the_current_loop_lag():
    # First order: i(tau) = (1 - e^-1) of the step, exactly (the exponential is integrated
    # in closed form, whatever the sub-step).
    dt = Drivetrain(HubMotorParams(current_loop_tau_s=0.005))
    body = locked_body()
    dt.command("L", 0.0, 10.0, True)
    dt.advance(body, 0.005)
    assert dt.motors["L"].current_a == pytest.approx(10.0 * (1 - math.exp(-1)), rel=1e-12)
    assert dt.torques[0] == pytest.approx(P.torque_constant * 10.0 * (1 - math.exp(-1)), rel=1e-12)
    assert dt.torques[1] == 0.0  # the right stage was never switched on


def test_back_emf_limits_the_current_at_speed():
    # |I R + Ke w| <= V: at w = 25 rad/s, (36 - 1.2*25)/0.25 = 24 A forward at most; braking
    # against the motion has (36 + 30)/0.25 = 264 A of headroom: the setpoint is reached.
    lo, hi = P.current_window(25.0)
    assert hi == pytest.approx(24.0) and lo == pytest.approx(-264.0)
    assert P.current_window(0.0) == pytest.approx((-144.0, 144.0))


def test_winding_heats_with_i2r():
    # 40 A in 0.25 ohm = 400 W into 400 J/K: 1 K/s at first; the cooling through 1.5 K/W
    # starts at 0 (ambient) and takes off (T - Ta)/Rth = 0.67 W after 1 s: -0.0017 K.
    dt = Drivetrain(HubMotorParams(current_loop_tau_s=0.0))
    body = locked_body()
    dt.command("L", 0.0, 40.0, True)
    dt.advance(body, 1.0)
    assert dt.motors["L"].temperature_c == pytest.approx(25.0 + 1.0 - 0.5 * 1.0 / 1.5 / 400, abs=1e-4)


def test_gates_off_means_coasting_at_once():
    dt = Drivetrain()
    body = locked_body()
    dt.command("L", 0.0, 20.0, True)
    dt.advance(body, 0.01)
    assert dt.torques[0] > 20.0
    dt.command("L", 0.01, 20.0, False)  # gates off, whatever the setpoint
    dt.advance(body, 0.0101)
    assert dt.torques[0] == 0.0 and dt.motors["L"].current_a == 0.0


def test_silent_stage_holds_its_setpoint_until_its_watchdog_then_coasts():
    watchdog = 10 * T  # the DBC's timeout of MOTOR_x_DRIVE: 10 cycles
    dt = Drivetrain(watchdogs={"L": watchdog, "R": watchdog})
    body = locked_body()
    dt.command("L", 0.0, 20.0, True)
    dt.advance(body, watchdog - 1e-6)
    assert dt.torques[0] > 20.0 and dt.events == []
    dt.advance(body, watchdog)
    assert dt.torques[0] == 0.0
    assert dt.events == [(pytest.approx(watchdog), "L", "watchdog")]
    # A setpoint that arrives later switches the stage on again.
    dt.command("L", 0.03, 5.0, True)
    dt.advance(body, 0.04)
    assert dt.torques[0] > 0.0


def pitch_acceleration(body, torques):
    return f(body.t, body.x, torques, body.params)[1]


def test_setpoint_step_half_way_acts_from_then_not_from_the_period_start():
    # A torque step arriving at (k + 0.5) T: with an ideal current loop (tau = 0), the pitch
    # acceleration is (B1 + C1 C_th)/A (spec eqs. 23-24) with the old torque before 0.5 T and
    # with the new one after, and the state at T is the two half-steps' composition.
    params = ScooterParams()
    motor = HubMotorParams(current_loop_tau_s=0.0)
    kt = motor.torque_constant
    i0, i1 = 2.0, 12.0  # A per wheel: C_th = 2 Kt i
    x0 = (0.05, 0.1, 0.0, 0.2, 0.0, 0.0)

    def spec_theta_ddot(x, c_theta):
        k = paper_coefficients(x[0], x[1], params)
        return (k["B1"] + k["C1"] * c_theta) / k["A"]

    body, dt = Plant(params, x0), Drivetrain(motor)
    for side in "LR":
        dt.command(side, 0.0, i0, True)
        dt.command(side, 0.5 * T, i1, True)
    dt.advance(body, 0.25 * T)
    assert pitch_acceleration(body, dt.torques) == pytest.approx(
        spec_theta_ddot(body.x, 2 * kt * i0), rel=1e-12)
    dt.advance(body, 0.75 * T)
    assert pitch_acceleration(body, dt.torques) == pytest.approx(
        spec_theta_ddot(body.x, 2 * kt * i1), rel=1e-12)
    dt.advance(body, T)

    def fine(x, c, t0, t1, n=200):  # the spec's ODE, fine RK4, torque c held on [t0, t1]
        h = (t1 - t0) / n
        for j in range(n):
            x = rk4_step(f, t0 + j * h, x, (c / 2, c / 2), params, h)
        return x

    reference = fine(fine(x0, 2 * kt * i0, 0.0, 0.5 * T), 2 * kt * i1, 0.5 * T, T)
    from_period_start = fine(x0, 2 * kt * i1, 0.0, T)
    # RK4 at h = 1 ms on this smooth system is accurate to ~1e-13; the wrong timing (the new
    # torque from kT) moves theta' by theta''-difference x T/2 = ~5e-3 rad/s.
    assert body.x[1] == pytest.approx(reference[1], abs=1e-11)
    assert body.x[0] == pytest.approx(reference[0], abs=1e-13)
    assert abs(from_period_start[1] - reference[1]) > 1e-3


# -- the slave's control law ---------------------------------------------------------------

CFG = MotorControlConfig()


def run_control(control, steps, **kw):
    args = dict(torque_cmd_nm=0.0, enabled=True, emergency=False, command_timed_out=False,
                speed_rad_s=0.0, temperature_c=25.0)
    args.update(kw)
    out = None
    for _ in range(steps):
        out = control.step(T, **args)
    return out


def test_setpoint_is_command_over_kt_within_the_ratings():
    c = MotorControl()
    assert run_control(c, 1, torque_cmd_nm=12.0).setpoint_a == pytest.approx(10.0)
    # 40 A stage rating beats 50 N m / 1.2 = 41.7 A of the motor's rating.
    assert CFG.max_current_a == 40.0
    assert run_control(c, 1, torque_cmd_nm=80.0).setpoint_a == 40.0
    assert run_control(c, 1, torque_cmd_nm=-80.0).setpoint_a == -40.0
    assert MotorControlConfig(current_limit_a=100.0).max_current_a == pytest.approx(50 / 1.2)
    out = run_control(c, 1, torque_cmd_nm=12.0, enabled=False)
    assert (out.setpoint_a, out.gate_on) == (0.0, False)


def test_command_timeout_ramps_down_then_switches_off():
    c = MotorControl()
    run_control(c, 1, torque_cmd_nm=48.0)  # 40 A
    # 2000 A/s: 4 A per 2 ms period, so 40 A takes exactly 10 periods, gates on until then.
    setpoints = [run_control(c, 1, command_timed_out=True) for _ in range(11)]
    assert [o.setpoint_a for o in setpoints[:10]] == pytest.approx([36 - 4 * k for k in range(10)])
    assert all(o.gate_on for o in setpoints[:9]) and not setpoints[9].gate_on
    assert all(o.faults & FAULT_COMMAND_TIMEOUT for o in setpoints)


def test_emergency_and_overtemperature_switch_off_at_once():
    c = MotorControl()
    run_control(c, 1, torque_cmd_nm=24.0)
    out = run_control(c, 1, torque_cmd_nm=24.0, emergency=True)
    assert (out.setpoint_a, out.gate_on) == (0.0, False)
    hot = MotorControl()
    assert run_control(hot, 1, torque_cmd_nm=24.0, temperature_c=119.0).gate_on
    out = run_control(hot, 1, torque_cmd_nm=24.0, temperature_c=121.0)
    assert not out.gate_on and out.faults & FAULT_OVERTEMP
    # Hysteresis: it stays off until 20 K below the trip point.
    assert not run_control(hot, 1, torque_cmd_nm=24.0, temperature_c=101.0).gate_on
    assert run_control(hot, 1, torque_cmd_nm=24.0, temperature_c=99.0).gate_on


def test_over_speed_is_flagged_from_the_measured_speed():
    c = MotorControl()
    assert not run_control(c, 1, speed_rad_s=29.9).faults & FAULT_OVERSPEED  # 35.9 V < 36 V
    assert run_control(c, 1, speed_rad_s=-30.1).faults & FAULT_OVERSPEED


def test_split_and_saturation():
    assert split_torque(10.0, 4.0, 50.0) == (7.0, 3.0, False)
    c_l, c_r, sat = split_torque(120.0, 20.0, 50.0)
    assert (c_l, c_r, sat) == (50.0, 50.0, True)
    c_l, c_r, sat = split_torque(-30.0, 90.0, 50.0)
    assert (c_l, c_r, sat) == (30.0, -50.0, True)
