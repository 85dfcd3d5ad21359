"""BLDC wheel-drive model and torque split."""

import math

import pytest

from firmware.app.torque_split import split_torque
from firmware.hal.motor_drive import FAULT_OVERTEMP, BldcDrive, BldcParams

P = BldcParams()


def settle(drive, cmd, speed, steps=200, dt=0.001):
    for _ in range(steps):
        drive.step(dt, cmd, speed)
    return drive.torque_nm


def test_first_order_response_reaches_63_percent_at_tau():
    d = BldcDrive(BldcParams(torque_tau_s=0.005))
    for _ in range(50):  # 50 x 0.1 ms = tau
        d.step(1e-4, 10.0, 0.0)
    assert d.torque_nm == pytest.approx(10.0 * (1 - math.exp(-1)), rel=1e-9)


def test_torque_limited_by_rating_and_current_limit():
    assert settle(BldcDrive(), 80.0, 0.0) == pytest.approx(min(P.torque_limit_nm, P.current_limit_a * P.torque_constant))
    big = BldcParams(current_limit_a=100.0)
    assert settle(BldcDrive(big), 80.0, 0.0) == pytest.approx(big.torque_limit_nm)
    assert settle(BldcDrive(), -80.0, 0.0) == pytest.approx(-48.0)


def test_back_emf_reduces_available_torque_with_speed():
    # At w = 25 rad/s: (V - Ke w)/R = (36 - 30)/0.25 = 24 A -> 28.8 N m forward.
    assert settle(BldcDrive(), 50.0, 25.0) == pytest.approx(24 * 1.2)
    # Braking against the motion is not limited by back-EMF (the EMF helps), only by 40 A.
    assert settle(BldcDrive(), -50.0, 25.0) == pytest.approx(-48.0)
    assert settle(BldcDrive(), 50.0, 10.0) > settle(BldcDrive(), 50.0, 28.0) > 0


def test_winding_heats_and_trips_over_temperature():
    d = BldcDrive(BldcParams(thermal_capacity_j_k=1.0))
    for _ in range(5000):
        d.step(0.001, 48.0, 0.0)
    assert d.faults & FAULT_OVERTEMP
    assert settle(d, 48.0, 0.0, steps=5) < 48.0  # stage backs off while too hot


def test_split_and_saturation():
    assert split_torque(10.0, 4.0, 50.0) == (7.0, 3.0, False)
    c_l, c_r, sat = split_torque(120.0, 20.0, 50.0)
    assert (c_l, c_r, sat) == (50.0, 50.0, True)
    c_l, c_r, sat = split_torque(-30.0, 90.0, 50.0)
    assert (c_l, c_r, sat) == (30.0, -50.0, True)
