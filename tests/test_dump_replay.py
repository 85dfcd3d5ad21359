"""dump and replay: candump filters and line formats, a log replayed into a lone master, and both
commands end to end over udp_multicast (interface-local ff01:: groups only)."""

from __future__ import annotations

import os
import random
import re
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

import can_dbc
from firmware.hal.e2e import frame_crc
from hil import scenarios as scenario_mod
from hil.canbus.timing import analyse
from hil.cli import main as cli
from hil.cli.replay import outgoing
from hil.errors import EscooterError, LogReadError
from hil.running.boards import build_board
from hil.running.lockstep import run_lockstep
from hil.running.plan import RunPlan
from hil.tools.dump import Decoder, wait_listening
from hil.tools.replay import read_log, replay_into_board
from hil.transport.candump import format_frame, format_log_frame, iface_label
from hil.transport.filters import (
    CAN_EFF_FLAG,
    CanFilter,
    FilterError,
    bus_filters,
    parse_filter,
    parse_filters,
    passes,
)
from hil.transport.spec import BusSpec, parse_spec, socketcan_state
from tests.cli import ROOT, escooter_cmd, first_fast, send_frames, udp_bus
from tests.processes import IN_VM, without_network

# dump starts in about 0.4 s here; in the emulated VM of the README (ESCOOTER_SLOW_MACHINE=1)
# it took 31 s, old and new code alike.
LISTEN_WAIT_S = 120.0 if IN_VM else 15.0
TORQUE_IDS = (0x100, 0x101)  # MASTER_TORQUE_CMD_L/R
LOG_LINE = re.compile(r"\(\d{10}\.\d{6}\) mcast0 [0-9A-F]{3}#(?:[0-9A-F]{2})*")


def frame(can_id, data=b"", extended=False, remote=False, dlc=None, ts=0.0):
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=extended,
                       is_remote_frame=remote, dlc=dlc, timestamp=ts)


# -- filters ------------------------------------------------------------------------------------
def test_filter_id_mask_passes_equal_masked_ids():
    f = parse_filter("100:7FE")
    assert f == CanFilter(0x100, 0x7FE, invert=False)
    assert [i for i in range(0x0FE, 0x104) if f.matches(frame(i))] == [0x100, 0x101]


def test_filter_inverted_passes_the_rest():
    f = parse_filter("700~700")
    assert f.invert
    assert f.matches(frame(0x100)) and f.matches(frame(0x6FF))
    assert not f.matches(frame(0x700)) and not f.matches(frame(0x705))


def test_filters_are_ored_and_none_passes_everything():
    filters = parse_filters(["100:7FF", "705:7FF"])
    assert [passes(frame(i), filters) for i in (0x100, 0x101, 0x705)] == [True, False, True]
    assert passes(frame(0x123), ())
    # An inverted filter OR'ed with anything: what either passes, passes.
    mixed = parse_filters(["100:7FF", "000~000"])  # the second passes nothing
    assert passes(frame(0x100), mixed) and not passes(frame(0x200), mixed)


def test_filter_eight_digits_is_extended_like_candump():
    f = parse_filter("12345678:DFFFFFFF")  # candump's example: only extended ID 12345678
    assert f.can_id == 0x12345678 | CAN_EFF_FLAG
    assert f.matches(frame(0x12345678, extended=True))
    assert not f.matches(frame(0x12345678, extended=True, remote=True))
    assert not parse_filter("678:7FF").matches(frame(0x679))
    assert parse_filter("678:7FF").matches(frame(0x12345678, extended=True))  # low 11 bits


@pytest.mark.parametrize("text", ["", "123", "12G:7FF", "123:7FF:1", "123456789:7FF",
                                  "0x100:7FF", "#FFFFFFFF", "100;7FF", "100:"])
def test_bad_filter_text_is_one_clear_error(text):
    with pytest.raises(FilterError) as exc:
        parse_filter(text)
    assert isinstance(exc.value, EscooterError) and isinstance(exc.value, ValueError)
    msg = str(exc.value)
    assert repr(text) in msg and "ID:MASK" in msg and "\n" not in msg


