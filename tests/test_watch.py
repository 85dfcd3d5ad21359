"""escooter-sil watch: the live view decoded from a lockstep run's bus.log, its Bokeh page, the
server as a user starts it (127.0.0.1 only, the URL on stderr, a clean exit), and its refusals."""

from __future__ import annotations

import asyncio
import bisect
import csv
import math
import os
import re
import selectors
import shutil
import signal
import subprocess
import threading
import time
import urllib.error
import urllib.request
from collections import Counter
from pathlib import Path

import can
import numpy as np
import pytest

import can_dbc
from firmware.hal.e2e import frame_crc
from hil import scenarios as scenario_mod
from hil.canbus.busload import frame_bits
from hil.running.lockstep import run_lockstep
from hil.running.plan import RunPlan
from hil.watch.live import LiveView
from tests.cli import ROOT, escooter, escooter_cmd, read_summary, refused, run_cmd, udp_bus
from tests.processes import READY_WAIT_S, Proc, pids_with, reap

DB = can_dbc.default_database()
NAMES = can_dbc.frame_names(DB)
HEARTBEATS = ("MASTER", "MOTOR_L", "MOTOR_R", "HMI", "PLANT")
# The URL as printed: its port, and the token without which the page refuses (403).
URL_LINE = re.compile(rb"^http://127\.0\.0\.1:(\d+)/\?token=[\w-]+$", re.M)
LIVE_VIEW = re.compile(r"live view: (http://127\.0\.0\.1:\d+/\?token=[\w-]+)$", re.M)


@pytest.fixture(scope="module")
def bus_log(tmp_path_factory) -> Path:
    """bus.log of a 1.5 s lockstep run of the default scenario (the master balances)."""
    out = tmp_path_factory.mktemp("watch") / "run"
    sc = scenario_mod.load("default").with_overrides(duration_s=1.5)
    summary = run_lockstep(RunPlan.build(sc, DB), out)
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


@pytest.mark.slow
def test_the_truth_frame_is_the_plant_and_the_yaw_frame_follows_the_handlebar(tmp_path):
    """What the page plots beside the estimates: PLANT_TRUTH is the plant's own state (states.csv
    at the same instant), MASTER_YAW_TELEMETRY the master's yaw and its reference."""
    out = tmp_path / "run"
    summary = run_lockstep(RunPlan.build(scenario_mod.load("default"), DB), out)  # turns 15 deg from 4.5 s
    assert summary["verdict"] == "stayed up", summary
    release = summary["release_time_s"]
    with open(out / "states.csv", newline="") as f:
        states = {round(float(r["t"]), 6): r for r in csv.DictReader(f)}
    frames = read_frames(out / "bus.log")
    truth = of(frames, "PLANT_TRUTH")
    period = DB.get_message_by_name("PLANT_TRUTH").cycle_time / 1e3
    assert len(truth) == pytest.approx((frames[-1].timestamp - frames[0].timestamp) / period, abs=2)
    compared = 0
    for m in truth:
        row = states.get(round(m.timestamp - release, 6))
        if row is None:  # held on the stand, before t = 0: states.csv starts at release
            continue
        values = decoded(m)
        # Within half the signal's LSB (0.0001 rad, 0.001 rad): the encoding's rounding only.
        assert values["Theta"] == pytest.approx(float(row["theta"]), abs=0.5e-4 + 1e-9)
        assert values["Yaw"] == pytest.approx(float(row["delta"]), abs=0.5e-3 + 1e-9)
        assert values["ThetaDot"] == pytest.approx(float(row["theta_dot"]), abs=0.5e-3 + 1e-9)
        compared += 1
    assert compared == pytest.approx(summary["sim_time_s"] / period, abs=2)

    yaw = [(m.timestamp - release, decoded(m)) for m in of(frames, "MASTER_YAW_TELEMETRY")]
    held = [v["YawRef"] for t, v in yaw if 5.0 <= t <= 6.5]  # the handlebar at 15 deg
    # The pot's ADC step is 0.08 deg (0.8 mV at 10 mV/deg), its noise a few of them: over 150
    # samples the mean is within one step of the handlebar's angle (measured: 0.005 deg off).
    assert sum(held) / len(held) == pytest.approx(math.radians(15.0), abs=math.radians(0.08))
    truth_t = [m.timestamp - release for m in truth]
    # Odometry from the hall speeds against the truth the plant sent last before (the master
    # ticks later in the period): measured within 2 LSB (0.002 rad) over the ride, the turn
    # included; 0.004 rad allows for the integrated hall quantisation.
    errors = [abs(v["Yaw"] - decoded(truth[bisect.bisect_right(truth_t, t) - 1])["Yaw"])
              for t, v in yaw if t > truth_t[0]]
    assert len(errors) > 0.9 * len(yaw) and max(errors) <= 0.004
    assert max(v["Yaw"] for _, v in yaw) > math.radians(10)  # it did turn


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


