"""Every board its own OS process on a real transport: balance, supervision, orphans, dump.

udp_multicast runs use interface-local IPv6 groups (ff01::/16), a fresh group and port per test.
Every test reaps what it started (processes are found by the test's tmp folder in their command
line), also when it fails.
"""

from __future__ import annotations

import inspect
import ipaddress
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

import can_dbc
from firmware.boards.hmi import REFRESH_S as HMI_PERIOD_S
from firmware.boards.hmi import HmiBoard
from firmware.boards.motor import MotorBoard
from hil.cli.replay import outgoing
from hil.evidence.metrics import max_abs_after, value_at
from hil.evidence.states import read_states
from hil.transport.spec import socketcan_state
from tests.cli import ROOT, escooter_cmd, first_fast, read_summary, run_cmd, send_frames, udp_bus
from tests.processes import IN_VM, READY_WAIT_S, Proc, pids_with, vcan_up, wait_gone, without_network

DB = can_dbc.default_database()
BOARDS = ("plant", "master", "motor-left", "motor-right", "hmi")


def node_reports(out: Path) -> dict[str, dict]:
    return {n: json.loads((out / f"node-{n}.json").read_text()) for n in BOARDS}


def check_host_overruns_are_real(s: dict, reports: dict) -> None:
    """A "host overrun" verdict must rest on a gap the node measured beyond its limit."""
    assert s["host_overruns"]
    for o in s["host_overruns"]:
        assert o["gap_ms"] > reports[o["board"]]["timeout_limit"]["overrun_gap_ms"]


def check_balanced_run(out: Path, theta0: float, jitter_deg: float) -> dict:
    """The run's own account, checked against what the nodes report (periods they ran, frames
    they sent), never against what a wall clock expects: a busy host may skip periods. A host
    that could not keep real time is a "host overrun" verdict: then the balance is not judged."""
    s = read_summary(out)
    reports = node_reports(out)
    assert s["completed"], s["stopped_because"]
    # Every frame a node handed to the transport reached the recorder.
    assert s["frames_by_message"] == s["frames_sent_by_message"] and s["frames_not_recorded"] == {}
    # One control-loop frame per period a node ran; the slaves add one of each on shutdown.
    plant, master = reports["plant"], reports["master"]
    assert plant["sent"]["PLANT_SENSORS"] == plant["periods"] == plant["sent"]["PLANT_MOTOR_L_SENSE"]
    assert master["sent"]["MASTER_TORQUE_CMD_L"] == master["periods"] == master["sent"]["MASTER_TORQUE_CMD_R"]
    for board, side in (("motor-left", "L"), ("motor-right", "R")):
        r = reports[board]
        assert r["sent"][f"MOTOR_{side}_DRIVE"] == r["sent"][f"MOTOR_{side}_STATUS"] == r["periods"] + 1
    assert all(r["receive_errors"] == dict.fromkeys(r["receive_errors"], 0) for r in reports.values())
    if s["verdict"] == "host overrun":
        check_host_overruns_are_real(s, reports)
        return s
    assert s["verdict"] == "stayed up" and not s["fell"], s["verdict"]
    rows = np.array(read_states(out / "states.csv"))
    t, th = rows[:, 0], rows[:, 1]
    assert th[0] == pytest.approx(theta0)
    assert abs(value_at(t, th, 0.5)) < 0.1 * abs(theta0)
    # Lockstep stays below 0.5 deg from 1 s on. In real time the transport latency varies by up
    # to a period and the odd deadline is missed (2 cores, 6 processes), so allow jitter_deg.
    assert max_abs_after(t, th, 1.0) < math.radians(jitter_deg)
    return s


@pytest.mark.realtime
def test_multiprocess_balances_on_udp_multicast(tmp_path, reaper):
    out = tmp_path / "run"
    res = subprocess.run(run_cmd(out, udp_bus(), "--scenario", "paper_fig7", "--duration", "2.5"),
                         cwd=ROOT, capture_output=True, text=True, timeout=READY_WAIT_S + 60)
    assert res.returncode in (0, 3), res.stderr[-3000:]  # stayed up, or a host overrun
    assert "escooter-sil dump --bus udp_multicast:[ff01::" in res.stderr  # how to watch it
    s = check_balanced_run(out, 0.1, jitter_deg=1.0)
    assert res.stdout.strip().splitlines()[-1].startswith(f"verdict: {s['verdict']}")
    assert s["mode"] == "realtime" and s["exit_status"] == dict.fromkeys(s["exit_status"], 0)
    # The logs say what each board went through.
    assert "CALIBRATE -> BALANCE" in (out / "logs" / "master.log").read_text()
    assert "HELD -> RELEASED" in (out / "logs" / "plant.log").read_text()
    assert wait_gone(reaper, 5) == []  # no board process left


def balancing_run(out: Path, duration_s: str, launcher: tuple[str, ...] = ()) -> Proc:
    """A long rest_10s run, returned once the scooter has been released."""
    run = Proc([*launcher, *run_cmd(out, udp_bus(), "--scenario", "rest_10s", "--duration", duration_s)])
    assert run.wait_for("all boards ready", READY_WAIT_S), run.stderr
    assert run.wait_for("plant RELEASED", 30), run.stderr
    return run


