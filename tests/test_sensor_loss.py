"""The master's sensor-loss strategies, the figures that see a sensor gap, and the campaign's
answer: which strategy is the default, and what it rides out."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware.app.kalman import FIRMWARE_TUNING, PitchKalman
from firmware.app.pitch_estimator import PitchEstimator
from firmware.app.sensor_loss import MAX_LIMIT_S, Action, SensorLossConfig
from hil import api as sil
from hil import scenarios as scenario_mod
from hil.campaign import heatmap, results
from hil.campaign import matrix as matrix_mod
from hil.campaign import table as campaign_table
from hil.evidence import metrics
from hil.evidence.states import sensor_gap

TIMEOUT = 0.02  # PLANT_SENSORS: 10 cycles at 500 Hz


def _actions(config: SensorLossConfig, timeout: float = TIMEOUT) -> list[tuple[float, Action]]:
    """(silence, action) where the action changes, silence on a 1 ms grid past the timeout."""
    out = []
    for ms in range(int(timeout * 1e3) + 1, 600):
        action = config.action(ms / 1e3, timeout)
        if not out or out[-1][1] is not action:
            out.append((ms / 1e3, action))
    return out


@pytest.mark.parametrize("strategy,expect", [
    ("latch", [(0.021, Action.PREDICT), (0.101, Action.FAULT)]),
    ("predict", [(0.021, Action.PREDICT), (0.451, Action.FAULT)]),
    ("hold", [(0.021, Action.HOLD), (0.451, Action.FAULT)]),
    ("torque_off", [(0.021, Action.PREDICT), (0.101, Action.TORQUE_OFF), (0.451, Action.FAULT)]),
])
def test_each_strategy_reacts_in_its_phases(strategy, expect):
    assert _actions(SensorLossConfig(strategy)) == expect


def test_the_limits_are_parameters_and_a_permanent_loss_stays_under_half_a_second():
    assert _actions(SensorLossConfig("torque_off", limit_s=0.3, predict_s=0.05)) == [
        (0.021, Action.PREDICT), (0.051, Action.TORQUE_OFF), (0.301, Action.FAULT)]
    # At 100 Hz the DBC's timeout is 100 ms: the latch's 5 timeouts would be 500 ms, so its
    # limit is held to the guarantee's.
    assert SensorLossConfig("latch").limit(0.1) == MAX_LIMIT_S
    for bad in ({"strategy": "pray"}, {"limit_s": 0.5}, {"limit_s": 0.0}, {"predict_s": -0.01}):
        with pytest.raises(ValueError):
            SensorLossConfig(**bad)


def test_reopening_the_angle_lets_the_next_samples_set_it_and_keeps_the_bias():
    kf = PitchKalman(0.002, FIRMWARE_TUNING)
    for _ in range(10000):  # converged on a level, still scooter with a 0.02 rad/s gyro bias
        kf.step(0.002, 0.02, 0.0)
    bias, p_bias = kf.bias, kf.covariance[1, 1]
    # steady state of the gyro-dominant tuning: P00 = 0.0150 (gain 0.15 % per sample)
    assert kf.covariance[0, 0] < 0.02 and bias == pytest.approx(0.02, rel=1e-3)
    kf.reopen_angle()
    p = kf.covariance
    assert p[0, 0] == FIRMWARE_TUNING.p0_angle and p[0, 1] == p[1, 0] == 0.0
    assert kf.bias == bias and p[1, 1] == p_bias
    # One sample at 0.1 rad: the gain is P/(P + R) with P = p0 plus one step's Q,
    # 0.5/(0.5 + 10) = 4.8 %, where the converged filter moves 0.15 %: 32 times as fast.
    kf.step(0.002, bias, 0.1)
    p0 = FIRMWARE_TUNING.p0_angle + FIRMWARE_TUNING.q_angle
    assert kf.angle == pytest.approx(0.1 * p0 / (p0 + FIRMWARE_TUNING.r), rel=1e-3)


def test_the_gap_figures_of_a_known_trace():
    """A pitch that rises linearly during the gap [1, 1.3) to 2 deg, decays back over
    0.5 s; an estimate that stayed at 0 during the gap."""
    gap = metrics.GapFigures(1.0, 1.3)
    for t in np.arange(0.0, 3.0, 0.002):
        t = round(float(t), 6)
        if t < 1.0:
            theta = 0.0
        elif t < 1.3:
            theta = math.radians(2.0) * (t - 1.0) / 0.3
        else:
            theta = math.radians(2.0) * max(0.0, 1 - (t - 1.3) / 0.5)
        gap.add(t, theta, 0.0 if t < 1.3 else theta)
    figures = gap.summary()
    assert figures["max_abs_pitch_deg"] == pytest.approx(2.0, abs=0.02)
    assert figures["pitch_error_at_end_deg"] == pytest.approx(-2.0 * 0.298 / 0.3, abs=1e-6)
    # back under 0.5 deg when 2 (1 - s/0.5) < 0.5: s > 0.375 s after the gap
    assert figures["back_within_s"] == pytest.approx(0.376, abs=0.002)


@pytest.mark.parametrize("text,window", [
    ("drop message=PLANT_SENSORS start_s=1 duration_s=0.3", (1.0, 1.3)),
    ("drop message=PLANT_SENSORS start_s=1 duration_s=0.3 p=0.5", None),  # not total
    ("drop message=PLANT_SENSORS start_s=1", None),  # permanent: no end
    ("drop message=MOTOR_L_STATUS start_s=1 duration_s=0.3", None),
    ("delay message=PLANT_SENSORS start_s=1 duration_s=0.3 delay_ms=5", None),
])
def test_a_sensor_gap_is_a_total_drop_of_the_sensor_frames_in_a_closed_window(text, window):
    rule = scenario_mod.load("rest_10s").with_faults([text]).faults[-1]
    got = sensor_gap([rule])
    assert got == (pytest.approx(window) if window else None)


def _cell(strategy: str, moment: str, length: str, falls: int, runs: int = 3) -> results.Cell:
    return results.Cell((("controller.sensor_loss", strategy), ("fault.start_s", moment),
                         ("fault.duration_s", length)), runs, falls, 0, 0, (), ())


def test_the_longest_gap_survived_is_the_last_length_before_any_fall(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text('scenario = "rest_10s"\n[fault]\nkind = "drop"\nmessage = "PLANT_SENSORS"\n'
                    '[axes]\n"controller.sensor_loss" = ["latch", "torque_off"]\n'
                    '"fault.start_s" = [1.0, 2.0]\n"fault.duration_s" = [0.1, 0.2, 0.3]\n'
                    '[map]\nx = "fault.start_s"\ny = "controller.sensor_loss"\n'
                    'longest = "fault.duration_s"\n')
    matrix = matrix_mod.load(path)
    falls = {("latch", "1.0"): (0, 3, 3), ("latch", "2.0"): (1, 3, 3),
             # a fall at 0.2 ends it, even if 0.3 (a luckier seed) stayed up
             ("torque_off", "1.0"): (0, 1, 0), ("torque_off", "2.0"): (0, 0, 0)}
    summary = [_cell(s, m, length, falls[(s, m)][i])
               for (s, m) in falls for i, length in enumerate(("0.1", "0.2", "0.3"))]
    assert results.longest_survived(matrix, summary) == {
        ("1.0", "latch"): "0.1", ("2.0", "latch"): None,
        ("1.0", "torque_off"): "0.1", ("2.0", "torque_off"): "0.3"}
    table = campaign_table.format_longest(matrix, summary)
    assert table.splitlines()[0] == "longest fault.duration_s survived in every run (all seeds):"
    assert table.splitlines()[3].split() == ["latch", "0.1", "none"]
    drawn = heatmap.draw(tmp_path / "map.png", matrix, summary)
    assert drawn.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_after_a_gap_the_accelerometer_is_compensated_without_a_derivative_across_it():
    """The wheels changed speed during a 100 ms gap (the torque was off, say): the mean axle
    acceleration over the gap is no acceleration the accelerometer feels now. Taken as one,
    the first sample's tilt would be off by tens of degrees: the fall this restart prevents."""
    def estimator():
        est = PitchEstimator(0.002, FIRMWARE_TUNING, accel_compensation=True)
        for _ in range(100):  # level and still
            est.step(0.002, 0.0, 9.80665, 0.0, wheel_speed_mean=0.0)
        for _ in range(50):  # the gap
            est.predict(0.002)
        return est

    across, restarted = estimator(), estimator()
    restarted.restart_derivatives()
    for est in (across, restarted):  # the wheels now turn at 5 rad/s, steadily; level, still
        est.step(0.002, 0.0, 9.80665, 0.0, wheel_speed_mean=5.0)
    assert restarted.accel_angle == pytest.approx(0.0, abs=1e-12)
    # 0.2 m x 5 rad/s over 0.1 s = 10 m/s^2, through the 20 ms low-pass: ~70 % of it
    assert abs(math.degrees(across.accel_angle)) > 20


