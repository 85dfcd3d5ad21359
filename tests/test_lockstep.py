"""Lockstep through CAN against the paper, determinism, and the run outputs."""

import math

import numpy as np
import pytest

from hil.evidence.metrics import max_abs_after, rms, settle_time, value_at
from tests.cli import escooter, first_fast, refused

HALF_DEG = math.radians(0.5)


@pytest.mark.parametrize("name,theta0", [("paper_fig7", 0.1), ("paper_fig9", -0.15)])
def test_paper_fig7_fig9_through_can(lockstep_run, name, theta0):
    # The physics issue's criteria, now with ADC quantisation, Kalman and CAN scaling in the loop.
    r = lockstep_run(name)
    t, th = r["t"], r["theta"]
    assert not r.summary["fell"]
    assert th[0] == pytest.approx(theta0)
    assert abs(value_at(t, th, 0.5)) < 0.1 * abs(theta0)
    assert max_abs_after(t, th, 1.0) < HALF_DEG
    assert -10 < r["g1_hat"].min() and r["g1_hat"].max() < -1  # bounded, far from projection
    assert np.abs(r["tau_hat"]).max() < 0.01
    # The master's telemetry tracks the truth: the paper's noisy Kalman within 1 deg after 1 s.
    late = t >= 1.0
    assert np.abs(r["theta_hat"][late] - th[late]).max() < math.radians(1.0)


@pytest.mark.slow
def test_rest_10s_like_fig18(lockstep_run):
    r = lockstep_run("rest_10s")
    assert r.summary["pitch_rms_deg"] < 0.15
    assert math.degrees(rms(r["theta"])) == pytest.approx(r.summary["pitch_rms_deg"])


@pytest.mark.parametrize("name", first_fast(1, ["start_minus3deg", "start_2p3deg"]))
def test_starts_settle_like_fig20_21(lockstep_run, name):
    r = lockstep_run(name)
    # through CAN (ADC, quantised frames, the calibrated estimator) measured 1.36 s (-3 deg) and
    # 0.99 s (2.3 deg) at the scenarios' seeds, at most 1.37 s over seeds 1-3: a quarter more
    assert r.summary["settle_time_s"] is not None and r.summary["settle_time_s"] <= 1.7


@pytest.mark.slow
def test_push_recovery_like_fig19(lockstep_run):
    r = lockstep_run("push_recovery")
    s = r.summary
    assert not s["fell"]
    # Fig. 19 sways by about 3 deg; the push (unknown in the paper) is sized for it: measured
    # 2.86 deg at the scenario's seed, 2.88-2.98 over seeds 1-3
    assert math.radians(2.5) < s["max_abs_pitch_rad"] < math.radians(3.5)
    # measured 0.404 s at the scenario's seed, 0.404-0.414 s over seeds 1-3 (the paper: about
    # 0.7 s, docs/model.md says why ours is shorter): 0.5 s leaves a fifth over the worst seed
    assert s["push_recovery_s"] is not None and s["push_recovery_s"] <= 0.5
    assert s["paper"]["settle_time_s"] == 0.7  # reported beside ours


@pytest.mark.slow
def test_paper_fig11_yaw_sweep(lockstep_run):
    runs = {r.summary["scenario"].split("=")[-1].rstrip("]"): r for r in lockstep_run("paper_fig11")}
    assert set(runs) == {"0.5", "1", "2"}
    step, t_step = math.radians(20), 0.5
    for zeta, r in runs.items():
        t, y = r["t"], r["delta"] / step
        after = t >= t_step
        overshoot = y[after].max() - 1
        if zeta == "1":
            # Kd on delta' only: a critically damped loop; odometry and quantisation add < 2 %.
            assert overshoot < 0.02
            outside = np.flatnonzero(np.abs(y - 1) > 0.02)
            assert t[outside[-1] + 1] - t_step <= 0.8
        if zeta == "0.5":
            assert 0.10 <= overshoot <= 0.25  # 16.3 % for an ideal second-order loop
        if zeta == "2":
            assert overshoot < 0.02 and value_at(t, y, t_step + 0.8) < 0.98  # slower, no overshoot


@pytest.mark.slow
def test_paper_fig12_ride(lockstep_run):
    r = lockstep_run("paper_fig12")
    assert not r.summary["fell"]
    assert r["x_dot"].max() > 0.3 and r["x_dot"].min() < 0  # leaning forward then back drives
    assert r["delta"].max() > 0.25 and r["delta"].min() < -0.25  # follows +/-20 deg handlebar
    assert np.abs(r["C_L"]).max() <= 50.0 + 1e-9 and np.abs(r["C_R"]).max() <= 50.0 + 1e-9