def test_only_plain_filters_are_pushed_down_to_the_bus():
    assert bus_filters(()) is None
    assert bus_filters(parse_filters(["100:7FE", "12345678:1FFFFFFF"])) == [
        {"can_id": 0x100, "can_mask": 0x7FE}, {"can_id": 0x12345678, "can_mask": 0x1FFFFFFF}]
    assert bus_filters(parse_filters(["100:7FE", "700~700"])) is None  # '~' may pass anything


# -- line formats -------------------------------------------------------------------------------
DATA = bytes.fromhex("DEADBEEF01234567")
DEFAULT_LINES = [  # candump vcan0, DLC 0..8 (no data: candump ends the line in one space)
    "  vcan0  123   [0] ",
    "  vcan0  123   [1]  DE",
    "  vcan0  123   [2]  DE AD",
    "  vcan0  123   [3]  DE AD BE",
    "  vcan0  123   [4]  DE AD BE EF",
    "  vcan0  123   [5]  DE AD BE EF 01",
    "  vcan0  123   [6]  DE AD BE EF 01 23",
    "  vcan0  123   [7]  DE AD BE EF 01 23 45",
    "  vcan0  123   [8]  DE AD BE EF 01 23 45 67",
]
LOG_LINES = [  # candump -L vcan0
    "(1734567890.123456) vcan0 123#",
    "(1734567890.123456) vcan0 123#DE",
    "(1734567890.123456) vcan0 123#DEAD",
    "(1734567890.123456) vcan0 123#DEADBE",
    "(1734567890.123456) vcan0 123#DEADBEEF",
    "(1734567890.123456) vcan0 123#DEADBEEF01",
    "(1734567890.123456) vcan0 123#DEADBEEF0123",
    "(1734567890.123456) vcan0 123#DEADBEEF012345",
    "(1734567890.123456) vcan0 123#DEADBEEF01234567",
]


@pytest.mark.parametrize("dlc", range(9))
def test_default_line_is_candumps(dlc):
    assert format_frame(frame(0x123, DATA[:dlc]), "vcan0") == DEFAULT_LINES[dlc]


@pytest.mark.parametrize("dlc", range(9))
def test_log_line_is_candump_L(dlc):
    msg = frame(0x123, DATA[:dlc], ts=1734567890.123456)
    assert format_log_frame(msg, "vcan0") == LOG_LINES[dlc]


def test_other_frame_kinds_and_small_timestamps():
    assert format_frame(frame(0x7, b"\x01"), "can0") == "  can0  007   [1]  01"
    assert format_frame(frame(0x12345678, b"\x01\x02", extended=True), "vcan0") == \
        "  vcan0  12345678   [2]  01 02"
    assert format_frame(frame(0x456, remote=True, dlc=4), "vcan0") == \
        "  vcan0  456   [4]  remote request"
    assert format_log_frame(frame(0x12345678, b"\xAB", extended=True, ts=0.0005), "vcan0") == \
        "(0000000000.000500) vcan0 12345678#AB"  # candump pads the seconds to 10 digits
    assert format_log_frame(frame(0x456, remote=True, dlc=4, ts=2.0), "vcan0") == \
        "(0000000002.000000) vcan0 456#R4"


def test_log_lines_read_back_with_python_can(tmp_path):
    frames = [frame(0x123, DATA[:n], ts=1734567890.0 + n / 1000) for n in range(9)]
    frames.append(frame(0x1ABCDEF0, b"\x01", extended=True, ts=1734567891.5))
    path = tmp_path / "dump.log"
    path.write_text("".join(format_log_frame(m, "mcast0") + "\n" for m in frames))
    back = list(can.LogReader(path))
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data), m.channel) for m in back] == \
        [(m.arbitration_id, m.is_extended_id, bytes(m.data), "mcast0") for m in frames]
    assert [m.timestamp for m in back] == pytest.approx([m.timestamp for m in frames], abs=1e-6)


def test_iface_labels():
    assert iface_label(parse_spec("udp_multicast:[ff01::e5c0:77:1]:45001")) == "mcast0"
    assert iface_label(parse_spec("socketcan:vcan0")) == "vcan0"
    assert iface_label(parse_spec("virtual:bench")) == "bench"
    assert iface_label(BusSpec("pcan", "PCAN_USBBUS1")) == "PCAN_USBBUS1"
    assert iface_label(BusSpec("slcan", "/dev/ttyACM0@115200")) == "slcan"


