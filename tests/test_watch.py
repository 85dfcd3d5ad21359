"""escooter-sil watch: the live view decoded from a lockstep run's bus.log, its Bokeh page, the
server as a user starts it (127.0.0.1 only, the URL on stderr, a clean exit), and its refusals."""

from __future__ import annotations

import asyncio
import math
import os
import re
import selectors
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from collections import Counter
from pathlib import Path

import can
import pytest

import can_dbc
from firmware.hal.e2e import frame_crc
from hil import scenario as scenario_mod
from hil.busload import frame_bits
from hil.lockstep import run_lockstep
from hil.watch.live import LiveView
from tests.cli import ROOT, escooter, refused
from tests.processes import pids_with, reap

DB = can_dbc.default_database()
NAMES = can_dbc.frame_names(DB)
HEARTBEATS = ("MASTER", "MOTOR_L", "MOTOR_R", "HMI", "PLANT")
URL_LINE = re.compile(rb"^http://127\.0\.0\.1:(\d+)/$", re.M)


@pytest.fixture(scope="module")
def bus_log(tmp_path_factory) -> Path:
    """bus.log of a 1.5 s lockstep run of the default scenario (the master balances)."""
    out = tmp_path_factory.mktemp("watch") / "run"
    summary = run_lockstep(scenario_mod.load("default").with_overrides(duration_s=1.5), out, DB)
    assert summary["master_state"] == "BALANCE", summary
    return out / "bus.log"


def read_frames(path: Path) -> list[can.Message]:
    with can.LogReader(path) as reader:
        return list(reader)


def of(frames, name: str) -> list[can.Message]:
    return [m for m in frames if NAMES[m.arbitration_id] == name]


def fed(frames, **kwargs) -> LiveView:
    view = LiveView(DB, **kwargs)
    for msg in frames:
        view.on_message_received(msg)
    return view


def decoded(msg: can.Message, decode_choices: bool = False) -> dict:
    return DB.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=decode_choices)


# -- LiveView -------------------------------------------------------------------------------------
def test_counts_series_and_states_are_those_of_bus_log(bus_log):
    frames = read_frames(bus_log)
    view = fed(frames)
    state = view.snapshot()

    assert state.frames == Counter(NAMES[m.arbitration_id] for m in frames)
    assert state.rejected == {} and state.unknown_ids == {} and state.error_frames == 0

    t0 = frames[0].timestamp
    telemetry = of(frames, "MASTER_TELEMETRY")
    new = view.take_new()
    assert new["MASTER_TELEMETRY.ThetaHat"] == ([m.timestamp - t0 for m in telemetry],
                                                [decoded(m)["ThetaHat"] for m in telemetry])
    for series in ("MASTER_TORQUE_CMD_L.TorqueCmd", "MOTOR_R_STATUS.WheelSpeed",
                   "MASTER_HMI.Pitch"):
        assert len(new[series][0]) == state.frames[series.split(".")[0]]
    assert all(ts == [] and vs == [] for ts, vs in view.take_new().values())  # nothing new since

    for board in HEARTBEATS:
        last = of(frames, f"{board}_HEARTBEAT")[-1]
        assert state.boards[board].state == str(decoded(last, True)["NodeState"])
        assert state.boards[board].heard_s == last.timestamp - t0
    assert state.boards["MASTER"].state == "BALANCE"
    assert state.boards["MOTOR_L"].state == state.boards["MOTOR_R"].state == "RUNNING"
    assert state.master_fault == "NONE" and state.master_warnings == 0
    assert state.emergencies == 0 and state.emergency_fault is None


def test_bus_load_is_the_last_second_of_frames(bus_log):
    frames = read_frames(bus_log)
    state = fed(frames).snapshot()
    newest = max(m.timestamp for m in frames)
    for name in ("MASTER_TORQUE_CMD_L", "MOTOR_L_STATUS", "MASTER_HEARTBEAT"):
        recent = [m for m in of(frames, name) if m.timestamp > newest - 1.0]
        bits = sum(frame_bits(m.dlc) for m in recent)
        assert state.load[name] == pytest.approx(bits / can_dbc.bitrate(DB))
    assert state.bus_load == pytest.approx(sum(state.load.values()))
    assert 0.2 < state.bus_load < 1.0  # the whole matrix at 500 Hz, worst-case stuffing


def frame(name: str, data: bytes, ts: float, **kwargs) -> can.Message:
    return can.Message(timestamp=ts, arbitration_id=DB.get_message_by_name(name).frame_id,
                       is_extended_id=False, data=data, **kwargs)