def test_summary_fields_and_frame_counts(lockstep_run):
    r = lockstep_run("paper_fig7")
    s = r.summary
    for key in ("fell", "max_abs_pitch_rad", "final_abs_pitch_rad", "settle_time_s",
                "peak_abs_torque_nm", "sim_time_s", "wall_time_s", "realtime_factor",
                "frames_by_message", "seed"):
        assert key in s
    assert s["seed"] == 7 and s["sim_time_s"] == pytest.approx(3.0)
    assert s["max_abs_pitch_rad"] == pytest.approx(np.abs(r["theta"]).max())
    assert s["peak_abs_torque_nm"] == pytest.approx((np.abs(r["C_L"]) + np.abs(r["C_R"])).max())
    # one wheel's RMS, both pooled (not the sum's, which would be up to twice it)
    assert s["torque_rms_nm"] == pytest.approx(np.sqrt(np.mean((r["C_L"] ** 2 + r["C_R"] ** 2) / 2)))
    assert s["pitch_rms_deg"] == pytest.approx(np.degrees(np.sqrt(np.mean(r["theta"] ** 2))))
    assert s["settle_time_s"] == pytest.approx(settle_time(r["t"], r["theta"]))
    # Frame counts follow the DBC cycle times over the whole simulated time (hold included).
    total = s["total_sim_time_s"] + s["dtc_read_s"]  # bus.log goes on through the DTC read
    fbm = s["frames_by_message"]
    assert fbm["PLANT_SENSORS"] == pytest.approx(total * 500, abs=2)
    assert fbm["MOTOR_L_STATUS"] == pytest.approx(total * 500, abs=2)
    assert fbm["MASTER_TELEMETRY"] == pytest.approx(total * 100, abs=2)
    assert fbm["MASTER_HEARTBEAT"] == pytest.approx(total * 10, abs=2)
    assert "EMERGENCY" not in fbm  # never in FAULT
    log_lines = (r.out / "bus.log").read_text().splitlines()
    assert len(log_lines) == sum(fbm.values())
    assert log_lines[0].startswith("(0.000000) sil0 080#")


def test_same_seed_is_bit_identical_other_seed_differs(lockstep_run, tmp_path):
    a = lockstep_run("start_2p3deg", duration_s=1.0)
    b_out = tmp_path / "again"
    import can_dbc
    from hil import scenarios as sm
    from hil.running.lockstep import run_lockstep
    from hil.running.plan import RunPlan

    sc = sm.load("start_2p3deg").with_overrides(duration_s=1.0)
    run_lockstep(RunPlan.build(sc, can_dbc.default_database()), b_out)
    for f in ("bus.log", "states.csv"):
        assert (a.out / f).read_bytes() == (b_out / f).read_bytes()
    c = lockstep_run("start_2p3deg", duration_s=1.0, seed=999)
    assert (a.out / "bus.log").read_bytes() != (c.out / "bus.log").read_bytes()
    assert (a.out / "states.csv").read_bytes() != (c.out / "states.csv").read_bytes()


@pytest.mark.parametrize("body,expect", first_fast(1, [
    ("duraton_s = 3\n", ["unknown key 'duraton_s'", "duration_s"]),
    ("[rider]\nmass_kg = 150\n", ["[rider] mass_kg = 150 is out of range", "0 .. 120 kg"]),
    ("seed = 'seven'\n", ["seed = 'seven' has the wrong type", "a number in"]),
    ("[sensors]\naccel_model = 'magic'\n", ["accel_model = 'magic' is not allowed", "'gravity'"]),
    ("duration_s = = 3\n", ["not valid TOML"]),
]))
def test_invalid_scenario_rejected_before_running(tmp_path, body, expect):
    bad = tmp_path / "bad.toml"
    bad.write_text(body)
    out = tmp_path / "out"
    res = escooter("run", "--lockstep", "--scenario", bad, "--out", out)
    refused(res, str(bad))
    assert all(e in res.stderr for e in expect), res.stderr
    assert not out.exists()  # nothing ran