def test_decoding_names_the_message_and_decodes_choices():
    db = can_dbc.default_database()
    decode = Decoder(db)
    msg = db.get_message_by_name("MASTER_TORQUE_CMD_L")
    data = bytearray(msg.encode({"TorqueCmd": -1.25, "Enable": 1, "Counter": 3, "CRC": 0}))
    data[-1] = frame_crc(0x100, data)
    assert decode(frame(0x100, data)) == \
        f"MASTER_TORQUE_CMD_L TorqueCmd=-1.25 N.m Enable=ON Counter=3 CRC={data[-1]}"
    data[-1] ^= 1  # as its receivers judge it: shown, and said to be rejected
    assert decode(frame(0x100, data)) == (f"MASTER_TORQUE_CMD_L TorqueCmd=-1.25 N.m Enable=ON "
                                          f"Counter=3 CRC={data[-1]} (bad CRC: its receivers reject it)")
    assert decode(frame(0x555, b"\x00")) == ""  # not in the DBC
    assert decode(frame(0x100, b"\x00")) == "MASTER_TORQUE_CMD_L (wrong length: 1 bytes, the DBC says 4)"


# -- a recorded run replayed into one board -----------------------------------------------------
def fig7_run_on(tmp_path_factory, bus_model: str):
    """A 1 s paper_fig7 lockstep run on a bus model: (scenario, folder with bus.log)."""
    sc = scenario_mod.load("paper_fig7").with_overrides(duration_s=1.0)
    sc = sc.with_values({("bus", "model"): bus_model}, "test")
    out = tmp_path_factory.mktemp(f"fig7-{bus_model}")
    run_lockstep(RunPlan.build(sc, can_dbc.default_database()), out)
    return sc, out


@pytest.fixture(scope="module")
def fig7_run(tmp_path_factory):
    return fig7_run_on(tmp_path_factory, "can")


@pytest.fixture(scope="module")
def fig7_ideal(tmp_path_factory):
    return fig7_run_on(tmp_path_factory, "ideal")


def replayed_master(run):
    sc, out = run
    with can.LogReader(out / "bus.log") as reader:
        recorded = list(reader)
    master = build_board("master", sc, can_dbc.default_database())
    return recorded, replay_into_board(recorded, master), master


def torque(frames):
    return [(m.arbitration_id, bytes(m.data), m.timestamp) for m in frames
            if m.arbitration_id in TORQUE_IDS]


def test_replaying_bus_log_into_a_lone_master_gives_its_torque_commands(fig7_run, fig7_ideal):
    # On the ideal bus a frame arrives when it is sent: the same frames at the same times.
    recorded, produced, master = replayed_master(fig7_ideal)
    want, got = torque(recorded), torque(produced)
    assert len(want) > 1000 and len(got) == len(want)
    assert [(i, d, f"{t:f}") for i, d, t in got] == [(i, d, f"{t:f}") for i, d, t in want]
    assert master.state.name == "BALANCE"
    # On the modelled bus, bus.log has each at its end of frame: the same bytes, each within the
    # analysis's worst-case response after the tick that sent it (0.305 ms for the left one,
    # 0.400 ms for the right at 1 Mbit/s: escooter-sil dbc --timing).
    recorded, produced, master = replayed_master(fig7_run)
    want, got = torque(recorded), torque(produced)
    assert [(i, d) for i, d, _ in got] == [(i, d) for i, d, _ in want]
    worst = {r.msg.frame_id: r.response_s for r in analyse(can_dbc.default_database(), 500.0, 1_000_000)}
    assert all(0 < t_bus - t_sent <= worst[i] for (i, _, t_sent), (_, _, t_bus) in zip(got, want))
    assert master.state.name == "BALANCE"


def test_replay_into_board_stops_at_until_s(fig7_run):
    sc, out = fig7_run
    master = build_board("master", sc, can_dbc.default_database())
    produced = replay_into_board(read_log(out / "bus.log"), master, until_s=0.1)
    times = [m.timestamp for m in produced if m.arbitration_id == 0x100]
    assert len(times) == 50 and max(times) <= 0.1  # ticks at 0.0005, 0.0025, ... 0.0985