@pytest.mark.parametrize("sig,how", [
    (signal.SIGKILL, "was killed by SIGKILL; last lines"),
    # a node shuts down cleanly on SIGTERM (exit status 0): still not this run's doing
    (signal.SIGTERM, "was stopped by SIGTERM from outside this run (exit status 0); last lines"),
], ids=["SIGKILL", "SIGTERM"])
@pytest.mark.realtime
def test_killed_board_is_reported_by_name(tmp_path, reaper, sig, how):
    out = tmp_path / "run"
    run = balancing_run(out, "30")
    try:
        victims = [p for p in pids_with("node motor-right") if p in pids_with(reaper)]
        assert len(victims) == 1
        os.kill(victims[0], sig)
        rc = run.proc.wait(60)
        summary = read_summary(out)
        last = run.proc.stdout.read().strip().splitlines()[-1]
        assert f"board motor-right {how}" in run.stderr
        if summary["verdict"] == "host overrun":  # a busy host's verdict comes first, by design
            assert rc == 3 and last.startswith("verdict: host overrun"), last
        else:  # verdict "stopped": the run could not complete
            assert rc == 4 and last.startswith(f"verdict: stopped: board motor-right {how}"), last
        if sig == signal.SIGTERM:
            assert "motor-right: stopped by SIGTERM" in (out / "logs" / "motor-right.log").read_text()
        assert not summary["completed"] and "motor-right" in summary["stopped_because"]
        assert (out / "bus.log").stat().st_size > 0  # what was recorded is kept
        assert wait_gone(reaper, 10) == []
    finally:
        run.proc.kill()


# A script's background job starts with SIGINT ignored (bash does so without job control):
# kill -INT must stop such a run cleanly all the same.
IGNORING_SIGINT = ("bash", "-c", 'trap "" INT; exec "$@"', "launcher")


@pytest.mark.parametrize("sig,status,because,launcher", [
    (signal.SIGINT, 130, "interrupted (Ctrl-C)", ()),
    (signal.SIGINT, 130, "interrupted (Ctrl-C)", IGNORING_SIGINT),
    (signal.SIGTERM, 143, "terminated (SIGTERM)", ())],
    ids=["SIGINT", "SIGINT-inherited-ignored", "SIGTERM"])
@pytest.mark.realtime
def test_ctrl_c_or_sigterm_stops_everything_and_keeps_the_recording(tmp_path, reaper, sig, status,
                                                                    because, launcher):
    out = tmp_path / "run"
    run = balancing_run(out, "60", launcher)
    try:
        run.proc.send_signal(sig)
        assert run.proc.wait(60) == status
        summary = read_summary(out)
        assert summary["stopped_because"] == because and not summary["completed"]
        out_text, _ = run.proc.communicate(timeout=10)
        last_line = out_text.strip().splitlines()[-1]
        if summary["verdict"] == "host overrun":  # a busy host's verdict comes first, by design
            check_host_overruns_are_real(summary, node_reports(out))
            assert last_line.startswith("verdict: host overrun"), last_line
        else:
            assert summary["verdict"] == "stopped"
            assert last_line == f"verdict: stopped: {because}"
        assert sum(summary["frames_by_message"].values()) > 100
        assert len((out / "bus.log").read_text().splitlines()) == sum(summary["frames_by_message"].values())
        assert len(read_states(out / "states.csv")) > 10  # the plant flushed its rows
        # Motor slaves went down commanding zero torque: their last status says so.
        import can

        with can.LogReader(str(out / "bus.log")) as reader:
            last = {}
            for msg in reader:
                last[msg.arbitration_id] = msg
        for name in ("MOTOR_L_STATUS", "MOTOR_R_STATUS"):
            m = DB.get_message_by_name(name)
            assert m.decode(last[m.frame_id].data)["TorqueApplied"] == 0.0
        assert wait_gone(reaper, 10) == []
    finally:
        run.proc.kill()


@pytest.mark.realtime
def test_boards_exit_when_the_orchestrator_is_killed(tmp_path, reaper):
    run = Proc(run_cmd(tmp_path / "run", udp_bus(), "--scenario", "rest_10s", "--duration", "60"))
    try:
        assert run.wait_for("all boards ready", READY_WAIT_S), run.stderr
        boards = [p for p in pids_with(reaper) if p != run.proc.pid]
        assert len(boards) == 5
        run.proc.kill()  # SIGKILL: no chance to clean up; the boards must notice by themselves
        run.proc.wait(10)
        assert wait_gone(reaper, 15) == []
    finally:
        run.proc.kill()


