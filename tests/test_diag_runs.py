"""Diagnostics in whole runs: the fault memory read through UDS after the ride, in lockstep and
in real time, kept across runs in --nvm; [[diag]] requests; a calibration write the balance uses;
a tester driving udsoncan's client while a real-time run goes on."""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

import can_dbc
from hil import api as sil
from hil import scenarios as scenario_mod
from hil.diag.bus import BusTester
from hil.diag.client import DiagError
from hil.diag.requests import DiagRequest, perform
from hil.running.realtime.host import GUEST_PRIORITY, use_normal_scheduling, use_scheduling
from hil.transport.spec import parse_spec
from tests.cli import escooter, read_summary, run_cmd, udp_bus
from tests.processes import reap

DB = can_dbc.load()
KILL = "kill board=motor-left start_s=3 restart_at_s=4"
# MOTOR_L_STATUS's timeout: SilTimeoutCycles x the control period (the master's watchdog)
STATUS_TIMEOUT_S = can_dbc.timeout_s(DB.get_message_by_name("MOTOR_L_STATUS"), 500.0)
#: the HMI's heartbeat drop below opens 2 s after the release, which is at board time 0 or later
WINDOW_OPENS_S = 2.0


def diag_steps(*steps: tuple[float, str, str]) -> str:
    return "".join(f'[[diag]]\nt_s = {t}\nboard = "{b}"\nrequest = "{r}"\n' for t, b, r in steps)


def test_a_killed_motors_dtc_is_read_after_the_fall_and_the_next_run_starts_with_it(tmp_path):
    nvm = tmp_path / "nvm"
    first = sil.run("default", [KILL], nvm=nvm, out=tmp_path / "a")
    assert first.fell and first.master_fault == "MOTOR_TIMEOUT"
    dtc, = first.dtcs("master")
    assert (dtc["dtc"], dtc["name"], dtc["confirmed"], dtc["occurrences"], dtc["aging"]) == (
        "C1002-00", "MOTOR_TIMEOUT", True, 1, 0)
    snap = dtc["snapshot"]
    # its watchdog runs out one timeout after the last status before the kill (one period of
    # the master's schedule either side)
    assert snap["ride_time_s"] == pytest.approx(3.0 + STATUS_TIMEOUT_S, abs=0.004)
    assert snap["pitch_deg"] is not None and snap["speed_m_s"] is not None and snap["torque_nm"] is not None
    assert (nvm / "master.nvm").is_file() and (nvm / "hmi.nvm").is_file()
    # the next run, on the same NVM: the DTC is there from its power-up, one cycle older
    scenario = tmp_path / "again.toml"
    scenario.write_text('name = "again"\nduration_s = 0.5\n' + diag_steps((0.0, "master", "read-dtc")))
    second = sil.run(scenario, nvm=nvm, out=tmp_path / "b")
    at_start, = second.summary["diag"][0]["dtcs"]
    assert at_start["name"] == "MOTOR_TIMEOUT" and at_start["aging"] == 1 and at_start["confirmed"]
    assert "testFailed" not in at_start["status_bits"]  # not failed in this operation cycle
    assert "ride_time_s" not in at_start["snapshot"]  # its time is the first run's clock
    assert second.dtcs("master")[0]["occurrences"] == 1


def test_a_killed_boards_memory_survives_its_restart_one_cycle_older(tmp_path):
    r = sil.run("default", ["drop message=MOTOR_R_HEARTBEAT board=hmi start_s=0.5 duration_s=0.5",
                            "kill board=hmi start_s=1.5 restart_at_s=2"], duration_s=3, out=tmp_path / "r")
    dtc, = r.dtcs("hmi")
    assert dtc["name"] == "LOST_COMMUNICATION_MOTOR_R" and dtc["aging"] == 1 and dtc["confirmed"]
    assert "powered up again" in r.log("hmi")


def test_a_corrupted_nvm_is_refused_in_one_line_before_the_run(tmp_path):
    nvm = tmp_path / "nvm"
    sil.run("rest_10s", duration_s=0.2, nvm=nvm, out=tmp_path / "a")
    page = nvm / "master.nvm"
    page.write_text(page.read_text().replace("{", "[", 1))
    before = page.read_bytes()
    res = escooter("run", "--lockstep", "--scenario", "rest_10s", "--duration", "0.2",
                   "--nvm", nvm, "--out", tmp_path / "b")
    assert res.returncode == 2 and res.stderr.strip().splitlines()[-1] == (
        f"escooter-sil run: error: NVM of master: {page}: its CRC-32 fails: the file is corrupted "
        "(delete it to start with a blank memory)"), res.stderr
    assert page.read_bytes() == before and not (tmp_path / "b").exists()


