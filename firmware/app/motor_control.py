"""The motor slave's control law: torque command -> phase-current setpoint for its power stage.

The slave knows its motor only from the datasheet (torque constant, ratings); what the motor
then does is physics (``plant.drivetrain``). From what it measures (speed, winding temperature)
it protects the motor and sets fault bits:

- enabled: setpoint = command / Kt, limited to the lower of the stage's current rating and
  the motor's torque rating;
- torque command timeout: the setpoint ramps to zero at ``ramp_down_a_per_s`` (a wheel that
  lets go at once under a rider is a fall of its own), then the gates switch off;
- EMERGENCY or over-temperature: gates off at once, the motor coasts;
- disabled (Enable = 0): gates off.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

FAULT_OVERSPEED = 0x01  # measured back-EMF above the bus voltage: the stage cannot hold torque
FAULT_OVERTEMP = 0x02
FAULT_COMMAND_TIMEOUT = 0x04
FAULT_BAD_FRAMES = 0x08  # command frames rejected (CRC, counter, DLC) in this period


@dataclass(frozen=True)
class MotorControlConfig:
    """What the slave firmware is built with: its motor's datasheet and its own limits."""

    torque_constant: float = 1.2  # N m / A
    torque_limit_nm: float = 50.0  # the motor's rating
    current_limit_a: float = 40.0  # the power stage's rating
    bus_voltage_v: float = 36.0  # nominal battery, for the over-speed check
    overtemp_c: float = 120.0
    overtemp_hysteresis_k: float = 20.0  # trips above overtemp_c, clears this far below it
    ramp_down_a_per_s: float = 2000.0  # 40 A to zero in 20 ms

    def __post_init__(self) -> None:
        for name in ("torque_constant", "torque_limit_nm", "current_limit_a", "bus_voltage_v",
                     "ramp_down_a_per_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"motor {name} must be > 0")

    @property
    def max_current_a(self) -> float:
        return min(self.current_limit_a, self.torque_limit_nm / self.torque_constant)


class DriveOutput(NamedTuple):  # NamedTuple: immutable, and cheap to build each period
    setpoint_a: float
    gate_on: bool
    faults: int


class MotorControl:
    def __init__(self, config: MotorControlConfig = MotorControlConfig()):
        self.config = config
        self.setpoint_a = 0.0
        self.gate_on = False
        self.overtemp = False

    def step(self, dt: float, torque_cmd_nm: float, enabled: bool, emergency: bool,
             command_timed_out: bool, speed_rad_s: float, temperature_c: float) -> DriveOutput:
        cfg = self.config
        faults = 0
        if abs(cfg.torque_constant * speed_rad_s) > cfg.bus_voltage_v:
            faults |= FAULT_OVERSPEED
        limit = cfg.overtemp_c - (cfg.overtemp_hysteresis_k if self.overtemp else 0.0)
        self.overtemp = temperature_c > limit
        if self.overtemp:
            faults |= FAULT_OVERTEMP
        if command_timed_out:
            faults |= FAULT_COMMAND_TIMEOUT
        if emergency or self.overtemp:
            self.setpoint_a, self.gate_on = 0.0, False
        elif command_timed_out:
            step = cfg.ramp_down_a_per_s * dt
            sp = self.setpoint_a
            self.setpoint_a = 0.0 if abs(sp) <= step else sp - step if sp > 0 else sp + step
            self.gate_on = self.gate_on and self.setpoint_a != 0.0
        elif enabled:
            i_max = cfg.max_current_a
            sp = torque_cmd_nm / cfg.torque_constant
            self.setpoint_a = i_max if sp > i_max else -i_max if sp < -i_max else sp
            self.gate_on = True
        else:
            self.setpoint_a, self.gate_on = 0.0, False
        return DriveOutput(self.setpoint_a, self.gate_on, faults)

    def torque_from_current(self, current_a: float) -> float:
        """The torque the slave reports: its datasheet Kt times the phase current it measures."""
        return self.config.torque_constant * current_a