@pytest.mark.parametrize("gap_s,survives", [(0.45, True), (0.50, False)])
@pytest.mark.slow
def test_the_default_rides_out_what_the_campaign_says_and_no_more(tmp_path, gap_s, survives):
    """The campaign's hardest cell for the default (torque_off): the 120 kg rider, the gap at
    4.5 s while turning, seed 2. It rode out 450 ms (peak 16.5 deg over the seeds) and fell at
    500 ms, past the 450 ms permanent-loss limit: there the limit, not the physics, ends it."""
    sc = scenario_mod.load("default")
    assert sc.master_config().sensor_loss == SensorLossConfig()  # the default strategy
    path = tmp_path / "heavy.toml"
    path.write_text(scenario_mod.SHIPPED.joinpath("default.toml").read_text(encoding="utf-8")
                    .replace("mass_kg = 75.0", "mass_kg = 120.0"))
    r = sil.run(path, [f"drop message=PLANT_SENSORS start_s=4.5 duration_s={gap_s}"], seed=2,
                out=tmp_path / "run")
    assert r.fell is not survives
    if survives:
        assert r.master_fault == "NONE" and r.summary["sensor_gap"]["back_within_s"] is not None
    else:
        assert r.master_fault == "SENSOR_TIMEOUT"  # the permanent loss, not a tilt
