"""Synthetic sensors and the master's 12-bit ADC: plant truth -> volts -> raw counts.

Each analog part is described by datasheet-like figures (``AnalogSensor``): output at zero input,
sensitivity, full-scale range. The firmware holds the same figures as calibration constants
(``firmware.hal.calibration``) to turn counts back into SI units; a test keeps the two in step.

Accelerometer models (equations.md section 8):
- ``gravity``: sees gravity only, the paper's Simulink assumption;
- ``specific_force`` (default, physical): gravity plus the acceleration of its mounting point,
  ``mount_height_m`` above the axle along the body.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import NamedTuple

STANDARD_GRAVITY = 9.80665  # m/s^2 per g: the unit accelerometer datasheets use
DEG = math.pi / 180.0
ACCEL_MODELS = ("gravity", "specific_force")


@dataclass(frozen=True)
class Adc:
    """Successive-approximation ADC: code = round(V / LSB), clipped to 0..2^bits-1 (it saturates)."""

    bits: int = 12
    vref: float = 3.3
    max_count: int = field(init=False)
    lsb_v: float = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "max_count", (1 << self.bits) - 1)
        object.__setattr__(self, "lsb_v", self.vref / (1 << self.bits))

    def counts(self, volts: float) -> int:
        code = round(volts / self.lsb_v)
        top = self.max_count
        return 0 if code < 0 else top if code > top else code


@dataclass(frozen=True)
class AnalogSensor:
    """A sensor whose output voltage is linear in the measured quantity, clipped at full scale."""

    part: str
    unit: str  # the datasheet's unit
    si_per_unit: float  # SI value of one datasheet unit
    zero_v: float  # output at zero input
    volts_per_unit: float  # sensitivity
    full_scale: float  # +/- range in datasheet units; the part's output clips beyond it

    def volts(self, si_value: float) -> float:
        v = si_value / self.si_per_unit
        fs = self.full_scale
        v = fs if v > fs else -fs if v < -fs else v
        return self.zero_v + self.volts_per_unit * v


# Datasheet-like figures of the parts on the scooter (supply 3.3 V, ratiometric parts re-centred).
ACCELEROMETER = AnalogSensor(
    part="ADXL335-class 3-axis analog accelerometer (2 axes used)",
    unit="g", si_per_unit=STANDARD_GRAVITY, zero_v=1.65, volts_per_unit=0.300, full_scale=3.0,
)
GYRO = AnalogSensor(
    part="LPY510AL-class analog pitch gyro, OUT pin (not the 4x amplified one)",
    unit="deg/s", si_per_unit=DEG, zero_v=1.23, volts_per_unit=0.0025, full_scale=400.0,
)
HANDLEBAR_POT = AnalogSensor(
    part="Bourns 3382-class 10 kOhm rotary position sensor, 330 deg electrical across 3.3 V",
    unit="deg", si_per_unit=DEG, zero_v=1.65, volts_per_unit=0.010, full_scale=60.0,
)
HALL_TACHO = AnalogSensor(
    part="hub-motor hall sensors (SS411A-class) into an LM2907-class F/V converter, direction-signed",
    unit="rad/s", si_per_unit=1.0, zero_v=1.65, volts_per_unit=0.040, full_scale=40.0,
)
# The motor slave's own analog inputs besides the tachometer.
PHASE_CURRENT = AnalogSensor(
    part="ACS770-class hall-effect current sensor on the phase, bidirectional, ratiometric",
    unit="A", si_per_unit=1.0, zero_v=1.65, volts_per_unit=0.025, full_scale=60.0,
)
WINDING_THERMOMETER = AnalogSensor(
    part="winding NTC through a linearising front end, TMP36-like scale (0.5 V at 0 degC)",
    unit="degC", si_per_unit=1.0, zero_v=0.5, volts_per_unit=0.010, full_scale=250.0,
)


@dataclass(frozen=True)
class SensorConfig:
    """Sensor models and their imperfections. Noise values are 1-sigma per sample."""

    accel_model: str = "specific_force"
    mount_height_m: float = 0.3  # accelerometer and gyro above the axle
    accel_noise_g: float = 0.01
    gyro_noise_rad_s: float = 0.005
    gyro_bias_rad_s: float = 0.02  # constant zero-rate offset of this particular gyro
    pot_noise_v: float = 0.001
    hall_noise_rad_s: float = 0.0
    adc: Adc = Adc()

    def __post_init__(self) -> None:
        if self.accel_model not in ACCEL_MODELS:
            raise ValueError(f"accel_model must be one of {ACCEL_MODELS}, got {self.accel_model!r}")
        for name in ("accel_noise_g", "gyro_noise_rad_s", "pot_noise_v", "hall_noise_rad_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")


class MotorSample(NamedTuple):  # NamedTuple: immutable, and cheap to build each period
    """One conversion of a motor slave's three analog inputs (counts 0..4095)."""

    hall_speed: int
    phase_current: int
    winding_temp: int


