"""Fault injection on the bus and the firmware's reactions, with the physics as the verdict."""

from __future__ import annotations

import math
import re

import can
import pytest

import can_dbc
from firmware.app.sensor_loss import STRATEGIES
from firmware.boards.master import MasterBoard
from firmware.hal.can_port import CanPort
from hil import api as sil
from hil import scenarios as scenario_mod
from hil.canbus.timing import analyse
from hil.errors import ScenarioError
from hil.faults import kills
from hil.faults.bus import FaultBus
from hil.faults.record import FaultRecord
from hil.faults.rules import FaultRule, Target, cli_table
from tests.cli import escooter, first_fast, refused

DB = can_dbc.default_database()
T = 0.002
FRAME_TIME = re.compile(r"\((\d+\.\d+)\)")


def drop_runs(result, rule: int = 1) -> list[int]:
    """Lengths of the runs of consecutive frames a drop rule took (from faults.log)."""
    times = [float(FRAME_TIME.search(line).group(1)) for line in result.fault_events
             if line.split()[2] == str(rule)]
    runs, last = [], None
    for t in times:
        # one frame a period: the next one T later, give or take its stuff bits' microseconds
        # on the bus (its end of frame is its time); two periods later, one got through between
        if last is not None and abs(t - last - T) < T / 4:
            runs[-1] += 1
        else:
            runs.append(1)
        last = t
    return runs


@pytest.mark.slow  # 10 s rides; examples/test_dropped_frames.py rides out 10 % sensor loss in the fast tier
@pytest.mark.parametrize("message,board", [("PLANT_SENSORS", "master"),
                                           ("MASTER_TORQUE_CMD_L", "motor-left"),
                                           ("MASTER_TORQUE_CMD_R", "motor-right")])
def test_ten_percent_loss_keeps_the_scooter_up_and_the_counters_see_it(tmp_path, message, board):
    # From release on (start_s = 0): the receiver has seen the message's counter before.
    r = sil.run("rest_10s", [f"drop message={message} board={board} p=0.1 start_s=0"],
                out=tmp_path / "run")
    assert not r.fell and r.verdict == "stayed up"
    assert r.max_abs_pitch_deg < 2.0
    # The rule took each matching frame with probability 0.1: within the binomial 99 % bound.
    n, k = r.faults[0]["matched"], r.faults[0]["injected"]
    assert n >= 5000 and abs(k / n - 0.1) <= 2.576 * math.sqrt(0.1 * 0.9 / n)
    # The receiver's E2E counter saw exactly that: a gap of 1-2 frames is counted as lost, a
    # run of 3 or more leaves the counter out of sequence: the next frame is rejected too.
    runs = drop_runs(r)
    assert sum(runs) == k
    assert r.summary["lost_frames"][board] == sum(m for m in runs if m <= 2)
    assert r.summary["rejected_frames"][board] == sum(1 for m in runs if m >= 3)


@pytest.mark.slow
def test_fifty_ms_of_total_sensor_loss_while_riding_is_bridged(tmp_path):
    # The default ride at 4.5 s: 75 kg rider leaning 1.5 deg and turning; 25 frames lost.
    r = sil.run("default", ["drop message=PLANT_SENSORS start_s=4.5 end_s=4.55"], out=tmp_path / "run")
    assert r.faults[0]["injected"] == 25
    assert not r.fell and r.master_fault == "NONE"
    log = r.log("master")
    assert ("warning SENSOR_LOSS: no PLANT_SENSORS for 22 ms, limit 20 ms: torque_off, "
            "prediction for 100 ms, then torque off; FAULT after 450 ms") in log
    assert "warning SENSOR_LOSS cleared" in log
    gap = r.summary["sensor_gap"]
    assert (gap["start_s"], gap["end_s"]) == (4.5, 4.55)
    # 50 ms of prediction on the gyro's last rate: off by 0.08 deg at the gap's end (the
    # estimate's own error is 0.1-0.3 deg at this point of the ride), the pitch never out of
    # its 0.5 deg band, so back within it at once.
    assert abs(gap["pitch_error_at_end_deg"]) < 0.2 and gap["back_within_s"] == 0.0


