"""The CAN bus as CAN has it: frame lengths with their real stuff bits, arbitration, the
controllers' fault confinement and bus-off, faults at the wire, and the response times the
analysis bounds (hil.canbus)."""

from __future__ import annotations

import json
import subprocess

import pytest

import can_dbc
from firmware.hal.can_driver import FAST_ATTEMPTS, FAST_RECOVERY_S, SLOW_RECOVERY_S, CanDriver
from hil import api as sil
from hil.canbus import frames
from hil.canbus.controller import BUS_OFF, ERROR_ACTIVE, ERROR_PASSIVE, CanController
from hil.canbus.model import CanBusModel
from hil.canbus.timing import analyse, deadline_s
from hil.canbus.wire import WireFaults
from hil.evidence.verdict import describe
from hil.faults.record import FaultRecord
from hil.transport.inproc import FrozenMessage
from tests.cli import ROOT, escooter, refused, run_cmd, short_run, udp_bus
from tests.processes import READY_WAIT_S, wait_gone

DB = can_dbc.default_database()
BIT = 1e-6  # at 1 Mbit/s


def reference_bits(arbitration_id: int, data: bytes) -> str:
    """A standard data frame's SOF..CRC bits, spelled out as ISO 11898-1 lists them."""
    body = f"0{arbitration_id:011b}000{len(data):04b}" + "".join(f"{b:08b}" for b in data)
    crc = 0
    for b in body:  # the polynomial division, bit by bit (x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1)
        top = ((crc >> 14) & 1) ^ (b == "1")
        crc = (crc << 1) & 0x7FFF
        crc ^= 0x4599 if top else 0
    return body + f"{crc:015b}"


def stuffed(bits: str) -> str:
    """The bits as a transmitter puts them on the wire: after five equal ones, the opposite."""
    out, run, last = "", 0, ""
    for b in bits:
        out += b
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            last = "1" if b == "0" else "0"
            out += last
            run = 1
    return out


# -- frames, bit by bit -------------------------------------------------------------------------

def test_crc15_has_its_check_value():
    # CRC-15/CAN of the ASCII bytes "123456789" is 0x059E (the catalogue's check value).
    assert frames.crc15(int.from_bytes(b"123456789", "big"), 72) == 0x059E


def test_a_frame_of_zeros_worked_out_by_hand():
    # ID 0x000, no data: SOF to the CRC are 34 zeros (the CRC of zeros is 0). A stuff bit after
    # every fifth: 6 of them (the one after the 30th leaves 4). Then 10 recessive bits (CRC
    # delimiter, ACK, ACK delimiter, EOF) and 3 of intermission: 34 + 6 + 10 + 3 = 53.
    t = frames.frame_time(0x000, b"")
    assert (t.stuffed, t.to_eof, t.total) == (6, 50, 53)


def test_a_frame_whose_stuff_bits_make_new_runs_worked_out_by_hand():
    # ID 0x7C0 = 11111 000000: SOF 0, then five 1s -> a stuff 0, which starts a run with the six
    # 0s of the ID: after four of them the run is five -> a stuff 1, and so on. The reference
    # spells the bits out and stuffs them one by one; the tables must agree on the total.
    data = bytes([0x0F, 0xF0, 0x00, 0xFF])
    bits = reference_bits(0x7C0, data)
    on_wire = stuffed(bits)
    assert on_wire.startswith("0" + "11111" + "0" + "0000" + "1")  # the first two stuff bits
    t = frames.frame_time(0x7C0, data)
    assert t.stuffed == len(on_wire) - len(bits) and t.to_eof == len(on_wire) + 10


def test_every_frame_length_agrees_with_the_bits_spelled_out():
    import random

    rng = random.Random(7)
    for _ in range(2000):
        frame_id = rng.randrange(0x800)
        data = bytes(rng.choice((0x00, 0xFF, rng.randrange(256))) for _ in range(rng.randrange(9)))
        bits = reference_bits(frame_id, data)
        assert frames.frame_time(frame_id, data).to_eof == len(stuffed(bits)) + 10, (frame_id, data)