@pytest.mark.slow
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
def test_the_grid_keeps_each_bucket_s_extremes_and_breaks_a_line_that_stopped(bus_log):
    pytest.importorskip("bokeh")
    from hil.watch.page import BUCKET_S, HOLD_CYCLES, Grid

    frames = read_frames(bus_log)
    view = fed(frames)
    grid = Grid(view, max_rows=100_000)
    state = grid.update()
    t0 = frames[0].timestamp
    n_buckets = math.floor(state.t_s / BUCKET_S) - math.floor(0.0)  # the last is not complete
    assert grid.total == len(grid.t) == 2 * n_buckets
    t = list(grid.t)
    assert t[:2] == pytest.approx([0.25 * BUCKET_S, 0.75 * BUCKET_S])

    # A 500 Hz series: each bucket's lowest and highest torque, in time order.
    torque = [(m.timestamp - t0, decoded(m)["TorqueCmd"]) for m in of(frames, "MASTER_TORQUE_CMD_L")]
    column = list(grid.columns["MASTER_TORQUE_CMD_L.TorqueCmd"])
    checked = 0
    for b in range(n_buckets):
        inside = [(tt, v) for tt, v in torque if math.floor(tt / BUCKET_S) == b]
        if not inside:
            continue
        low, high = min(inside, key=lambda p: p[1]), max(inside, key=lambda p: p[1])
        first, last = sorted((low, high))
        assert column[2 * b:2 * b + 2] == [first[1], last[1]], b
        checked += 1
    assert checked > 0.9 * n_buckets  # every bucket with a frame (the motors start late)
    assert len(torque) > 3 * checked  # and it did decimate: 10 frames a bucket into 2 rows

    # A 10 Hz series holds its value between frames (its cycle is under HOLD_CYCLES cycles).
    hmi = [(m.timestamp - t0, decoded(m)["Pitch"]) for m in of(frames, "MASTER_HMI")]
    pitch = list(grid.columns["MASTER_HMI.Pitch"])
    first_b = math.floor(hmi[0][0] / BUCKET_S)
    assert all(math.isnan(v) for v in pitch[:2 * first_b])  # nothing before its first frame
    assert not any(math.isnan(v) for v in pitch[2 * first_b:])
    assert set(pitch[2 * first_b:]) == {v for _, v in hmi if _ < n_buckets * BUCKET_S}

    assert grid.update() == grid.live.snapshot() and grid.total == 2 * n_buckets  # nothing new
    tt, columns, seen = grid.since(0)  # what a session opened now gets: every row kept
    assert list(tt) == t and seen == grid.total and list(columns["MASTER_HMI.Pitch"]) == pitch
    tt, columns, seen = grid.since(seen)
    assert len(tt) == 0 and seen == grid.total

    # Only MASTER_TELEMETRY from now on, a second later: the motors' lines break once
    # HOLD_CYCLES of their cycle (or of a bucket) have passed without a frame.
    later = [can.Message(timestamp=frames[-1].timestamp + 1.0 + 0.01 * i,
                         arbitration_id=m.arbitration_id, data=m.data, is_extended_id=False)
             for i, m in enumerate(of(frames, "MASTER_TELEMETRY")[:20])]
    for m in later:
        view.on_message_received(m)
    before = grid.total
    grid.update()
    tt, columns, _ = grid.since(before)
    hold = HOLD_CYCLES * max(BUCKET_S, DB.get_message_by_name("MOTOR_L_STATUS").cycle_time / 1e3)
    gone = tt > state.t_s + hold + BUCKET_S
    assert gone.any() and np.isnan(columns["MOTOR_L_STATUS.WheelSpeed"][gone]).all()
    assert not np.isnan(columns["MASTER_TELEMETRY.ThetaHat"][tt > later[0].timestamp - t0 + BUCKET_S]).any()


