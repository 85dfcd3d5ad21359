"""A board of the user's own in a supervised run (`run --external BOARD`): what the run tells it,
what it refuses, how it watches the external board's frames, and whole runs with a foreign master.

The foreign masters here are our own `escooter-sil node master` started by hand (the seat works
for any board that keeps the contract) and examples/external_master.py (no import from this
project), each on its own udp_multicast group in ff01::/16.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time

import can
import pytest

import can_dbc
from firmware.hal import e2e
from hil.errors import ScenarioError
from hil.evidence.verdict import overruns_before_joining
from hil.faults.plan import FaultPlan
from hil.faults.rules import cli_table, from_values
from hil.running.boards import BOARD_NAMES
from hil.running.realtime.seats import ExternalBoard, ExternalWatch, boards_of
from tests.cli import ROOT, escooter, escooter_cmd, read_summary, refused, run_cmd, udp_bus
from tests.processes import IN_VM, READY_WAIT_S, Proc, vcan_up, wait_gone

DB = can_dbc.default_database()
RATE = 500.0
EXAMPLE = ROOT / "examples" / "external_master.py"
# rest_10s with our master: max |theta| 0.23 deg in lockstep, 0.26 deg measured in real time
# with it as the external board; real time's allowance (check_balanced_run) is 1 deg of jitter.
REST_MAX_PITCH_DEG = 1.0


def frame(name: str, t: float, counter: int = 0, good_crc: bool = True, **signals) -> can.Message:
    """A frame of ``name`` as a board would send it (CRC right, or off by one)."""
    msg = DB.get_message_by_name(name)
    values = {s.name: 0 for s in msg.signals} | signals
    if "Counter" in values:
        values["Counter"] = counter
    data = bytearray(msg.encode(values))
    if "CRC" in values:
        data[-1] = e2e.frame_crc(msg.frame_id, data) ^ (0 if good_crc else 1)
    return can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False, timestamp=t)


# -- what the external board is told, and what the watch judges ---------------------------------

def test_an_external_board_is_what_its_dbc_node_sends_and_receives():
    master = ExternalBoard.of("master", DB, RATE)
    control = [m for m in DB.messages if not can_dbc.is_diag(m)]  # its diagnostics are optional
    assert {m.name for m in master.sends} == {m.name for m in control if "MASTER" in m.senders}
    assert {m.name for m in master.receives} == {m.name for m in control if "MASTER" in m.receivers}
    assert [m.name for m in master.answers] == ["DIAG_MASTER_RESP"]
    # Silent = its longest receive timeout passed (MASTER_HEARTBEAT: 3 x 100 ms): every
    # receiver has then declared all of it missing. Quiet = two 2 ms periods + 50 ms.
    assert master.silence_s == pytest.approx(0.3) and master.quiet_s == pytest.approx(0.054)
    # The HMI's heartbeat is supervised by no one: three of its cycles.
    assert ExternalBoard.of("hmi", DB, RATE).silence_s == pytest.approx(0.3)


def test_the_first_valid_frame_is_one_with_the_right_length_and_crc():
    watch = ExternalWatch(boards_of(["master"], DB, RATE))
    watch.on_message_received(frame("MASTER_TORQUE_CMD_L", 1.0, good_crc=False))
    bad_length = frame("MASTER_HEARTBEAT", 1.001)
    bad_length.data = bytearray(bad_length.data) + b"\0"
    bad_length.dlc = 3
    watch.on_message_received(bad_length)
    watch.on_message_received(frame("PLANT_SENSORS", 1.002))  # not the master's
    assert watch.missing() == ["master"]
    line = watch.never_came(30)
    assert line.startswith("no valid frame from the external master within 30 s (expected any of "
                           "MASTER_TORQUE_CMD_L (0x100)")
    assert "EMERGENCY" not in line.split(";")[0]  # sent only in FAULT: not what to wait for
    assert "1 x MASTER_TORQUE_CMD_L: bad CRC" in line and "1 x MASTER_HEARTBEAT: length 3 (DLC 2)" in line
    watch.on_message_received(frame("MASTER_HEARTBEAT", 1.003))  # unprotected: any payload fits
    assert watch.missing() == []
    assert watch.report(wall_start=1.0)["master"]["first_valid_frame_s"] == pytest.approx(0.003)


def test_silence_is_judged_against_what_the_tap_heard_not_the_wall_clock():
    watch = ExternalWatch(boards_of(["master"], DB, RATE))
    watch.on_message_received(frame("MASTER_TORQUE_CMD_L", 10.0))
    watch.on_message_received(frame("PLANT_SENSORS", 10.05))
    assert watch.silent() is None and not watch.quiet()  # 50 ms: within its quiet limit
    watch.on_message_received(frame("PLANT_SENSORS", 10.1))
    assert watch.quiet() and watch.silent() is None  # 100 ms: quiet, not yet silent
    watch.on_message_received(frame("PLANT_SENSORS", 10.31))
    assert watch.silent() == ("master", 10.0)  # 310 ms > its 300 ms silence limit
    watch.on_message_received(frame("MASTER_TORQUE_CMD_L", 10.32, counter=1))  # back
    assert watch.silent() is None
    report = watch.report(wall_start=9.0)["master"]
    assert report["longest_gap_ms"] == pytest.approx(320)
    assert report["longest_gap_from_s"] == pytest.approx(1.0)


def test_with_an_external_plant_the_release_is_the_first_drive_frame_with_gates_on():
    watch = ExternalWatch(boards_of(["plant"], DB, RATE), watch_release=True, db=DB)
    watch.on_message_received(frame("MOTOR_L_DRIVE", 2.0, GateEnable=0))
    assert watch.release_at is None
    watch.on_message_received(frame("MOTOR_R_DRIVE", 2.5, GateEnable=1))
    watch.on_message_received(frame("MOTOR_L_DRIVE", 2.6, GateEnable=1))
    assert watch.release_at == 2.5


# -- fault rules that need control of the external board ----------------------------------------

def rules(*texts):
    return [from_values(cli_table(t), i + 1, t, f"--fault {t!r}") for i, t in enumerate(texts)]


def refuse_control(rules, db, external):
    """The run's plan refuses a rule that needs control of an external board as it is built."""
    FaultPlan.build(rules, 0, db, BOARD_NAMES, external)


