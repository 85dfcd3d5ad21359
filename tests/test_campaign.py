"""Fault campaigns: the matrix, the statistics, and whole campaigns on Dask (local, resumed
after an interrupt, and on a loopback cluster started with `dask scheduler` / `dask worker`)."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from firmware.app.sensor_loss import STRATEGIES
from hil.campaign import driver, engine, job, results, table
from hil.campaign import matrix as matrix_mod
from hil.errors import ScenarioError
from hil.running.plan import RunPlan
from tests.cli import escooter, escooter_cmd, first_fast
from tests.processes import reap

TINY = """
description = "two loss rates x two messages, 1 s from rest"
scenario = "rest_10s"
seeds = {seeds}

[fault]
kind = "drop"

[axes]
duration_s = [1.0]
"fault.p" = [0.0, 0.5]
"fault.message" = ["PLANT_SENSORS", "MASTER_TORQUE_CMD_L"]

[map]
x = "fault.p"
y = "fault.message"
"""


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def without_wall(rows):
    return [{k: v for k, v in r.items() if k not in job.WALL_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 16-run matrix and its campaign, run once on a local cluster of two workers."""
    base = tmp_path_factory.mktemp("tiny")
    path = base / "tiny.toml"
    path.write_text(TINY.format(seeds=4), encoding="utf-8")
    res = escooter("campaign", path, "--out", base / "local", "--workers", 2, timeout=600)
    assert res.returncode == 0, res.stderr
    return path, base / "local", res


# -- the matrix -----------------------------------------------------------------------------