def with_counter(msg: can.Message, counter: int) -> bytes:
    """The frame's payload with another counter, its CRC right."""
    m = DB.get_message_by_frame_id(msg.arbitration_id)
    values = dict(decoded(msg), Counter=counter % 16, CRC=0)
    data = bytearray(m.encode(values))
    data[-1] = frame_crc(m.frame_id, data)
    return bytes(data)


def test_rejected_frames_are_counted_never_raised_nor_plotted(bus_log):
    frames = read_frames(bus_log)
    view = fed(frames)
    view.take_new()  # the log's points
    last_cmd = of(frames, "MASTER_TORQUE_CMD_L")[-1]
    counter = decoded(last_cmd)["Counter"]
    ts = frames[-1].timestamp + 0.001
    flipped = bytearray(last_cmd.data)
    flipped[-1] ^= 0x01
    bad = [
        frame("MASTER_TORQUE_CMD_L", bytes(flipped), ts),  # a CRC bit flipped (checked first)
        frame("MASTER_TORQUE_CMD_L", bytes(last_cmd.data), ts),  # the last one again: repeated
        frame("MASTER_TORQUE_CMD_L", with_counter(last_cmd, counter + 6), ts),  # 5 lost: a jump
        frame("MASTER_TELEMETRY", bytes(7), ts),  # 8 bytes in the DBC
        frame("MOTOR_L_STATUS", bytes(3), ts),  # protected, and too short for its CRC byte
        can.Message(timestamp=ts, arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)),
        can.Message(timestamp=ts, arbitration_id=0x100, is_extended_id=True, data=bytes(4)),
        can.Message(timestamp=ts, is_error_frame=True),
    ]
    for msg in bad:
        view.on_message_received(msg)  # raises nothing
    state = view.snapshot()
    assert state.rejected == {
        "MASTER_TORQUE_CMD_L": {"crc": 1, "repeated": 1, "out_of_sequence": 1},
        "MASTER_TELEMETRY": {"wrong_length": 1},
        "MOTOR_L_STATUS": {"wrong_length": 1},
    }
    assert state.unknown_ids == {"0x7FF": 1, "0x00000100": 1}
    assert state.error_frames == 1
    expected = Counter(NAMES[m.arbitration_id] for m in frames)
    expected.update({"MASTER_TORQUE_CMD_L": 3, "MASTER_TELEMETRY": 1, "MOTOR_L_STATUS": 1,
                     "0x7FF": 1, "0x00000100": 1})
    assert state.frames == expected  # every frame on the wire counts, rejected or not
    assert all(ts == [] for ts, _ in view.take_new().values())  # none was plotted

    # After the jump the counter check follows the new sequence, as a receiving board's does.
    view.on_message_received(frame("MASTER_TORQUE_CMD_L", with_counter(last_cmd, counter + 7), ts))
    assert len(view.take_new()["MASTER_TORQUE_CMD_L.TorqueCmd"][0]) == 1
    assert view.snapshot().rejected["MASTER_TORQUE_CMD_L"] == {"crc": 1, "repeated": 1,
                                                               "out_of_sequence": 1}


def test_take_new_keeps_the_newest_points_and_loses_none_across_threads(bus_log):
    telemetry = of(read_frames(bus_log), "MASTER_TELEMETRY")
    bounded = fed(telemetry, max_points=50)
    ts, vs = bounded.take_new()["MASTER_TELEMETRY.G1Hat"]
    t0 = telemetry[0].timestamp
    assert ts == [m.timestamp - t0 for m in telemetry[-50:]]
    assert vs == [decoded(m)["G1Hat"] for m in telemetry[-50:]]

    # Frames arriving in one thread while another takes: every point is taken exactly once.
    view = LiveView(DB)
    many = [can.Message(timestamp=i * 0.01, arbitration_id=m.arbitration_id, data=m.data,
                        is_extended_id=False) for i, m in enumerate(telemetry * 20)]
    feeder = threading.Thread(target=lambda: [view.on_message_received(m) for m in many])
    taken: list[float] = []
    feeder.start()
    while feeder.is_alive():
        taken += view.take_new()["MASTER_TELEMETRY.TauHat"][0]
    feeder.join()
    taken += view.take_new()["MASTER_TELEMETRY.TauHat"][0]
    assert taken == [m.timestamp for m in many]


