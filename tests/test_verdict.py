"""The verdict belongs to the firmware: what the physics does when a board dies or a frame is
lost, the boards' own account of it, and the verdict and exit status of a run (lockstep)."""

from __future__ import annotations

import subprocess
from types import SimpleNamespace

import can
import numpy as np
import pytest

import can_dbc
from hil import scenarios as sm
from hil.evidence.verdict import FELL, HOST_OVERRUN, STAYED_UP, STOPPED, decide, describe, tightest_timeouts
from hil.running.lockstep import run_lockstep
from hil.running.plan import RunPlan
from hil.running.realtime.protocol import TimeoutLimitReport
from hil.running.realtime.report import host_overruns
from tests.cli import escooter, escooter_cmd, read_summary
from tests.conftest import RunResult

DB = can_dbc.default_database()
T = 0.002
DRIVE_TIMEOUT_S = can_dbc.timeout_s(DB.get_message_by_name("MOTOR_L_DRIVE"), 500.0)


def kill_scenario(tmp_path, board: str, t_s: float = 1.0):
    path = tmp_path / f"kill_{board}.toml"
    # 4.5 s: with no torque from 1 s, the balanced scooter falls at about 3.1 s
    path.write_text(f"duration_s = 4.5\nseed = 5\n[initial]\ntheta_rad = 0.02\n"
                    f"[[kill]]\nboard = '{board}'\nt_s = {t_s}\n")
    return sm.load(path)


def last_frame_time(log, name: str) -> float:
    frame_id = DB.get_message_by_name(name).frame_id
    with can.LogReader(str(log)) as reader:
        return max(m.timestamp for m in reader if m.arbitration_id == frame_id)


def test_killed_motor_board_coasts_after_its_power_stage_timeout(tmp_path):
    out = tmp_path / "run"
    summary = run_lockstep(RunPlan.build(kill_scenario(tmp_path, "motor-left"), DB), out)
    r = RunResult(out, summary)
    t, c_l, c_r = r["t"], r["C_L"], r["C_R"]
    assert [(k["kill"], k["t_s"]) for k in summary["injected_faults"]] == [("motor-left", 1.0)]
    # The board's last drive frame (board time) in plant time: the setpoint it carried is
    # held by the power stage until its watchdog (the DBC's 10 cycles, 20 ms), then coasting.
    t_last = last_frame_time(out / "bus.log", "MOTOR_L_DRIVE") - summary["release_time_s"]
    assert 1.0 - T <= t_last < 1.0
    assert DRIVE_TIMEOUT_S == pytest.approx(0.020)
    cut = t_last + DRIVE_TIMEOUT_S
    assert np.all(c_l[t >= cut - 1e-9] == 0.0)
    holding = (t > t_last) & (t < cut - 1e-9)
    assert holding.sum() == 10 and np.all(c_l[holding] != 0.0)  # physics, not a harness hold
    assert "MOTOR_L power stage: no MOTOR_L_DRIVE for 20 ms, gates off" in (
        out / "logs" / "plant.log").read_text()
    # The rest is the firmware's: no MOTOR_L_STATUS for 50 ms -> FAULT, EMERGENCY, the right
    # wheel lets go too, and with no torque at all the scooter falls.
    master_log = (out / "logs" / "master.log").read_text()
    assert "BALANCE -> FAULT: MOTOR_TIMEOUT: no MOTOR_L_STATUS for 52 ms, limit 50 ms" in master_log
    assert "killed by the scenario" in (out / "logs" / "motor-left.log").read_text()
    assert summary["master_fault"] == "MOTOR_TIMEOUT"
    assert np.all(c_r[t >= t_last + 0.06] == 0.0)
    assert summary["fell"] and summary["verdict"] == FELL