class RawSample(NamedTuple):  # NamedTuple: immutable, and cheap to build each period
    """One ADC conversion of the master's four analog channels (counts 0..4095)."""

    accel_fwd: int
    accel_up: int
    gyro: int
    handlebar: int


class SensorSuite:
    """Samples the truth into ADC counts; all randomness from one seeded generator."""

    def __init__(self, config: SensorConfig = SensorConfig(), seed: int = 0, gravity: float = 9.8):
        self.config = config
        self.gravity = gravity  # the plant's g (the paper uses 9.8)
        self._rng = random.Random(seed)

    def specific_force(self, x, xdot) -> tuple[float, float]:
        """(f_fwd, f_up) in m/s^2 along the body axes at the sensor (equations.md section 8)."""
        theta, theta_dot = x[0], x[1]
        s, c, g = math.sin(theta), math.cos(theta), self.gravity
        if self.config.accel_model == "gravity":
            return -g * s, g * c
        h = self.config.mount_height_m
        x_ddot, theta_ddot = xdot[3], xdot[1]
        return (x_ddot * c + h * theta_ddot - g * s, x_ddot * s - h * theta_dot * theta_dot + g * c)

    def sample(self, x, xdot, handlebar_rad: float) -> RawSample:
        """Convert the state x and its derivative xdot (for the accelerations) into ADC counts."""
        cfg, gauss, adc = self.config, self._rng.gauss, self.config.adc
        f_fwd, f_up = self.specific_force(x, xdot)
        accel_sigma = cfg.accel_noise_g * STANDARD_GRAVITY
        f_fwd += gauss(0.0, accel_sigma)
        f_up += gauss(0.0, accel_sigma)
        rate = x[1] + cfg.gyro_bias_rad_s + gauss(0.0, cfg.gyro_noise_rad_s)
        pot_v = HANDLEBAR_POT.volts(handlebar_rad) + gauss(0.0, cfg.pot_noise_v)
        return RawSample(
            accel_fwd=adc.counts(ACCELEROMETER.volts(f_fwd)),
            accel_up=adc.counts(ACCELEROMETER.volts(f_up)),
            gyro=adc.counts(GYRO.volts(rate)),
            handlebar=adc.counts(pot_v),
        )

    def hall_counts(self, wheel_speed_rad_s: float) -> int:
        """One wheel's hall tachometer reading as ADC counts (the motor slave's ADC)."""
        noise = self._rng.gauss(0.0, self.config.hall_noise_rad_s) if self.config.hall_noise_rad_s else 0.0
        return self.config.adc.counts(HALL_TACHO.volts(wheel_speed_rad_s + noise))

    def motor_sample(self, wheel_speed_rad_s: float, current_a: float,
                     temperature_c: float) -> MotorSample:
        """A motor slave's ADC inputs: hall tachometer, phase current, winding temperature."""
        counts = self.config.adc.counts
        return MotorSample(self.hall_counts(wheel_speed_rad_s), counts(PHASE_CURRENT.volts(current_a)),
                           counts(WINDING_THERMOMETER.volts(temperature_c)))