@pytest.mark.slow
def test_page_streams_only_new_rows_and_shows_the_states(bus_log):
    pytest.importorskip("bokeh")
    from bokeh.document import Document
    from bokeh.models import ColumnDataSource, Div

    from hil.watch.page import CLOCK_SOURCE, PLOTS, STATUS_EVERY, UPDATE_MS, Grid, Page

    frames = read_frames(bus_log)
    view = fed(frames)
    grid = Grid(view, max_rows=10_000)  # what the server's sessions share

    def sources(doc):
        """The fast plots' source, then the slow ones' (the one with G1Hat)."""
        found = [s for s in doc.select({"type": ColumnDataSource}) if s.name != CLOCK_SOURCE]
        return sorted(found, key=lambda s: len(s.data) == 1 + sum(
            len(p.lines) for p in PLOTS if p.slow))

    doc = Document()
    page = Page(doc, grid, "test")
    assert UPDATE_MS <= 100  # at least ten updates a second

    def update(page=page):  # what the server's one job does for each page (Dashboard.tick)
        page.update(grid.update())

    update()
    fast, slow = sources(doc)
    (clock,) = doc.select({"name": CLOCK_SOURCE})
    assert clock.data["t"].tolist() == [view.snapshot().t_s]
    fast_lines = [line for plot in PLOTS if not plot.slow for line in plot.lines]
    assert len(fast.data) == 1 + len(fast_lines) and len(fast.data["t"]) == grid.total > 0
    assert len(slow.data["t"]) == 0  # the slow plots wait for the tables' turn
    for _ in range(STATUS_EVERY - 1):
        update()
    assert len(slow.data["t"]) == grid.total
    (status,) = [d for d in doc.select({"type": Div}) if "Boards" in d.text]
    assert "BALANCE" in status.text and "MASTER_TORQUE_CMD_L" in status.text
    # Pitch in degrees: ThetaHat's column is the grid's radians, scaled.
    column = fast.data[f"y{[line.series for line in fast_lines].index('MASTER_TELEMETRY.ThetaHat')}"]
    assert np.allclose(column, np.degrees(np.array(grid.columns["MASTER_TELEMETRY.ThetaHat"])),
                       equal_nan=True)

    rows = len(fast.data["t"])
    update()  # nothing new on the bus: nothing streamed again
    assert len(fast.data["t"]) == rows

    # A second tab opened now starts with the same rows; then both get what is new.
    late = Document()
    late_page = Page(late, grid, "test")

    def late_update(page=late_page):
        page.update(grid.update())

    late_update()
    late_fast, _ = sources(late)
    assert len(late_fast.data["t"]) == rows
    hmi_length = DB.get_message_by_name("MASTER_HMI").length
    view.on_message_received(frame("MASTER_HMI", bytes(hmi_length), frames[-1].timestamp + 0.1))
    for callback, src in ((update, fast), (late_update, late_fast)):
        callback()
        assert len(src.data["t"]) > rows  # the buckets up to the new frame


