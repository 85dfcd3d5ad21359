"""Baseline balance law: LQR state feedback on (theta, theta'), designed for the design model.

The design model is the spec's pitch equation linearised at theta = 0 for the rider the law is
designed for (``LawContext.pitch_model``): theta'' = a theta + b C_theta. The gain minimises

    J = integral of  q_theta theta^2 + q_rate theta'^2 + r C_theta^2  dt

For this two-state system the Riccati equation A'P + PA - P B B' P / r + Q = 0 has a closed form
(its (1,1) and (2,2) entries give P's off-diagonal and rate entries):

    p12 = r (a + sqrt(a^2 + b^2 q_theta / r)) / b^2        p22 = sqrt(r (2 p12 + q_rate)) / |b|
    C_theta = -(b / r) (p12 theta_err + p22 theta'_err)

Default weights by Bryson's rule: 3 deg of pitch, 30 deg/s of pitch rate and 50 N m of
C_theta (one wheel's rating) weigh the same: q_theta = 1/0.0524^2, q_rate = 1/0.524^2,
r = 1/50^2. For the 75 kg rider that gives C = 1148 theta + 136 theta', closed-loop poles at
-10.4 and -22.8 rad/s; the paper's law linearised (the ``pd`` law) puts them at
-10.1 +/- 7.0j. Bryson at 1 deg, 10 deg/s would ask for a -70 rad/s pole, faster than the
filter and the motors' current loop can follow.
Like the PD, no integral: the speed is not held by any of the laws.
"""

from __future__ import annotations

import math

from firmware.app.laws import LawContext, Param, PitchLaw, PitchModel

PARAMS = {
    "q_theta": Param(1.0 / math.radians(3.0) ** 2, 1e-6, 1e9, "1/rad^2", "weight on pitch"),
    "q_rate": Param(1.0 / math.radians(30.0) ** 2, 0.0, 1e9, "s^2/rad^2", "weight on pitch rate"),
    "r": Param(1.0 / 50.0**2, 1e-9, 1e3, "1/(N m)^2", "weight on C_theta"),
}


def lqr_gains(model: PitchModel, q_theta: float, q_rate: float, r: float) -> tuple[float, float]:
    """(k_theta, k_rate) with C_theta = k_theta theta_err + k_rate theta'_err, both > 0."""
    a, b = model.a, model.b
    if b == 0.0:
        raise ValueError("the design model has no torque input (b = 0)")
    p12 = r * (a + math.sqrt(a * a + b * b * q_theta / r)) / (b * b)
    p22 = math.sqrt(r * (2.0 * p12 + q_rate)) / abs(b)
    return -b * p12 / r, -b * p22 / r


class PitchLQR(PitchLaw):
    def __init__(self, k_theta: float, k_rate: float):
        self.k_theta, self.k_rate = k_theta, k_rate

    def step(self, dt, theta, theta_dot, theta_ref=0.0, theta_ref_dot=0.0, theta_ref_ddot=0.0):
        return self.k_theta * (theta - theta_ref) + self.k_rate * (theta_dot - theta_ref_dot)


def make(params: dict[str, float], context: LawContext) -> PitchLQR:
    return PitchLQR(*lqr_gains(context.pitch_model, params["q_theta"], params["q_rate"], params["r"]))