def test_no_frame_is_longer_than_the_worst_case_the_analysis_assumes():
    for dlc in range(9):
        for pattern in (0x00, 0xFF, 0xF0, 0x0F, 0x78, 0x87, 0x3C, 0xC3):
            assert frames.frame_time(0x555, bytes([pattern] * dlc)).total <= frames.worst_case_bits(dlc)
    assert frames.worst_case_bits(8) == 135 and frames.worst_case_bits(0) == 55


# -- arbitration and time on the bus ------------------------------------------------------------

def bus(bitrate=1_000_000, wire=None):
    return CanBusModel(bitrate, wire or WireFaults((), (), 0, lambda: 0.0), FaultRecord(None), "sil0")


def frame(frame_id: int, data: bytes, at: float = 0.0) -> FrozenMessage:
    return FrozenMessage(at, frame_id, False, False, False, "sil0", len(data), data)


def test_two_frames_queued_together_go_lower_id_first_each_at_its_end_of_frame():
    b = bus()
    a, c = CanController("a"), CanController("c")
    b.attach("a", a, frozenset())
    b.attach("c", c, frozenset())
    listener = b.attach("recorder", None, None)
    a.give(frame(0x200, b"\x11\x22"), 0.0)
    c.give(frame(0x100, b"\x33"), 0.0)
    b.advance(1.0)
    got = list(listener.inbox)
    assert [m.arbitration_id for m in got] == [0x100, 0x200]
    first = frames.frame_time(0x100, b"\x33")
    second = frames.frame_time(0x200, b"\x11\x22")
    assert got[0].timestamp == pytest.approx(first.to_eof * BIT)
    # the second starts when the bus is free: after the first's intermission
    assert got[1].timestamp == pytest.approx((first.total + second.to_eof) * BIT)


def test_a_frame_queued_later_waits_for_the_one_on_the_bus_whatever_its_priority():
    b = bus()
    a, c = CanController("a"), CanController("c")
    b.attach("a", a, frozenset())
    b.attach("c", c, frozenset())
    listener = b.attach("recorder", None, None)
    a.give(frame(0x700, bytes(8)), 0.0)
    b.advance(10 * BIT)  # 0x700 won an empty bus: it is on the wire now
    c.give(frame(0x001, b""), 10 * BIT)
    b.advance(1.0)
    assert [m.arbitration_id for m in listener.inbox] == [0x700, 0x001]


def test_a_frame_not_yet_at_its_end_is_not_delivered():
    b = bus(125_000)
    a = CanController("a")
    b.attach("a", a, frozenset())
    listener = b.attach("recorder", None, None)
    a.give(frame(0x100, bytes(4)), 0.0)
    eof = frames.frame_time(0x100, bytes(4)).to_eof * 8e-6
    b.advance(eof - 1e-7)
    assert not listener.inbox
    b.advance(eof + 1e-7)
    assert [m.timestamp for m in listener.inbox] == [pytest.approx(eof)]


def test_the_next_instance_given_while_one_is_queued_is_a_transmit_overrun():
    c = CanController("master", can_dbc.frame_names(DB))
    c.give(frame(0x100, b"\x01\x00\x00\x00"), 0.0)
    c.give(frame(0x100, b"\x02\x00\x00\x00"), 0.002)  # the first never went out
    assert c.figures().tx_overruns == {"MASTER_TORQUE_CMD_L": 1}
    assert [p.frame.data[0] for p in c.hardware] == [2]  # the newest replaced the stale one


def test_the_controller_offers_only_its_three_buffers():
    c = CanController("master")
    for frame_id in (0x130, 0x120, 0x121, 0x100):
        c.give(frame(frame_id, b""), 0.0)
    # three buffers, filled in priority order; the fourth waits in the driver's queue
    assert sorted(p.frame.arbitration_id for p in c.hardware) == [0x120, 0x121, 0x130]
    assert [p.frame.arbitration_id for p in c.queue] == [0x100]