@pytest.mark.realtime
def test_dump_of_a_live_run_decodes_every_message(tmp_path, reaper):
    # Killing motor-left is an injected fault: the master times out on its status, goes to
    # FAULT and sends EMERGENCY, the right motor drops torque, the scooter falls - so every
    # message of the DBC appears on the bus, and the run still completes.
    scenario = tmp_path / "kill_left.toml"
    scenario.write_text("duration_s = 5.0\n[initial]\ntheta_rad = 0.05\n"
                        "[[kill]]\nboard = 'motor-left'\nt_s = 1.0\n")
    bus = udp_bus()
    # dump writes to a file, not a pipe nobody reads during the run: a full pipe would block it
    # and its socket would overflow. No --timeout: a loaded host's boards may take longer to
    # send their first frame than any silence we would allow (CI: over 5 s); it is stopped
    # once it has written as many lines as the run counted, or a minute after the run.
    dump_out = open(tmp_path / "dump.log", "w")
    dump = Proc(escooter_cmd("dump", "--bus", bus, "-L"), stdout=dump_out)
    try:
        assert dump.wait_for("listening", READY_WAIT_S), dump.stderr
        out = tmp_path / "run"
        res = subprocess.run(run_cmd(out, bus, "--scenario", str(scenario)), cwd=ROOT,
                             capture_output=True, text=True, timeout=READY_WAIT_S + 60)
        s = read_summary(out)
        if s["verdict"] == "host overrun":  # a busy host's verdict comes first, by design
            check_host_overruns_are_real(s, {o["board"]: json.loads(
                (out / f"node-{o['board']}.json").read_text()) for o in s["host_overruns"]})
            assert res.returncode == 3, res.stderr[-3000:]
        else:
            assert res.returncode == 1, res.stderr[-3000:]  # verdict "fell"
        assert [(k["kill"], k["t_s"]) for k in s["injected_faults"]] == [("motor-left", 1.0)]
        assert s["fell"] and s["frames_by_message"]["EMERGENCY"] > 0
        check_killed_motor_coasts(out, s)
        expected = sum(s["frames_by_message"].values())
        deadline = time.monotonic() + (60 if not IN_VM else 300)
        while (tmp_path / "dump.log").read_text().count("\n") < expected and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(0.5)  # a frame beyond the count would show by now
        dump.proc.send_signal(signal.SIGINT)
        dump.proc.wait(timeout=60)
        dump_out.close()
        lines = (tmp_path / "dump.log").read_text()
    finally:
        dump.proc.kill()
    assert lines.count("\n") == expected
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(can_dbc.DBC_PATH)],
                             input=lines, capture_output=True, text=True, timeout=300).stdout
    # every control message (BENCH_RIDER is sent only while the live page drives a run), and
    # the diagnostic frames the run's tester exchanged at the end (none with the killed motor
    # slave, none functional)
    assert {m.name for m in DB.messages if not can_dbc.is_diag(m)} - {"BENCH_RIDER"} \
        <= set(s["frames_by_message"])
    assert {"DIAG_MASTER_REQ", "DIAG_MASTER_RESP", "DIAG_MOTOR_L_REQ"} <= set(s["frames_by_message"])
    for name in s["frames_by_message"]:
        assert f"{name}(" in decoded, name
    assert wait_gone(reaper, 10) == []


@pytest.mark.realtime
def test_killed_motor_board_is_detected_by_the_master_and_rejoins_after_restart(tmp_path, reaper):
    out = tmp_path / "run"
    res = subprocess.run(run_cmd(out, udp_bus(), "--scenario", "rest_10s", "--duration", "3",
                                 "--fault", "kill board=motor-left start_s=1.0 restart_at_s=1.8"),
                         cwd=ROOT, capture_output=True, text=True, timeout=READY_WAIT_S + 60)
    s = read_summary(out)
    assert res.returncode in (1, 3), res.stderr[-3000:]  # no torque on the left: it falls
    (kill,) = s["injected_faults"]
    assert kill["kill"] == "motor-left" and kill["at_s"] == pytest.approx(s["release_time_s"] + 1.0, abs=0.06)
    # The master's timeout of MOTOR_L_STATUS is the DBC's 25 cycles, 50 ms after the last
    # status (sent at most a period before the kill), seen at its next tick.
    master = (out / "logs" / "master.log").read_text()
    fault = re.search(r"\[\s*([\d.]+)\] MASTER BALANCE -> FAULT: MOTOR_TIMEOUT: no MOTOR_L_STATUS", master)
    assert fault, master
    detected_after = float(fault.group(1)) - kill["at_s"]
    assert 0.05 - 0.002 <= detected_after <= 0.05 + 2 * 0.002 + 0.005  # + the kill's own latency
    # Restarted, it boots again, and the HMI shows it lost, then alive.
    assert kill["restarted_at_s"] > kill["at_s"]
    hmi = (out / "logs" / "hmi.log").read_text()
    lost = re.search(r"\[\s*([\d.]+)\] HMI MOTOR_L lost", hmi)
    back = re.search(r"\[\s*([\d.]+)\] HMI MOTOR_L alive", hmi[lost.end():])
    assert lost and back and float(back.group(1)) > kill["restarted_at_s"]
    # A fresh board: it leaves INIT again (to READY, or to FAULT if EMERGENCY comes first).
    assert "MOTOR_L INIT -> " in (out / "logs" / "motor-left.log").read_text().split("RUNNING")[-1]
    assert s["faults"] == [{"rule": 1, "fault": "kill board=motor-left start_s=1.0 restart_at_s=1.8",
                            "matched": 1, "injected": 1, "first_at_s": kill["at_s"]}]
    assert wait_gone(reaper, 10) == []


MULTI_KILL = ("kill board=hmi start_s=0.5 restart_at_s=1.0",
              "kill board=hmi start_s=2.0 restart_at_s=2.5",
              "kill board=motor-right start_s=3.0")