def test_cli_rate_override_out_of_range(tmp_path):
    res = escooter("run", "--lockstep", "--rate", "50", "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "control_rate_hz = 50" in res.stderr and "100 .. 1000 Hz" in res.stderr


@pytest.mark.slow
def test_cli_run_lockstep_writes_outputs_and_record(tmp_path):
    out = tmp_path / "o"
    res = escooter("run", "--lockstep", "--scenario", "start_2p3deg", "--duration", "0.5", "--out",
               str(out), "--record", str(tmp_path / "bus.blf"), "--seed", "3")
    assert res.returncode == 0, res.stderr
    for f in ("bus.log", "states.csv", "summary.json"):
        assert (out / f).stat().st_size > 0
    assert "realtime_factor" in res.stdout and "settle_time_s" in res.stdout
    import can

    with can.LogReader(str(tmp_path / "bus.blf")) as reader:
        n_blf = sum(1 for _ in reader)
    assert n_blf == len((out / "bus.log").read_text().splitlines())


def test_cli_dbc_prints_matrix_and_load():
    # Vehicle frames at 500 Hz, by hand (worst-case stuffing, 1 Mbit/s): 2 torque commands
    # 4 bytes (95 bits) + 2 statuses 8 bytes (135 bits) at 500/s = 230 kbit/s; telemetry 100/s
    # x 135 = 13.5 kbit/s; yaw telemetry (6 bytes) 100/s x 115 = 11.5 kbit/s; MASTER_HMI (7
    # bytes) 10/s x 125 = 1.25 kbit/s; EMERGENCY at its 100 ms cycle (counted, though only sent
    # in FAULT) and 4 heartbeats, 10/s x 75 = 3.75 kbit/s: 260.0 kbit/s, 26.0 %. The I/O frames
    # add the sensors (8 bytes), 2 motor senses (6 bytes), 2 drive frames (4 bytes) at 500/s,
    # the plant heartbeat and PLANT_TRUTH (8 bytes, 100/s), the bench's rider (8 bytes, 10/s,
    # counted though only sent while the live page drives a run): 292.85 kbit/s more, 55.3 %.
    res = escooter("dbc")
    assert res.returncode == 0
    assert "PLANT_SENSORS        io" in res.stdout and "MOTOR_L_STATUS       vehicle" in res.stdout
    assert "bus load 26.0 % (the real scooter's bus" in res.stdout
    assert "bus load 55.3 % (the emulator's bus" in res.stdout
    res = escooter("dbc", "--rate", "1000", "--max-load", "40")  # vehicle frames: 49.0 %
    assert res.returncode == 1 and "bus load 49.0 %" in res.stdout and "ABOVE LIMIT" in res.stdout


def test_cli_bad_dbc(tmp_path):
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ nonsense")
    res = escooter("dbc", "--dbc", str(bad))
    assert res.returncode == 2 and str(bad) in res.stderr and "not a valid DBC" in res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize("seed", range(5))
def test_streamed_figures_equal_those_of_the_whole_trace(seed):
    """The summary's figures are kept row by row (memory flat for any run length): the same
    as the array functions give over the whole trace, pushes and settling included."""
    from hil.evidence.metrics import PitchFigures

    rng = np.random.default_rng(seed)
    t = np.arange(2000) * 0.002
    theta = np.radians(3.0) * np.exp(-t) * np.cos(9 * t) + rng.normal(0, 0.001, t.size)
    c_l, c_r = rng.normal(0, 5, t.size), rng.normal(0, 5, t.size)
    push = 1.0
    figures = PitchFigures(push_start=push)
    for row in zip(t, theta, c_l, c_r):
        figures.add(*map(float, row))
    assert figures.max_abs_pitch == np.abs(theta).max() and figures.final_abs_pitch == abs(theta[-1])
    assert figures.settling.time == settle_time(t, theta)
    after = t >= push
    expect = settle_time(t[after], theta[after])
    assert figures.push_recovery_s == (None if expect is None else expect - push)
    assert figures.rms == pytest.approx(rms(theta), rel=1e-12)
    assert figures.peak_abs_torque == (np.abs(c_l) + np.abs(c_r)).max()
    assert figures.settling.time is not None  # the decay settles: the case is not vacuous


@pytest.mark.parametrize("values", [[0.0, 0.001, 0.0], [0.1, 0.0, 0.1], [0.1, 0.0, 0.0], []])
def test_streamed_settling_at_its_edges(values):
    from hil.evidence.metrics import Settling

    s = Settling()
    t = [0.5 + 0.1 * i for i in range(len(values))]
    for ti, v in zip(t, values):
        s.add(ti, v)
    expect = settle_time(np.array(t), np.array(values)) if values else None
    assert s.time == expect