def test_a_dbc_without_a_signal_has_no_series_of_it(bus_log):
    view = LiveView(DB, series=(("MASTER_TELEMETRY", "ThetaHat"), ("MASTER_TELEMETRY", "NoSuch"),
                                ("NO_SUCH_MESSAGE", "X")))
    assert view.series == ("MASTER_TELEMETRY.ThetaHat",)
    for msg in read_frames(bus_log):
        view.on_message_received(msg)
    assert set(view.take_new()) == {"MASTER_TELEMETRY.ThetaHat"}


def test_a_bus_feed_hands_the_view_every_frame_on_the_bus(bus_log):
    pytest.importorskip("bokeh")
    from hil.transport.spec import BusSpec, open_bus
    from hil.watch.server import BusFeed

    frames = read_frames(bus_log)
    view = LiveView(DB)
    spec = BusSpec("virtual", f"watch-test-{os.getpid()}")  # this process only
    feed = BusFeed(spec, view)
    try:
        feed.start()
        with open_bus(spec) as sender:
            for msg in frames:
                sender.send(msg)
    finally:
        feed.stop()  # drains what is still queued
    assert view.snapshot().frames == Counter(NAMES[m.arbitration_id] for m in frames)
    assert view.snapshot().boards["MASTER"].state == "BALANCE"


# -- the page -------------------------------------------------------------------------------------
def test_page_streams_only_new_points_and_shows_the_states(bus_log):
    pytest.importorskip("bokeh")
    from bokeh.document import Document
    from bokeh.models import ColumnDataSource, Div

    from hil.watch.page import PLOTS, Recent, build_document

    frames = read_frames(bus_log)
    view = fed(frames)
    recent = Recent(view, view.max_points)  # what the server's sessions share
    doc = Document()
    build_document(doc, recent, "test")
    (update,) = doc.session_callbacks
    assert update.period == 100
    update.callback()
    sources = list(doc.select({"type": ColumnDataSource}))
    lengths = sorted(len(s.data["t"]) for s in sources)
    counts = Counter(NAMES[m.arbitration_id] for m in frames)
    plotted = [line.series for plot in PLOTS for line in plot.lines]
    assert lengths == sorted(counts[series.split(".")[0]] for series in plotted)
    telemetry = of(frames, "MASTER_TELEMETRY")
    pitch_deg = [math.degrees(decoded(m)["ThetaHat"]) for m in telemetry]
    assert any(s.data["y"] == pytest.approx(pitch_deg) for s in sources)
    (status,) = [d for d in doc.select({"type": Div}) if "Boards" in d.text]
    assert "BALANCE" in status.text and "MASTER_TORQUE_CMD_L" in status.text

    update.callback()  # nothing new on the bus: nothing streamed again
    assert sorted(len(s.data["t"]) for s in sources) == lengths

    # A second tab opened now starts with the same recent points; then both get what is new.
    late = Document()
    build_document(late, recent, "test")
    (late_update,) = late.session_callbacks
    late_update.callback()
    late_sources = list(late.select({"type": ColumnDataSource}))
    assert sorted(len(s.data["t"]) for s in late_sources) == lengths
    hmi_length = DB.get_message_by_name("MASTER_HMI").length
    view.on_message_received(frame("MASTER_HMI", bytes(hmi_length), frames[-1].timestamp + 0.01))
    for callback, srcs in ((update, sources), (late_update, late_sources)):
        callback.callback()
        assert sum(len(s.data["t"]) for s in srcs) == sum(lengths) + 2  # Pitch and Speed


# -- the command ----------------------------------------------------------------------------------
def watch_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "hil.cli.main", "watch", *map(str, args)]


def start(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))


def read_stderr_until(proc: subprocess.Popen, pattern: re.Pattern, timeout: float = 15.0):
    """What stderr said until ``pattern`` matched (a wait, not a sleep); the match."""
    seen = b""
    deadline = time.monotonic() + timeout
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stderr, selectors.EVENT_READ)
        while (match := pattern.search(seen)) is None:
            left = deadline - time.monotonic()
            if left <= 0 or proc.poll() is not None:
                raise AssertionError(f"no {pattern.pattern!r} on stderr: "
                                     f"{seen.decode(errors='replace')!r}")
            if sel.select(left):
                seen += os.read(proc.stderr.fileno(), 4096)
    return seen, match