def test_a_gain_needs_security_access_and_once_written_the_balance_uses_it(tmp_path):
    def ride(k1: float):
        path = tmp_path / f"k1_{k1:g}.toml"
        path.write_text('name = "gain"\nduration_s = 3.0\n' + diag_steps(
            (1.0, "master", "session extended"), (1.0, "master", "write gain_k1 10"),
            (1.0, "master", "unlock"), (1.0, "master", f"write gain_k1 {k1:g}"),
            (1.1, "master", "read gain_k1")))
        return sil.run(path, out=tmp_path / f"k1_{k1:g}")

    same, changed = ride(15), ride(10)  # 15: the default, written back as it was
    answers = [(a["request"], a["ok"], a.get("nrc")) for a in changed.summary["diag"]]
    assert answers == [("session extended", True, None), ("write gain_k1 10", False, "0x33"),
                       ("unlock", True, None), ("write gain_k1 10", True, None),
                       ("read gain_k1", True, None)]
    assert changed.summary["diag"][-1]["value"] == 10.0
    written_at = changed.summary["diag"][3]["answered_at_s"]
    a, b = same.states, changed.states
    before, after = a["t"] < written_at - 0.01, a["t"] > written_at + 0.1
    assert np.array_equal(a["C_L"][before], b["C_L"][before])  # the same ride until the write
    # then the law is another: e1's weight in C_theta goes from 1 + c1 - 15^2 to 1 + c1 - 10^2
    assert np.abs(a["C_L"][after] - b["C_L"][after]).max() > 0.05
    assert "calibration gain_k1 = 10 written by a tester" in changed.log("master")


@pytest.mark.realtime
def test_in_real_time_the_killed_motors_dtc_is_read_after_the_fall_and_kept_in_nvm(tmp_path, reaper):
    nvm, out = tmp_path / "nvm", tmp_path / "rt"
    scenario = tmp_path / "rt.toml"  # the default ride, with a tester's requests after the fall
    scenario.write_text(scenario_mod.SHIPPED.joinpath("default.toml").read_text(encoding="utf-8")
                        + "\n" + diag_steps((4.5, "hmi", "reset"), (5.0, "hmi", "read software_version"),
                                             (5.0, "master", "read master_state")))
    # The HMI's memory is a file of the run: killed and started again, it reads it back; an
    # ECUReset after the fall (the ECUs are still up) is one more power cycle.
    hmi_kill = ["--fault", "drop message=MOTOR_R_HEARTBEAT board=hmi start_s=1.5 duration_s=0.5",
                "--fault", "kill board=hmi start_s=2.6 restart_at_s=3"]
    res = subprocess.run(run_cmd(out, udp_bus(), "--scenario", scenario, "--fault", KILL, *hmi_kill,
                                 "--nvm", nvm), capture_output=True, text=True, timeout=240)
    summary = read_summary(out)
    assert summary["master_fault"] == "MOTOR_TIMEOUT", res.stderr[-2000:]
    reset, version, late = summary["diag"]
    assert reset["ok"] and version["ok"] and version["value"], summary["diag"]
    # asked after the fall (3.7 s), answered by the fallen scooter's master: FAULT, MOTOR_TIMEOUT
    assert late["ok"] and late["value"] == [3, 2]
    hmi_log = (out / "logs" / "hmi.log").read_text()
    assert "ECUReset (hard reset) by a tester: power cycle" in hmi_log
    lost_r = next(d for d in summary["dtcs"]["hmi"] if d["name"] == "LOST_COMMUNICATION_MOTOR_R")
    assert lost_r["confirmed"]
    if lost_r["occurrences"] == 1:
        assert lost_r["aging"] == 2  # its restart, then the reset
    else:  # it failed again since: only a host that held the HMI up past the timeout does that
        assert lost_r["aging"] == 0 and summary["verdict"] == "host overrun"
        assert "host overrun" in hmi_log  # (a killed instance's overruns are in its log only)
    dtc, = summary["dtcs"]["master"]
    assert dtc["name"] == "MOTOR_TIMEOUT" and dtc["confirmed"] and dtc["snapshot"]["pitch_deg"] is not None
    # the host's timing: the watchdog's timeout after the kill, give or take a few periods
    assert dtc["snapshot"]["ride_time_s"] == pytest.approx(3.0 + STATUS_TIMEOUT_S, abs=0.03)
    again = sil.run("rest_10s", duration_s=0.2, nvm=nvm, out=tmp_path / "next")
    assert again.dtcs("master")[0]["aging"] == 1  # what real time wrote, lockstep reads