# (board, rule, t_s, restart_at_s) of each kill MULTI_KILL makes, in order
MULTI_KILL_SCHEDULE = [("hmi", 1, 0.5, 1.0), ("hmi", 2, 2.0, 2.5), ("motor-right", 3, 3.0, None)]
CUT_ALLOWANCE_S = 0.02  # how late a real-time power cut may come on a host that keeps real time
CONTROL_BOARDS = ("plant", "master", "motor-left", "motor-right")  # a tick every control period


KILLED_BOARD_FRAME = {"hmi": "HMI_HEARTBEAT", "motor-right": "MOTOR_R_STATUS"}  # one per tick


def host_stalled(out: Path, s: dict, kill: dict) -> bool:
    """Whether the killed board sent nothing, in the 300 ms before its power cut came, for
    longer than 1.5 of its frame's cycles and than the cut's delay: a stall that explains it.
    A cut left to the board's next tick would not pass (its frames came every cycle until
    then). Board time = the frame's wall time - the recording's start."""
    import can

    msg = DB.get_message_by_name(KILLED_BOARD_FRAME[kill["kill"]])
    due = s["release_time_s"] + kill["t_s"]
    with can.LogReader(str(out / "bus.log")) as reader:
        times = [m.timestamp - s["recording_started_unix"] for m in reader
                 if m.arbitration_id == msg.frame_id]
    window = [t for t in times if due - 0.3 <= t <= kill["at_s"]]
    gaps = [b - a for a, b in zip(window, window[1:])]
    late = kill["at_s"] - due
    return bool(gaps) and max(gaps) > max(1.5 * can_dbc.cycle_s(msg, 500.0), late)


def host_starved(s: dict) -> bool:
    """Whether the summary shows a host that did not keep real time: a host overrun (a node not
    scheduled for longer than its timeouts allow), or a control board whose ticks came further
    apart than its period and the power cut's allowance."""
    period_ms = 1e3 / s["control_rate_hz"]
    gaps = [s["longest_gap_ms"].get(b) or 0.0 for b in CONTROL_BOARDS]
    return bool(s["host_overruns"]) or max(gaps) - period_ms > CUT_ALLOWANCE_S * 1e3


# A cut aimed at in time but woken later than this is a host that starved the node (the HMI's
# 100 ms period: a cut left to its next tick could be that late, were it not aimed at).
CUT_WAKE_UP_LIMIT_S = 0.1


def next_release_after(board: str, t: float, control_rate_hz: float = 500.0) -> float:
    """Board time of the killed board's first release after ``t``: its grid, (k + phase) x
    period from the epoch, as the runner ticks (hil.running.realtime.runner)."""
    cls = {"hmi": HmiBoard, "motor-right": MotorBoard}[board]
    period = HMI_PERIOD_S if cls is HmiBoard else 1.0 / control_rate_hz
    phase = inspect.signature(cls).parameters["phase"].default
    return (math.floor(t / period - phase) + 1 + phase) * period


def check_kills_came(out: Path, s: dict, mode: str) -> None:
    """The kills of MULTI_KILL_SCHEDULE that came, each when due and its restart at the board's
    first period from restart_at_s. All of them, unless a host overrun ended the run (the
    scooter fell) before the rest were due. A real-time cut must be aimed at by its node before
    it is due; one woken later than CUT_WAKE_UP_LIMIT_S is excused only by a measured stall: a
    hole in the killed instance's own frames before the cut (host_stalled), or the other boards'
    figures (host_starved). Beside a CPU hog this host once stalled every board at once for 14 ms
    and the HMI's cut for 18 ms in one run, and cut the HMI 40 ms late in another."""
    kills = s["injected_faults"]
    came = [(k["kill"], k["rule"], k["t_s"], k["restart_at_s"]) for k in kills]
    release = s["release_time_s"]
    if came != MULTI_KILL_SCHEDULE:
        assert mode == "realtime" and s["host_overruns"], (mode, came)
        assert came == MULTI_KILL_SCHEDULE[:len(came)], came
        ended = s["sim_time_s"]  # after release, as t_s
        assert ended < MULTI_KILL_SCHEDULE[len(came)][2] + CUT_ALLOWANCE_S, (ended, s["stopped_because"])
    assert [f["injected"] for f in s["faults"]] == [1] * len(came) + [0] * (3 - len(came))
    for k in kills:
        late = k["at_s"] - (release + k["t_s"])
        if mode == "lockstep":  # simulated time: the power goes at that instant
            assert late == pytest.approx(0.0, abs=1e-9)
        else:
            # The node sleeps to its power cut as to a release: it aims at the cut before it is
            # due (a cut left to the supervisor's 50 ms poll, or to the HMI's next tick, is never
            # aimed at). How close to its time it then comes is the host's wake-up latency, a
            # figure of hil.bench.kill_timing (0.1 ms median); an idle CI run once woke the HMI
            # 58 ms late with every board's ticks on time, the cut aimed at in time.
            starved = host_stalled(out, s, k) or host_starved(s)
            due = release + k["t_s"]
            assert k["aimed_at_s"] is not None, k
            # In time, or at its first wake-up after the due time: the tick that was running
            # when it fell due ends before the next release. That tick's release may wake late
            # (an idle CI run woke the HMI 35 ms late) and, below the control boards' priority
            # on 2 cores, the tick itself may run past the due time (an idle CI run: aimed 9 ms late).
            assert k["aimed_at_s"] <= due or k["aimed_at_s"] < next_release_after(k["kill"], due) \
                or starved, k
            assert 0.0 <= late < CUT_WAKE_UP_LIMIT_S or starved, \
                (k, s["scheduling"], s["longest_gap_ms"], s["host_overruns"])
        if k["restart_at_s"] is not None:  # the HMI's first 100 ms period from then
            back = k["restarted_at_s"] - (release + k["restart_at_s"])
            assert 0.0 <= back < 0.1 + 1e-9, (mode, k)


