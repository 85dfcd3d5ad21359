"""PD left/right turning controller (equations.md section 5).

The yaw plant is G(s) = C3 / s^2, so (Kp + Kd s) closes the loop to
(Kd s + Kp) C3 / (s^2 + Kd C3 s + Kp C3); matching s^2 + 2 zeta wn s + wn^2 gives
Kp = wn^2 / C3 and Kd = 2 zeta wn / C3.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware.app.laws import YawLaw


@dataclass(frozen=True)
class YawTuning:
    zeta: float = 1.0
    omega_n: float = 10.0  # rad/s

    def __post_init__(self) -> None:
        if self.zeta <= 0 or self.omega_n <= 0:
            raise ValueError("yaw zeta and omega_n must be > 0")


class YawPD(YawLaw):
    """C_delta = -(Kp (delta - delta_ref) + Kd delta'). ``c3`` is the firmware's nominal C3."""

    def __init__(self, c3: float, tuning: YawTuning = YawTuning()):
        if c3 <= 0:
            raise ValueError("C3 must be > 0")
        self.tuning = tuning
        self.kp = tuning.omega_n**2 / c3
        self.kd = 2.0 * tuning.zeta * tuning.omega_n / c3

    def step(self, dt: float, delta: float, delta_dot: float, delta_ref: float) -> float:
        # Stateless PD; dt is kept for the common step(dt, ...) signature of the app layer.
        return -(self.kp * (delta - delta_ref) + self.kd * delta_dot)


class YawOdometry:
    """Yaw angle and rate from the two wheel speeds: delta' = R (w_L - w_R) / D.

    The hub motors' hall sensors measure rotor-to-stator speed; the body's pitch rate is common to
    both wheels and cancels in the difference.
    """

    def __init__(self, wheel_radius_m: float, track_width_m: float):
        self.k = wheel_radius_m / track_width_m
        self.delta = 0.0
        self.delta_dot = 0.0

    def step(self, dt: float, omega_left: float, omega_right: float) -> tuple[float, float]:
        rate = self.k * (omega_left - omega_right)
        self.delta += 0.5 * (self.delta_dot + rate) * dt  # trapezoid
        self.delta_dot = rate
        return self.delta, self.delta_dot
