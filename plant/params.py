"""Physical parameters of the scooter (equations.md section 2, paper Table 1) and of its rider.

Every value docs/equations.md marks **[choice]** is a field here with its default, so a scenario
can change it. The rider is merged into the body as one rigid pendulum: combined mass, combined
centre-of-gravity distance ``L`` and combined inertia about that centre (parallel-axis theorem).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from plant.profiles import Profile


@dataclass(frozen=True)
class Push:
    """A horizontal force on the body, positive forward, constant over ``[t_start, t_start+duration)``.

    It acts at ``height_m`` above the axle along the body; ``None`` means at the body's centre
    of gravity (the combined one when a rider is on).
    """

    t_start: float
    duration: float
    force_n: float
    height_m: float | None = None

    def __post_init__(self) -> None:
        if self.duration <= 0:
            raise ValueError(f"push duration must be > 0 s, got {self.duration}")


# The range each checked field of ScooterParams must lie in (the scenario's allowed values too).
RANGES: dict[str, tuple[float, float]] = {
    "wheel_mass": (0.1, 100), "body_mass": (1, 500), "wheel_radius": (0.02, 1),
    "cog_distance": (0.05, 3), "track_width": (0.1, 3), "rider_mass": (0, 120),
    "rider_cog_height": (0.1, 2.5), "fall_angle": (0.05, 1.5),
}


@dataclass(frozen=True)
class ScooterParams:
    """Table 1 of the paper plus the rider. Lengths in m, masses in kg, angles in rad."""

    wheel_mass: float = 7.0  # M_W, one wheel
    body_mass: float = 26.0  # M_B, chassis without rider
    wheel_radius: float = 0.2  # R
    cog_distance: float = 0.6  # L, axle -> body CoG  [choice]: the extraction lost one of L, D
    track_width: float = 0.6  # D, between the wheels' contact patches
    gravity: float = 9.8  # g, as the paper uses it
    # Body inertia about its own CoG. None -> M_B L^2 / 3, which turns the general pitch equation
    # into the paper's (4/3) M_B L^2 form of eq. (18).
    body_inertia_cog: float | None = None
    rider_mass: float = 0.0  # kg; 0: no rider
    rider_cog_height: float = 0.9  # rider's CoG above the axle when standing upright
    rider_gyration_radius: float = 0.3  # rider's radius of gyration about own CoG (pitch)
    # Rider lean relative to the platform (rad, + forward), quasi-static: it moves the combined
    # CoG off the body axis, which the balance loop feels as a gravity torque.
    rider_lean: Profile = field(default_factory=lambda: Profile.constant(0.0))
    pushes: tuple[Push, ...] = ()
    fall_angle: float = 0.5  # |theta| beyond this is a fall; the plant stops integrating

    # Derived in __post_init__ (combined body seen by the equations):
    M_B: float = field(init=False)  # combined body mass
    L: float = field(init=False)  # combined CoG distance
    J_B: float = field(init=False)  # combined inertia about the combined CoG
    C3: float = field(init=False)  # yaw gain of eq. (30), delta'' = C3 * C_delta
    # Constant entries of the pitch/drive mass matrix, precomputed for the integrator's hot loop.
    mass_matrix_a11: float = field(init=False, repr=False)  # J_B + M_B L^2
    mass_matrix_a22: float = field(init=False, repr=False)  # 2 M_W + M_B
    mbl: float = field(init=False, repr=False)  # M_B L
    mwr: float = field(init=False, repr=False)  # M_W R

    def __post_init__(self) -> None:
        for name, (lo, hi) in RANGES.items():
            value = getattr(self, name)
            if not (lo <= value <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")
        j0 = self.body_inertia_cog
        if j0 is None:
            j0 = self.body_mass * self.cog_distance**2 / 3.0
        m0, l0 = self.body_mass, self.cog_distance
        mr, hr = self.rider_mass, self.rider_cog_height
        m = m0 + mr
        length = (m0 * l0 + mr * hr) / m
        inertia = (
            j0
            + m0 * (l0 - length) ** 2
            + mr * self.rider_gyration_radius**2
            + mr * (hr - length) ** 2
        )
        set_ = object.__setattr__
        set_(self, "M_B", m)
        set_(self, "L", length)
        set_(self, "J_B", inertia)
        set_(self, "C3", 6.0 / ((9.0 * self.wheel_mass + m) * self.wheel_radius * self.track_width))
        set_(self, "mass_matrix_a11", inertia + m * length * length)
        set_(self, "mass_matrix_a22", 2.0 * self.wheel_mass + m)
        set_(self, "mbl", m * length)
        set_(self, "mwr", self.wheel_mass * self.wheel_radius)

    def lean_offset(self, t: float) -> float:
        """Angle between the body axis and the combined CoG, from the rider's lean at time t."""
        if self.rider_mass == 0.0:
            return 0.0
        phi = self.rider_lean(t)
        if phi == 0.0:
            return 0.0
        mr, hr = self.rider_mass, self.rider_cog_height
        return math.atan2(
            mr * hr * math.sin(phi), self.body_mass * self.cog_distance + mr * hr * math.cos(phi)
        )

    def push_force(self, t: float) -> tuple[float, float]:
        """(force N, height m) of the pushes acting at time t (forces add; height of the last)."""
        force, height = 0.0, self.L
        for p in self.pushes:
            if p.t_start <= t < p.t_start + p.duration:
                force += p.force_n
                if p.height_m is not None:
                    height = p.height_m
        return force, height