# -- the fault rules' table ----------------------------------------------------------------------
def test_live_faults_count_each_rule_from_the_nodes_logs_as_they_grow(tmp_path):
    from hil.watch.faults import LiveFaults

    rules = scenario_mod.load("rest_10s").with_faults(
        ["drop message=PLANT_SENSORS p=0.5", "corrupt message=MOTOR_L_STATUS",
         "kill board=hmi start_s=1"]).faults
    logs = tmp_path / "logs"
    logs.mkdir()
    kills: list[dict] = []
    faults = LiveFaults()
    faults.follow(lambda: rules, logs, lambda: kills)
    assert [(r.rule, r.fault, r.injected, r.seen_at_s) for r in faults.rows(0.5)] == [
        (1, "drop message=PLANT_SENSORS p=0.5", 0, None),
        (2, "corrupt message=MOTOR_L_STATUS", 0, None), (3, "kill board=hmi start_s=1", 0, None)]
    line = "{t:.6f} rule {rule} master rx {action} (0000000001.004000) sil0 080#4A0C27F5E88B0A3C\n"
    with open(logs / "faults-master.log", "a") as master:
        master.write(line.format(t=1.0, rule=1, action="drop") * 3)
        master.write(line.format(t=1.1, rule=1, action="drop")[:20])  # still being written
        master.flush()
        rows = faults.rows(1.25)
        assert [r.injected for r in rows] == [3, 0, 0] and rows[0].seen_at_s == 1.25
        master.write(line.format(t=1.1, rule=1, action="drop")[20:])
        master.flush()
        (logs / "faults-master-left.log").write_text(line.format(t=1.2, rule=2, action="corrupt"))
        kills.append({"kill": "hmi", "rule": 3, "t_s": 1.0, "at_s": 1.5, "restart_at_s": None})
        rows = faults.rows(1.5)
    assert [r.injected for r in rows] == [4, 1, 1]  # the half line counted once it was whole
    assert [r.seen_at_s for r in rows] == [1.25, 1.5, 1.5]  # the first sighting stays
    (logs / "faults-master.log").unlink()  # merged into faults.log as the run ends
    assert [r.injected for r in faults.rows(2.0)] == [4, 1, 1]

    faults.follow(lambda: rules[:1], tmp_path / "next" / "logs")  # a sweep's next variant starts at 0
    assert [(r.rule, r.injected) for r in faults.rows(0.1)] == [(1, 0)]


def test_a_recorded_run_shows_its_rules_and_what_each_did(tmp_path):
    pytest.importorskip("bokeh")
    from hil.watch.faults import RecordedFaults
    from hil.watch.page import status_html

    sc = scenario_mod.load("rest_10s").with_overrides(duration_s=1.0).with_faults(
        ["drop message=PLANT_SENSORS p=0.2 start_s=0", "delay message=MOTOR_R_STATUS delay_ms=1"])
    summary = run_lockstep(RunPlan.build(sc, DB), tmp_path / "run")
    faults = RecordedFaults(tmp_path / "run" / "summary.json")
    rows = faults.rows()
    assert [(r.rule, r.fault, r.injected) for r in rows] == [
        (f["rule"], f["fault"], f["injected"]) for f in summary["faults"]]
    drops = sum(1 for line in (tmp_path / "run" / "faults.log").read_text().splitlines()
                if " rule 1 " in line)
    assert rows[0].injected == drops > 0 and rows[1].injected > 0
    view = fed(read_frames(tmp_path / "run" / "bus.log"))
    page = status_html(view.snapshot(), view, rows, faults.heading)
    assert "the whole run" in page and "drop message=PLANT_SENSORS p=0.2 start_s=0" in page
    assert f"<td style='padding:0 1em 0 0'>{drops}</td>" in page
    assert RecordedFaults(tmp_path / "no-such" / "summary.json").rows() == []  # a bare log
    assert "Fault rules" not in status_html(view.snapshot(), view)


# -- the command ----------------------------------------------------------------------------------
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


def session_token(page: str) -> str:
    """The session token a served page opens its websocket with (the server signed it)."""
    return re.search(r'"token":"([^"]+)"', page).group(1)


def websocket_status(port: int, origin: str, token: str | None = None) -> str:
    """'open' or the HTTP status a Bokeh websocket handshake from ``origin`` gets, with the
    session ``token`` (None: one made here, which the server did not sign)."""
    from bokeh.util.token import generate_jwt_token, generate_session_id
    from tornado.httpclient import HTTPClientError, HTTPRequest
    from tornado.websocket import websocket_connect

    async def attempt() -> str:
        request = HTTPRequest(f"ws://127.0.0.1:{port}/ws", headers={"Origin": origin},
                              request_timeout=10)
        made = token if token is not None else generate_jwt_token(generate_session_id())
        try:
            conn = await websocket_connect(request, subprotocols=["bokeh", made])
        except HTTPClientError as exc:
            return str(exc.code)
        conn.close()
        return "open"

    return asyncio.run(attempt())