def test_replay_sends_what_the_filters_select_from_a_candump_l_file(tmp_path):
    # A real `candump -l` file: no R/T suffix, another interface name, extended and remote frames.
    path = tmp_path / "candump-2024-05-01_120000.log"
    path.write_text("(1714564800.000100) can0 123#DEADBEEF\n"
                    "(1714564800.000200) can0 12345678#0102\n"
                    "(1714564800.000300) can0 456#R\n"
                    "(1714564800.000400) can0 700#\n"
                    "(1714564800.000500) can0 701#00\n"
                    "(1714564800.000600) can0 124#01\n"
                    "(1714564800.000700) can0 1FF#02\n")
    channel = f"dr-{random.randrange(1 << 30)}"
    with can.Bus(interface="virtual", channel=channel) as rx:
        rc = cli.main(["replay", str(path), "100:700", "12345678:1FFFFFFF", "456:7FF", "--fast",
                       "--bus", f"virtual:{channel}", "--skip-ids", "124:7FF", "-n", "3"])
        got = []
        while (m := rx.recv(0.2)) is not None:
            got.append(m)
    assert rc == 0
    assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, bytes(m.data)) for m in got] == [
        (0x123, False, False, b"\xDE\xAD\xBE\xEF"), (0x12345678, True, False, b"\x01\x02"),
        (0x456, False, True, b"")]


def test_replayed_frames_are_restamped_by_the_bus():
    sent = outgoing(can.Message(arbitration_id=0x101, data=b"\x01\x02\x03\x04", channel="sil0",
                                is_rx=True, timestamp=1.5))
    assert (sent.arbitration_id, bytes(sent.data), sent.dlc) == (0x101, b"\x01\x02\x03\x04", 4)
    assert sent.channel is None and sent.is_rx is False


# -- end to end over udp_multicast --------------------------------------------------------------
@pytest.fixture
def spawn():
    """Start processes; every one is killed (by PID) and reaped at teardown, pass or fail."""
    procs: list[subprocess.Popen] = []

    def start(*args, **kwargs) -> subprocess.Popen:
        kwargs.setdefault("stdout", subprocess.PIPE)
        kwargs.setdefault("stderr", subprocess.PIPE)
        p = subprocess.Popen(escooter_cmd(*args), cwd=ROOT, **kwargs)
        procs.append(p)
        return p

    try:
        yield start
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
            for pipe in (p.stdout, p.stderr):
                if pipe is not None:
                    pipe.close()


def read_lines(proc: subprocess.Popen, n: int, timeout: float = 10.0) -> list[str]:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    buf = b""
    deadline = time.monotonic() + timeout
    while buf.count(b"\n") < n and time.monotonic() < deadline:
        if sel.select(deadline - time.monotonic()):
            chunk = os.read(proc.stdout.fileno(), 65536)
            if not chunk:
                break
            buf += chunk
    sel.close()
    return buf.decode().splitlines()


# --fast sends ~25k frames/s, a little faster than dump prints; the backlog waits in the UDP
# receive buffer, which holds only ~500 datagrams where rmem_max is the kernel default (208 kB)
# and the process cannot force more. So the burst stays below that, wherever the test runs
# (hil/bench/dump_rate.py measures the sustained rate). The first 400 frames hold all 14 messages.
BURST = 400


