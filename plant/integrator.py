"""Fixed-step RK4 and the rigid body of the scooter, advanced one sub-step or one period at a time.

``Plant`` is the body alone, driven by wheel torques. Held over a step (zero-order hold) they
are what the algorithm testbench applies; ``plant.drivetrain`` instead gives the torques the hub
motors produce over each sub-step, sampled at RK4's stage times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant.dynamics import f
from plant.params import ScooterParams

# Largest RK4 sub-step. The fastest closed-loop pitch pole is about 30 rad/s, so h*|lambda| <=
# 0.06 and RK4's local error (~(h*lambda)^5/120, 7e-9 relative) is far below sensor noise.
MAX_SUBSTEP_S = 2e-3


def rk4_step(fun, t: float, x, u, params, h: float, u_mid=None, u_end=None) -> tuple[float, ...]:
    """One classical Runge-Kutta step of size h for x' = fun(t, x, u(t), params).

    ``u`` is the input at t; ``u_mid`` and ``u_end`` at t + h/2 and t + h, where RK4 evaluates
    the derivative (by default u is held: zero-order hold). An input known along the step, such
    as a motor current rising after a setpoint step, then keeps RK4's fourth order.
    """
    u_mid = u if u_mid is None else u_mid
    u_end = u_mid if u_end is None else u_end
    k1 = fun(t, x, u, params)
    half = 0.5 * h
    k2 = fun(t + half, [xi + half * ki for xi, ki in zip(x, k1)], u_mid, params)
    k3 = fun(t + half, [xi + half * ki for xi, ki in zip(x, k2)], u_mid, params)
    k4 = fun(t + h, [xi + h * ki for xi, ki in zip(x, k3)], u_end, params)
    h6 = h / 6.0
    # List comprehensions rather than tuple(generator): cheaper in this hot loop.
    return tuple([xi + h6 * (a + 2.0 * (b + c) + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4)])


def substeps_for(period_s: float, max_substep_s: float = MAX_SUBSTEP_S) -> int:
    """Smallest number of equal sub-steps per control period that keeps each <= max_substep_s."""
    return max(1, math.ceil(period_s / max_substep_s - 1e-9))


@dataclass
class FallReport:
    fell: bool = False
    time_s: float | None = None
    theta_rad: float | None = None


class Plant:
    """The scooter's rigid-body state, advanced by RK4 from the wheel torques.

    ``held`` models the stand (or a helper's hands) that keeps the scooter still at its initial
    state while the master calibrates; releasing it starts the dynamics.
    """

    def __init__(self, params: ScooterParams, x0, t0: float = 0.0, max_substep_s=MAX_SUBSTEP_S):
        self.params = params
        self.x = tuple(float(v) for v in x0)
        if len(self.x) != 6:
            raise ValueError("the plant state has 6 entries (theta, theta_dot, x, x_dot, delta, delta_dot)")
        self.t = t0
        self.max_substep_s = max_substep_s
        self.held = False
        self.fall = FallReport()

    def _lie_still(self) -> None:
        """After a fall the scooter lies where it fell, at rest (no more dynamics): its rates
        zero from the sample after the fall on, so its gyro reads a scooter on the ground."""
        theta, _, x, _, delta, _ = self.x
        self.x = (theta, 0.0, x, 0.0, delta, 0.0)

    def advance(self, u, dt: float) -> tuple[float, ...]:
        """Integrate over dt with torques u = (C_L, C_R) held; stops for good at a fall."""
        if self.fall.fell or self.held:
            if self.fall.fell:
                self._lie_still()
            self.t += dt
            return self.x
        n = substeps_for(dt, self.max_substep_s)
        h = dt / n
        x, t, p = self.x, self.t, self.params
        for _ in range(n):
            x = rk4_step(f, t, x, u, p, h)
            t += h
            if abs(x[0]) > p.fall_angle:
                self.fall = FallReport(True, t, x[0])
                break
        self.x = x
        self.t = self.t + dt
        return x

    def step(self, h: float, u, u_mid, u_end) -> tuple[float, ...]:
        """One RK4 sub-step of h (at most ``max_substep_s``) with the torques at its start,
        middle and end; held or fallen, only the time moves."""
        t = self.t
        self.t = t + h
        if self.fall.fell or self.held:
            if self.fall.fell:
                self._lie_still()
            return self.x
        x = rk4_step(f, t, self.x, u, self.params, h, u_mid, u_end)
        self.x = x
        if abs(x[0]) > self.params.fall_angle:
            self.fall = FallReport(True, t + h, x[0])
        return x

    def derivative(self, u) -> tuple[float, ...]:
        """x' at the current state and input: the accelerations an accelerometer feels."""
        if self.held or self.fall.fell:
            return (0.0,) * 6
        return f(self.t, self.x, u, self.params)