class LoseOneFrame(can.BusABC):
    """A board's bus that loses (or corrupts) the first frame of one ID it sends after t0: the
    frame never reaches the wire as sent, so no receiver sees the original."""

    def __init__(self, inner, frame_id: int, t0: float, corrupt: bool):
        self.inner, self.frame_id, self.t0, self.corrupt = inner, frame_id, t0, corrupt
        self.hit: float | None = None
        self.channel_info = "lose-one-frame"
        super().__init__(channel=inner.channel)

    def send(self, msg, timeout=None):
        if self.hit is None and msg.arbitration_id == self.frame_id and msg.timestamp >= self.t0:
            self.hit = msg.timestamp
            if not self.corrupt:
                return
            data = bytearray(msg.data)
            data[0] ^= 0x10
            msg = can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False,
                              timestamp=msg.timestamp)
        self.inner.send(msg, timeout)

    def drain(self):
        return self.inner.drain()

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), True

    def shutdown(self):
        super().shutdown()
        self.inner.shutdown()


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory):
    out = tmp_path_factory.mktemp("undisturbed")
    sc = sm.load("start_2p3deg").with_overrides(duration_s=1.0)
    return sc, RunResult(out, run_lockstep(RunPlan.build(sc, DB), out))


@pytest.mark.parametrize("corrupt", [False, True], ids=["dropped", "corrupted"])
def test_lost_motor_status_does_not_change_the_torque_the_plant_applies(tmp_path, undisturbed, corrupt):
    sc, ref = undisturbed
    status_id = DB.get_message_by_name("MOTOR_L_STATUS").frame_id
    t0 = ref.summary["release_time_s"] + 0.5  # mid-balance, torque far from zero
    edges = {}

    def edge(name, bus):
        if name != "motor-left":
            return bus
        edges[name] = LoseOneFrame(bus, status_id, t0, corrupt)
        return edges[name]

    out = tmp_path / "run"
    run = RunResult(out, run_lockstep(RunPlan.build(sc, DB), out, edge=edge))
    hit = edges["motor-left"].hit - ref.summary["release_time_s"]  # the lost status, plant time
    # Every row up to the plant's tick after the loss, when the period in which the status went
    # missing has been integrated, is bit-identical: the plant never used the status.
    same = ref["t"] <= hit + T / 2 + 1e-9
    assert same.sum() > 200 and abs(ref["C_L"][same][-1]) > 0.1
    for col in ("C_L", "C_R", "theta", "theta_dot", "x_dot"):
        assert np.array_equal(run[col][same], ref[col][same]), col
    master = run.summary
    if corrupt:  # the master saw it and refused it
        assert master["rejected_frames"]["master"] == 1
    else:  # the master saw a gap in the counter
        assert master["lost_frames"]["master"] == 1
    assert master["verdict"] == STAYED_UP


@pytest.mark.slow
def test_lockstep_run_writes_board_logs_and_its_verdict_is_its_exit_status(tmp_path):
    out = tmp_path / "run"
    scenario = kill_scenario(tmp_path, "master", 0.5)
    res = escooter("run", "--lockstep", "--scenario", scenario.path, "--out", out, timeout=300)
    # The master dies: both slaves lose their commands (20 ms), ramp down, the scooter falls.
    assert res.returncode == 1, res.stderr
    last = res.stdout.strip().splitlines()[-1]
    assert last.startswith("verdict: fell at t = "), last
    for board in ("motor-left", "motor-right"):
        text = (out / "logs" / f"{board}.log").read_text()
        assert "RUNNING -> FAULT: no MASTER_TORQUE_CMD_" in text
        assert "limit 20 ms; setpoint ramps down" in text
    assert (out / "logs" / "master.log").read_text().count("killed by the scenario") == 1


# -- the verdict and what counts as a host overrun -----------------------------------------

def test_tightest_timeout_per_board_comes_from_the_dbc():
    limits = tightest_timeouts(DB, 500.0)
    # Every control-loop board touches a 10-cycle (20 ms) timeout: the master receives
    # PLANT_SENSORS and sends the torque commands, the slaves receive those and send their
    # drive frames, the plant sends the sensors and receives the drive frames.
    assert {n: round(lim.timeout_s, 6) for n, lim in limits.items()} == {
        "MASTER": 0.02, "MOTOR_L": 0.02, "MOTOR_R": 0.02, "PLANT": 0.02, "HMI": 0.3}
    assert limits["MASTER"].message == "PLANT_SENSORS"
    # A gap longer than the timeout minus one period can make a watchdog expire: firmware time
    # moves in whole periods.
    assert limits["MASTER"].overrun_gap_s(T) == pytest.approx(0.018)
    assert tightest_timeouts(DB, 100.0)["MASTER"].timeout_s == pytest.approx(0.1)