@pytest.mark.slow
def test_dump_follows_replay_over_udp_multicast(fig7_run, spawn, tmp_path):
    _, out = fig7_run
    log = out / "bus.log"
    recorded = list(read_log(log))[:BURST]
    n = len(recorded)
    bus, blf = udp_bus(), tmp_path / "dump.blf"
    dump = spawn("dump", "--bus", bus, "-L", "-n", n, "--timeout", 5, "--record", blf)
    wait_listening(dump, LISTEN_WAIT_S)
    replay = subprocess.run(escooter_cmd("replay", log, "--fast", "-n", n, "--bus", bus), cwd=ROOT,
                            capture_output=True, text=True, timeout=60)
    assert replay.returncode == 0, replay.stderr
    assert f"replayed {n} frames" in replay.stdout
    stdout, stderr = dump.communicate(timeout=30)
    assert dump.returncode == 0, stderr
    lines = stdout.decode().splitlines()
    assert len(lines) == n
    assert all(LOG_LINE.fullmatch(line) for line in lines), lines[:3]
    # Same frames, same order: ID#DATA of every line against the recording.
    assert [line.split(" ", 2)[2] for line in lines] == \
        [f"{m.arbitration_id:03X}#{m.data.hex().upper()}" for m in recorded]
    # The -L lines are what cantools decode reads.
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(can_dbc.DBC_PATH)],
                             input=stdout, capture_output=True, timeout=60)
    assert decoded.returncode == 0, decoded.stderr
    db = can_dbc.default_database()
    names = {db.get_message_by_frame_id(m.arbitration_id).name for m in recorded}
    # every message but EMERGENCY (never in FAULT), BENCH_RIDER (only while the live page
    # drives a run) and the diagnostics (the tester's read comes at the end, after this burst)
    assert names == {m.name for m in db.messages if not can_dbc.is_diag(m)} - {"EMERGENCY",
                                                                                "BENCH_RIDER"}
    text = decoded.stdout.decode()
    for name in names:
        assert f"{name}(" in text, name
    assert text.count("MASTER_TORQUE_CMD_L(") == sum(m.arbitration_id == 0x100 for m in recorded)
    # The record holds every printed frame.
    with can.LogReader(blf) as reader:
        back = list(reader)
    assert len(back) == n
    assert [m.arbitration_id for m in back] == [m.arbitration_id for m in recorded]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
@pytest.mark.slow
def test_dump_stops_cleanly_on_a_signal_and_keeps_the_record(spawn, tmp_path, sig):
    bus, rec = udp_bus(), tmp_path / "rec.log"
    dump = spawn("dump", "--bus", bus, "--record", rec, "--decode", "100:7FF", "101:7FF")
    wait_listening(dump, LISTEN_WAIT_S)
    torque = [frame(0x100 + i % 3, bytes([i, 0, 1, 0x5A])) for i in range(30)]
    send_frames(bus, torque)
    lines = read_lines(dump, 20)
    assert len(lines) == 20  # 0x102 filtered out
    assert lines[0].startswith("  mcast0  100   [4]  00 00 01 5A  MASTER_TORQUE_CMD_")
    dump.send_signal(sig)
    _, stderr = dump.communicate(timeout=10)
    assert dump.returncode == 0, stderr
    assert b"Traceback" not in stderr
    with can.LogReader(rec) as reader:
        back = list(reader)
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == \
        [(m.arbitration_id, bytes(m.data)) for m in torque if m.arbitration_id != 0x102]
    assert {m.channel for m in back} == {"mcast0"}


@pytest.mark.slow
def test_dump_ends_quietly_when_its_reader_goes_away(spawn):
    bus = udp_bus()
    dump = spawn("dump", "--bus", bus)
    wait_listening(dump, LISTEN_WAIT_S)
    send_frames(bus, [frame(0x123, b"\x01")])
    assert read_lines(dump, 1) == ["  mcast0  123   [1]  01"]
    dump.stdout.close()  # like `escooter-sil dump | head -1`
    deadline = time.monotonic() + 10
    while dump.poll() is None and time.monotonic() < deadline:
        send_frames(bus, [frame(0x123, b"\x02")] * 5)
        time.sleep(0.05)
    assert dump.wait(timeout=5) == 0
    stderr = dump.stderr.read().decode()
    assert "Traceback" not in stderr and "Exception" not in stderr and "BrokenPipe" not in stderr


@pytest.mark.slow
def test_dump_timeout_ends_an_idle_dump(spawn):
    dump = spawn("dump", "--bus", udp_bus(), "--timeout", "0.3")
    wait_listening(dump, LISTEN_WAIT_S)
    stdout, _ = dump.communicate(timeout=10)
    assert dump.returncode == 0 and stdout == b""


