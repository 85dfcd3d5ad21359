"""A balance law of your own, for the master's seat (firmware.app.laws): pole placement on the
design model.

Ride it with ``[controller] law = "pitch_law:PolePlacement"`` in a scenario beside this file
(or ``escooter-sil run --lockstep --law pitch_law:PolePlacement`` from this folder), its
parameters in ``[controller.params]``::

    [controller]
    law = "pitch_law:PolePlacement"
    [controller.params]
    omega_n = 12.0

The master calls ``step`` once per control period with its pitch estimate (the Kalman filter's)
and the reference, and sends the C_theta it returns, split between the wheels and saturated.
A law that raises, or returns NaN, is the master's NON_FINITE fault: torque off, EMERGENCY, a
DTC, and the run's verdict says so.
"""

from __future__ import annotations

from firmware.app.laws import LawContext, Param, PitchLaw


class PolePlacement(PitchLaw):
    """PD whose gains put the closed loop's poles where omega_n and zeta say, for the rider the
    law is designed for: theta'' = a theta + b C (context.pitch_model), C = kp theta + kd theta',
    so s^2 - b kd s - (a + b kp) = s^2 + 2 zeta omega_n s + omega_n^2."""

    PARAMS = {  # checked like every scenario key: unknown names and values out of range refused
        "omega_n": Param(10.0, 1.0, 60.0, "rad/s", "closed-loop natural frequency"),
        "zeta": Param(1.0, 0.2, 3.0, "", "closed-loop damping"),
    }

    def __init__(self, params: dict[str, float], context: LawContext):
        a, b = context.pitch_model.a, context.pitch_model.b
        wn, zeta = params["omega_n"], params["zeta"]
        self.kp = -(wn * wn + a) / b
        self.kd = -2.0 * zeta * wn / b

    def step(self, dt, theta, theta_dot, theta_ref=0.0, theta_ref_dot=0.0, theta_ref_ddot=0.0):
        return self.kp * (theta - theta_ref) + self.kd * (theta_dot - theta_ref_dot)
