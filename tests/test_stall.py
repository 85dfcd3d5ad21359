"""The stall fault: a board's periodic task held up (a long interrupt, a CPU overload), in
lockstep and in real time, on record and judged as the firmware's test, never the host's."""

from __future__ import annotations

import can
import pytest

import can_dbc
from hil import api as sil
from hil.canbus.frames import frame_time, worst_case_bits
from hil.errors import ScenarioError
from tests.cli import read_summary, refused, run_cmd, short_run, udp_bus
from tests.processes import READY_WAIT_S, Proc, wait_gone

DB = can_dbc.default_database()
T = 0.002  # the control period at 500 Hz
MASTER_PHASE = 0.25  # the master ticks a quarter period after the plant (hil.running.lockstep)
TORQUE_L = DB.get_message_by_name("MASTER_TORQUE_CMD_L").frame_id
# The motor slaves' timeout on the torque commands: the DBC's SilTimeoutCycles, 10 x 2 ms.
COMMAND_TIMEOUT_S = can_dbc.timeout_s(DB.get_message_by_name("MASTER_TORQUE_CMD_L"), 500.0)


def torque_times(result) -> list[float]:
    with can.LogReader(str(result.out / "bus.log")) as reader:
        return [m.timestamp for m in reader if m.arbitration_id == TORQUE_L]


def stalled_master(tmp_path, ms: float):
    return sil.run("rest_10s", [f"stall board=master start_s=1 duration_ms={ms}"], duration_s=1.5,
                   out=tmp_path / f"stall{ms:g}")


def test_a_stalled_master_runs_no_tick_inside_the_window_and_the_slaves_time_it_out(tmp_path):
    result = stalled_master(tmp_path, 40)
    release = result.summary["release_time_s"]
    # The first master tick inside the window (1 s after release) is where the stall begins.
    begins = (int((release + 1.0) / T - MASTER_PHASE - 1e-9) + 1 + MASTER_PHASE) * T
    assert result.fault_events == [f"{begins:.6f} rule 1 master task stall 40.000 ms"]
    times = torque_times(result)
    inside = [t for t in times if begins - 1e-9 <= t < begins + 0.040 - 1e-9]
    assert inside == []  # 20 ticks not run, so 20 commands not sent
    before = max(t for t in times if t < begins)
    after = min(t for t in times if t >= begins)
    # the first tick from the window's end, 20 ticks + 1 later; bus.log has each at its end of
    # frame, which its stuff bits move by at most the span of a 4-byte frame's length (16 bits)
    span = (worst_case_bits(4) - frame_time(TORQUE_L, bytes([0x55] * 4)).total + 1) * 1e-6
    assert after - before == pytest.approx(0.040 + T, abs=span)
    # The motor slave saw its commands stop for longer than their timeout: its reaction, logged.
    log = result.log("motor-left")
    assert f"no MASTER_TORQUE_CMD_L for 22 ms, limit {COMMAND_TIMEOUT_S * 1e3:.0f} ms" in log
    assert "task held up by the scenario (fault 1" in result.log("master")
    assert result.faults == [{"rule": 1, "fault": "stall board=master start_s=1 duration_ms=40",
                              "matched": 1, "injected": 1, "first_at_s": pytest.approx(begins)}]
    assert result.verdict == "stayed up"


def test_a_stall_shorter_than_the_command_timeout_goes_unnoticed_by_the_slaves(tmp_path):
    result = stalled_master(tmp_path, 10)  # 5 ticks, well inside the 20 ms the slaves allow
    assert "FAULT" not in result.log("motor-left")
    assert len(result.fault_events) == 1 and result.verdict == "stayed up"


@pytest.mark.parametrize("text,says", [
    ("stall board=plant start_s=1 duration_ms=40", "the plant is the world, not a board's task"),
    ("stall board=master start_s=1", "a stall fault needs duration_ms"),
    ("stall start_s=1 duration_ms=40", "a stall fault needs board"),
    ("stall board=master start_s=1 duration_ms=40 message=PLANT_SENSORS", "message not allowed"),
])
def test_a_stall_that_cannot_happen_is_refused(text, says):
    with pytest.raises(ScenarioError, match=says):
        sil.run("rest_10s", [text], duration_s=0.2)


def test_a_refused_stall_is_one_line_and_exit_2(tmp_path):
    refused(short_run(tmp_path / "r", "--fault", "stall board=plant start_s=1 duration_ms=5"),
            "the plant is the world")
    assert not (tmp_path / "r").exists()


@pytest.mark.realtime
def test_a_stall_in_real_time_is_the_faults_doing_not_a_host_overrun(tmp_path, reaper):
    # 60 ms without a tick: three times what the master's frames' timeouts allow, so as a host
    # stall it would be a host overrun; injected, it is the scenario's, on record.
    out = tmp_path / "run"
    run = Proc(run_cmd(out, udp_bus(), "--scenario", "rest_10s", "--duration", "2.5",
                       "--fault", "stall board=master start_s=1 duration_ms=60"))
    try:
        rc = run.proc.wait(READY_WAIT_S + 60)
    finally:
        run.proc.kill()
    s = read_summary(out)
    ours = [o for o in s["host_overruns"] if o["board"] == "master" and o["gap_ms"] >= 55]
    assert ours == [], s["host_overruns"]  # the stall's gap is not the host's
    assert s["faults"][0]["injected"] == 1
    line = (out / "faults.log").read_text().splitlines()
    assert len(line) == 1 and line[0].endswith(" rule 1 master task stall 60.000 ms"), line
    t = float(line[0].split()[0])
    assert t == pytest.approx(s["release_time_s"] + 1.0, abs=T)  # the first release in the window
    assert "task held up by the scenario" in (out / "logs" / "master.log").read_text()
    assert "no MASTER_TORQUE_CMD_L for" in (out / "logs" / "motor-left.log").read_text()
    if s["verdict"] != "host overrun":  # a busy host's own stalls would say more
        assert rc == 0 and s["verdict"] == "stayed up", s["stopped_because"]
    assert wait_gone(reaper, 10) == []