def websocket_status(port: int, origin: str) -> str:
    """'open' or the HTTP status a Bokeh websocket handshake from ``origin`` gets."""
    from bokeh.util.token import generate_jwt_token, generate_session_id
    from tornado.httpclient import HTTPClientError, HTTPRequest
    from tornado.websocket import websocket_connect

    async def attempt() -> str:
        request = HTTPRequest(f"ws://127.0.0.1:{port}/ws", headers={"Origin": origin},
                              request_timeout=10)
        token = generate_jwt_token(generate_session_id())
        try:
            conn = await websocket_connect(request, subprotocols=["bokeh", token])
        except HTTPClientError as exc:
            return str(exc.code)
        conn.close()
        return "open"

    return asyncio.run(attempt())


def test_watch_serves_a_log_on_127_0_0_1_and_exits_after_its_duration(bus_log, tmp_path):
    pytest.importorskip("bokeh")
    log = tmp_path / "bus.log"  # in this test's folder: its path marks the process
    shutil.copy(bus_log, log)
    proc = start(watch_cmd("--log", log, "--speed", "0", "--port", "0", "--duration", "5"))
    with reap(proc):
        seen, match = read_stderr_until(proc, URL_LINE)
        port = int(match.group(1))
        url = f"http://127.0.0.1:{port}/"
        with urllib.request.urlopen(url, timeout=10) as response:
            assert response.status == 200
            body = response.read().decode()
        assert "bokeh" in body.lower() and "<html" in body.lower()
        # The page's websocket is allowed from the URL printed and from localhost, no other.
        assert websocket_status(port, f"http://127.0.0.1:{port}") == "open"
        assert websocket_status(port, f"http://localhost:{port}") == "open"
        assert websocket_status(port, "http://example.com") == "403"
        assert proc.wait(timeout=20) == 0
        rest = seen + proc.stderr.read()
    assert b"Traceback" not in rest, rest.decode()
    assert f"end of {log}, {len(read_frames(bus_log))} frames".encode() in rest, rest.decode()
    assert pids_with(str(tmp_path)) == []


def test_sigterm_stops_watch_cleanly(bus_log, tmp_path):
    pytest.importorskip("bokeh")
    log = tmp_path / "bus.log"
    shutil.copy(bus_log, log)
    proc = start(watch_cmd("--log", log))  # the recorded pace, no duration: until a signal
    with reap(proc):
        read_stderr_until(proc, URL_LINE)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert b"Traceback" not in proc.stderr.read()
    assert pids_with(str(tmp_path)) == []


def test_watch_without_bokeh_names_the_extra(bus_log):
    refused(escooter("watch", "--log", bus_log, "--duration", "1", hide="bokeh"),
            "escooter-sil[watch]")


@pytest.mark.parametrize("args, expect", [
    (("--log", "no-such.log"), "no-such.log: no such file"),
    (("--log", "{log}", "--speed", "-1"), "--speed -1"),
    (("--log", "{log}", "--port", "70000"), "--port 70000"),
    (("--log", "{log}", "--bus", "virtual:x"), "either --log or a bus"),
    (("--speed", "2"), "needs --log"),
])
def test_watch_refuses_bad_input_in_one_line(bus_log, args, expect):
    pytest.importorskip("bokeh")
    refused(escooter("watch", *(a.format(log=bus_log) for a in args), "--duration", "1"), expect)


def test_run_watch_serves_the_page_while_the_run_goes(tmp_path):
    """run --watch: the page is served on 127.0.0.1 while the run goes, and ends with it (that
    its plots move is the browser test's to show)."""
    pytest.importorskip("bokeh")
    from tests.test_realtime import READY_WAIT_S, Proc, run_cmd, udp_bus

    run = Proc(run_cmd(tmp_path / "run", udp_bus(), "--scenario", "rest_10s", "--duration", "4",
                       "--watch"))
    try:
        assert run.wait_for("live view: http://127.0.0.1:", 60), run.stderr
        url = re.search(r"live view: (http://127\.0\.0\.1:\d+/)", run.stderr).group(1)
        assert run.wait_for("plant RELEASED", READY_WAIT_S), run.stderr
        with urllib.request.urlopen(url, timeout=10) as response:
            assert response.status == 200 and "bokeh" in response.read().decode().lower()
        assert run.proc.wait(120) in (0, 3), run.stderr[-2000:]  # stayed up, or host overrun
        with pytest.raises(OSError):  # the page ends with the run
            urllib.request.urlopen(url, timeout=5)
    finally:
        run.proc.kill()
    assert pids_with(str(tmp_path)) == []


def test_run_watch_is_for_real_time_runs(tmp_path):
    refused(escooter("run", "--lockstep", "--watch", "--out", tmp_path / "r"),
            "--watch shows a real-time run as it goes")
    assert not (tmp_path / "r").exists()