# -- fault confinement --------------------------------------------------------------------------

def test_the_error_counters_move_as_iso_11898_1_says_and_the_state_follows():
    c = CanController("x")
    for _ in range(15):
        c.transmit_error()
    assert (c.tec, c.state) == (120, ERROR_ACTIVE)
    c.transmit_error()
    assert (c.tec, c.state) == (128, ERROR_PASSIVE)  # at 128: error-passive
    c.transmitted()
    assert (c.tec, c.state) == (127, ERROR_ACTIVE)  # a frame sent: -1
    for _ in range(16):
        c.transmit_error()
    assert c.tec == 255 and c.state == ERROR_PASSIVE  # 255 is still on the bus
    c.transmit_error()
    assert c.state == BUS_OFF and c.bus_off_events == 1  # past 255: bus-off
    r = CanController("y")
    for _ in range(130):
        r.receive_error()
    assert (r.rec, r.state) == (130, ERROR_PASSIVE)
    r.received()
    assert r.rec == 127  # a frame received well from above 127: back to 127
    r.received()
    assert r.rec == 126 and r.state == ERROR_ACTIVE


def test_bus_off_ends_128_runs_of_11_recessive_bits_after_the_restart():
    b = bus()
    c = CanController("x")
    b.attach("x", c, frozenset())
    for _ in range(32):
        c.transmit_error()
    assert c.state == BUS_OFF
    b.advance(0.010)  # an idle bus, but no restart asked for: it stays off
    assert c.state == BUS_OFF
    c.restart()  # its driver asks, at 10 ms
    recovery = 128 * 11 * BIT  # 1.408 ms on an idle bus at 1 Mbit/s
    b.advance(0.010 + recovery - 20 * BIT)
    assert c.state == BUS_OFF
    b.advance(0.010 + recovery + 20 * BIT)
    assert (c.state, c.tec, c.rec) == (ERROR_ACTIVE, 0, 0)


def test_the_driver_recovers_fast_a_few_times_then_slowly():
    class Registers:
        state, tec, rec, bus_off_events = ERROR_ACTIVE, 0, 0, 0
        restarts: list = []

        def restart(self):
            self.restarts.append(now)
            self.state = ERROR_ACTIVE

    regs, lines = Registers(), []
    driver = CanDriver(regs, lambda t, text: lines.append((t, text)))
    now = 0.0
    offs = []
    for k in range(FAST_ATTEMPTS + 2):  # bus-off again at each restart, at once
        regs.state, regs.bus_off_events = BUS_OFF, regs.bus_off_events + 1
        offs.append(now)
        while regs.state == BUS_OFF:
            now = round(now + 0.002, 6)
            driver.poll(now)
        now = round(now + 0.002, 6)
    waits = [r - o for r, o in zip(Registers.restarts, offs)]
    # each restart at the first tick from its wait: within a tick of the strategy's times
    assert all(FAST_RECOVERY_S <= w < FAST_RECOVERY_S + 0.0021 for w in waits[:FAST_ATTEMPTS])
    assert all(SLOW_RECOVERY_S <= w < SLOW_RECOVERY_S + 0.0021 for w in waits[FAST_ATTEMPTS:])
    assert "bus-off 1: restart in 10 ms" in lines[0][1]


# -- faults at the wire, in lockstep ------------------------------------------------------------