@pytest.mark.realtime
def test_one_kill_schedule_in_lockstep_and_in_real_time(tmp_path, reaper):
    """Every kill and restart of one schedule happens in both modes: a board killed twice, one
    for good. Real time: each power cut at its time (a timer in the node, not the supervisor's
    poll or the board's next tick), each restart's first frame at the board's first period
    from restart_at_s (a replacement waiting, imported), as in lockstep; and the killed
    instances' frames are in bus.log as the run's own, never as another sender's."""
    faults = [word for rule in MULTI_KILL for word in ("--fault", rule)]
    common = ("--scenario", "rest_10s", "--duration", "4", *faults)
    for mode, cmd in (("lockstep", escooter_cmd("run", "--lockstep", "--out", tmp_path / "lockstep",
                                                 *common)),
                      ("realtime", run_cmd(tmp_path / "realtime", udp_bus(), *common))):
        res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=READY_WAIT_S + 120)
        s = read_summary(tmp_path / mode)
        assert s["completed"], (mode, res.stderr[-2000:])
        check_kills_came(tmp_path / mode, s, mode)
    rt = read_summary(tmp_path / "realtime")
    assert rt["frames_from_elsewhere"] == {} and rt["frames_not_recorded"] == {}
    # Only the last HMI reports what it sent; each one before it sent a heartbeat every 100 ms
    # for about 1 s, in bus.log as this run's own.
    hmi_kills = sum(k["kill"] == "hmi" for k in rt["injected_faults"])
    extra = rt["frames_by_message"]["HMI_HEARTBEAT"] - rt["frames_sent_by_message"]["HMI_HEARTBEAT"]
    assert round(7.5 * hmi_kills) <= extra <= 11 * hmi_kills, (extra, hmi_kills)
    assert wait_gone(reaper, 10) == []


def check_killed_motor_coasts(out: Path, s: dict) -> None:
    """The killed slave's power stage holds its last setpoint until its watchdog (the DBC's
    20 ms), then the motor coasts: C_L is exactly 0 in states.csv from then on. Judged on the
    plant's own clock: from its watchdog's trip in its log (a mapping of the journals' wall
    times onto the states axis was once 8 ms off beside a busy host), which must come no
    sooner than the watchdog after the kill's time."""
    from firmware.boards.base import DEBUG_LINE

    drive = DB.get_message_by_name("MOTOR_L_DRIVE")
    timeout = can_dbc.timeout_s(drive, s["control_rate_hz"])
    trip = f"MOTOR_L power stage: no MOTOR_L_DRIVE for {timeout * 1e3:.0f} ms, gates off"
    lines = [DEBUG_LINE.match(line) for line in
             (out / "logs" / "plant.log").read_text().splitlines()]
    (board_t,) = [float(m.group(1)) for m in lines if m and m.group(3).startswith(trip)]
    t_trip = board_t - s["release_time_s"]
    (kill,) = s["injected_faults"]
    assert t_trip >= kill["t_s"] + timeout - 0.001, (t_trip, kill)
    rows = np.array(read_states(out / "states.csv"))
    t, c_l = rows[:, 0], rows[:, 7]
    assert np.all(c_l[t >= t_trip + 0.001] == 0.0)
    held = (t > t_trip - timeout + 0.002) & (t < t_trip - 0.002)
    assert held.sum() >= 6 and np.all(c_l[held] != 0.0)


def send_junk_datagram(bus_spec: str) -> None:
    """One UDP datagram that is no python-can frame, to the run's interface-local group."""
    import socket

    group, port = bus_spec.split("[", 1)[1].split("]:")
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as sock:
        sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 1)
        sock.sendto(b"\x00 not a CAN frame", (group, int(port)))


