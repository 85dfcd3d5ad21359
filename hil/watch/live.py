"""What the live dashboard shows, decoded from the frames on the bus with the DBC and nothing else.

``LiveView`` is a python-can ``Listener``: frames arrive in a receiver thread
(``on_message_received``), the page reads in another (``take_new``, ``snapshot``); one lock
guards both sides. It keeps

- time series of the signals in ``SERIES`` (t = the frame's timestamp minus the first frame's,
  in seconds; values in the DBC's units). ``take_new`` hands over the points added since its
  previous call, at most ``max_points`` per series (the oldest are dropped first), so the page
  streams only new data and an unread view cannot grow without bound;
- each board's state (its heartbeat's NodeState, by the DBC's value-table name), the master's
  FaultCode and Warnings (MASTER_HMI), EMERGENCY (how many, the last FaultCode);
- frames per message (totals) and the bus load per message over the last second of bus time
  (worst-case stuffed frame lengths, ``hil.canbus.busload.frame_bits``, against the DBC's bitrate);
- rejections, counted and never raised: on E2E-protected messages (Counter and CRC signals) a
  wrong CRC, a repeated or out-of-sequence counter, as the receiving boards judge them; on any
  message a wrong length, a remote frame, a payload cantools cannot decode; frames whose ID is
  not in the DBC, and error frames. A rejected frame adds no point to any series: the plots
  show what a receiver would accept.
"""

from __future__ import annotations

import threading
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import NamedTuple

import can

import can_dbc
from firmware.hal.can_port import FrameCheck
from hil.canbus.busload import frame_bits

# (message, signal) of every time series kept; a series is named "MESSAGE.Signal".
SERIES = (
    ("PLANT_TRUTH", "Theta"),  # the bench's instruments: absent from a real scooter's CAN
    ("PLANT_TRUTH", "Yaw"),
    ("MASTER_TELEMETRY", "ThetaHat"),
    ("MASTER_TELEMETRY", "ThetaDotHat"),
    ("MASTER_TELEMETRY", "G1Hat"),
    ("MASTER_TELEMETRY", "TauHat"),
    ("MASTER_YAW_TELEMETRY", "Yaw"),
    ("MASTER_YAW_TELEMETRY", "YawRef"),
    ("MASTER_HMI", "Pitch"),
    ("MASTER_HMI", "Speed"),
    ("MASTER_TORQUE_CMD_L", "TorqueCmd"),
    ("MASTER_TORQUE_CMD_R", "TorqueCmd"),
    ("MOTOR_L_STATUS", "TorqueApplied"),
    ("MOTOR_R_STATUS", "TorqueApplied"),
    ("MOTOR_L_STATUS", "WheelSpeed"),
    ("MOTOR_R_STATUS", "WheelSpeed"),
)
HEARTBEAT_SUFFIX = "_HEARTBEAT"  # BOARD_HEARTBEAT carries BOARD's NodeState
STATE_SIGNAL = "NodeState"
MASTER_STATUS = "MASTER_HMI"  # FaultCode and Warnings of the master
EMERGENCY = "EMERGENCY"
FAULT_SIGNAL = "FaultCode"
WARNINGS_SIGNAL = "Warnings"
LOAD_WINDOW_S = 1.0
DEFAULT_MAX_POINTS = 20_000  # 20 s of a control-loop frame at 1 kHz


def series_name(message: str, signal: str) -> str:
    return f"{message}.{signal}"


def id_label(frame_id: int, extended: bool) -> str:
    return f"0x{frame_id:08X}" if extended else f"0x{frame_id:03X}"


class BoardState(NamedTuple):
    state: str  # the heartbeat's NodeState by its value-table name (the number without one)
    heard_s: float  # when its last heartbeat came (t, s)


@dataclass
class LiveState:
    """A copy of everything but the series, taken at one instant (``LiveView.snapshot``)."""

    t_s: float | None  # the newest frame's t
    t0: float | None  # the first frame's timestamp: t = 0 (epoch seconds on a live bus)
    frames: dict[str, int]  # per message name (an ID not in the DBC: by its hex label)
    load: dict[str, float]  # fraction of the bitrate over the last second, same keys
    bus_load: float
    rejected: dict[str, dict[str, int]]  # message -> kind (crc, repeated, wrong_length...) -> n
    unknown_ids: dict[str, int]
    error_frames: int
    boards: dict[str, BoardState]
    master_fault: str | None
    master_warnings: int | None
    emergencies: int
    emergency_fault: str | None


@dataclass
class _Track:
    """What the view does with the frames of one DBC message, resolved once from the DBC."""

    check: FrameCheck  # its length, CRC and counter as the receiving boards judge them
    series: tuple[tuple[str, str], ...]  # (signal, series name)
    board: str | None = None  # BOARD of a BOARD_HEARTBEAT
    state_names: dict[int, str] = field(default_factory=dict)
    fault_names: dict[int, str] = field(default_factory=dict)


class _Points:
    """Points of one series not taken yet, the newest ``max_points`` of them."""

    __slots__ = ("t", "v")

    def __init__(self, max_points: int):
        self.t: deque[float] = deque(maxlen=max_points)
        self.v: deque[float] = deque(maxlen=max_points)


