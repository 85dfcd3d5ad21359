"""The scooter's equations of motion (equations.md section 3), as ``f(t, x, u, params)``.

States (``STATE_NAMES``): pitch theta (+ = leaning forward), its rate, forward position x of the
axle midpoint, its rate, yaw delta (+ = turning right: the left wheel runs ahead), its rate.
Inputs (``INPUT_NAMES``): wheel torques C_L, C_R applied by the motors between body and wheel.

Pitch and drive are the paper's eqs. (18) and (22), written with a general body inertia about its
CoG so that a rider can be merged into the body::

    (J_B + M_B L^2) th'' + M_B L cos(psi) x''          = M_B g L sin(psi) - C_th + F h cos(th)
    (M_B L cos(psi) + M_W R) th'' + (2 M_W + M_B) x''   = M_B L th'^2 sin(psi) + C_th / R + F

with psi = theta + (rider lean offset of the CoG) and F a push at height h. With J_B = M_B L^2/3,
no lean and no push, solving this 2x2 system gives exactly the paper's A, B1, C1, B2, C2 (the
tests check that). Yaw is eq. (30): delta'' = C3 * C_delta.
"""

from __future__ import annotations

import math

import numpy as np

from plant.params import ScooterParams

STATE_NAMES = ("theta", "theta_dot", "x", "x_dot", "delta", "delta_dot")
INPUT_NAMES = ("C_L", "C_R")


def f(t: float, x, u, params: ScooterParams) -> tuple[float, ...]:
    """State derivative of the scooter at time t, state x, input u = (C_L, C_R)."""
    theta, theta_dot, _, x_dot, _, delta_dot = x
    c_l, c_r = u
    c_theta = c_l + c_r
    theta_ddot, x_ddot = pitch_drive_accelerations(t, theta, theta_dot, c_theta, params)
    return (theta_dot, theta_ddot, x_dot, x_ddot, delta_dot, params.C3 * (c_l - c_r))


def pitch_drive_accelerations(
    t: float, theta: float, theta_dot: float, c_theta: float, p: ScooterParams
) -> tuple[float, float]:
    """(theta'', x'') from the 2x2 mass matrix of eqs. (18) and (22)."""
    psi = theta + p.lean_offset(t) if p.rider_mass else theta
    s, c = math.sin(psi), math.cos(psi)
    mbl = p.mbl
    a11, a22 = p.mass_matrix_a11, p.mass_matrix_a22
    a12 = mbl * c
    a21 = a12 + p.mwr
    r1 = mbl * p.gravity * s - c_theta
    r2 = mbl * theta_dot * theta_dot * s + c_theta / p.wheel_radius
    if p.pushes:
        force, height = p.push_force(t)
        r1 += force * height * math.cos(theta)
        r2 += force
    det = a11 * a22 - a12 * a21
    return (a22 * r1 - a12 * r2) / det, (a11 * r2 - a21 * r1) / det


def paper_coefficients(theta: float, theta_dot: float, p: ScooterParams) -> dict[str, float]:
    """The paper's closed forms A, B1, C1, B2, C2 (eqs. 23-24), so A*th'' = B1 + C1*C_th etc.

    Valid for the paper's body (J_B = M_B L^2 / 3, no rider lean); used to check ``f``.
    """
    s, c = math.sin(theta), math.cos(theta)
    mb, length, mw, r, g = p.M_B, p.L, p.wheel_mass, p.wheel_radius, p.gravity
    return {
        "A": (2 * mw + mb) - 0.75 * (mw * r + mb * length * c) * c / length,
        "B1": 0.75 * g * (2 * mw + mb) * s / length - 0.75 * mb * theta_dot**2 * s * c,
        "C1": -0.75 * ((2 * mw + mb) / (mb * length**2) + c / (r * length)),
        "B2": mb * length * theta_dot**2 * s - 0.75 * g * (mw * r + mb * length * c) * s / length,
        "C2": 1 / r + 0.75 * (mw * r + mb * length * c) / (mb * length**2),
    }


def wheel_speeds(x, p: ScooterParams) -> tuple[float, float]:
    """Left and right wheel speed relative to the body (rad/s): what a hub motor's hall sensors see.

    A wheel rolls at (x' +/- D/2 * delta') / R over the ground; its stator turns with the body at
    theta', so the rotor-to-stator speed is the difference.
    """
    _, theta_dot, _, x_dot, _, delta_dot = x
    half_track = 0.5 * p.track_width * delta_dot
    r = p.wheel_radius
    return (x_dot + half_track) / r - theta_dot, (x_dot - half_track) / r - theta_dot


def linearise(
    params: ScooterParams, x0=None, u0=(0.0, 0.0), t: float = 0.0, eps: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians (A, B) of f at (x0, u0) by central differences, python-control style."""
    x0 = np.zeros(len(STATE_NAMES)) if x0 is None else np.asarray(x0, dtype=float)
    u0 = np.asarray(u0, dtype=float)
    n, m = len(x0), len(u0)
    a = np.zeros((n, n))
    b = np.zeros((n, m))
    for i in range(n):
        dx = np.zeros(n)
        dx[i] = eps
        a[:, i] = (np.array(f(t, x0 + dx, u0, params)) - np.array(f(t, x0 - dx, u0, params))) / (
            2 * eps
        )
    for j in range(m):
        du = np.zeros(m)
        du[j] = eps
        b[:, j] = (np.array(f(t, x0, u0 + du, params)) - np.array(f(t, x0, u0 - du, params))) / (
            2 * eps
        )
    return a, b