@pytest.mark.parametrize("text,says", [
    ("kill board=master start_s=1", "master is external (--external master); this run cannot cut its power"),
    ("stall board=master start_s=1 duration_ms=40", "this run cannot hold its task up"),
    ("silence board=master start_s=1", "acts on what it sends inside master"),
    ("drop message=MASTER_TORQUE_CMD_L direction=tx", "acts on what it sends inside master"),
    ("drop message=PLANT_SENSORS", "acts on what it receives inside master"),
    ("drop p=0.1", "name an emulated receiver with board=..."),
])
def test_a_rule_that_needs_control_of_the_external_board_is_refused(text, says):
    with pytest.raises(ScenarioError, match=r"^fault 1 \(" + text.split()[0]) as err:
        refuse_control(rules(text), DB, {"master"})
    assert says in str(err.value)


def test_rules_at_emulated_receivers_act_on_the_external_boards_frames():
    refuse_control(rules("drop message=MASTER_TORQUE_CMD_L p=0.2", "drop p=0.1 board=motor-left",
                         "kill board=hmi start_s=1", "corrupt message=MASTER_TORQUE_CMD_R"), DB, {"master"})


@pytest.mark.slow
def test_external_input_mistakes_are_refused_before_anything_runs(tmp_path):
    for args, says in [(("--external", "master", "--lockstep"), "--external needs a real-time run"),
                       (("--external", "plant", "--plot"), "--plot draws the plant's states.csv"),
                       (("--external", "master", "--external-timeout", "0"), "--external-timeout 0"),
                       (tuple(a for b in ("plant", "master", "motor-left", "motor-right", "hmi")
                              for a in ("--external", b)), "nothing is left to emulate")]:
        res = escooter("run", "--out", tmp_path / "r", *args, timeout=60)
        refused(res, says)  # argparse's own one line
        assert res.stderr.startswith("escooter-sil run: error: ") and not (tmp_path / "r").exists()