@pytest.mark.slow
def test_watch_serves_a_log_on_127_0_0_1_and_exits_after_its_duration(bus_log, tmp_path):
    pytest.importorskip("bokeh")
    log = tmp_path / "bus.log"  # in this test's folder: its path marks the process
    shutil.copy(bus_log, log)
    proc = start(escooter_cmd("watch", "--log", log, "--speed", "0", "--port", "0", "--duration", "5"))
    with reap(proc):
        seen, match = read_stderr_until(proc, URL_LINE)
        port, url = int(match.group(1)), match.group(0).decode()
        with pytest.raises(urllib.error.HTTPError, match="403"):  # the page needs the token
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10)
        with urllib.request.urlopen(url, timeout=10) as response:
            assert response.status == 200
            body = response.read().decode()
        assert "bokeh" in body.lower() and "<html" in body.lower()
        # The page's websocket is allowed from the URL printed and from localhost, no other,
        # and only with the session token the page was served with.
        token = session_token(body)
        assert websocket_status(port, f"http://127.0.0.1:{port}", token) == "open"
        assert websocket_status(port, f"http://localhost:{port}", token) == "open"
        assert websocket_status(port, "http://example.com", token) == "403"
        assert websocket_status(port, f"http://127.0.0.1:{port}") == "403"
        assert proc.wait(timeout=20) == 0
        rest = seen + proc.stderr.read()
    assert b"Traceback" not in rest, rest.decode()
    assert f"end of {log}, {len(read_frames(bus_log))} frames".encode() in rest, rest.decode()
    assert pids_with(str(tmp_path)) == []


@pytest.mark.slow
def test_sigterm_stops_watch_cleanly(bus_log, tmp_path):
    pytest.importorskip("bokeh")
    log = tmp_path / "bus.log"
    shutil.copy(bus_log, log)
    proc = start(escooter_cmd("watch", "--log", log))  # the recorded pace, no duration: until a signal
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
@pytest.mark.slow
def test_watch_refuses_bad_input_in_one_line(bus_log, args, expect):
    pytest.importorskip("bokeh")
    refused(escooter("watch", *(a.format(log=bus_log) for a in args), "--duration", "1"), expect)


@pytest.mark.realtime
def test_run_watch_serves_the_page_while_the_run_goes(tmp_path):
    """run --watch: the page is served on 127.0.0.1 while the run goes, and ends with it (that
    its plots move is the browser test's to show)."""
    pytest.importorskip("bokeh")
    run = Proc(run_cmd(tmp_path / "run", udp_bus(), "--scenario", "rest_10s", "--duration", "4",
                       "--watch"))
    try:
        assert run.wait_for("live view: http://127.0.0.1:", 60), run.stderr
        url = LIVE_VIEW.search(run.stderr).group(1)
        assert run.wait_for("plant RELEASED", READY_WAIT_S), run.stderr
        with pytest.raises(urllib.error.HTTPError, match="403"):  # the page needs the token
            urllib.request.urlopen(url.split("?")[0], timeout=10)
        with urllib.request.urlopen(url, timeout=10) as response:
            assert response.status == 200 and "bokeh" in response.read().decode().lower()
        assert run.proc.wait(120) in (0, 3), run.stderr[-2000:]  # stayed up, or host overrun
        with pytest.raises(OSError):  # the page ends with the run
            urllib.request.urlopen(url, timeout=5)
    finally:
        run.proc.kill()
    assert pids_with(str(tmp_path)) == []


@pytest.mark.slow
def test_run_watch_is_for_real_time_runs(tmp_path):
    refused(escooter("run", "--lockstep", "--watch", "--out", tmp_path / "r"),
            "--watch shows a real-time run as it goes")
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_the_benchmark_reads_the_pages_counts_and_t0_as_the_page_writes_them(bus_log):
    """hil.bench.watch_keeps_up compares the page's Messages table with bus.log and measures
    from the page's t = 0: both read from the text the page shows."""
    pytest.importorskip("bokeh")
    from hil.bench.browser import as_text
    from hil.bench.watch_keeps_up import bus_log_counts, page_counts
    from hil.watch.page import status_html

    frames = read_frames(bus_log)
    view = fed(frames)
    state = view.snapshot()
    text = as_text(status_html(state, view))
    logged = bus_log_counts(bus_log, NAMES)
    assert page_counts(text, logged) == logged == Counter(state.frames)
    assert float(re.search(r"timestamp ([\d.]+)", text).group(1)) == pytest.approx(frames[0].timestamp)


