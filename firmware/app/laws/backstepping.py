"""Adaptive integral backstepping balance controller (equations.md section 4, paper eq. 61).

With x1 = theta, x2 = theta' and the pitch dynamics g1 * x2' = C_theta - h, the law is::

    e1 = theta_ref - theta        z1 = integral(e1)
    alpha = k1 e1 + c1 z1 + theta_ref'          e2 = alpha - theta'
    eps = (1 + c1 - k1^2) e1 - k1 c1 z1 + (k1 + k2) e2 + theta_ref''
    C_theta = g1_hat * (eps + tau_hat)
    tau_hat' = k4 e2          g1_hat' = k5 (eps + tau_hat) e2

It uses no model parameter: g1_hat and tau_hat are estimated online.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware.app.laws import PitchLaw


@dataclass(frozen=True)
class BacksteppingGains:
    k1: float = 15.0
    k2: float = 26.4
    c1: float = 0.001
    k4: float = 0.001
    k5: float = -0.95
    # [choice] g1_hat starts at the nominal g1 = A/C1 of the riderless scooter at theta = 0
    # (18.75 / -9.455 = -1.98), tau_hat at 0.
    g1_hat0: float = -2.0
    tau_hat0: float = 0.0
    # Projection of g1_hat onto a negative interval: the law divides nothing by g1_hat, but if
    # the estimate crossed zero the torque would change sign. Standard parameter projection.
    g1_hat_min: float = -50.0
    g1_hat_max: float = -0.1

    def __post_init__(self) -> None:
        if self.k1 <= 0 or self.k2 <= 0 or self.c1 < 0:
            raise ValueError("backstepping gains need k1 > 0, k2 > 0, c1 >= 0")
        if self.k4 <= 0 or self.k5 >= 0:
            raise ValueError("adaptive gains need k4 > 0 and k5 < 0 (equations.md section 4)")
        if not (self.g1_hat_min < self.g1_hat0 < self.g1_hat_max < 0):
            raise ValueError("g1_hat0 must lie inside the negative interval (g1_hat_min, g1_hat_max)")


class AdaptiveBackstepping(PitchLaw):
    """Holds z1, g1_hat, tau_hat. ``step`` returns C_theta and then advances the estimates."""

    def __init__(self, gains: BacksteppingGains = BacksteppingGains()):
        self.gains = gains
        self.reset()

    def reset(self) -> None:
        self.z1 = 0.0
        self.g1_hat = self.gains.g1_hat0
        self.tau_hat = self.gains.tau_hat0

    def step(
        self,
        dt: float,
        theta: float,
        theta_dot: float,
        theta_ref: float = 0.0,
        theta_ref_dot: float = 0.0,
        theta_ref_ddot: float = 0.0,
    ) -> float:
        g = self.gains
        k1, c1 = g.k1, g.c1
        e1 = theta_ref - theta
        alpha = k1 * e1 + c1 * self.z1 + theta_ref_dot
        e2 = alpha - theta_dot
        eps = (1.0 + c1 - k1 * k1) * e1 - k1 * c1 * self.z1 + (k1 + g.k2) * e2 + theta_ref_ddot
        v = eps + self.tau_hat
        c_theta = self.g1_hat * v
        # Forward-Euler updates, as the dsPIC does them once per control period.
        self.z1 += e1 * dt
        self.tau_hat += g.k4 * e2 * dt
        g1 = self.g1_hat + g.k5 * v * e2 * dt
        self.g1_hat = g.g1_hat_min if g1 < g.g1_hat_min else g.g1_hat_max if g1 > g.g1_hat_max else g1
        return c_theta

    def estimates(self) -> dict[str, float]:
        return {"g1_hat": self.g1_hat, "tau_hat": self.tau_hat}