# -- whole runs ---------------------------------------------------------------------------------

@pytest.mark.realtime
def test_without_its_external_board_the_run_ends_in_one_line_within_the_timeout(tmp_path, reaper):
    out = tmp_path / "run"
    started = time.monotonic()
    res = subprocess.run(run_cmd(out, udp_bus(), "--external", "master", "--external-timeout", "3",
                                 "--scenario", "rest_10s"),
                         cwd=ROOT, capture_output=True, text=True, timeout=READY_WAIT_S + 60)
    took = time.monotonic() - started
    assert res.returncode == 4, res.stderr[-2000:]
    assert res.stdout.strip().splitlines() == [
        "verdict: stopped: no valid frame from the external master within 3 s (expected any of "
        "MASTER_TORQUE_CMD_L (0x100), MASTER_TORQUE_CMD_R (0x101), MASTER_TELEMETRY (0x120), "
        "MASTER_YAW_TELEMETRY (0x121), MASTER_HMI (0x130), MASTER_HEARTBEAT (0x701))"]
    # What it was told: where to join, what to send, the contract.
    assert "external board master (DBC node MASTER): join udp_multicast:[ff01::" in res.stderr
    assert "0x100 MASTER_TORQUE_CMD_L  4 bytes  every 2 ms" in res.stderr
    assert "docs/board-contract.md" in res.stderr
    summary = read_summary(out)
    assert summary["external_missing"] == ["master"] and summary["verdict"] == "stopped"
    assert not (out / "node-master.json").exists()  # its seat was left empty
    assert {p.name for p in out.glob("node-*.json")} == {f"node-{b}.json" for b in
                                                         ("plant", "motor-left", "motor-right", "hmi")}
    # The timeout counts from the start, after the boards' imports: 3 s of it, not 30.
    assert took < 3 + (READY_WAIT_S if IN_VM else 40)
    assert wait_gone(reaper, 10) == []


@contextlib.contextmanager
def seat_taken_by(tmp_path, start_master):
    """A rest_10s run with the master's seat left empty and ``start_master(bus)`` joined in it;
    both processes are ended whatever happens."""
    out, bus = tmp_path / "run", udp_bus()
    run = Proc(run_cmd(out, bus, "--external", "master", "--external-timeout", str(READY_WAIT_S),
                       "--scenario", "rest_10s"))
    master = None
    try:
        assert run.wait_for("waiting up to", READY_WAIT_S), run.stderr
        master = start_master(bus)
        assert run.wait_for("external master joined", READY_WAIT_S + 30), run.stderr
        yield run, master, out
    finally:
        if master is not None:
            master.kill()
            master.wait()
        run.proc.kill()