@pytest.mark.realtime
def test_malformed_frames_and_junk_datagrams_are_counted_not_fatal(tmp_path, reaper):
    # What a live bus must survive: a frame whose DLC (2) is not its data's length (3 bytes: no
    # receiver can unpack it; replay refuses to send one, a sender of another's may), PLANT_SENSORS
    # with 2 bytes instead of 8, and an ID that is not in the DBC.
    junk = [can.Message(timestamp=1.0, arbitration_id=0x080, is_extended_id=False, dlc=2,
                        data=b"\xF8\x97\x09", check=False),
            can.Message(timestamp=1.001, arbitration_id=0x080, is_extended_id=False, data=b"\x01\x02"),
            can.Message(timestamp=1.002, arbitration_id=0x7FF, is_extended_id=False, data=b"\x00")]
    out = tmp_path / "run"
    bus = udp_bus()
    # Sent from this process, as replay sends them: a replay process's own start-up (importing
    # python-can and cantools) took over 3 s beside a CPU hog, and on a busy host its frames
    # once came after the plant's end, where no board sees them.
    run = Proc(run_cmd(out, bus, "--scenario", "rest_10s", "--duration", "10"))
    try:
        assert run.wait_for("plant RELEASED", READY_WAIT_S), run.stderr
        send_junk_datagram(bus)
        send_frames(bus, map(outgoing, junk))
        rc = run.proc.wait(120)
        stdout = run.proc.stdout.read()
    finally:
        run.proc.kill()
    s = read_summary(out)
    assert rc in (0, 3) and s["completed"], run.stderr[-2000:]
    errors = s["receive_errors"]
    for board in BOARDS:  # udp_multicast hands every process every datagram
        assert errors[board]["undecodable"] == 2, (board, errors[board])
        assert errors[board]["unknown_id"] == 1, (board, errors[board])
    assert errors["master"]["wrong_dlc"] == 1  # the only board that listens to PLANT_SENSORS
    last = stdout.strip().splitlines()[-1]
    assert "2 undecodable datagrams at master" in last and "1 frame with a wrong DLC at master" in last
    assert "receive error, dropped (undecodable" in (out / "logs" / "master.log").read_text()
    # The replay's decodable frames came from no board of the run: another sender, named. Only
    # the tap hears such frames and the junk, and a busy host makes it lose datagrams (bus.log
    # is merged from the boards' journals for that): what it missed of the boards' frames
    # shows it did; then it may have missed some of these too, never counted more.
    elsewhere = {"PLANT_SENSORS": 1, "0x7FF": 1}
    if sum(s["frames_missed_by_tap"].values()) == 0:
        assert errors["recorder"]["undecodable"] == 2
        assert s["frames_from_elsewhere"] == elsewhere
        assert "2 frames on the bus that no board of this run sent (another sender on udp_multicast" in last
    else:
        assert errors["recorder"]["undecodable"] <= 2, s["frames_missed_by_tap"]
        assert all(elsewhere.get(m, 0) >= n for m, n in s["frames_from_elsewhere"].items()), s
    assert wait_gone(reaper, 10) == []


def run_with_a_deaf_supervisor(out: Path, stopped_s: float, meanwhile=None):
    """A real-time run whose supervisor (the tap's process) is stopped for ``stopped_s`` after
    the release, as on a host too busy to schedule it: its socket buffer overflows and the tap
    loses frames, as three listeners and a CPU hog made it lose a third of them. Returns the
    exit status, stdout and the summary."""
    run = Proc(run_cmd(out, udp_bus(), "--scenario", "rest_10s", "--duration", str(stopped_s + 3)))
    try:
        assert run.wait_for("plant RELEASED", READY_WAIT_S), run.stderr
        os.kill(run.proc.pid, signal.SIGSTOP)
        time.sleep(stopped_s)
        if meanwhile is not None:
            meanwhile()
        os.kill(run.proc.pid, signal.SIGCONT)
        rc = run.proc.wait(READY_WAIT_S)
        stdout = run.proc.stdout.read()
    finally:
        run.proc.send_signal(signal.SIGCONT)  # a no-op once it has ended
        run.proc.kill()
    return rc, stdout, read_summary(out)


@pytest.mark.realtime
def test_bus_log_holds_every_frame_sent_while_the_supervisor_could_not_listen(tmp_path, reaper):
    out = tmp_path / "run"
    rc, stdout, s = run_with_a_deaf_supervisor(out, 4.0)
    assert rc in (0, 3), stdout[-2000:]  # stayed up, or the host overran a board meanwhile
    missed = sum(s["frames_missed_by_tap"].values())
    sent = sum(s["frames_sent_by_message"].values())
    assert missed > 1000, s["frames_missed_by_tap"]  # the tap really lost frames ...
    # ... and bus.log still holds every frame every board sent, and nothing else
    assert s["frames_not_recorded"] == {} and s["frames_from_elsewhere"] == {}
    assert s["frames_by_message"] == s["frames_sent_by_message"]
    assert sum(1 for _ in open(out / "bus.log")) == sent
    assert not list((out / "logs").glob("tx-*.log")) and not (out / "logs" / "tap.log").exists()
    assert wait_gone(reaper, 10) == []


@pytest.mark.realtime
def test_frames_missing_from_bus_log_make_the_evidence_incomplete_and_the_exit_status_say_so(tmp_path,
                                                                                            reaper):
    out = tmp_path / "run"
    # While the tap is deaf, the master's journal loses what it held (a disk that failed):
    # frames neither the journal nor the tap has.
    rc, stdout, s = run_with_a_deaf_supervisor(
        out, 4.0, meanwhile=lambda: os.truncate(out / "logs" / "tx-master.log", 0))
    missing = sum(s["frames_not_recorded"].values())
    assert missing > 0 and set(s["frames_not_recorded"]) <= set(s["frames_sent_by_message"])
    assert sum(s["frames_by_message"].values()) == sum(s["frames_sent_by_message"].values()) - missing
    last = stdout.strip().splitlines()[-1]
    assert f"{missing} frames sent but not recorded in bus.log" in last, last
    if s["verdict"] != "host overrun":  # a busy host's own verdict would say more
        assert rc == 5 and last.startswith(f"verdict: evidence incomplete: the scooter stayed up, "
                                           f"but bus.log lacks {missing} frames the boards sent"), last
    assert (out / "logs" / "tx-master.log").exists() or s["bus_log_error"] is None
    assert wait_gone(reaper, 10) == []