@pytest.mark.realtime
def test_run_watch_in_headless_chromium_the_plots_grow_while_the_run_goes(tmp_path):
    """The page as a user sees it: run --watch opened in a real browser (Debian's Chromium,
    headless, through selenium). The plots' data grows while the run goes (hooked in the page,
    read back after the run) and every line draws; the tables show the boards and the fault
    rule's count; a screenshot is saved."""
    pytest.importorskip("bokeh")
    from hil.bench import browser as chromium
    from hil.watch.page import PLOTS

    if (reason := chromium.missing()) is not None:
        pytest.skip(reason)
    rule = "drop message=MOTOR_L_STATUS p=0.05 start_s=0"
    shot = tmp_path / "watch.png"
    # The browser first: started beside five real-time boards on two cores it took 20 s.
    with chromium.HeadlessChromium() as browser:
        # 25 s: beside the boards the browser needed 10 to 20 s to load the page and catch up.
        run = Proc(run_cmd(tmp_path / "run", udp_bus(), "--scenario", "default", "--duration",
                           "25", "--watch", "--fault", rule))
        try:
            assert run.wait_for("live view: http://127.0.0.1:", 60), run.stderr
            url = LIVE_VIEW.search(run.stderr).group(1)  # with its token
            assert browser.open(url) == sum(len(plot.lines) for plot in PLOTS)
            assert browser.install_probe() == sum(len(plot.lines) for plot in PLOTS)
            # The look at the page comes after the run: beside the boards a question to the
            # browser can take seconds.
            rc = run.proc.wait(120)
            ended = time.time()
            # At once: a page whose server has gone tries to reconnect after 2 s.
            landings, points, text = browser.landings(), browser.line_lengths(), browser.text()
            browser.screenshot(shot)
            injected = re.search(re.escape(rule) + r" (\d+)", text)
        finally:
            run.proc.kill()
            run.proc.wait()
    assert rc in (0, 3), run.stderr[-2000:]  # stayed up, or the host could not keep real time
    assert all(points), points  # every line drew
    # The plots' data grew while the run went: points landed in each plotted source (the fast
    # plots' and the slow ones') again and again, each time reaching further in time, the
    # first of them a second or more before the run ended (its page lingers half a second).
    for source in {landing.source for landing in landings} | {0, 1}:
        mine = [landing for landing in landings if landing.source == source]
        assert len(mine) >= 5, (source, len(mine))
        assert all(b.newest_t > a.newest_t for a, b in zip(mine, mine[1:])), source
        assert mine[0].wall_s < ended - 1.0, (source, ended - mine[0].wall_s)
    assert "BALANCE" in text and "MOTOR_L_STATUS" in text and "Fault rules (so far)" in text
    assert injected and int(injected.group(1)) > 0, text
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 50_000
    assert pids_with(str(tmp_path)) == []


class _PageLag:
    """How far the page is behind the bus (its newest frame's wall time against now). Behind by
    more than ``limit_s`` for ``patience_s`` on end, the page stands still: a host too loaded
    for a browser beside the run (beside a CPU hog on 2 cores it did). Its panel cannot be
    judged there, and the test says so instead of failing the code; so too when the page is
    that far behind as the test's time runs out. A page that falls behind for a while and
    catches up is waited for (in one whole .ci/run, idle, a page was 11 s behind after its
    load)."""

    PATTERN = re.compile(r"bus time t = ([\d.]+) s \(t = 0: the first frame, timestamp ([\d.]+)\)")

    def __init__(self, deadline: float, limit_s: float = 10.0, patience_s: float = 30.0):
        self.deadline, self.limit_s, self.patience_s = deadline, limit_s, patience_s
        self.behind_since: float | None = None
        self.worst_s = 0.0

    def wait_for(self, browser, found) -> None:
        """Looks at the page once a second (each look costs the browser too) until
        ``found(text)``."""
        while not found(text := browser.text()):
            self.check(text)
            time.sleep(1.0)

    def check(self, text: str) -> None:
        """Fails the test past the deadline (monotonic) unless the page is behind: skips then."""
        deadline = self.deadline
        now, t = time.monotonic(), self.PATTERN.search(text)
        behind = 0.0 if t is None else time.time() - float(t.group(2)) - float(t.group(1))
        self.worst_s = max(self.worst_s, behind)
        if behind <= self.limit_s:
            self.behind_since = None
            assert now < deadline, text
            return
        if self.behind_since is None:
            self.behind_since = now
        if now - self.behind_since > self.patience_s or now >= deadline:
            pytest.skip(f"the page stood {behind:.0f} s behind the bus for {now - self.behind_since:.0f} s: "
                        "this host is too loaded for a browser beside the run")