# -- what the user can get wrong ----------------------------------------------------------------
def bad_input_cases(tmp_path: Path):
    garbage = tmp_path / "garbage.log"
    garbage.write_text("this is not a candump log\n")
    binary = tmp_path / "garbage.blf"
    binary.write_bytes(b"\x00\x01 not a BLF file")
    unknown = tmp_path / "bus.xyz"
    unknown.write_text("(0.0) vcan0 123#00\n")
    udp = "udp_multicast:[ff01::e5c0:1:1]:50000"
    return {
        "unknown bus spec": (["dump", "--bus", "can42:x"], "unknown bus spec"),
        "group outside ff01::/16": (["dump", "--bus", "udp_multicast:[ff02::1]:50000"], "ff01::/16"),
        "ipv4 group": (["replay", garbage, "--bus", "udp_multicast:[239.1.2.3]:50000"], "ff01::/16"),
        "no vcan0": (["dump", "--bus", "socketcan:vcan0"], "vcan0"),
        "bad filter": (["dump", "--bus", udp, "10G:7FF"], "ID:MASK"),
        "missing log": (["replay", tmp_path / "nope.log", "--bus", udp], "no such file"),
        "garbage log": (["replay", garbage, "--bus", udp], "garbage.log, line 1: no CAN frame as written"),
        "garbage blf": (["replay", binary, "--bus", udp], "not a valid .blf file"),
        "unknown suffix": (["replay", unknown, "--bus", udp], "unknown log format '.xyz'"),
        "bad record suffix": (["dump", "--bus", udp, "--record", tmp_path / "x.foo"], "--record"),
    }


CASES = ["unknown bus spec", "group outside ff01::/16", "ipv4 group", "no vcan0", "bad filter",
         "missing log", "garbage log", "garbage blf", "unknown suffix", "bad record suffix"]


@pytest.mark.parametrize("case", first_fast(2, CASES))
def test_bad_input_is_one_line_and_exit_2(tmp_path, case):
    if case == "no vcan0" and socketcan_state("vcan0") == "up":
        pytest.skip("vcan0 exists and is up on this machine")
    args, expect = bad_input_cases(tmp_path)[case]
    cmd = escooter_cmd(*args)
    if "ff01::/16" in expect:  # a group that can leave the host: never let it be opened
        cmd = without_network(cmd)
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"escooter-sil {args[0]}: error: ") and expect in lines[0]
    assert "Traceback" not in r.stderr


def test_garbled_log_is_refused_before_any_frame_is_sent(tmp_path):
    path = tmp_path / "half.log"
    path.write_text("(0.000100) can0 123#01\n(0.000200) can0 123#02\nbroken line here and more\n")
    channel = f"dr-{random.randrange(1 << 30)}"
    args = cli.build_parser().parse_args(["replay", str(path), "--bus", f"virtual:{channel}"])
    with can.Bus(interface="virtual", channel=channel) as rx:
        with pytest.raises(LogReadError, match=r"half\.log, line 3: no CAN frame as written"):
            args._main(args)
        assert rx.recv(0.1) is None


MALFORMED = [  # (line, what the refusal says): no CAN frame as written, whatever python-can reads
    ("(0.000000) sil0 080#F8979", "odd number of hexadecimal digits (5)"),  # read as F8 97 09, DLC 2
    ("(0.000000) sil0 080#F8979 R", "odd number of hexadecimal digits (5)"),
    ("(0.000000) sil0 080#000102030405060708", "9 data bytes cannot be a classic CAN frame"),
    ("(0.000000) sil0 800#00", "ID 800 is above 7FF"),
    ("(0.000000) sil0 080#F8G9", "is not hexadecimal"),
    ("(0.000000) sil0 80#F8", "3- or 8-digit hexadecimal ID"),
    ("(0.000000) sil0 123##1" + "AB" * 9, "9 data bytes cannot be a CAN FD frame"),
]


@pytest.mark.parametrize("line,says", MALFORMED)
def test_a_line_that_is_no_frame_as_written_refuses_the_log_before_anything_is_sent(tmp_path, line,
                                                                                 says):
    # Before: replay sent '080#F8979' as F8 97 09 with exit 0 and no word.
    path = tmp_path / "bus.log"
    path.write_text(f"(0.000000) sil0 123#01\n{line}\n(0.002000) sil0 123#02\n")
    channel = f"dr-{random.randrange(1 << 30)}"
    with can.Bus(interface="virtual", channel=channel) as rx:
        args = cli.build_parser().parse_args(["replay", str(path), "--fast", "--bus", f"virtual:{channel}"])
        with pytest.raises(LogReadError) as refusal:
            args._main(args)
        assert rx.recv(0.1) is None  # not even the good frame before it
    text = str(refusal.value)
    assert text.startswith(f"{path}, line 2: no CAN frame as written: {line!r}: ") and says in text, text
    assert text.endswith("; nothing was sent") and "\n" not in text