@pytest.mark.realtime
def test_a_master_the_host_does_not_schedule_is_a_host_overrun_not_a_firmware_fault(tmp_path, reaper):
    # This test is the host: it stops the master's process for 60 ms (SIGSTOP, SIGCONT) 1 s
    # after release, three times what the 20 ms timeouts on its frames allow. The ride lasts 6 s:
    # a loaded host may show us the release late (CI: 2.4 s late), and the stop must fall in it.
    out = tmp_path / "run"
    run = Proc(run_cmd(out, udp_bus(), "--scenario", "rest_10s", "--duration", "6"))
    try:
        assert run.wait_for("plant RELEASED", READY_WAIT_S), run.stderr
        master = pids_with(f"node master --out {out}")
        assert len(master) == 1, master
        time.sleep(0.5)
        stopped_at = time.time()
        os.kill(master[0], signal.SIGSTOP)
        time.sleep(0.060)
        os.kill(master[0], signal.SIGCONT)
        rc = run.proc.wait(READY_WAIT_S)
        stdout = run.proc.stdout.read()
    finally:
        run.proc.kill()
    assert rc == 3, run.stderr[-3000:]
    s = read_summary(out)
    assert s["verdict"] == "host overrun"
    # The stall we made is among the overruns; a busy host may have stalled a board longer
    # (then that one, the worst, is what the last line names).
    # It began at its last tick before the stop: within a period of when we stopped it (a busy
    # host's own stalls of the master, elsewhere in the ride, are not ours).
    stopped_s = stopped_at - s["recording_started_unix"] - s["release_time_s"]
    assert stopped_s < 6.0 - 0.5, stopped_s  # we stopped it during the ride
    ours = [o for o in s["host_overruns"] if o["board"] == "master" and o["gap_ms"] >= 55.0
            and o["t_s"] is not None and stopped_s - 0.005 <= o["t_s"] <= stopped_s + 0.001]
    assert ours, (stopped_s, s["host_overruns"])
    assert ours[0]["message"] in ("PLANT_SENSORS", "MASTER_TORQUE_CMD_L", "MASTER_TORQUE_CMD_R")
    worst = s["host_overruns"][0]
    last = stdout.strip().splitlines()[-1]
    assert last.startswith(f"verdict: host overrun: {worst['board']} not scheduled for "
                           f"{worst['gap_ms']:.0f} ms"), last
    if worst is ours[0]:
        assert "times out after 20 ms" in last  # MASTER's tightest timeout, at 500 Hz
    log = (out / "logs" / "master.log").read_text()
    gaps = [float(g) for g in re.findall(r"host overrun: this process ran no period for ([\d.]+) ms", log)]
    assert max(gaps) >= 55.0 and "not the firmware's doing" in log, log
    assert wait_gone(reaper, 10) == []


@pytest.mark.parametrize("args,expect", first_fast(2, [
    (["run", "--bus", "canbus:0"], "unknown bus spec 'canbus:0'"),
    (["run", "--bus", "udp_multicast:[ff02::1]:43000"], "only interface-local IPv6 groups"),
    (["node", "master", "--bus", "udp_multicast:[239.1.2.3]:43000"], "only interface-local"),
    # python-can's own spelling goes through the same checks
    (["run", "-i", "udp_multicast", "-c", "ff02::1"], "only interface-local"),
    (["dump", "-i", "udp_multicast", "-c", "239.1.1.1"], "only interface-local"),
    (["replay", "x.log", "-i", "udp_multicast", "-c", "ff15::1"], "only interface-local"),
    # in-process buses cannot join processes
    (["run", "--bus", "virtual:bench"], "an in-process bus, which a real-time run cannot use"),
    (["run", "-i", "virtual", "-c", "bench"], "an in-process bus, which a real-time run cannot use"),
    (["node", "master", "--bus", "virtual:bench"], "an in-process bus, which a node cannot use"),
    (["dump", "--bus", "virtual:"], "virtual needs a channel name"),
    (["run", "--lockstep", "--bus", "udp_multicast:[ff01::1]:43000"], "--lockstep runs every board"),
]))
def test_bad_bus_spec_is_one_line_exit_2(args, expect):
    cmd = without_network(escooter_cmd(*args)) if "interface-local" in expect else escooter_cmd(*args)
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and expect in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_python_can_spelling_without_a_group_gets_an_interface_local_one():
    import argparse

    from hil.transport.spec import spec_from_args

    for fresh in (True, False):
        args = argparse.Namespace(bus=None, interface="udp_multicast", channel=None, bus_kwargs={})
        spec = spec_from_args(args, fresh=fresh)
        assert ipaddress.ip_address(spec.channel) in ipaddress.ip_network("ff01::/16")
        assert 1024 <= dict(spec.kwargs)["port"] <= 65535