@pytest.mark.parametrize("strategy", first_fast(1, list(STRATEGIES)))
def test_permanent_sensor_loss_faults_within_half_a_second_whatever_the_strategy(tmp_path, strategy):
    path = tmp_path / "standing.toml"  # rest_10s's rider, 3 s, the strategy under test
    path.write_text(f'duration_s = 3.0\nseed = 18\n[rider]\nmass_kg = 85.0\n'
                    f'[controller]\nsensor_loss = "{strategy}"\n')
    sc = scenario_mod.load(path)
    r = sil.run(path, ["drop message=PLANT_SENSORS start_s=1"], out=tmp_path / "run")
    release = r.summary["release_time_s"]
    fault = re.search(r"\[\s*([\d.]+)\] MASTER BALANCE -> FAULT: SENSOR_TIMEOUT", r.log("master"))
    # The last frame before the window: the plant's at release + 1 s - T, taken by the master
    # at its tick T/4 later. The master faults at its first tick past the strategy's limit.
    last_taken = release + 1.0 - T + T / 4
    timeout = can_dbc.timeout_s(can_dbc.default_database().get_message_by_name("PLANT_SENSORS"), 500.0)
    limit = sc.master_config().sensor_loss.limit(timeout)
    assert float(fault.group(1)) - last_taken == pytest.approx(limit + T, abs=1e-9)
    assert limit + T < 0.5
    emergencies = r.frames("EMERGENCY")
    assert emergencies[0]["FaultCode"] == "SENSOR_TIMEOUT"
    # on the bus at its end of frame: within its worst-case response after the faulting tick
    emergency = next(m for m in analyse(DB, 500.0, 1_000_000) if m.msg.name == "EMERGENCY")
    assert 0 < emergencies[0]["t"] - float(fault.group(1)) <= emergency.response_s
    after = r.states["t"] > 1.0 + limit + 2 * T
    assert (r.states["C_L"][after] == 0).all() and (r.states["C_R"][after] == 0).all()


def test_fully_corrupted_status_never_reaches_the_controller(tmp_path, monkeypatch):
    seen = []
    original = MasterBoard.on_frame

    def spy(self, name, signals, now, stamp):
        seen.append((name, now))
        return original(self, name, signals, now, stamp)

    monkeypatch.setattr(MasterBoard, "on_frame", spy)
    r = sil.run("rest_10s", ["corrupt message=MOTOR_L_STATUS board=master start_s=1"],
                duration_s=2, out=tmp_path / "run")
    start = r.summary["release_time_s"] + 1.0
    end = r.summary["total_sim_time_s"]  # the ride's end: the rule's window closes there
    reached = [t for name, t in seen if name == "MOTOR_L_STATUS" and start + T < t <= end]
    on_wire = [f for f in r.frames("MOTOR_L_STATUS") if start < f["t"] <= end]
    assert reached == [] and len(on_wire) > 100  # sent all along, none accepted
    assert r.summary["rejected_frames"]["master"] == r.faults[0]["injected"]
    # 100 % bad frames: the bad-frame score (+4 each) reaches 4 x 25 cycles after 25 frames,
    # just before the 50 ms status timeout would.
    assert r.master_fault == "BAD_FRAMES"
    assert "MOTOR_L_STATUS: bad-frame score 100, limit 100" in r.log("master")


def test_a_valid_crc_corruption_reaches_the_controller_and_plausibility_catches_the_gross_ones(tmp_path):
    r = sil.run("rest_10s", ["corrupt message=PLANT_SENSORS board=master valid_crc=true p=0.05"],
                duration_s=3, out=tmp_path / "run")
    assert r.summary["rejected_frames"]["master"] == 0  # E2E cannot see it
    implausible = re.search(r"rejected an implausible PLANT_SENSORS \((.+)\)", r.log("master"))
    assert implausible and ("accelerometer" in implausible.group(1) or "gyro" in implausible.group(1))
    assert r.summary["receive_errors"]["master"]["undecodable"] == 0
    assert not r.fell