class LiveView(can.Listener):
    def __init__(self, db, series=SERIES, max_points: int = DEFAULT_MAX_POINTS):
        self.bitrate = can_dbc.bitrate(db)
        self.max_points = max_points
        self._lock = threading.Lock()
        self._tracks: dict[tuple[int, bool], _Track] = {}
        #: the DBC's messages by frame ID (arbitration priority), for listing them
        self.message_names = tuple(m.name for m in sorted(db.messages, key=lambda m: m.frame_id))
        wanted: dict[str, list[tuple[str, str]]] = {}
        for message, signal in series:
            wanted.setdefault(message, []).append((signal, series_name(message, signal)))
        names: list[str] = []
        for m in db.messages:
            signals = {s.name: s for s in m.signals}
            plotted = tuple((sig, name) for sig, name in wanted.get(m.name, ()) if sig in signals)
            names.extend(name for _, name in plotted)
            track = _Track(FrameCheck(m), plotted)
            if m.name.endswith(HEARTBEAT_SUFFIX) and STATE_SIGNAL in signals:
                track.board = m.name[: -len(HEARTBEAT_SUFFIX)]
                track.state_names = can_dbc.choice_names(signals[STATE_SIGNAL])
            if FAULT_SIGNAL in signals:
                track.fault_names = can_dbc.choice_names(signals[FAULT_SIGNAL])
            self._tracks[(m.frame_id, bool(m.is_extended_frame))] = track
        #: the series this DBC carries, in ``series`` order (a signal it lacks has none)
        self.series = tuple(series_name(m, s) for m, s in series if series_name(m, s) in names)
        #: each series' GenMsgCycleTime in s (None: the DBC gives its message none)
        self.series_cycle_s = {name: (db.get_message_by_name(name.split(".")[0]).cycle_time or 0)
                               / 1000 or None for name in self.series}
        self._new = {name: _Points(max_points) for name in self.series}
        self._t0: float | None = None
        self._last_ts: float | None = None
        self._frames: Counter[str] = Counter()
        self._load_frames: dict[str, deque[tuple[float, int]]] = {}  # the last second's (ts, bits)
        self._load_bits: Counter[str] = Counter()
        self._rejected: dict[str, Counter[str]] = {}
        self._unknown_ids: Counter[str] = Counter()
        self._error_frames = 0
        self._boards: dict[str, BoardState] = {}
        self._master_fault: str | None = None
        self._master_warnings: int | None = None
        self._emergencies = 0
        self._emergency_fault: str | None = None

    # -- the receiver's side ----------------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self._receive(msg)

    def _receive(self, msg: can.Message) -> None:
        ts = msg.timestamp
        if self._t0 is None:
            self._t0 = ts
        self._last_ts = ts if self._last_ts is None else max(self._last_ts, ts)
        if msg.is_error_frame:
            self._error_frames += 1
            return
        extended = bool(msg.is_extended_id)
        track = self._tracks.get((msg.arbitration_id, extended))
        label = track.check.name if track is not None else id_label(msg.arbitration_id, extended)
        self._frames[label] += 1
        self._count_load(label, ts, frame_bits(msg.dlc))
        if track is None:
            self._unknown_ids[label] += 1
            return
        if msg.is_remote_frame:
            self._reject(label, "remote")
            return
        values = track.check.check(msg.data)
        if isinstance(values, str):  # the receivers drop it too
            self._reject(label, values)
            return
        t = ts - self._t0
        for signal, name in track.series:
            points = self._new[name]
            points.t.append(t)
            points.v.append(float(values[signal]))
        if track.board is not None:
            state = int(values[STATE_SIGNAL])
            self._boards[track.board] = BoardState(track.state_names.get(state, str(state)), t)
        if label == MASTER_STATUS:
            self._master_fault = self._fault_name(track, values)
            if WARNINGS_SIGNAL in values:
                self._master_warnings = int(values[WARNINGS_SIGNAL])
        elif label == EMERGENCY:
            self._emergencies += 1
            self._emergency_fault = self._fault_name(track, values)

    @staticmethod
    def _fault_name(track: _Track, values) -> str | None:
        if FAULT_SIGNAL not in values:
            return None
        code = int(values[FAULT_SIGNAL])
        return track.fault_names.get(code, str(code))

    def _reject(self, label: str, kind: str) -> None:
        self._rejected.setdefault(label, Counter())[kind] += 1

    def _count_load(self, label: str, ts: float, bits: int) -> None:
        window = self._load_frames.get(label)
        if window is None:
            window = self._load_frames[label] = deque()
        window.append((ts, bits))
        self._load_bits[label] += bits
        self._forget_old(label, window, ts)

    def _forget_old(self, label: str, window: deque, now: float) -> None:
        while window and window[0][0] <= now - LOAD_WINDOW_S:
            self._load_bits[label] -= window.popleft()[1]

    # -- the page's side ----------------------------------------------------------------------
    def take_new(self) -> dict[str, tuple[list[float], list[float]]]:
        """Per series, (t, values) of the points added since the previous call (at most
        ``max_points``, the newest)."""
        with self._lock:
            taken, self._new = self._new, {name: _Points(self.max_points) for name in self.series}
        return {name: (list(p.t), list(p.v)) for name, p in taken.items()}

    def snapshot(self) -> LiveState:
        with self._lock:
            now, t0 = self._last_ts, self._t0
            if now is not None:  # else no frame yet, no window
                for label, window in self._load_frames.items():  # a message fallen silent: 0
                    self._forget_old(label, window, now)
            load = {label: bits / self.bitrate / LOAD_WINDOW_S
                    for label, bits in self._load_bits.items()}
            return LiveState(
                t_s=None if now is None or t0 is None else now - t0,
                t0=t0,
                frames=dict(self._frames),
                load=load,
                bus_load=sum(load.values()),
                rejected={label: dict(kinds) for label, kinds in self._rejected.items()},
                unknown_ids=dict(self._unknown_ids),
                error_frames=self._error_frames,
                boards=dict(self._boards),
                master_fault=self._master_fault,
                master_warnings=self._master_warnings,
                emergencies=self._emergencies,
                emergency_fault=self._emergency_fault)