@pytest.mark.realtime
def test_the_panel_in_headless_chromium_drives_the_run_and_its_ride_replays_in_lockstep(tmp_path):
    """The panel as a user drives it: the lean slider moved, and the speed rises in bus.log;
    "Drop sensors 300 ms" pressed, and faults.log and the page show the rule; "Save this ride",
    and the ride rides again in lockstep with the same verdict."""
    pytest.importorskip("bokeh")
    from hil.bench import browser as chromium
    from hil.bench.panel_latency import wait_released

    if (reason := chromium.missing()) is not None:
        pytest.skip(reason)
    out = tmp_path / "run"
    # A small window: beside a CPU hog the browser has half a core, and painting the page at its
    # full size fell behind until its websocket stood still.
    with chromium.HeadlessChromium(window=(1000, 700)) as browser:
        # 120 s: beside five boards on two cores the browser needs 10 to 20 s to load the page
        # and do what the test asks; beside a CPU hog it was still at it after 60 s.
        run = Proc(run_cmd(out, udp_bus(), "--scenario", "rest_10s", "--duration", "120", "--watch"))
        try:
            assert run.wait_for("live view: http://127.0.0.1:", 60), run.stderr
            browser.open(LIVE_VIEW.search(run.stderr).group(1))
            wait_released(browser)
            browser.set_value("lean", 3.0)
            time.sleep(2.0)
            browser.set_value("lean", 0.0)
            browser.click("Drop sensors 300 ms")
            lag = _PageLag(deadline=time.monotonic() + 80)
            lag.wait_for(browser, lambda text: "fault 1: drop message=PLANT_SENSORS" in text)
            # the page's fault table: the rule as the run took it, and what it did so far
            table = re.compile(r"drop message=PLANT_SENSORS start_s=\S+ end_s=\S+ (\d+)")
            lag.wait_for(browser, lambda text: (m := table.search(text)) is not None and int(m.group(1)) > 0)
            browser.click("Save this ride")
            lag.wait_for(browser, lambda text: "ride saved: " in text)
            print(f"the page was {lag.worst_s:.1f} s behind the bus at worst")
            rc = run.proc.wait(180)
        finally:
            run.proc.kill()
            run.proc.wait()
    assert rc in (0, 3), run.stderr[-2000:]  # stayed up, or the host could not keep real time
    bench, speed = DB.get_message_by_name("BENCH_RIDER"), DB.get_message_by_name("MASTER_HMI")
    frames = read_frames(out / "bus.log")
    leaned = next(m.timestamp for m in frames if m.arbitration_id == bench.frame_id
                  and bench.decode(m.data)["Lean"] == 3.0)
    speeds = [(m.timestamp, speed.decode(m.data)["Speed"]) for m in frames
              if m.arbitration_id == speed.frame_id]
    before = max(abs(v) for t, v in speeds if leaned - 1.0 <= t < leaned)
    after = max(v for t, v in speeds if leaned <= t < leaned + 3.0)
    # rest_10s stands still (a few cm/s); 3 deg of lean for 2 s rolls it forward at 0.3 m/s
    # and more (0.5 measured) before the master brings it back under the rider.
    assert before < 0.1 and after > 0.3, (before, after)
    drops = [line for line in (out / "faults.log").read_text().splitlines() if " rule 1 " in line]
    assert drops and all(" drop " in line for line in drops)
    s = read_summary(out)
    assert s["faults"][0]["fault"].startswith("drop message=PLANT_SENSORS start_s=")
    assert s["faults"][0]["injected"] == len(drops)
    if s["verdict"] == "host overrun":
        return  # the real-time ride was the host's: nothing to compare the replay with
    replay = subprocess.run(escooter_cmd("run", "--lockstep", "--scenario", out / "ride.toml",
                                         "--out", tmp_path / "replay"),
                            capture_output=True, text=True, timeout=300)
    assert replay.returncode in (0, 1), replay.stderr[-2000:]
    assert read_summary(tmp_path / "replay")["verdict"] == s["verdict"]
