"""Sensors and ADC: integer counts, saturation, inversion by the firmware's calibration, seeding."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware.hal import calibration as cal
from plant import sensors as sn
from plant.sensors import Adc, RawSample, SensorConfig, SensorSuite

PAIRS = [
    (sn.ACCELEROMETER, cal.ACCEL),
    (sn.GYRO, cal.GYRO),
    (sn.HANDLEBAR_POT, cal.HANDLEBAR),
    (sn.HALL_TACHO, cal.HALL),
]
ADC = Adc()


def test_adc_is_12_bit_at_3v3():
    assert ADC.max_count == 4095
    assert ADC.lsb_v == pytest.approx(3.3 / 4096)
    assert cal.ADC_LSB_V == ADC.lsb_v


@pytest.mark.parametrize("part,calib", PAIRS)
def test_firmware_calibration_is_the_datasheet_inverse(part, calib):
    assert calib.zero_v == part.zero_v
    assert calib.volts_per_si == pytest.approx(part.volts_per_unit / part.si_per_unit, rel=1e-12)


@given(volts=st.floats(-1e6, 1e6, allow_nan=False))
def test_counts_are_integers_in_range_and_saturate(volts):
    c = ADC.counts(volts)
    assert isinstance(c, int) and 0 <= c <= 4095
    if volts >= 3.3:
        assert c == 4095  # saturates high, never wraps to a small code
    if volts <= 0:
        assert c == 0


@pytest.mark.parametrize("part,calib", PAIRS)
@given(frac=st.floats(-1.0, 1.0))
def test_counts_invert_to_truth_within_one_count(part, calib, frac):
    # Only where neither the part nor the ADC clips: inside the part's full scale and 0..3.3 V.
    si = frac * part.full_scale * part.si_per_unit
    v = part.volts(si)
    if not (0.0 <= v <= 3.3 - ADC.lsb_v):
        return
    back = calib.to_si(ADC.counts(v))
    assert abs(back - si) <= calib.si_per_count


@pytest.mark.parametrize("part", [p for p, _ in PAIRS])
def test_sensor_clips_at_full_scale(part):
    huge = 1e3 * part.full_scale * part.si_per_unit
    assert part.volts(huge) == pytest.approx(part.zero_v + part.volts_per_unit * part.full_scale)
    assert part.volts(-huge) == pytest.approx(part.zero_v - part.volts_per_unit * part.full_scale)


def _samples(seed, n=200, cfg=SensorConfig()):
    s = SensorSuite(cfg, seed)
    x, xd = (0.02, 0.1, 0, 0.5, 0, 0), (0.1, 0.3, 0.5, 1.0, 0, 0)
    return [s.sample(x, xd, 0.1) for _ in range(n)] + [s.hall_counts(3.0) for _ in range(5)]


def test_same_seed_same_noise_other_seed_differs():
    assert _samples(7) == _samples(7)
    assert _samples(7) != _samples(8)


def test_noise_level_matches_configuration():
    # 0.01 g 1-sigma on 372 counts/g = 3.7 counts; over 2000 samples the sample sigma is within
    # ~5 % of it (quantisation adds 1/12 count^2, negligible).
    s = SensorSuite(SensorConfig(accel_model="gravity"), seed=3)
    ups = [s.sample((0, 0, 0, 0, 0, 0), (0,) * 6, 0.0).accel_up for _ in range(2000)]
    mean = sum(ups) / len(ups)
    sigma = math.sqrt(sum((u - mean) ** 2 for u in ups) / (len(ups) - 1))
    counts_per_g = 0.300 / ADC.lsb_v
    assert sigma == pytest.approx(0.01 * counts_per_g, rel=0.08)
    assert mean == pytest.approx((1.65 + 0.3 * 9.8 / 9.80665) / ADC.lsb_v, abs=0.3)


def test_accelerometer_models():
    # Tilted 0.1 rad, accelerating forward at 2 m/s^2 and theta'' = 1 rad/s^2, at rest otherwise.
    x, xd = (0.1, 0.0, 0, 0, 0, 0), (0.0, 1.0, 0.0, 2.0, 0, 0)
    grav = SensorSuite(SensorConfig(accel_model="gravity")).specific_force(x, xd)
    assert cal.accel_tilt(*grav) == pytest.approx(0.1, abs=1e-12)
    sf = SensorSuite(SensorConfig(accel_model="specific_force", mount_height_m=0.3)).specific_force(x, xd)
    # Spec section 8: f_fwd = x'' cos(th) + h th'' - g sin(th), f_up = x'' sin(th) - h th'^2 + g cos(th)
    assert sf[0] == pytest.approx(2 * math.cos(0.1) + 0.3 * 1.0 - 9.8 * math.sin(0.1))
    assert sf[1] == pytest.approx(2 * math.sin(0.1) + 9.8 * math.cos(0.1))
    # The tilt error is about (x'' + h th'')/g = 2.3/9.8 rad.
    assert 0.1 - cal.accel_tilt(*sf) == pytest.approx(2.3 / 9.8, rel=0.1)
    with pytest.raises(ValueError, match="accel_model"):
        SensorConfig(accel_model="magic")


def test_raw_sample_holds_four_channels():
    r = _samples(1, n=1)[0]
    assert isinstance(r, RawSample)
    assert all(0 <= v <= 4095 for v in (r.accel_fwd, r.accel_up, r.gyro, r.handlebar))