def our_master_by_hand(bus: str) -> subprocess.Popen:
    """Our own master, started as a user would start theirs: not supervised by the run."""
    return subprocess.Popen(escooter_cmd("node", "master", "--bus", bus, "--scenario", "rest_10s"),
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def finish(run: Proc, timeout: float = 120) -> tuple[int, str]:
    """The run's exit status and last line."""
    rc = run.proc.wait(timeout)
    return rc, run.proc.stdout.read().strip().splitlines()[-1]


def check_external_master_ride(out, rc: int, last: str) -> dict:
    summary = read_summary(out)
    if summary["verdict"] == "host overrun":  # a busy host's verdict comes first, by design
        assert rc == 3 and last.startswith("verdict: host overrun"), last
        return summary
    assert rc == 0 and last.startswith("verdict: stayed up"), (last, summary["stopped_because"])
    assert summary["completed"] and not summary["fell"]
    assert math.degrees(summary["max_abs_pitch_rad"]) < REST_MAX_PITCH_DEG
    # Its frames are the tap's and named as the external board's, not "another sender".
    assert summary["frames_from_elsewhere"] == {}
    # One per period of the 10 s ride, as the tap heard them: only the tap hears an external
    # board, and beside a busy host it loses datagrams. The share it missed of the emulated
    # boards' frames (their journals have them) is what it may have missed of these.
    ext = summary["frames_from_external"]
    missed = sum(summary["frames_missed_by_tap"].values()) / sum(summary["frames_sent_by_message"].values())
    assert ext["MASTER_TORQUE_CMD_L"] > 0.9 * 10.0 * RATE * (1 - missed), (ext, missed)
    assert summary["frames_by_message"]["MASTER_TORQUE_CMD_L"] == ext["MASTER_TORQUE_CMD_L"]
    # The motor slaves took its commands: none rejected.
    assert summary["rejected_frames"]["motor-left"] == 0 == summary["rejected_frames"]["motor-right"]
    assert summary["external_boards"]["master"]["invalid_frames"] == {}
    return summary


@pytest.mark.realtime
def test_our_own_master_started_by_hand_takes_the_seat(tmp_path, reaper):
    with seat_taken_by(tmp_path, our_master_by_hand) as (run, _, out):
        check_external_master_ride(out, *finish(run))
    assert wait_gone(reaper, 10) == []


@pytest.mark.realtime
def test_an_external_board_that_goes_silent_is_named_in_the_verdict(tmp_path, reaper):
    with seat_taken_by(tmp_path, our_master_by_hand) as (run, master, out):
        assert run.wait_for("plant RELEASED", 30), run.stderr
        time.sleep(1.0)
        master.send_signal(signal.SIGKILL)  # the user's board crashes mid-ride
        rc, last = finish(run, 60)
        summary = read_summary(out)
        if summary["verdict"] == "host overrun":
            assert rc == 3
        else:
            assert rc == 4 and summary["verdict"] == "stopped", last
            assert last.startswith("verdict: stopped: the external master went silent at t = "), last
            assert "no valid frame for over 300 ms" in last and "its doing, not the emulator's" in last
        assert summary["external_boards"]["master"]["frames"] > 100
    assert wait_gone(reaper, 10) == []


# -- examples/external_master.py: a master of one's own, python-can and cantools alone ----------

def test_the_example_master_imports_nothing_of_this_project():
    import ast

    tree = ast.parse(EXAMPLE.read_text())
    top = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import)
           for alias in node.names}
    top |= {node.module.split(".")[0] for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0}
    ours = {"can_dbc", "firmware", "hil", "plant", "tests"}
    assert top & ours == set()
    assert top - set(sys.stdlib_module_names) - {"__future__"} <= {"can", "cantools", "numpy"}


def example_master(bus: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(EXAMPLE), "--bus", bus], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


@pytest.mark.realtime
def test_the_example_master_balances_in_the_supervised_run(tmp_path, reaper):
    with seat_taken_by(tmp_path, example_master) as (run, master, out):
        check_external_master_ride(out, *finish(run))
        master.send_signal(signal.SIGTERM)  # stops cleanly: zero torque, bus closed, exit 0
        assert master.wait(30) == 0
        log = master.stderr.read()
        assert "CALIBRATE -> BALANCE" in log and "stopped" in log.splitlines()[-1]
    assert wait_gone(reaper, 10) == []


def printed_advice(block: str) -> str:
    """The lines of the printed block that tell a program on this host how to start."""
    if "the emulated boards run under SCHED_FIFO" not in block:
        pytest.skip("the boards could not have SCHED_FIFO here, so no advice is printed: "
                    + block.splitlines()[0])
    start = block.index("the emulated boards run under SCHED_FIFO")
    return " ".join(line.strip() for line in block[start:].split("waiting up to")[0].splitlines())


