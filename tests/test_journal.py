"""bus.log of a real-time run, merged from the boards' journals and the supervisor's tap
(``hil.running.realtime.journal``): every journalled frame, the tapped ones no journal holds, in
time order."""

from __future__ import annotations

import random
import tracemalloc
from collections import Counter
from pathlib import Path

import can
import pytest

from hil.running.realtime.journal import TxJournal, merge

NAMES = {0x080: "PLANT_SENSORS", 0x100: "MASTER_TORQUE_CMD_L", 0x700: "MASTER_HEARTBEAT"}


def frame(t: float, frame_id: int, data: bytes) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=frame_id, data=data, is_extended_id=False)


def write(path: Path, frames) -> None:
    journal = TxJournal(path, "mcast0")
    for msg in frames:
        journal.write(msg)
    journal.close()


def lines(path: Path) -> list[tuple[float, str]]:
    out = []
    for line in path.read_text().splitlines():
        stamp, iface, token, direction = line.split()
        assert iface == "mcast0" and direction == "R"
        out.append((float(stamp[1:-1]), token))
    return out


def test_bus_log_holds_every_journalled_frame_and_the_tapped_ones_no_journal_has(tmp_path):
    plant = [frame(1.0 + 0.002 * k, 0x080, bytes([k % 16, k // 16, 7])) for k in range(500)]
    master = [frame(1.0005 + 0.002 * k, 0x100, bytes([k % 16, 0xAA])) for k in range(500)]
    rng = random.Random(1)
    # The tap heard 60 % of the boards' frames, a little after they were sent, and two frames
    # from elsewhere: one with a board's ID (a replay), one with an unknown ID.
    heard = [frame(m.timestamp + 0.0003, m.arbitration_id, m.data) for m in plant + master
             if rng.random() < 0.6]
    foreign = [frame(1.3001, 0x080, bytes([9, 9])), frame(1.5002, 0x7FF, b"\x00")]
    tap = sorted(heard + foreign, key=lambda m: m.timestamp)
    write(tmp_path / "tx-plant.log", plant)
    write(tmp_path / "tx-master.log", master)
    write(tmp_path / "tap.log", tap)
    counts = merge({"plant": tmp_path / "tx-plant.log", "master": tmp_path / "tx-master.log"},
                   tmp_path / "tap.log", tmp_path / "bus.log")
    got = lines(tmp_path / "bus.log")
    want = sorted([(m.timestamp, f"{m.arbitration_id:03X}#{m.data.hex().upper()}")
                   for m in plant + master] + [(1.3001, "080#0909"), (1.5002, "7FF#00")])
    assert [token for _, token in got] == [token for _, token in want]
    assert [t for t, _ in got] == sorted(t for t, _ in got)  # in time order
    assert counts.only_tapped == Counter({0x080: 1, 0x7FF: 1})
    assert sum(counts.tap_missed.values()) == 1000 - len(heard)
    assert counts.in_bus_log == Counter({0x080: 501, 0x100: 500, 0x7FF: 1})
    missing, elsewhere = counts.account({"plant": {"PLANT_SENSORS": 500}, "master":
                                         {"MASTER_TORQUE_CMD_L": 500}}, NAMES)
    assert missing == {} and elsewhere == {"PLANT_SENSORS": 1, "0x7FF": 1}


def test_repeated_payloads_match_one_for_one_and_a_tap_ahead_of_the_journal_too(tmp_path):
    # A heartbeat whose 4-bit counter wraps: the same payload every 16 frames, 0.1 s apart. The
    # tap's clock reads 1 ms early here (it is still one clock; a copy may seem to precede).
    sent = [frame(10.0 + 0.1 * k, 0x700, bytes([k % 16])) for k in range(64)]
    write(tmp_path / "tx-master.log", sent)
    write(tmp_path / "tap.log", [frame(m.timestamp - 0.001, 0x700, m.data) for m in sent])
    counts = merge({"master": tmp_path / "tx-master.log"}, tmp_path / "tap.log", tmp_path / "bus.log")
    assert len(lines(tmp_path / "bus.log")) == 64
    assert not counts.only_tapped and not counts.tap_missed


def test_a_journal_short_of_what_its_board_sent_is_made_up_by_the_tap_or_counted_missing(tmp_path):
    sent = [frame(1.0 + 0.002 * k, 0x100, bytes([k % 16])) for k in range(100)]
    write(tmp_path / "tx-master.log", sent[:90])  # its last 10 never reached the file
    write(tmp_path / "tap.log", sent[:95])  # the tap heard 5 of those
    counts = merge({"master": tmp_path / "tx-master.log"}, tmp_path / "tap.log", tmp_path / "bus.log")
    assert len(lines(tmp_path / "bus.log")) == 95
    missing, elsewhere = counts.account({"master": {"MASTER_TORQUE_CMD_L": 100}}, NAMES)
    assert missing == {"MASTER_TORQUE_CMD_L": 5} and elsewhere == {}


def test_a_line_cut_short_by_a_kill_is_no_frame(tmp_path):
    path = tmp_path / "tx-hmi.log"
    write(path, [frame(1.0, 0x700, b"\x01")])
    with open(path, "a") as f:
        f.write("(1.100000) mcast0 70")  # the process died mid-line
    counts = merge({"hmi": path}, tmp_path / "no-tap.log", tmp_path / "bus.log")
    assert lines(tmp_path / "bus.log") == [(1.0, "700#01")] and counts.in_bus_log == Counter({0x700: 1})


@pytest.mark.slow
def test_memory_stays_flat_however_long_the_run(tmp_path):
    def peak_bytes(n: int) -> int:
        folder = tmp_path / str(n)
        folder.mkdir()
        frames = [frame(1.0 + 0.0002 * k, 0x080, k.to_bytes(8, "little")) for k in range(n)]
        write(folder / "tx-plant.log", frames)
        write(folder / "tap.log", frames[::2])
        tracemalloc.start()
        merge({"plant": folder / "tx-plant.log"}, folder / "tap.log", folder / "bus.log")
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return peak

    # 10x the frames (every payload distinct, so nothing is shared) within 1.5x the memory:
    # only the matching window's frames (5000 per simulated second here) are held.
    assert peak_bytes(100_000) < 1.5 * peak_bytes(10_000)
