"""ADC counts -> SI units, with the calibration constants the firmware is built with.

These are the datasheet figures of the parts (the firmware cannot read the plant): zero-input
voltage and sensitivity per channel. ``tests/test_sensors.py`` checks they match the parts that
``plant.sensors`` emulates, so counts invert to the true quantity within one count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

ADC_VREF_V = 3.3
ADC_BITS = 12
ADC_LSB_V = ADC_VREF_V / (1 << ADC_BITS)
G_STANDARD = 9.80665
DEG = math.pi / 180.0


@dataclass(frozen=True)
class ChannelCalibration:
    """Linear calibration of one ADC channel: SI = (counts*LSB - zero_v) / volts_per_si."""

    zero_v: float
    volts_per_si: float

    def to_si(self, counts: int) -> float:
        return (counts * ADC_LSB_V - self.zero_v) / self.volts_per_si

    @property
    def si_per_count(self) -> float:
        return ADC_LSB_V / self.volts_per_si


# The master's inputs: accelerometer 300 mV/g, 1.65 V at 0 g; gyro 2.5 mV/(deg/s), 1.23 V at
# rest; handlebar pot 10 mV/deg, 1.65 V centred.
ACCEL = ChannelCalibration(zero_v=1.65, volts_per_si=0.300 / G_STANDARD)
GYRO = ChannelCalibration(zero_v=1.23, volts_per_si=0.0025 / DEG)
HANDLEBAR = ChannelCalibration(zero_v=1.65, volts_per_si=0.010 / DEG)
# A motor slave's inputs: hall tacho 40 mV/(rad/s), 1.65 V at standstill; phase current
# 25 mV/A, 1.65 V at 0 A; winding temperature 10 mV/degC, 0.5 V at 0 degC.
HALL = ChannelCalibration(zero_v=1.65, volts_per_si=0.040)
PHASE_CURRENT = ChannelCalibration(zero_v=1.65, volts_per_si=0.025)
WINDING_TEMP = ChannelCalibration(zero_v=0.5, volts_per_si=0.010)


def accel_tilt(f_fwd: float, f_up: float) -> float:
    """Pitch seen by the accelerometer: atan2(-f_fwd, f_up); exact when it feels gravity only."""
    return math.atan2(-f_fwd, f_up)


class ImuSample(NamedTuple):  # NamedTuple: immutable, and cheap to build each period
    """One conversion of the master's analog inputs, in SI units."""

    f_fwd: float  # specific force along the body's forward axis, m/s^2
    f_up: float  # ... along the body's up axis, m/s^2
    gyro_rate: float  # pitch rate as the gyro reads it (offset included), rad/s
    handlebar: float  # handlebar angle, rad


def imu_sample(accel_fwd: int, accel_up: int, gyro: int, handlebar: int) -> ImuSample:
    """ADC counts of the four channels -> SI units."""
    return ImuSample(ACCEL.to_si(accel_fwd), ACCEL.to_si(accel_up), GYRO.to_si(gyro),
                     HANDLEBAR.to_si(handlebar))