@pytest.mark.skipif(socketcan_state("vcan0") != "missing", reason="vcan0 exists here")
def test_a_missing_interface_is_refused_before_any_node_starts(tmp_path):
    out = tmp_path / "run"
    res = subprocess.run(escooter_cmd("run", "--bus", "socketcan:vcan0", "--out", str(out)), cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "socketcan:vcan0: no such interface" in res.stderr and not out.exists()


@pytest.mark.skipif(socketcan_state("vcan0") == "up", reason="vcan0 exists here")
@pytest.mark.slow
def test_missing_socketcan_interface_names_it_and_the_fix(tmp_path):
    res = subprocess.run(escooter_cmd("node", "master", "--bus", "socketcan:vcan0"), cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "socketcan:vcan0: no such interface" in res.stderr and "ip link add dev vcan0" in res.stderr


@vcan_up
@pytest.mark.realtime
def test_multiprocess_on_vcan0(tmp_path, reaper):
    out = tmp_path / "run"
    if not IN_VM:
        res = subprocess.run(run_cmd(out, "socketcan:vcan0", "--scenario", "paper_fig7", "--duration", "2.5"),
                             cwd=ROOT, capture_output=True, text=True, timeout=READY_WAIT_S + 60)
        assert res.returncode == 0, res.stderr[-3000:]
        check_balanced_run(out, 0.1, jitter_deg=1.0)
        assert wait_gone(reaper, 10) == []
        return
    # Inside ../shared/bin/vcan-vm (software-emulated, Python 13x slower on a plain loop and far
    # slower on syscalls) five real-time processes cannot keep even the lowest control rate the
    # firmware allows, 100 Hz: measured there, the master ran 24 of 270 periods. So in the VM this
    # checks the chain on a real vcan0 - every board's frames cross the kernel's CAN stack, the
    # kernel acceptance filters hold, supervision and shutdown work - and that the firmware reacts
    # to the missed deadlines the safe way (FAULT, EMERGENCY, torque off), not the balance.
    # Normal scheduling: boards that cannot keep real time anyway would, under SCHED_FIFO,
    # starve the recorder (the summary then counts the frames it missed).
    res = subprocess.run(run_cmd(out, "socketcan:vcan0", "--scenario", "paper_fig7", "--duration",
                                 "2.5", "--rate", "100", "--scheduling", "normal"),
                         cwd=ROOT, capture_output=True, text=True, timeout=READY_WAIT_S + 300)
    summary = read_summary(out)
    names = {n for n, c in summary["frames_by_message"].items() if c > 0}
    assert {"PLANT_SENSORS", "MASTER_TORQUE_CMD_L", "MOTOR_L_STATUS", "MOTOR_R_STATUS",
            "HMI_HEARTBEAT", "PLANT_HEARTBEAT"} <= names
    reports = node_reports(out)
    assert all(r["frames_received"] > 0 for r in reports.values())
    # Kernel filters: a motor slave only gets its command, its hall frame, heartbeats, EMERGENCY.
    assert reports["motor-left"]["frames_received"] < 0.5 * sum(summary["frames_by_message"].values())
    assert summary["frames_not_recorded"] == {}
    if summary["verdict"] == "host overrun":  # the emulated host could not keep 100 Hz: said so
        check_host_overruns_are_real(summary, reports)
    elif res.returncode != 0:
        assert "never started balancing" in res.stderr or summary["fell"]
        assert summary["frames_by_message"].get("EMERGENCY", 0) > 0
        assert reports["master"]["deadline_misses"] > 0
    assert wait_gone(reaper, 60) == []


@vcan_up
@pytest.mark.slow
def test_candump_capture_reads_back_through_replay(tmp_path, reaper):
    # A real `candump -L vcan0` capture of frames from `replay`, read back by `replay` again.
    from hil import scenarios as sm
    from hil.running.lockstep import run_lockstep
    from hil.running.plan import RunPlan

    run_lockstep(RunPlan.build(sm.load("paper_fig7").with_overrides(duration_s=0.2), DB), tmp_path / "ls")
    capture = tmp_path / "candump.log"
    with open(capture, "w") as f:
        candump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=f, text=True)
        try:
            time.sleep(1.0 if not IN_VM else 10.0)  # candump has no ready signal
            res = subprocess.run(escooter_cmd("replay", str(tmp_path / "ls" / "bus.log"), "--fast", "--bus",
                                     "socketcan:vcan0"), cwd=ROOT, capture_output=True, text=True,
                                 timeout=READY_WAIT_S)
            assert res.returncode == 0, res.stderr
            time.sleep(1.0 if not IN_VM else 10.0)
        finally:
            candump.send_signal(signal.SIGINT)
            candump.wait(30)
    sent = (tmp_path / "ls" / "bus.log").read_text().splitlines()
    got = capture.read_text().splitlines()
    assert len(got) == len(sent)
    assert [line.split()[2] for line in got] == [line.split()[2] for line in sent]
    import can

    with can.LogReader(str(capture)) as reader:
        assert sum(1 for _ in reader) == len(sent)
    res = subprocess.run(escooter_cmd("replay", str(capture), "--fast", "--bus", "socketcan:vcan0"), cwd=ROOT,
                         capture_output=True, text=True, timeout=READY_WAIT_S)
    assert res.returncode == 0, res.stderr