def test_motor_board_without_commands_ramps_to_zero_within_its_documented_time(tmp_path):
    # Fig. 9's start from -0.15 rad: 20 ms after release the wheels push their 40 A limit.
    r = sil.run("paper_fig9", ["drop message=MASTER_TORQUE_CMD_L board=motor-left start_s=0.02"],
                duration_s=0.2, out=tmp_path / "run")
    t, c_l = r.states["t"], r.states["C_L"]
    held = abs(c_l[(t > 0.02) & (t < 0.04)])
    assert held.min() > 40.0  # the last setpoint, held until the timeout
    # 20 ms of silence (the DBC's 10 cycles) after the last command, then the setpoint falls
    # at 2000 A/s: 40 A in 20 ms, with the 2 ms current loop behind it; then the gates go off.
    last_cmd = 0.02 - T  # sent at (k + 1/4) T, taken by the slave at (k + 1/2) T
    ramp_start, ramp_s = last_cmd + 0.022, 40.0 / 2000.0
    ramping = c_l[(t > ramp_start + 2 * T) & (t < ramp_start + ramp_s - 2 * T)]
    assert len(ramping) >= 5 and (abs(ramping) < 40 * 1.2).all() and (ramping != 0).all()
    assert (abs(ramping[1:]) < abs(ramping[:-1])).all()  # a ramp, not a step
    assert (c_l[t >= ramp_start + ramp_s + T] == 0.0).all()
    assert "RUNNING -> FAULT: no MASTER_TORQUE_CMD_L for 22 ms, limit 20 ms; setpoint ramps down" \
        in r.log("motor-left")


@pytest.mark.slow
def test_the_same_fault_run_twice_with_one_seed_is_identical(tmp_path):
    faults = ["drop message=PLANT_SENSORS p=0.1", "delay message=MOTOR_L_STATUS delay_ms=1 jitter_ms=2",
              "corrupt message=MASTER_TORQUE_CMD_R p=0.05", "duplicate message=MOTOR_R_STATUS p=0.1",
              "drop message=MOTOR_L_DRIVE p_good_bad=0.02 p_bad_good=0.5 loss_bad=1"]
    a = sil.run("rest_10s", faults, duration_s=2, out=tmp_path / "a")
    b = sil.run("rest_10s", faults, duration_s=2, out=tmp_path / "b")
    c = sil.run("rest_10s", faults, duration_s=2, seed=99, out=tmp_path / "c")
    for name in ("faults.log", "bus.log", "states.csv"):
        assert (a.out / name).read_bytes() == (b.out / name).read_bytes(), name
    assert (a.out / "faults.log").read_bytes() != (c.out / "faults.log").read_bytes()
    assert all(f["injected"] > 0 for f in a.faults)


@pytest.mark.slow
def test_an_rx_fault_is_local_to_its_receiver(tmp_path):
    # Corrupting PLANT_SENSORS at the master's receiver: the wire (bus.log) keeps every frame
    # as sent, with a valid CRC.
    r = sil.run("rest_10s", ["corrupt message=PLANT_SENSORS board=master p=0.5 end_s=0.2"],
                duration_s=0.5, out=tmp_path / "run")
    assert r.summary["rejected_frames"]["master"] > 0
    port = CanPort(DB, "MASTER")
    frames = [m for m in can.LogReader(str(r.out / "bus.log")) if m.arbitration_id == 0x080]
    assert all(port.decode(m) is not None for m in frames)


# -- the grammar ----------------------------------------------------------------------------

