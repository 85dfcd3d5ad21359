"""The motor slave's power stage and BLDC hub motor: torque command -> torque on the wheel.

A first-order current loop (time constant ``torque_tau_s``) follows the commanded torque after
three limits: the motor's torque rating, the power stage's current limit, and the voltage left
after the back-EMF: |V_phase| = |I R + Ke w| <= V_bus, so at speed the available torque falls.
A lumped thermal model (I^2 R heating, one thermal resistance) gives the winding temperature.

Defaults describe a 36 V hub motor of a two-wheel scooter: Kt = Ke = 1.2 N m/A, no-load speed
V/Ke = 30 rad/s (6 m/s on 0.2 m wheels), 40 A phase current limit (48 N m), 50 N m rating.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

FAULT_OVERSPEED = 0x01  # back-EMF above the bus voltage: the stage can no longer hold torque
FAULT_OVERTEMP = 0x02


@dataclass(frozen=True)
class BldcParams:
    torque_limit_nm: float = 50.0
    current_limit_a: float = 40.0
    torque_constant: float = 1.2  # Kt, N m / A (= Ke in V s / rad, SI)
    bus_voltage_v: float = 36.0
    phase_resistance_ohm: float = 0.25
    torque_tau_s: float = 0.002  # current-loop response
    thermal_resistance_k_w: float = 1.5
    thermal_capacity_j_k: float = 400.0
    ambient_c: float = 25.0
    overtemp_c: float = 120.0

    def __post_init__(self) -> None:
        for name in ("torque_limit_nm", "current_limit_a", "torque_constant", "bus_voltage_v",
                     "phase_resistance_ohm", "thermal_resistance_k_w", "thermal_capacity_j_k"):
            if getattr(self, name) <= 0:
                raise ValueError(f"BLDC {name} must be > 0")
        if self.torque_tau_s < 0:
            raise ValueError("BLDC torque_tau_s must be >= 0")

    def current_window(self, wheel_speed: float) -> tuple[float, float]:
        """(I_min, I_max) the stage can drive at this speed: current limit and back-EMF headroom."""
        emf = self.torque_constant * wheel_speed
        r = self.phase_resistance_ohm
        i_max = min(self.current_limit_a, (self.bus_voltage_v - emf) / r)
        i_min = max(-self.current_limit_a, (-self.bus_voltage_v - emf) / r)
        return i_min, i_max


class BldcDrive:
    """State: applied torque, phase current, winding temperature, fault bits of the last step."""

    def __init__(self, params: BldcParams = BldcParams()):
        self.params = params
        self.torque_nm = 0.0
        self.temperature_c = params.ambient_c
        self.faults = 0
        self._alpha_dt: tuple[float, float] | None = None  # (dt, 1 - exp(-dt/tau)) cache

    @property
    def current_a(self) -> float:
        return self.torque_nm / self.params.torque_constant

    def step(self, dt: float, torque_cmd_nm: float, wheel_speed: float) -> float:
        p = self.params
        if self.faults & FAULT_OVERTEMP:
            torque_cmd_nm = 0.0  # the stage shuts down until the winding has cooled
        target = max(-p.torque_limit_nm, min(p.torque_limit_nm, torque_cmd_nm))
        i_min, i_max = p.current_window(wheel_speed)
        i_target = target / p.torque_constant
        if i_min <= i_max:
            i_target = max(i_min, min(i_max, i_target))
        else:  # far over-speed: no current can be driven either way, so no torque
            i_target = 0.0
        target = i_target * p.torque_constant
        if self._alpha_dt is None or self._alpha_dt[0] != dt:
            self._alpha_dt = (dt, 1.0 if p.torque_tau_s == 0 else 1.0 - math.exp(-dt / p.torque_tau_s))
        alpha = self._alpha_dt[1]
        self.torque_nm += alpha * (target - self.torque_nm)
        i = self.current_a
        heat = i * i * p.phase_resistance_ohm
        cooling = (self.temperature_c - p.ambient_c) / p.thermal_resistance_k_w
        self.temperature_c += (heat - cooling) * dt / p.thermal_capacity_j_k
        faults = 0
        # Over-temperature trips above overtemp_c and clears 20 K below it (hysteresis).
        if self.temperature_c > p.overtemp_c or (
            self.faults & FAULT_OVERTEMP and self.temperature_c > p.overtemp_c - 20.0
        ):
            faults |= FAULT_OVERTEMP
        if abs(p.torque_constant * wheel_speed) > p.bus_voltage_v:
            faults |= FAULT_OVERSPEED
        self.faults = faults
        return self.torque_nm