def test_the_refusal_is_one_line_and_exit_2_from_the_command_line(tmp_path):
    path = tmp_path / "odd.log"
    path.write_text("(0.000000) sil0 080#F8979\n")
    r = subprocess.run(escooter_cmd("replay", path, "--bus", "virtual:odd"), cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert (r.returncode, r.stdout) == (2, "")
    assert r.stderr.splitlines() == [f"escooter-sil replay: error: {path}, line 1: no CAN frame as "
                                     "written: '(0.000000) sil0 080#F8979': data 'F8979' has an odd "
                                     "number of hexadecimal digits (5): not whole bytes; nothing was sent"]


def test_frames_malformed_for_the_dbc_are_sent_exactly_as_written(tmp_path):
    # The way to test a board's receive checks: a CAN frame the DBC calls malformed goes out
    # byte for byte: PLANT_SENSORS 3 bytes long (DLC 8 in the DBC), the same 8 bytes with a CRC
    # one off, an ID the DBC lacks, a remote frame, an empty frame.
    good = "004897F505800568"
    lines = ["080#F89709", f"080#{good[:-2]}69", "7AB#DEADBEEF", "080#R8", "080#"]
    path = tmp_path / "malformed.log"
    path.write_text("".join(f"({i / 1000:.6f}) sil0 {x} R\n" for i, x in enumerate(lines)))
    channel = f"dr-{random.randrange(1 << 30)}"
    with can.Bus(interface="virtual", channel=channel) as rx:
        assert cli.main(["replay", str(path), "--fast", "--bus", f"virtual:{channel}"]) == 0
        got = []
        while (m := rx.recv(0.2)) is not None:
            got.append(m)
    assert [(m.arbitration_id, m.is_remote_frame, m.dlc, bytes(m.data).hex().upper()) for m in got] == [
        (0x080, False, 3, "F89709"), (0x080, False, 8, good[:-2] + "69"), (0x7AB, False, 4, "DEADBEEF"),
        (0x080, True, 8, ""), (0x080, False, 0, "")]


def test_a_frame_of_another_format_that_is_no_can_frame_is_refused_at_its_place(tmp_path):
    # python-can's ASC reader takes "d 8 01 02 03" as a DLC of 8 with 3 bytes, and an 11-bit 923.
    path = tmp_path / "x.asc"
    path.write_text("date Mon Dec 21 05:00:00.000 pm 2026\nbase hex  timestamps absolute\n"
                    "Begin Triggerblock Mon Dec 21 05:00:00.000 pm 2026\n"
                    "   0.000000 1  123             Rx   d 2 01 02\n"
                    "   0.001000 1  123             Rx   d 8 01 02 03\nEnd TriggerBlock\n")
    refusal = r"x\.asc: frame 2 is no CAN frame as read \(DLC 8 with 3 data bytes\)"
    with pytest.raises(LogReadError, match=refusal):
        list(read_log(path))


# -- SocketCAN, when this machine has it ------------------------------------------------------
@pytest.mark.skipif(socketcan_state("vcan0") != "up",
                    reason="needs SocketCAN vcan0 up (sudo modprobe vcan && sudo ip link add dev "
                           "vcan0 type vcan && sudo ip link set up vcan0); this kernel has none")
def test_dump_on_socketcan_vcan0(spawn):
    dump = spawn("dump", "--bus", "socketcan:vcan0", "-n", "3", "--timeout", "5", "123:7FF")
    wait_listening(dump, LISTEN_WAIT_S)
    with can.Bus(interface="socketcan", channel="vcan0") as bus:
        for m in (frame(0x123, b"\xDE\xAD"), frame(0x124, b"\x00"), frame(0x123, b""),
                  frame(0x123, DATA)):
            bus.send(m)
    stdout, stderr = dump.communicate(timeout=10)
    assert dump.returncode == 0, stderr
    assert stdout.decode().splitlines() == [
        "  vcan0  123   [2]  DE AD", "  vcan0  123   [0] ",
        "  vcan0  123   [8]  DE AD BE EF 01 23 45 67"]