def test_a_bit_error_delays_a_frame_never_loses_it_and_moves_the_counters(tmp_path):
    r = sil.run("rest_10s", ["bit_error message=MASTER_TORQUE_CMD_L p=0.2 start_s=0.5 end_s=1.0"],
                duration_s=1.2, out=tmp_path / "r")
    ideal = sil.run("rest_10s", ["bit_error message=MASTER_TORQUE_CMD_L p=0.2 start_s=0.5 end_s=1.0"],
                    duration_s=1.2, out=tmp_path / "ideal", bus_model="ideal")
    hits = [line for line in r.fault_events if "bit error at bit" in line]
    assert 30 < len(hits) < 120  # 250 frames in the window, p = 0.2 each attempt
    # every torque command got through, late: as many as on the ideal bus, and the receiver's
    # counter saw none missing
    assert len(r.frames("MASTER_TORQUE_CMD_L")) == len(ideal.frames("MASTER_TORQUE_CMD_L"))
    assert r.summary["lost_frames"]["motor-left"] == 0 and r.summary["rejected_frames"]["motor-left"] == 0
    master = r.summary["can_controllers"]["master"]
    assert master["transmit_errors"] == len(hits)
    assert r.summary["can_controllers"]["plant"]["receive_errors"] == len(hits)
    assert r.summary["response_time_ms"]["MASTER_TORQUE_CMD_L"]["max"] > 0.1  # it waited
    # an error frame in bus.log per bit error
    assert (r.out / "bus.log").read_text().count(" 20000080#") == len(hits)


def test_a_high_bit_error_rate_takes_its_sender_bus_off_and_its_receivers_react(tmp_path):
    r = sil.run("rest_10s", ["bit_error board=motor-left p=1 start_s=1 end_s=1.1"],
                duration_s=1.5, out=tmp_path / "r")
    log = r.log("motor-left")
    assert "error-active -> error-passive" in log and "error-passive -> bus-off" in log
    c = r.summary["can_controllers"]["motor-left"]
    assert c["bus_off_events"] >= 2  # its fast recoveries run into the errors again
    # the master timed its status out: its reaction to the frames that stopped coming
    assert r.master_fault == "MOTOR_TIMEOUT"
    assert "bus-offs at motor-left" in describe(r.summary)


def in_window(result, message: str, start_s: float, end_s: float) -> int:
    release = result.summary["release_time_s"]
    return sum(1 for f in result.frames(message) if release + start_s <= f["t"] < release + end_s)


def test_a_babbling_node_starves_the_ids_below_it(tmp_path):
    high = sil.run("rest_10s", ["babble message=0x001 load=1.0 start_s=0.5 end_s=0.6"],
                   duration_s=0.8, out=tmp_path / "high")
    low = sil.run("rest_10s", ["babble message=0x7FF load=1.0 start_s=0.5 end_s=0.6"],
                  duration_s=0.8, out=tmp_path / "low")
    # At the top of the priorities it takes the whole bus for the 100 ms of its window: not one
    # torque command or motor status gets through; each new instance replaces the stale one
    # in its controller, a transmit overrun, 49 of the 50 periods.
    for message in ("MASTER_TORQUE_CMD_L", "MOTOR_L_STATUS"):
        assert in_window(high, message, 0.5, 0.6) == 0
        assert high.summary["tx_overruns"][message] >= 45
    # At the bottom it gets the bus only when nobody else wants it: every frame on time.
    assert in_window(low, "MASTER_TORQUE_CMD_L", 0.5, 0.6) == 50
    assert low.summary["response_time_ms"]["MASTER_TORQUE_CMD_L"]["max"] < 0.5
    assert not low.summary.get("frames_late")
    assert set(low.summary["tx_overruns"]) == {"0x7FF"}  # only the babbler's own frames wait
    assert low.summary["frames_by_message"]["0x7FF"] > 100  # it did babble


def test_a_stuck_dominant_bus_takes_every_sender_off_and_they_come_back(tmp_path):
    r = sil.run("rest_10s", ["bus_dominant start_s=1 duration_s=0.005"], duration_s=1.2,
                out=tmp_path / "r")
    controllers = r.summary["can_controllers"]
    # every board with a frame to send was a transmitter in the window: bus-off; each one's
    # driver brought it back, error-active
    assert all(c["bus_off_events"] >= 1 for n, c in controllers.items() if n in ("master", "motor-left"))
    assert all(c["state"] == "error-active" for c in controllers.values())
    assert "bus dominant" in "\n".join(r.fault_events)