def test_host_overruns_are_judged_up_to_the_scenario_end():
    limit = TimeoutLimitReport("PLANT_SENSORS", timeout_ms=20.0, overrun_gap_ms=18.0)
    reports = {  # the two fields of a node's report (hil.running.realtime.protocol.NodeReport) it reads
        "master": SimpleNamespace(timeout_limit=limit,
                                  host=SimpleNamespace(overruns=[{"at_s": 1.774, "gap_ms": 42.0}])),
        "plant": SimpleNamespace(timeout_limit=limit, host=SimpleNamespace(
            overruns=[{"at_s": 0.2, "gap_ms": 25.0}, {"at_s": 9.0, "gap_ms": 90.0}])),
        "hmi": None,  # killed: no report
    }
    found = host_overruns(reports, release_time_s=0.504, duration_s=5.0)
    # Longest first; the one during calibration counts (t < 0), the one after the end does not.
    assert [(o["board"], o["gap_ms"]) for o in found] == [("master", 42.0), ("plant", 25.0)]
    assert found[0]["t_s"] == pytest.approx(1.27)
    summary = {"verdict": decide(True, True, found), "host_overruns": found,
               "master_fault": "SENSOR_TIMEOUT", "master_state": "FAULT"}
    assert summary["verdict"] == HOST_OVERRUN  # even though the scooter fell
    assert describe(summary) == (
        "verdict: host overrun: master not scheduled for 42 ms at t = 1.27 s; PLANT_SENSORS times "
        "out after 20 ms (+1 more); the firmware cannot be judged; master FAULT SENSOR_TIMEOUT")
    assert decide(False, False, []) == STOPPED and decide(True, False, []) == STAYED_UP


def test_the_verdict_says_when_every_host_overrun_came_before_the_external_board_joined():
    # The user's program took a core from the boards while it started (chrt -f 10 from its
    # first import): the overrun is the host's, and the last line says it was that start-up.
    overrun = {"board": "motor-left", "gap_ms": 55.0, "at_s": 1.2, "t_s": None,
               "message": "MASTER_TORQUE_CMD_L", "timeout_ms": 20.0}
    summary = {"verdict": HOST_OVERRUN, "host_overruns": [overrun],
               "external_boards": {"master": {"first_valid_frame_s": 1.9}}}
    assert describe(summary) == (
        "verdict: host overrun: motor-left not scheduled for 55 ms at 1.20 s after the start (before "
        "release); MASTER_TORQUE_CMD_L times out after 20 ms; the firmware cannot be judged; every "
        "host overrun came before the external master's first valid frame (1.90 s after the start): "
        "its start-up held the boards off (docs/external-board.md, on one host)")
    # One overrun after it joined: the ride itself was held off, and nothing is said of start-up.
    later = dict(overrun, at_s=4.0, gap_ms=30.0)
    assert "start-up" not in describe(dict(summary, host_overruns=[overrun, later]))
    # No external board, or one that never sent a valid frame: nothing to say either.
    assert "start-up" not in describe(dict(summary, external_boards={}))
    never = {"master": {"first_valid_frame_s": None}}
    assert "start-up" not in describe(dict(summary, external_boards=never))


def test_the_last_line_names_every_receive_error():
    summary = {"verdict": STAYED_UP, "receive_errors": {"master": {"undecodable": 0, "wrong_dlc": 3},
                                                        "hmi": {"undecodable": 1}},
               "frames_not_recorded": {"PLANT_SENSORS": 2, "MOTOR_L_STATUS": 1}}
    assert describe(summary) == ("verdict: stayed up; 3 frames with a wrong DLC at master, "
                                 "1 undecodable datagram at hmi, 3 frames sent but not recorded in bus.log")


@pytest.mark.slow
def test_sigterm_stops_a_lockstep_run_with_its_summary(tmp_path):
    import signal
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen(escooter_cmd("run", "--lockstep", "--scenario", "rest_10s", "--duration",
                                         "600", "--out", out),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "states.csv").exists() or (out / "states.csv").stat().st_size < 10_000:
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        stdout, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 143
    summary = read_summary(out)
    assert summary["verdict"] == STOPPED and summary["stopped_because"] == "terminated (SIGTERM)"
    assert stdout.strip().splitlines()[-1] == "verdict: stopped: terminated (SIGTERM)"
    assert summary["frames_by_message"]["PLANT_SENSORS"] > 100