def test_every_cell_and_seed_is_one_run_with_the_axes_applied(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(TINY.format(seeds=3).replace('duration_s = [1.0]', '"rider.mass_kg" = [60, 120]'))
    m = matrix_mod.load(path)
    runs = m.runs
    assert len(runs) == 2 * 2 * 2 * 3 and [r.index for r in runs] == list(range(24))
    assert len({r.folder for r in runs}) == 24
    r = runs[-1]  # the last combination, the last seed
    assert r.cell == "rider.mass_kg=120,fault.p=0.5,fault.message=MASTER_TORQUE_CMD_L" and r.seed == 2
    assert r.scenario.seed == 2 and r.scenario.get("rider", "mass_kg") == 120
    rule = r.scenario.faults[-1]
    assert (rule.kind, rule.p, rule.message) == ("drop", 0.5, "MASTER_TORQUE_CMD_L")
    assert runs[0].scenario.get("rider", "mass_kg") == 60 and runs[0].scenario.faults[-1].p == 0.0


def test_the_shipped_matrices_load():
    drop = matrix_mod.load("drop_sweep")
    assert len(drop.runs) == 6 * 3 * 5 and drop.map_axes == ("fault.p", "fault.message")
    gap = matrix_mod.load("sensor_loss")
    windows = {(r.scenario.faults[-1].start_s, r.scenario.faults[-1].end_s) for r in gap.runs}
    assert (4.5, 4.5 + 0.6) in windows and len(windows) == 12 * 3
    strategies = {r.scenario.master_config().sensor_loss.strategy for r in gap.runs}
    assert strategies == set(STRATEGIES)
    assert {r.scenario.get("rider", "mass_kg") for r in gap.runs} == {0, 75, 120}
    assert len(gap.runs) == 4 * 3 * 3 * 12 * 3 and gap.map_longest == "fault.duration_s"
    bus = matrix_mod.load("bus_timing")
    assert len(bus.runs) == 4 * 3 * 5 * 3
    # the rule axis: "none" is a cell without a rule, the others carry theirs as written
    kinds = {r.cell.split("fault=")[1]: [f.kind for f in r.scenario.faults] for r in bus.runs}
    assert kinds["none"] == [] and kinds["bit_error p=0.01"] == ["bit_error"]
    assert {r.plan.bitrate for r in bus.runs} == {125_000, 250_000, 500_000, 1_000_000}


def test_cases_are_the_first_axis_each_with_its_scenario_keys_and_rules(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text('scenario = "rest_10s"\nseeds = [7]\n[axes]\n"controller.law" = ["pd", "lqr"]\n'
                    '[[case]]\nname = "calm"\n'
                    '[[case]]\nname = "pushed heavy"\nscenario = "push_recovery"\n"rider.mass_kg" = 110.0\n'
                    'fault = ["drop message=PLANT_SENSORS p=0.1",\n'
                    '         "delay message=MOTOR_L_STATUS delay_ms=2"]\n')
    m = matrix_mod.load(path)
    assert m.axis_names == ("case", "controller.law") and len(m.runs) == 4
    by_cell = {r.cell: r.scenario for r in m.runs}
    assert list(by_cell) == ["case=calm,controller.law=pd", "case=calm,controller.law=lqr",
                             "case=pushed heavy,controller.law=pd", "case=pushed heavy,controller.law=lqr"]
    calm, heavy = by_cell["case=calm,controller.law=pd"], by_cell["case=pushed heavy,controller.law=lqr"]
    assert calm.name == "rest_10s" and not calm.faults and calm.get("rider", "mass_kg") == 85.0  # its own
    assert heavy.name == "push_recovery" and heavy.get("rider", "mass_kg") == 110.0  # the case's key wins
    assert [(f.kind, f.message) for f in heavy.faults] == [("drop", "PLANT_SENSORS"),
                                                           ("delay", "MOTOR_L_STATUS")]
    assert heavy.master_config().law.name == "lqr" and heavy.seed == 7
    # the LQR is designed for the case's rider (the default design rider is the scenario's own)
    calm_lqr = by_cell["case=calm,controller.law=lqr"]
    assert heavy.master_config().pitch_model != calm_lqr.master_config().pitch_model
    assert m.varies_controller and not matrix_mod.load("drop_sweep").varies_controller


def test_the_ride_figures_of_a_cell_count_a_push_never_settled_as_longer_than_any():
    m = matrix_mod.load("controllers")
    base = {c: "" for c in results.columns(m)}
    def row(case, seed, rms, push):
        return {**base, "case": case, "controller.law": "pd", "seed": str(seed), "run": str(seed),
                "cell": f"case={case},controller.law=pd",
                "verdict": "stayed up", "fell": "false", "max_abs_pitch_deg": "1.0",
                "pitch_rms_deg": rms, "push_recovery_s": push, "torque_rms_nm": "2.0"}
    rows = [row("push", 0, "0.2", "0.5"), row("push", 1, "0.4", job.NEVER), row("push", 2, "0.3", job.NEVER),
            row("rest", 0, "0.1", ""), row("rest", 1, "0.3", "")]
    cells = {dict(c.values)["case"]: c for c in results.cells(m, rows) if c.runs}
    push, rest = cells["push"], cells["rest"]
    assert push.median_rms == pytest.approx(0.3) and push.median_torque_rms == 2.0
    assert push.push_recoveries == (0.5, None, None) and push.median_push_recovery is None
    assert push.row()["median_push_recovery_s"] == job.NEVER  # 2 of 3 never: the median is never
    assert rest.push_recoveries == () and rest.row()["median_push_recovery_s"] == ""  # no push
    rows[2] = row("push", 2, "0.3", "0.7")
    push = next(c for c in results.cells(m, rows) if dict(c.values)["case"] == "push" and c.runs)
    assert push.median_push_recovery == pytest.approx(0.7)  # 0.5, 0.7, never: the middle one


@pytest.mark.parametrize("text,expect", first_fast(2, [
    ('scenario = "rest_10s"\nseedz = 3', "unknown key 'seedz'"),
    ('seeds = 3', "scenario is missing"),
    ('scenario = "rest_10s"\nseeds = 0', "seeds = 0 is out of range"),
    ('scenario = "rest_10s"\n[axes]\n"fault.p" = [0.1]', "there is no [fault] rule to vary"),
    ('scenario = "rest_10s"\n[fault]\nkind = "drop"\n[axes]\n"fault.q" = [0.1]',
     "'q' is not a fault key"),
    ('scenario = "rest_10s"\n[fault]\nkind = "drop"\n[axes]\n"fault.p" = [0.1, 2.0]',
     "(cell fault.p=2): [fault] p = 2.0 is out of range"),
    ('scenario = "rest_10s"\n[axes]\n"rider.mass_kg" = [60, 900]', "mass_kg = 900 is out of range"),
    ('scenario = "rest_10s"\n[axes]\n"rider.weight" = [60]', "neither fault.KEY nor a scenario key"),
    ('scenario = "rest_10s"\n[fault]\nkind = "drop"\n[axes]\n"fault.message" = ["NOPE"]',
     "message 'NOPE' is not in the DBC"),
    ('scenario = "rest_10s"\n[fault]\nkind = "drop"\nboard = "hmi"\n'
     '[axes]\n"fault.message" = ["PLANT_SENSORS"]',
     "hmi does not receive PLANT_SENSORS"),
    ('scenario = "rest_10s"\n[axes]\nduration_s = [1.0]\n[map]\nx = "fault.p"',
     "[map] 'fault.p' is not one of the axes"),
    ('scenario = "rest_10s"\n[axes]\nduration_s = [2.0, 1.0]\n[map]\nlongest = "duration_s"',
     "longest = 'duration_s': its values must be numbers in increasing order"),
    ('scenario = "rest_10s"\n[axes]\nduration_s = [1.0, 2.0]\n[map]\nx = "duration_s"\n'
     'longest = "duration_s"',
     "[map] x, y and longest must be different axes"),
    ('scenario = "rest_10s"\n[axes]\n"controller.sensor_loss" = ["guess"]',
     "sensor_loss = 'guess' is not allowed"),
    ('scenario = "no_such_scenario"', "cannot read scenario"),
    ('scenario = "rest_10s"\n[fault]\nkind = "drop"\n[axes]\nfault = ["none"]',
     "cannot go with a [fault] table"),
    ('scenario = "rest_10s"\n[axes]\nfault = ["none", 0.1]', "each value is a rule"),
    ('scenario = "rest_10s"\n[axes]\nfault = ["none", "bit_error p=2"]',
     "(cell fault=bit_error p=2): [fault] p = 2 is out of range"),
    ('scenario = "rest_10s"\n[[case]]\nscenario = "push_recovery"', "([[case]] #1): a case needs a name"),
    ('scenario = "rest_10s"\n[[case]]\nname = "a"\n[[case]]\nname = "a"', "case 'a' is named twice"),
    ('scenario = "rest_10s"\n[[case]]\nname = "a"\n"rider.mass_kg" = 900.0',
     "mass_kg = 900.0 is out of range"),
    ('scenario = "rest_10s"\n[[case]]\nname = "a"\nfault = "drop p=2"', "p = 2 is out of range"),
    ('scenario = "rest_10s"\n[[case]]\nname = "a"\nfault = 3', "fault is a rule as --fault takes it"),
    ('scenario = "rest_10s"\n[axes]\nfault = ["none"]\n[[case]]\nname = "a"',
     "cannot go with [[case]] tables"),
    ('scenario = "rest_10s"\n[axes]\n"controller.params.kp" = [1.0]',
     "[controller] law = 'adaptive_backstepping' takes its parameters as [controller] k1"),
    ('scenario = "rest_10s"\n[axes]\n"controller.law" = ["pd"]\n"controller.params.ki" = [1.0]',
     "unknown parameter [controller.params] 'ki'; its parameters: kp, kd"),
]))
def test_a_bad_matrix_is_refused_in_one_line_before_anything_runs(tmp_path, text, expect):
    path = tmp_path / "m.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=None) as info:
        matrix_mod.load(path)
    assert expect in str(info.value) and "\n" not in str(info.value)
    res = escooter("campaign", path, "--out", tmp_path / "out", "--workers", 1, timeout=120)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and expect in res.stderr, res.stderr
    assert not (tmp_path / "out").exists()


# -- the statistics -------------------------------------------------------------------------

def test_wilson_interval_against_its_closed_forms_and_a_textbook_value():
    z2 = results.Z_95 ** 2
    assert results.wilson(0, 5) == (0.0, pytest.approx(z2 / (5 + z2)))  # 0 of n: [0, z²/(n+z²)]
    assert results.wilson(5, 5) == (pytest.approx(5 / (5 + z2)), 1.0)
    # 1 of 10: 1.79 % .. 40.4 % (Newcombe 1998, Table I, method 3, rounded there to 4 places)
    low, high = results.wilson(1, 10)
    assert low == pytest.approx(0.0179, abs=5e-5) and high == pytest.approx(0.4042, abs=5e-5)
    assert all(math.isnan(v) for v in results.wilson(0, 0))


def test_time_in_fault_counts_each_emergency_episode_to_one_cycle_past_its_last_frame():
    import can_dbc
    from firmware.hal.e2e import frame_crc

    db = can_dbc.default_database()
    watch = job.ReactionWatch(db, 500.0)
    emergency, status = db.get_message_by_name("EMERGENCY"), db.get_message_by_name("MOTOR_L_STATUS")

    def frame(msg, t, good_crc=True, **signals):
        full = {s.name: 0 for s in msg.signals} | signals
        data = bytearray(msg.encode(full, strict=False))
        if "CRC" in full:  # as its sender makes it (or one off: what its receivers reject)
            data[-1] = frame_crc(msg.frame_id, data) ^ (0 if good_crc else 1)
        return can.Message(arbitration_id=msg.frame_id, data=data, timestamp=t, is_extended_id=False)

    for t in (1.0, 1.1, 1.2, 3.0, 3.1):  # two episodes, 100 ms cycle
        watch.on_message_received(frame(emergency, t, FaultCode=1, MasterState=3))
    assert watch.time_in_fault_s(end=3.15) == pytest.approx((1.3 - 1.0) + (3.15 - 3.0))
    for t, faults in ((2.0, 0), (2.002, 8), (2.004, 8), (2.006, 0), (2.008, 4)):
        watch.on_message_received(frame(status, t, Faults=faults))
    # a status frame its receivers would reject (a corrupted one) is no reaction of the slave's
    watch.on_message_received(frame(status, 2.010, good_crc=False, Faults=2))
    assert watch.reactions == [(2.002, "MOTOR_L_STATUS Faults=0x8"), (2.008, "MOTOR_L_STATUS Faults=0x4")]


def test_the_reactions_on_the_debug_ports_are_read_with_their_time(tmp_path):
    (tmp_path / "master.log").write_text(
        "[    0.5025] MASTER CALIBRATE -> BALANCE: gyro offset +0.02 rad/s; torque enabled\n"
        "[    4.5205] MASTER warning SENSOR_LOSS: no PLANT_SENSORS for 22 ms, limit 20 ms\n"
        "[    4.5405] MASTER warning SENSOR_LOSS cleared\n"
        "[    4.6205] MASTER BALANCE -> FAULT: SENSOR_TIMEOUT: no PLANT_SENSORS for 102 ms\n")
    (tmp_path / "hmi.log").write_text("[    1.2000] HMI MOTOR_L lost: no MOTOR_L_HEARTBEAT for 310 ms\n"
                                      "[    1.9000] HMI MOTOR_L alive\n")
    assert job.logged_reactions(tmp_path) == [
        (1.2, "HMI MOTOR_L lost"), (4.5205, "MASTER warning SENSOR_LOSS"),
        (4.6205, "MASTER BALANCE -> FAULT: SENSOR_TIMEOUT")]


def test_a_sensor_gap_is_detected_after_the_dbc_timeout_and_a_permanent_loss_faults_at_the_limit(tmp_path):
    """Time to detect, end to end: a gap of 50 ms is warned of one PLANT_SENSORS timeout after
    its first lost frame; one of 600 ms outlasts the sensor-loss limit (450 ms) and faults."""
    import can_dbc

    timeout = can_dbc.timeout_s(can_dbc.default_database().get_message_by_name("PLANT_SENSORS"), 500.0)
    base = matrix_mod.scenario_mod.load("rest_10s").with_overrides(duration_s=1.0)
    limit = base.master_config().sensor_loss.limit(timeout)
    rows = {}
    for gap in (0.05, 0.6):
        sc = base.with_faults([f"drop message=PLANT_SENSORS start_s=0.2 duration_s={gap}"])
        plan = RunPlan.build(sc, can_dbc.default_database())
        rows[gap] = job.execute(matrix_mod.Run(0, f"gap={gap}", (), 0, plan), str(tmp_path))
    short, long = rows[0.05], rows[0.6]
    # the last frame before the gap came one period earlier; the master ticks a quarter period late
    assert timeout <= short["time_to_detect_s"] <= timeout + 2 * 0.002
    assert short["first_reaction"] == "MASTER warning SENSOR_LOSS" and short["time_in_fault_s"] == 0
    assert short["gap_back_within_s"] == 0.0 and abs(short["gap_pitch_error_deg"]) < 0.2
    assert long["master_fault"] == "SENSOR_TIMEOUT"
    # in FAULT from the limit into the gap to the end of the 1 s run, within the same 2 periods
    assert abs(long["time_in_fault_s"] - (1.0 - 0.2 - limit)) <= 2 * 0.002


# -- whole campaigns ------------------------------------------------------------------------

@pytest.mark.campaign
def test_a_local_campaign_writes_rows_cells_onsets_and_the_map(tiny):
    path, out, res = tiny
    rows = read_rows(out / results.RESULTS_CSV)
    assert [int(r["run"]) for r in rows] == list(range(16)) and not any(r["error"] for r in rows)
    for r in rows:  # each row is its run folder's summary, read back
        summary = json.loads((out / r["folder"] / "summary.json").read_text())
        assert r["verdict"] == summary["verdict"] and r["fell"] == str(summary["fell"]).lower()
        assert int(r["frames_injected"]) == sum(f["injected"] for f in summary["faults"])
        assert float(r["max_abs_pitch_deg"]) == pytest.approx(math.degrees(summary["max_abs_pitch_rad"]),
                                                              abs=1e-6)
        if r["fault.p"] == "0.0":
            assert r["frames_injected"] == "0" and r["time_to_detect_s"] == "" and r["fell"] == "false"
        else:  # half of a 500 Hz message over 1.5 s (calibration included): binomial 99 % bound
            n = summary["faults"][0]["matched"]
            assert abs(int(r["frames_injected"]) - n / 2) < 2.58 * math.sqrt(n / 4)
    # summary.csv: the cells, with falls and the Wilson interval of their rows
    cells = read_rows(out / results.SUMMARY_CSV)
    assert len(cells) == 4
    for c in cells:
        mine = [r for r in rows if (r["fault.p"], r["fault.message"]) == (c["fault.p"], c["fault.message"])]
        falls = sum(r["fell"] == "true" for r in mine)
        assert (int(c["runs"]), int(c["falls"])) == (4, falls)
        assert float(c["fall_rate_high"]) == pytest.approx(results.wilson(falls, 4)[1], abs=1e-6)
    # the onset lines say, per message, where it starts to fall, as the rows do
    for message in ("PLANT_SENSORS", "MASTER_TORQUE_CMD_L"):
        falling = [p for p in ("0.0", "0.5") if any(r["fell"] == "true" for r in rows
                                                    if (r["fault.p"], r["fault.message"]) == (p, message))]
        line = next(text for text in res.stdout.splitlines() if f"fault.message = {message}:" in text)
        if falling:
            assert f"falls from fault.p = {falling[0]}" in line
        else:
            assert "never falls up to fault.p = 0.5" in line
    assert (out / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert res.stdout.splitlines()[-1].startswith("campaign: 16 runs (16 now, 0 kept)")


@pytest.mark.campaign
def test_an_interrupted_campaign_resumes_without_redoing_finished_runs(tiny, tmp_path):
    path, reference, _ = tiny
    out = tmp_path / "out"
    proc = subprocess.Popen(escooter_cmd("campaign", path, "--out", out, "--workers", "1"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    with reap(proc):
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            csv_path = out / results.RESULTS_CSV
            if csv_path.exists() and len(csv_path.read_text().splitlines()) >= 1 + 3:
                break
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole group, workers too
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    first = read_rows(out / results.RESULTS_CSV)
    assert 3 <= len(first) < 16 and "the same command finishes the campaign" in err
    res = escooter("campaign", path, "--out", out, "--workers", 2, timeout=600)
    assert res.returncode == 0, res.stderr
    assert f"resuming: {len(first)} of 16 runs finished before, kept" in res.stderr
    assert f"({16 - len(first)} now, {len(first)} kept)" in res.stdout.splitlines()[-1]
    final = read_rows(out / results.RESULTS_CSV)
    by_run = {r["run"]: r for r in final}
    for r in first:  # kept as they were: the same worker and wall time, so not run again
        assert by_run[r["run"]] == r
    assert without_wall(final) == without_wall(read_rows(reference / results.RESULTS_CSV))


@pytest.mark.campaign
def test_a_crashing_run_is_a_row_with_its_error_and_is_tried_again_next_time(tiny, tmp_path, monkeypatch):
    path, reference, _ = tiny
    m = matrix_mod.load(path)
    real = job.run_lockstep

    def crash_on_seed_2(plan, *args, **kwargs):
        if plan.scenario.seed == 2:
            raise RuntimeError("boom in the run")
        return real(plan, *args, **kwargs)

    monkeypatch.setattr(job, "run_lockstep", crash_on_seed_2)
    with engine.cluster(2, processes=False) as client:  # threads: the patch reaches the workers
        outcome = driver.run(m, tmp_path / "out", client)
    failed = [r for r in outcome.rows if r["error"]]
    assert len(outcome.rows) == 16 and {r["seed"] for r in failed} == {"2"} and len(failed) == 4
    assert all(r["error"] == "RuntimeError: boom in the run" for r in failed)
    assert sum(c.errors for c in outcome.cells) == 4 and all(c.runs == 3 for c in outcome.cells)
    monkeypatch.setattr(job, "run_lockstep", real)
    with engine.cluster(2, processes=False) as client:
        again = driver.run(m, tmp_path / "out", client)
    assert (again.ran, again.kept) == (4, 12) and not again.errors
    assert without_wall(again.rows) == without_wall(read_rows(reference / results.RESULTS_CSV))


def scheduler_address(sched_file, scheduler, timeout):
    """The address a `dask scheduler` wrote to its file. Dask writes the file in place, not
    atomically: the file exists empty for a moment, so wait until it parses, not until it exists."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and scheduler.poll() is None:
        try:
            return json.loads(sched_file.read_text())["address"]
        except (FileNotFoundError, json.JSONDecodeError, KeyError):
            time.sleep(0.1)
    pytest.fail(f"the Dask scheduler wrote no address to {sched_file} in {timeout} s "
                f"(exit status {scheduler.poll()})")


@pytest.mark.campaign
def test_the_same_campaign_on_a_loopback_dask_cluster_gives_the_same_results(tiny, tmp_path):
    path, reference, _ = tiny
    sched_file = tmp_path / "scheduler.json"
    dask = Path(sys.executable).with_name("dask")
    scheduler = subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                  "--no-dashboard", "--dashboard-address", "127.0.0.1:0",
                                  "--scheduler-file", str(sched_file)],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                 start_new_session=True)
    with reap(scheduler):
        address = scheduler_address(sched_file, scheduler, timeout=60)
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen([str(dask), "worker", address, "--host", "127.0.0.1",
                                   "--nworkers", "2", "--nthreads", "1", "--no-dashboard"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  start_new_session=True)
        with reap(worker):
            res = escooter("campaign", path, "--out", tmp_path / "remote", "--scheduler", address,
                           timeout=600)
            assert res.returncode == 0, res.stderr
    assert f"on {address}" in res.stderr
    remote = read_rows(tmp_path / "remote" / results.RESULTS_CSV)
    assert without_wall(remote) == without_wall(read_rows(reference / results.RESULTS_CSV))
    assert {r["worker"].rsplit(":", 1)[1] for r in remote} != {str(os.getpid())}


@pytest.mark.campaign
def test_refusals_are_one_line_and_exit_2(tiny, tmp_path):
    path, reference, _ = tiny
    other = tmp_path / "other.toml"
    other.write_text(TINY.format(seeds=1))
    res = escooter("campaign", other, "--out", reference, timeout=120)
    assert res.returncode == 2 and "holds a campaign of another matrix" in res.stderr
    res = escooter("campaign", path, "--workers", 2, "--scheduler", "tcp://127.0.0.1:1", "--out",
                   tmp_path / "a", timeout=120)
    assert res.returncode == 2 and "give one of them" in res.stderr and not (tmp_path / "a").exists()
    res = escooter("campaign", path, "--scheduler", "tcp://127.0.0.1:1", "--out", tmp_path / "b", timeout=120)
    assert res.returncode == 2 and res.stderr.strip().splitlines()[-1].startswith(
        "escooter-sil campaign: error: cannot reach the Dask scheduler at tcp://127.0.0.1:1"), res.stderr
    (tmp_path / "c").write_text("x")
    res = escooter("campaign", path, "--out", tmp_path / "c", timeout=120)
    assert res.returncode == 2 and "is a file, not a folder" in res.stderr


@pytest.mark.campaign
def test_drop_sweep_completes_and_says_per_message_where_the_scooter_starts_to_fall(tmp_path):
    """The shipped campaign, whole: 90 runs of 10.5 s. Up to 40 % loss of any one of the three
    control-critical messages the scooter stands (before the fix of the acceleration
    compensation over missed samples, 20 % sensor loss fell in 5 of 5 seeds), and the pitch
    excursion grows with the sensor loss: the loss reaches the controller. At 50 % status loss
    the master may time the status out (1 of 5 seeds): after 3 or more losses in a row the E2E
    counter check rejects the next good frame too, so a gap outlasts the 50 ms timeout."""
    out = tmp_path / "drop"
    res = escooter("campaign", "drop_sweep", "--out", out, "--workers", 2, timeout=1800)
    assert res.returncode == 0, res.stderr
    rows = read_rows(out / results.RESULTS_CSV)
    assert len(rows) == 90 and not any(r["error"] for r in rows)
    onsets = [line for line in res.stdout.splitlines() if line.startswith("fault.message = ")]
    assert len(onsets) == 3
    for message in ("PLANT_SENSORS", "MASTER_TORQUE_CMD_L", "MOTOR_L_STATUS"):
        mine = [r for r in rows if r["fault.message"] == message]
        falling = sorted({float(r["fault.p"]) for r in mine if r["fell"] == "true"})
        line = next(onset for onset in onsets if f"= {message}:" in onset)
        assert line.endswith("never falls up to fault.p = 0.5") if not falling else \
            f"falls from fault.p = {falling[0]}" in line
        assert all(p > 0.4 for p in falling), f"{message}: fell at p = {falling}"
        for r in (r for r in mine if r["fell"] == "true"):  # only by the status timeout
            assert (message, r["master_fault"]) == ("MOTOR_L_STATUS", "MOTOR_TIMEOUT"), r

    def median_pitch(p):
        return statistics.median(float(r["max_abs_pitch_deg"]) for r in rows
                                 if r["fault.message"] == "PLANT_SENSORS" and r["fault.p"] == p)
    # measured 0.23 deg without loss and 0.48 deg at 50 %: more than 1.5x apart
    assert median_pitch("0.5") > 1.5 * median_pitch("0.0")
    assert (out / "map.png").exists() and (out / results.SUMMARY_CSV).exists()


@pytest.mark.slow
def test_a_run_that_never_released_is_counted_stopped_not_stayed_up(tmp_path):
    """All sensor frames lost from the start: the master never leaves calibration, the run
    stops. Neither a fall nor a scooter that stayed up: the fall rate leaves it out."""
    path = tmp_path / "m.toml"
    path.write_text('scenario = "rest_10s"\nseeds = 1\n[fault]\nkind = "drop"\n'
                    'message = "PLANT_SENSORS"\n[axes]\nduration_s = [1.0]\n"fault.p" = [0.0, 1.0]\n')
    m = matrix_mod.load(path)
    with engine.cluster(1, processes=False) as client:
        outcome = driver.run(m, tmp_path / "out", client)
    fine, blind = outcome.cells
    assert (fine.runs, fine.falls, fine.stopped) == (1, 0, 0)
    assert (blind.runs, blind.falls, blind.stopped) == (0, 0, 1)
    assert outcome.rows[1]["verdict"] == "stopped"
    lines = table.format_table(m, outcome.cells).splitlines()
    assert lines[-1].split()[-2:] == ["1", "0"]  # stopped 1, errors 0


def test_a_bus_campaign_reports_overruns_late_frames_and_torque_latency_per_cell(tmp_path):
    """The same second of riding at 1 Mbit/s and at 125 kbit/s (a vehicle load of 208 %)."""
    path = tmp_path / "m.toml"
    path.write_text('scenario = "rest_10s"\nseeds = 1\n[axes]\nduration_s = [1.0]\n'
                    '"bus.bitrate" = [1000000, 125000]\nfault = ["none", "bit_error p=0.01"]\n'
                    '[map]\nx = "bus.bitrate"\ny = "fault"\n')
    m = matrix_mod.load(path)
    with engine.cluster(1, processes=False) as client:
        outcome = driver.run(m, tmp_path / "out", client)
    fast, fast_noise, slow, _ = outcome.cells
    # 1 Mbit/s: no frame waits past its deadline; a torque command's longest response within
    # the analysis (dbc --timing: R = 0.305 ms for MASTER_TORQUE_CMD_L, 0.400 ms for _R)
    assert fast.tx_overruns == (0,) and fast.frames_late == (0,) and fast.bus_offs == (0,)
    assert 0.09 < fast.worst_torque_latency <= 0.400
    # bit errors: frames sent again, later, but nobody goes bus-off at 1 in 100
    assert fast_noise.worst_torque_latency > fast.worst_torque_latency
    assert fast_noise.bus_offs == (0,)
    # 125 kbit/s cannot carry the frames: every torque command is late, many overrun
    assert slow.tx_overruns[0] > 100 and slow.frames_late[0] > 100
    head = table.format_table(m, outcome.cells).splitlines()[0]
    assert "overruns/run" in head and "bus-offs/run" in head
    assert float(slow.row()["mean_tx_overruns"]) == slow.tx_overruns[0]  # summary.csv's
    # the onsets name the first bitrate with a late frame, with its counts
    # the onsets name, per fault, the first bitrate with a late frame, from the fastest down
    quiet, noisy = results.onsets(m, outcome.cells)
    assert quiet.startswith("duration_s = 1.0, fault = none: never falls up to bus.bitrate = 125000; "
                            "frames late from bus.bitrate = 125000 (")
    assert noisy.startswith("duration_s = 1.0, fault = bit_error p=0.01: ")


def test_a_results_file_of_other_columns_is_refused_not_silently_redone(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(TINY.format(seeds=1))
    m = matrix_mod.load(path)
    out = tmp_path / "out"
    driver.open_folder(m, out)
    # an earlier version's results.csv: one column fewer; its rows must not be dropped unasked
    old = [c for c in results.columns(m) if c != "tx_overruns"]
    (out / results.RESULTS_CSV).write_text(",".join(old) + "\n0,cell\n")
    with pytest.raises(driver.CampaignError, match="has other columns") as info:
        driver.open_folder(m, out)
    assert "\n" not in str(info.value)
    assert (out / results.RESULTS_CSV).read_text().startswith(",".join(old))
