"""Baseline balance law: PD on the pitch error, the paper's law linearised.

At theta_ref = 0, c1 ~ 0 and a fixed g1_hat, the adaptive backstepping law (``backstepping.py``)
is C_theta = -g1_hat ((1 + c1 + k1 k2) theta + (k1 + k2) theta'): with the paper's gains and
g1_hat0 = -2.0 that is C = 794 theta + 82.8 theta' (examples/external_master.py rides with it).
The defaults are computed from ``BacksteppingGains``'s, so the two laws start out the same and
differ only by the adaptation and the integral.
"""

from __future__ import annotations

from firmware.app.laws import LawContext, Param, PitchLaw
from firmware.app.laws.backstepping import BacksteppingGains

_PAPER = BacksteppingGains()
KP = -_PAPER.g1_hat0 * (1.0 + _PAPER.c1 + _PAPER.k1 * _PAPER.k2)  # 794.0 N m/rad
KD = -_PAPER.g1_hat0 * (_PAPER.k1 + _PAPER.k2)  # 82.8 N m s/rad

PARAMS = {
    "kp": Param(KP, 0.0, 1e5, "N m/rad", "C_theta per rad of pitch error"),
    "kd": Param(KD, 0.0, 1e4, "N m s/rad", "C_theta per rad/s of pitch-rate error"),
}


class PitchPD(PitchLaw):
    """C_theta = kp (theta - theta_ref) + kd (theta' - theta_ref')."""

    def __init__(self, kp: float = KP, kd: float = KD):
        self.kp, self.kd = kp, kd

    def step(self, dt, theta, theta_dot, theta_ref=0.0, theta_ref_dot=0.0, theta_ref_ddot=0.0):
        return self.kp * (theta - theta_ref) + self.kd * (theta_dot - theta_ref_dot)


def make(params: dict[str, float], context: LawContext) -> PitchPD:
    return PitchPD(params["kp"], params["kd"])