@pytest.mark.realtime
def test_the_printed_advice_followed_word_for_word_keeps_the_run_up(tmp_path, reaper):
    # The advice before ("a program on this host should too (chrt -f 10 ...)") voided the run:
    # a program started under chrt imports and loads at real-time priority, and the boards
    # went unscheduled for 55-106 ms before the release (host overrun).
    def as_advised(bus: str) -> subprocess.Popen:
        advice = printed_advice(run.stderr)
        assert "start it at normal priority and, once its set-up is done" in advice, advice
        assert "raise it to 8, below every emulated board" in advice, advice
        assert "chrt -f" not in advice, advice  # no command line that starts it under SCHED_FIFO
        call = advice.split("examples/external_master.py does: ")[1].split(" not under chrt")[0]
        assert call == "os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(8))", call
        return example_master(bus)  # at normal priority: this process's own

    out, bus = tmp_path / "run", udp_bus()
    run = Proc(run_cmd(out, bus, "--external", "master", "--external-timeout", str(READY_WAIT_S),
                       "--scenario", "rest_10s"))
    master = None
    try:
        assert run.wait_for("waiting up to", READY_WAIT_S), run.stderr
        master = as_advised(bus)
        assert run.wait_for("external master joined", READY_WAIT_S + 30), run.stderr
        # ... and, set up, it made that call: it runs at the priority the block names.
        assert os.sched_getscheduler(master.pid) == os.SCHED_FIFO
        assert os.sched_getparam(master.pid).sched_priority == 8
        rc, last = finish(run)
        summary = read_summary(out)
        # What the advice is for: no overrun while the program started (measured: 0 in 10 runs
        # started as advised, 3 of 10 under chrt -f 10; docs/external-board.md).
        assert overruns_before_joining(summary) is None, last
        joined_s = summary["external_boards"]["master"]["first_valid_frame_s"]
        if summary["host_overruns"]:
            # A host that stalls boards under SCHED_FIFO 10 while the program runs below them, at
            # 8, is busy with something else (CI measured 53 such gaps of 19-74 ms in one run):
            # its own verdict comes first, by design. The advice's claim is the start-up's.
            after = [o for o in summary["host_overruns"] if joined_s is None or o["at_s"] >= joined_s]
            assert after, summary["host_overruns"]
            assert rc == 3 and last.startswith("verdict: host overrun"), last
        else:
            assert rc == 0, last  # and the ride stayed up
            check_external_master_ride(out, rc, last)
    finally:
        if master is not None:
            master.kill()
            master.wait()
        run.proc.kill()
    assert wait_gone(reaper, 10) == []


@vcan_up
@pytest.mark.realtime
def test_the_example_master_takes_the_seat_on_vcan0(tmp_path, reaper):
    # Inside ../shared/bin/vcan-vm five real-time processes cannot keep even 100 Hz (see
    # test_realtime's vcan0 test): this checks the chain over the kernel's CAN stack - the
    # example joins on socketcan, its frames reach the emulated receivers and pass their E2E
    # checks - and, outside the VM, the balance.
    out = tmp_path / "run"
    slow = ("--rate", "100", "--scheduling", "normal") if IN_VM else ()
    run = Proc(run_cmd(out, "socketcan:vcan0", "--external", "master", "--external-timeout",
                       str(READY_WAIT_S), "--scenario", "rest_10s", "--duration", "3", *slow))
    master = None
    try:
        assert run.wait_for("waiting up to", READY_WAIT_S), run.stderr
        master = subprocess.Popen([sys.executable, str(EXAMPLE), "--bus", "socketcan:vcan0",
                                   "--rate", "100" if IN_VM else "500"], cwd=ROOT,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        assert run.wait_for("external master joined", READY_WAIT_S + 30), run.stderr
        rc, last = finish(run, READY_WAIT_S + 300)
        summary = read_summary(out)
        assert summary["frames_from_external"]["MASTER_TORQUE_CMD_L"] > 0
        assert summary["frames_from_elsewhere"] == {}
        motor = json.loads((out / "node-motor-left.json").read_text())
        assert motor["rejected_frames"] == 0 and motor["frames_received"] > 0
        if not IN_VM:
            assert rc in (0, 3), last
    finally:
        if master is not None:
            master.kill()
            master.wait()
        run.proc.kill()
    assert wait_gone(reaper, 60) == []