def test_cli_and_toml_spell_the_same_rule(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text('[[fault]]\nkind = "drop"\nmessage = "PLANT_SENSORS"\np = 0.1\n'
                        '[[kill]]\nboard = "hmi"\nt_s = 2.0\n')
    from hil import scenarios as sm

    sc = sm.load(scenario).with_faults(["delay message=0x110 delay_ms=2 board=master"])
    drop, kill, delay = sc.faults
    assert (drop.kind, drop.message, drop.p, drop.index) == ("drop", "PLANT_SENSORS", 0.1, 1)
    assert (kill.kind, kill.board, kill.start_s) == ("kill", "hmi", 2.0)
    assert (delay.kind, delay.message, delay.delay_ms, delay.index) == ("delay", "0x110", 2.0, 3)
    assert cli_table("corrupt valid_crc=true bits=3") == {"kind": "corrupt", "valid_crc": True, "bits": 3}


def test_a_second_kill_of_a_board_must_wait_until_it_is_back():
    from hil import scenarios as sm

    sc = sm.default().with_faults(["kill board=hmi start_s=0.5 restart_at_s=1.0",
                                   "kill board=hmi start_s=2.0 restart_at_s=2.5",
                                   "kill board=motor-right start_s=3.0"])
    assert [(o.board, o.instance, o.down_s, o.up_s) for o in kills.schedule(sc.faults)] == [
        ("hmi", 0, 0.5, 1.0), ("hmi", 1, 2.0, 2.5), ("motor-right", 0, 3.0, None)]
    with pytest.raises(ScenarioError, match=r"hmi is down then \(fault 1 kills it at 0.5 s and it "
                                            r"is back at 1 s\); kill it again once it is back"):
        sm.default().with_faults(["kill board=hmi start_s=0.5 restart_at_s=1.0",
                                  "kill board=hmi start_s=0.8"])
    with pytest.raises(ScenarioError, match="never comes back"):
        sm.default().with_faults(["kill board=hmi start_s=0.5", "kill board=hmi start_s=2"])


def test_a_window_with_only_an_end_opens_at_start_up():
    # [start-up, release + end_s): before the release too, as a rule without a window does
    until = FaultRule(1, "drop end_s=1", "drop", end_s=1.0)
    always = FaultRule(2, "drop", "drop")
    for rule in (until, always):
        assert rule.active(0.1, None)  # before the release
        assert rule.active(1.2, 0.5)  # after it, inside the window
    assert not until.active(1.6, 0.5) and always.active(1.6, 0.5)
    late = FaultRule(3, "drop start_s=1", "drop", start_s=1.0)
    assert not late.active(0.1, None) and not late.active(1.2, 0.5) and late.active(1.6, 0.5)


def test_corrupt_without_a_message_flips_only_frames_a_crc_protects():
    from hil.faults.rules import resolve
    from hil.running.boards import BOARD_NAMES

    db = can_dbc.default_database()

    def names(target):
        return {db.get_message_by_frame_id(i).name for i in target.frame_ids}

    # the left motor slave hears its torque command (protected), EMERGENCY and the master's
    # heartbeat (not): flipped bits that fail a CRC only where there is one
    (crc,) = resolve([FaultRule(1, "corrupt board=motor-left", "corrupt", board="motor-left")],
                     db, BOARD_NAMES)
    assert names(crc) == {"MASTER_TORQUE_CMD_L"}
    (valid,) = resolve([FaultRule(1, "corrupt board=motor-left valid_crc=true", "corrupt",
                                  board="motor-left", valid_crc=True)], db, BOARD_NAMES)
    assert names(valid) == {"MASTER_TORQUE_CMD_L", "EMERGENCY", "MASTER_HEARTBEAT"}
    with pytest.raises(ScenarioError, match="hmi does not receive any vehicle message a CRC protects"):
        resolve([FaultRule(1, "corrupt board=hmi", "corrupt", board="hmi")], db, BOARD_NAMES)


def test_two_rules_that_differ_draw_independently_and_one_rule_always_the_same():
    from hil.faults.bus import _Active

    def draws(rule: FaultRule, seed: int = 0) -> list[float]:
        rng = _Active(Target(rule, "master", "rx", frozenset({1})), seed).rng
        return [rng.random() for _ in range(5)]

    sensors = FaultRule(1, "drop message=PLANT_SENSORS p=0.5", "drop", message="PLANT_SENSORS", p=0.5)
    status = FaultRule(1, "drop message=MOTOR_L_STATUS p=0.5", "drop", message="MOTOR_L_STATUS", p=0.5)
    respelled = FaultRule(1, "drop p=0.50 message=PLANT_SENSORS", "drop", message="PLANT_SENSORS", p=0.5)
    assert draws(sensors) != draws(status)  # two campaign cells that differ only in the message
    assert draws(sensors) == draws(sensors) == draws(respelled)  # the rule, not its spelling
    assert draws(sensors, 1) != draws(sensors, 0)


def test_duration_s_gives_the_window_by_its_length():
    from hil import scenarios as sm

    by_length, by_end = sm.default().with_faults(["drop message=PLANT_SENSORS start_s=4.5 duration_s=0.05",
                                                  "drop message=PLANT_SENSORS start_s=4.5 end_s=4.55"]).faults
    assert (by_length.start_s, by_length.end_s) == (by_end.start_s, by_end.end_s) == (4.5, 4.55)


@pytest.mark.parametrize("text,expect", first_fast(4, [
    ("teleport message=PLANT_SENSORS", "[fault] kind = 'teleport' is not allowed"),
    ("drop message=PLANT_SENSORS p=2", "p = 2 is out of range"),
    ("drop delay_ms=3", "delay_ms not allowed for a drop fault"),
    ("delay message=PLANT_SENSORS", "a delay fault needs delay_ms"),
    ("drop p_good_bad=0.1", "Gilbert-Elliott drop needs all of"),
    ("drop message=PLANT_SENSORZ", "message 'PLANT_SENSORZ' is not in the DBC"),
    ("drop message=PLANT_SENSORS board=hmi", "hmi does not receive PLANT_SENSORS"),
    ("drop start_s=2 end_s=1", "end_s (1) must be after start_s (2)"),
    ("kill board=master", "a kill fault needs start_s"),
    ("drop duration_s=0.1", "duration_s needs start_s and replaces end_s"),
    ("drop start_s=1 end_s=2 duration_s=0.1", "duration_s needs start_s and replaces end_s"),
    ("drop message", "'message' is not key=value"),
    # restart_s was a time after release that read like a down-time: renamed, and said so
    ("kill board=hmi start_s=1 restart_s=2", "restart_s is now restart_at_s: when the fresh board starts"),
    ("kill board=plant start_s=1 restart_at_s=2", "the plant is the world; killing it ends the run"),
    # no CRC to fail: the flipped bits would be taken by every receiver
    ("corrupt message=EMERGENCY", "EMERGENCY has no CRC (no E2E protection)"),
    ("corrupt message=MASTER_HEARTBEAT bits=2", "MASTER_HEARTBEAT has no CRC"),
]))
def test_a_bad_rule_is_one_line_and_exit_2(tmp_path, text, expect):
    refused(escooter("run", "--lockstep", "--fault", text, "--out", tmp_path / "out", timeout=120), expect)
    assert not (tmp_path / "out").exists()  # refused before anything ran


# -- each kind on a FaultBus ----------------------------------------------------------------

class Wire(can.BusABC):
    """A bus that hands back what it is given: send() queues, drain() returns the queue."""

    def __init__(self):
        self.sent, self.queue = [], []
        self.channel_info = "wire"
        super().__init__(channel="wire")

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def drain(self):
        out, self.queue = self.queue, []
        return out

    def _recv_internal(self, timeout):
        return (self.queue.pop(0) if self.queue else None), True


@pytest.fixture(autouse=True)
def _shut_down_fault_buses():
    yield
    while OPEN_BUSES:
        OPEN_BUSES.pop().shutdown()


OPEN_BUSES: list = []


def fault_bus(text: str, direction: str = "rx", ids=(0x080,), seed: int = 1):
    from hil import scenarios as sm

    rule = sm.parse({}).with_faults([text]).faults[0]
    clock = {"now": 0.0}
    record = FaultRecord(None)
    bus = FaultBus(Wire(), "master", [Target(rule, "master", direction, frozenset(ids))], seed, DB,
                   clock=lambda: clock["now"], release=lambda: 0.0, record=record)
    OPEN_BUSES.append(bus)
    return bus, clock, record


def sensor_frames(n: int, start: float = 0.0):
    port = CanPort(DB, "PLANT")
    return [port.encode("PLANT_SENSORS", {"AccelFwd": 2048, "AccelUp": 2420, "Gyro": 1525 + i % 7,
                                          "Handlebar": 2048}, start + i * T) for i in range(n)]


def test_delay_holds_a_frame_until_it_is_due_and_keeps_its_payload():
    bus, clock, _ = fault_bus("delay message=PLANT_SENSORS delay_ms=3")
    frame = sensor_frames(1)[0]
    bus.inner.queue.append(frame)
    assert bus.drain() == []
    clock["now"] = 0.0029
    assert bus.drain() == []
    clock["now"] = 0.003
    (late,) = bus.drain()
    assert late.timestamp == pytest.approx(0.003) and late.data == frame.data and late is not frame
    assert frame.timestamp == 0.0  # the original, shared in lockstep, is untouched


def test_duplicate_and_stale_are_refused_by_the_receivers_counter():
    # Every frame twice: each copy repeats its counter. Half the frames replaced by the last
    # one let through: each stale one repeats that counter.
    for text in ("duplicate message=PLANT_SENSORS", "stale message=PLANT_SENSORS p=0.5"):
        bus, _, record = fault_bus(text)
        port = CanPort(DB, "MASTER")
        bus.inner.queue.extend(sensor_frames(40))
        seen, repeats = set(), []
        for frame in bus.drain():
            if bytes(frame.data) in seen:  # a copy of one already passed on
                repeats.append(port.decode(frame))
            else:
                seen.add(bytes(frame.data))
                port.decode(frame)
        assert len(repeats) == record.injected[1] > 5 and repeats == [None] * len(repeats), text


def test_burst_drops_exactly_n_consecutive_frames_from_the_window_start():
    bus, clock, record = fault_bus("drop message=PLANT_SENSORS burst=4 start_s=0.01")
    frames = sensor_frames(20)
    got = []
    for f in frames:
        clock["now"] = f.timestamp
        bus.inner.queue.append(f)
        got += bus.drain()
    lost = sorted(round(f.timestamp / T) for f in frames if f not in got)
    assert lost == [5, 6, 7, 8] and record.injected[1] == 4


def test_gilbert_elliott_loses_at_its_stationary_rate():
    # pi_bad = p_gb / (p_gb + p_bg) = 0.05 / 0.25 = 0.2; loss = pi_bad * loss_bad = 0.16.
    bus, _, record = fault_bus("drop message=PLANT_SENSORS p_good_bad=0.05 p_bad_good=0.2 loss_bad=0.8")
    n = 40000
    bus.inner.queue.extend(sensor_frames(n))
    kept = len(bus.drain())
    loss = 1 - kept / n
    # Bursty losses: the standard error is several times the binomial one; 0.02 is about 5 of
    # them (the chain's correlation time 1/(p_gb + p_bg) = 4 frames).
    assert loss == pytest.approx(0.16, abs=0.02)
    assert record.injected[1] == n - kept


def test_corruption_fails_the_crc_unless_asked_to_keep_it_valid():
    port = CanPort(DB, "MASTER")
    bus, _, _ = fault_bus("corrupt message=PLANT_SENSORS bits=3")
    bus.inner.queue.extend(sensor_frames(50))
    assert all(port.decode(f) is None for f in bus.drain())
    assert port.stats.crc_errors == 50
    port = CanPort(DB, "MASTER")
    bus, _, _ = fault_bus("corrupt message=PLANT_SENSORS valid_crc=true")
    clean = sensor_frames(50)
    bus.inner.queue.extend(sensor_frames(50))
    changed = bus.drain()
    assert all(port.decode(f) is not None for f in changed)  # E2E cannot see it
    assert all(a.data != b.data and a.data[-2] & 0xF0 == b.data[-2] & 0xF0  # counter kept
               for a, b in zip(changed, clean))


def test_silence_and_tx_faults_act_before_the_wire():
    bus, clock, record = fault_bus("silence board=master start_s=0.004", direction="tx", ids=(0x100,))
    port = CanPort(DB, "MASTER")
    for k in range(5):
        clock["now"] = k * T
        bus.send(port.encode("MASTER_TORQUE_CMD_L", {"TorqueCmd": 1.0, "Enable": 1}, k * T))
    assert [round(m.timestamp / T) for m in bus.inner.sent] == [0, 1]
    assert record.injected[1] == 3


def test_a_rule_without_a_message_spares_the_bench_io():
    from hil import scenarios as sm
    from hil.faults.rules import resolve
    from hil.running.boards import BOARD_NAMES

    sc = sm.parse({}).with_faults(["drop board=master p=0.5"])
    (target,) = resolve(sc.faults, DB, BOARD_NAMES)
    names = {DB.get_message_by_frame_id(i).name for i in target.frame_ids}
    assert "PLANT_SENSORS" not in names and "MOTOR_L_STATUS" in names  # I/O only when named
    named = resolve(sm.parse({}).with_faults(["drop message=PLANT_SENSORS"]).faults, DB, BOARD_NAMES)
    assert [(t.board, t.frame_ids) for t in named] == [("master", frozenset({0x080}))]
    assert FaultRule(1, "x", "drop", start_s=1.0).active(1.5, 0.5) is True
    assert FaultRule(1, "x", "drop", start_s=1.0).active(1.4, 0.5) is False
    with pytest.raises(ScenarioError, match="not in the DBC"):
        resolve(sm.parse({}).with_faults(["drop message=0x7AA"]).faults, DB, BOARD_NAMES)