def test_the_ideal_bus_is_the_bus_of_before_bit_for_bit(tmp_path):
    # The same run on --bus-model ideal twice: identical, and no frame waits.
    a = sil.run("rest_10s", duration_s=0.5, out=tmp_path / "a", bus_model="ideal")
    b = sil.run("rest_10s", duration_s=0.5, out=tmp_path / "b", bus_model="ideal")
    assert (a.out / "bus.log").read_bytes() == (b.out / "bus.log").read_bytes()
    assert a.summary["bus_model"].startswith("ideal") and "response_time_ms" not in a.summary


def test_one_seed_gives_the_same_logs_on_the_modelled_bus(tmp_path):
    rules = ["bit_error message=MOTOR_R_STATUS p=0.3 start_s=0.2",
             "babble message=0x050 rate_hz=2000 start_s=0.3"]
    a = sil.run("rest_10s", rules, duration_s=0.6, out=tmp_path / "a")
    b = sil.run("rest_10s", rules, duration_s=0.6, out=tmp_path / "b")
    for name in ("bus.log", "states.csv", "faults.log"):
        assert (a.out / name).read_bytes() == (b.out / name).read_bytes()


# -- response times against the analysis --------------------------------------------------------

@pytest.mark.parametrize("scenario", ["default", "push_recovery"])
def test_every_measured_response_stays_within_the_analysis(tmp_path, scenario):
    r = sil.run(scenario, out=tmp_path / "r")
    bound = {m.msg.name: m.response_s for m in analyse(DB, 500.0, 1_000_000)}
    measured = r.summary["response_time_ms"]
    assert set(measured) >= {"MASTER_TORQUE_CMD_L", "MOTOR_L_STATUS", "MASTER_HEARTBEAT"}
    for name, times in measured.items():
        if can_dbc.is_diag(DB.get_message_by_name(name)):
            continue  # the tester's read at the end: sporadic, no period to analyse
        assert times["max"] <= bound[name] * 1e3 + 1e-9, (name, times, bound[name])


def test_a_torque_commands_deadline_is_the_motor_slaves_tick():
    # the master ticks at 0.25 T, the slaves at 0.5 T (docs/board-contract.md): 0.25 T
    torque = DB.get_message_by_name("MASTER_TORQUE_CMD_L")
    assert deadline_s(torque, 500.0) == pytest.approx(0.0005)
    status = DB.get_message_by_name("MOTOR_L_STATUS")  # 0.5 T to the master's next 0.25 T
    assert deadline_s(status, 500.0) == pytest.approx(0.0015)
    assert deadline_s(DB.get_message_by_name("MASTER_HEARTBEAT"), 500.0) == pytest.approx(0.1)


# -- what the user sees -------------------------------------------------------------------------

def test_a_bus_too_slow_for_its_frames_no_longer_stays_up_silently(tmp_path):
    slow = tmp_path / "slow.dbc"
    slow.write_text(can_dbc.DBC_PATH.read_text().replace('BA_ "Baudrate" 1000000;', 'BA_ "Baudrate" 125000;'))
    out = tmp_path / "run"
    res = escooter("run", "--lockstep", "--dbc", slow, "--duration", "2", "--out", out)
    last = res.stdout.strip().splitlines()[-1]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["bus_model"].startswith("CAN at 125 kbit/s")
    assert sum(summary["tx_overruns"].values()) > 100 and sum(summary["frames_late"].values()) > 100
    assert "transmit overruns" in last and "past their deadline" in last, last
    # and the firmware's reaction is in the same line: its receivers reject what comes late
    assert "failed E2E" in last or "FAULT" in last, last


def test_dbc_timing_flags_what_misses_its_deadline_and_exits_1():
    ok = escooter("dbc", "--timing")
    assert ok.returncode == 0 and "every one of the 12 messages meets its deadline" in ok.stdout
    slow = escooter("dbc", "--timing", "--bitrate", "125000")
    assert slow.returncode == 1
    assert "MASTER_TORQUE_CMD_L" in slow.stdout and "MISSES" in slow.stdout