@pytest.mark.realtime
def test_a_tester_reads_and_clears_the_hmis_lost_motor_dtc_while_the_run_goes_on(tmp_path, reaper):
    bus = udp_bus()
    out = tmp_path / "rt"
    # 15 s: time for a tester on a loaded host, which reads every frame of the bus to find its
    # answers and may miss some (then it asks again)
    proc = subprocess.Popen(run_cmd(out, bus, "--scenario", "rest_10s", "--duration", "15", "--fault",
                                    "drop message=MOTOR_L_HEARTBEAT board=hmi start_s=2 duration_s=1"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    tester = BusTester(parse_spec(bus), DB)

    def ask(*texts: str) -> list[dict]:
        with tester.client("hmi", timeout_s=5.0) as client:
            return [perform(client, DiagRequest.parse(t)) for t in texts]

    def lost_left(answer: dict) -> dict | None:
        return next((d for d in answer["dtcs"] if d["name"] == "LOST_COMMUNICATION_MOTOR_L"), None)

    with reap(proc):
        try:
            # as escooter-sil diag does: just below the boards, or a loaded host starves it
            use_scheduling("fifo", GUEST_PRIORITY)
            deadline, dtc = time.monotonic() + 90, None
            early: list[dict] = []  # losses before the window, a loaded host's (cleared)
            # until the window's loss is set and its heartbeat is back (testFailed clear)
            while (dtc is None or "testFailed" in dtc["status_bits"]) and time.monotonic() < deadline \
                    and proc.poll() is None:
                time.sleep(0.3)
                try:
                    dtc = lost_left(ask("read-dtc")[0])
                    at = ((dtc or {}).get("snapshot") or {}).get("time_s")
                    if dtc is not None and "testFailed" not in dtc["status_bits"] \
                            and dtc["occurrences"] == 1 and at is not None and at < WINDOW_OPENS_S:
                        # A heartbeat lost and back before the window opened: a host that held
                        # motor-left up as the run started (seen on a loaded CI host). Not the
                        # window's: cleared, and the window's own loss waited for.
                        early.append(dtc)
                        dtc = None
                        ask("clear-dtc")
                except DiagError:
                    pass  # not up yet, or an answer missed
            assert dtc is not None and dtc["confirmed"], "the tester never read the HMI's DTC"
            snap = dtc["snapshot"]
            assert snap["pitch_deg"] is not None and snap["speed_m_s"] is not None
            assert snap["torque_nm"] is None  # the HMI applies none
            back = "testFailed" not in dtc["status_bits"]
            cleared = after = {"ok": False, "dtcs": []}
            for _ in range(5 if back else 0):
                try:
                    cleared, after = ask("clear-dtc", "read-dtc")
                    break
                except DiagError:
                    time.sleep(0.3)
            if back:
                assert cleared["ok"] and lost_left(after) is None
        finally:
            use_normal_scheduling()
            tester.close()
        proc.wait(90)
    summary = read_summary(out)
    if not back:  # the heartbeat never stayed back: only a host that could not keep time does that
        assert summary["verdict"] == "host overrun", summary["verdict"]
        pytest.skip("the host held a board up past its heartbeat's timeout again and again "
                    "(verdict host overrun): the DTC kept failing, nothing to clear")
    # (a loaded host may void the run's balance: "host overrun"; the read is what is tested)
    assert summary["verdict"] in ("stayed up", "host overrun")
    left = [d for d in summary["dtcs"]["hmi"] if d["name"] == "LOST_COMMUNICATION_MOTOR_L"]
    said = [line for line in (out / "logs" / "hmi.log").read_text().splitlines()
            if "MOTOR_L" in line and " speed " not in line]
    # Cleared, it stays cleared, unless the heartbeat was lost again, with no fault on it: a
    # host's doing (seen once on a loaded CI host). Then the record is a new one, born after the
    # clear: one occurrence, its snapshot later than the cleared one's (a clear that did nothing
    # would leave the old record, its first failure's snapshot kept).
    if left:
        again, = left
        assert again["occurrences"] == 1 and again["snapshot"]["time_s"] > snap["time_s"], \
            (again, dtc, early, said)
        print(f"the heartbeat was lost again after the clear (host): {said}")


def test_a_tester_flooding_the_master_leaves_the_balance_as_it_was(tmp_path):
    """Requests back to back for 2 s of the ride: served in the master's slack, at IDs below
    every control frame, they change no torque and make no frame late."""
    flood = [(round(1.0 + 0.004 * i, 3), "master", req) for i in range(500)
             for req in ("read pitch_estimate",)]
    path = tmp_path / "flood.toml"  # the default ride, with the requests
    path.write_text(scenario_mod.SHIPPED.joinpath("default.toml").read_text(encoding="utf-8")
                    + "\n" + diag_steps(*flood))
    quiet = sil.run("default", duration_s=4.0, out=tmp_path / "quiet")
    busy = sil.run(path, duration_s=4.0, out=tmp_path / "busy")
    answered = [a for a in busy.summary["diag"] if a["ok"]]
    assert len(answered) == 500 and busy.summary["frames_by_message"]["DIAG_MASTER_REQ"] >= 500
    assert (tmp_path / "quiet" / "states.csv").read_bytes() == (tmp_path / "busy" / "states.csv").read_bytes()
    assert busy.summary["frames_late"] == {} and busy.summary["tx_overruns"] == {}
    for name in ("MASTER_TORQUE_CMD_L", "MOTOR_L_STATUS"):
        # a diagnostic frame can block a control frame for its own length at most (non-preemptive)
        extra = busy.summary["response_time_ms"][name]["max"] - quiet.summary["response_time_ms"][name]["max"]
        assert extra <= 0.135, name  # an 8-byte frame with worst-case stuffing, 1 Mbit/s


def test_an_ecu_reset_power_cycles_the_board_and_its_memory_survives_one_cycle_older(tmp_path):
    path = tmp_path / "reset.toml"
    path.write_text('name = "reset"\nduration_s = 3.0\n' + diag_steps(
        (1.5, "hmi", "read-dtc"), (1.6, "hmi", "reset"), (2.0, "hmi", "read-dtc"),
        (2.1, "master", "reset")))
    r = sil.run(path, ["drop message=MOTOR_R_HEARTBEAT board=hmi start_s=0.5 duration_s=0.5"],
                out=tmp_path / "run")
    before, reset, after, refused = r.summary["diag"]
    assert [d["name"] for d in before["dtcs"]] == ["LOST_COMMUNICATION_MOTOR_R"]
    assert before["dtcs"][0]["aging"] == 0 and reset["ok"]
    assert after["dtcs"][0]["aging"] == 1 and after["dtcs"][0]["occurrences"] == 1  # a power cycle older
    assert "testFailedThisOperationCycle" not in after["dtcs"][0]["status_bits"]
    assert refused["nrc"] == "0x22"  # the master keeps its rider: no reset while balancing
    log = r.log("hmi")
    assert "ECUReset (hard reset) by a tester: power cycle" in log and "powered up again" in log
    assert not r.fell


def test_the_gyro_calibration_routine_runs_once_the_torque_is_off(tmp_path):
    path = tmp_path / "routine.toml"
    # FAULT at ~1.05 s; with the torque off the scooter is down at about 2.65 s, lying still
    path.write_text('name = "routine"\nduration_s = 5.0\n' + diag_steps(
        (0.5, "master", "session extended"), (0.5, "master", "routine gyro_calibration start"),
        (3.5, "master", "tester-present"), (3.5, "master", "routine gyro_calibration start"),
        (4.5, "master", "routine gyro_calibration results"), (4.5, "master", "read gyro_offset")))
    r = sil.run(path, ["kill board=motor-left start_s=1"], out=tmp_path / "run")
    balancing, start, results, offset = (r.summary["diag"][i] for i in (1, 3, 4, 5))
    assert balancing["nrc"] == "0x22"  # not while it balances
    assert start["ok"] and results["status"] == 2  # done: the scooter lay still
    # the fallen scooter's gyro reads its bias and noise only: the offset it found is small
    assert abs(results["value"]) < 0.05 and offset["value"] == pytest.approx(results["value"])
    assert "gyro calibration done" in r.log("master")