@pytest.mark.parametrize("text,says", [
    ("babble message=0x001", "needs rate_hz"),
    ("babble message=0x900 load=0.1", "no 11-bit ID"),
    ("bus_dominant start_s=1", "needs its window's end"),
    ("bit_error message=PLANT_SENSORS board=master", "master does not send PLANT_SENSORS"),
])
def test_a_wire_fault_that_cannot_be_is_one_line_and_exit_2(tmp_path, text, says):
    refused(short_run(tmp_path / "r", "--fault", text), says)


# -- in real time, over a transport with no bus timing of its own -------------------------------

@pytest.mark.realtime
def test_in_real_time_a_bit_error_is_sent_again_and_a_run_of_them_takes_its_sender_off(tmp_path, reaper):
    out = tmp_path / "run"
    rules = ["bit_error message=MASTER_TORQUE_CMD_L p=0.05 start_s=0.5 end_s=1.0",
             "bit_error board=motor-right p=1 start_s=1.5 end_s=1.52"]
    res = subprocess.run(run_cmd(out, udp_bus(), "--scenario", "rest_10s", "--duration", "2.5",
                                 *(x for rule in rules for x in ("--fault", rule))),
                         cwd=ROOT, capture_output=True, text=True, timeout=READY_WAIT_S + 60)
    s = json.loads((out / "summary.json").read_text())
    assert s["bus_model"].endswith("each board's CAN controller emulated: fault confinement, "
                                   "bus-off, no arbitration")
    assert "no bus timing of its own" in s["bus_model"]
    events = (out / "faults.log").read_text().splitlines()
    master_hits = [e for e in events if " rule 1 master tx bit error" in e]
    assert 5 < len(master_hits) < 60  # 250 commands in the window, p = 0.05 each attempt
    c = s["can_controllers"]
    assert c["master"]["transmit_errors"] == len(master_hits) and c["master"]["state"] == "error-active"
    # sent again at once: the left slave missed none of them
    assert s["lost_frames"]["motor-left"] == 0 and s["rejected_frames"]["motor-left"] == 0
    # every other controller saw each error frame (the tap and the boards are on one bus)
    assert c["plant"]["receive_errors"] >= len(master_hits)
    # the right slave's every attempt destroyed for 20 ms: 32 errors take it bus-off, and its
    # driver brings it back (10 ms, then 128 x 11 bit times). The driver polls once a tick, and
    # 32 retransmissions at p = 1 can pass error-passive and reach bus-off between two polls.
    assert c["motor-right"]["bus_off_events"] >= 1
    log = (out / "logs" / "motor-right.log").read_text()
    assert "-> bus-off" in log and "bus-off -> error-active" in log
    if s["verdict"] != "host overrun":
        assert res.returncode == 0, res.stdout[-2000:]
    assert wait_gone(reaper, 10) == []


@pytest.mark.realtime
def test_in_real_time_a_babble_rule_brings_its_own_node_onto_the_bus(tmp_path, reaper):
    out = tmp_path / "run"
    res = subprocess.run(run_cmd(out, udp_bus(), "--scenario", "rest_10s", "--duration", "1.5",
                                 "--fault", "babble message=0x001 rate_hz=500 start_s=0.5 end_s=1.0"),
                         cwd=ROOT, capture_output=True, text=True, timeout=READY_WAIT_S + 60)
    s = json.loads((out / "summary.json").read_text())
    # 500 Hz for 0.5 s from the release: 250 frames, each on record and in bus.log
    assert s["faults"][0]["injected"] == 250
    assert (out / "faults.log").read_text().count(" babbler tx babble ") == 250
    assert s["frames_by_message"]["0x001"] == 250
    assert s["can_controllers"]["babbler"]["state"] == "error-active"
    # its ID is the run's own: no board counts it as a foreign frame
    assert all(e.get("unknown_id", 0) == 0 for e in s["receive_errors"].values())
    if s["verdict"] != "host overrun":
        assert res.returncode == 0, res.stdout[-2000:]
    assert wait_gone(reaper, 10) == []
