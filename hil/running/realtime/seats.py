"""The user's own boards in their seats in a supervised real-time run (``run --external BOARD``).

The run starts every other board and leaves the external one's seat empty: the user's process
(a real ECU behind a CAN adapter, or their own code) joins the bus in its place. This module
says what that board must do (``instructions``), watches its frames on the supervisor's tap
(``ExternalWatch``), and is what the orchestrator asks of them (``ExternalSeats``). The first
valid frame (ID and length of a message its DBC node sends, decodable, its CRC right where
E2E-protected) lets the run go on; a silence longer than its frames' longest receive timeout
stops the run, named as that board's doing. The emulated receivers check its frames (counter,
CRC, timeouts) as they check any other; this watch only judges whether it is there. The fault
rules that would need control of an external board are refused when the run's plan is built
(``hil.faults.plan``).

With the plant external the physics is the user's: the release is the first MOTOR_x_DRIVE with
its gates on (the contract's t = 0), the run lasts the scenario's duration after it, there is
no states.csv, and a fall is what our master reports (TILT_LIMIT).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

import can_dbc
from firmware.hal.can_port import BAD_CRC, UNDECODABLE, WRONG_LENGTH, FrameCheck, is_protected
from hil.errors import RunError
from hil.running.boards import BOARD_NAMES
from hil.running.realtime.host import GUEST_PRIORITY, RT_PRIORITY

DEFAULT_TIMEOUT_S = 30.0  # for the first valid frame: time to start a program or power an ECU
CONTRACT = "docs/board-contract.md (or: escooter-sil dbc --contract)"
# What a program of the user's on this host calls once it is set up, beside boards under SCHED_FIFO.
RAISE_PRIORITY = f"os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({GUEST_PRIORITY}))"
DRIVE_MESSAGES = ("MOTOR_L_DRIVE", "MOTOR_R_DRIVE")  # gates on = the plant's release


@dataclass(frozen=True)
class ExternalBoard:
    """What one external board sends and receives, from the DBC."""

    name: str  # command-line name
    node: str  # DBC node
    sends: tuple  # cantools messages: its control frames (what it must send to be in the run)
    receives: tuple
    silence_s: float  # no frame for this long: every receiver has timed all of it out
    quiet_s: float  # no frame for this long: it may be going silent
    answers: tuple = ()  # its diagnostic responses, if it answers a tester (optional)

    @classmethod
    def of(cls, name: str, db, rate_hz: float) -> ExternalBoard:
        node = BOARD_NAMES[name]
        # Diagnostics are the board's own business: a board of the user's need not answer them.
        mine = sorted((m for m in db.messages if node in m.senders), key=lambda m: m.frame_id)
        sends = tuple(m for m in mine if not can_dbc.is_diag(m))
        answers = tuple(m for m in mine if can_dbc.is_diag(m))
        receives = tuple(sorted((m for m in db.messages if node in m.receivers and not can_dbc.is_diag(m)),
                                key=lambda m: m.frame_id))
        limits = [can_dbc.timeout_s(m, rate_hz) or 0.0 for m in sends]
        cycles = [can_dbc.cycle_s(m, rate_hz) or 0.0 for m in sends]
        # Unsupervised frames only (the HMI's heartbeat): three of its slowest cycles.
        silence = max(max(limits, default=0.0), 3 * max(cycles, default=0.0))
        # Two of its fastest cycles, plus the tap's batching and a busy host's latency.
        quiet = min(silence, 2 * min((c for c in cycles if c), default=0.0) + 0.05)
        return cls(name, node, sends, receives, silence, quiet, answers)


def boards_of(names, db, rate_hz: float) -> dict[str, ExternalBoard]:
    return {n: ExternalBoard.of(n, db, rate_hz) for n in dict.fromkeys(names)}


def _frame_line(msg, rate_hz: float, peers: str) -> str:
    cycle = can_dbc.cycle_s(msg, rate_hz)
    timeout = can_dbc.timeout_s(msg, rate_hz)
    every = f"every {cycle * 1e3:g} ms" if cycle else "on event"
    if can_dbc.only_when_active(msg):
        every += " while active"
    return (f"    0x{msg.frame_id:03X} {msg.name:<20} {msg.length} bytes  {every:<26} "
            f"{'E2E' if is_protected(msg) else '   '}  "
            f"{'timeout ' + format(timeout * 1e3, 'g') + ' ms' if timeout else 'no timeout':<16} {peers}")


def instructions(boards: dict[str, ExternalBoard], spec, rate_hz: float, timeout_s: float,
                 fifo: bool = False) -> str:
    """The block printed for the user before the run waits for their board(s); ``fifo``: the
    emulated boards run under SCHED_FIFO, which starves a program of this host at normal
    priority."""
    lines = []
    channel = f"interface={spec.interface!r}" + (f", channel={spec.channel!r}" if spec.channel else "")
    channel += "".join(f", {k}={v!r}" for k, v in spec.kwargs)
    for b in boards.values():
        lines += [f"external board {b.name} (DBC node {b.node}): join {spec} "
                  f"(python-can: can.Bus({channel})), control rate {rate_hz:g} Hz",
                  "  it must send:"]
        lines += [_frame_line(m, rate_hz, "to " + can_dbc.receivers_label(m)) for m in b.sends]
        lines.append("  it receives:")
        lines += [_frame_line(m, rate_hz, "from " + ", ".join(m.senders)) for m in b.receives]
    lines.append(f"  the contract: {CONTRACT}")
    if fifo:
        lines += [f"  the emulated boards run under SCHED_FIFO (priority {RT_PRIORITY}, the HMI "
                  f"{RT_PRIORITY - 1}). A program on this host:",
                  "  start it at normal priority and, once its set-up is done (bus open, DBC loaded), "
                  "raise it",
                  f"  to {GUEST_PRIORITY}, below every emulated board, as examples/external_master.py does:",
                  f"      {RAISE_PRIORITY}",
                  "  not under chrt: at real-time priority from its first instruction, its imports and "
                  "set-up",
                  "  compete with the boards before the ride begins (docs/external-board.md)"]
    names = ", ".join(boards)
    lines.append(f"waiting up to {timeout_s:g} s for the first valid frame of {names} ...")
    return "\n".join(lines)


@dataclass
class _Seen:
    """What the tap heard of one external board (kernel receive times, wall clock)."""

    first_valid: float | None = None
    last: float | None = None
    frames: int = 0
    invalid: dict[str, int] = field(default_factory=dict)  # "MSG: bad CRC" -> count
    longest_gap_s: float = 0.0
    longest_gap_from: float | None = None


class ExternalWatch(can.Listener):
    """Fed every frame the supervisor's tap hears (in the recorder's thread); read by the
    supervision loop. Silence is judged against the newest frame the tap heard from anyone,
    not the wall clock: a tap that fell behind on a busy host never reads as a silent board."""

    def __init__(self, boards: dict[str, ExternalBoard], watch_release: bool = False, db=None):
        self.boards = boards
        # No counter check: the emulated receivers judge its sequence; this watch its presence.
        self._by_id = {m.frame_id: (b.name, FrameCheck(m, sequence=False))
                       for b in boards.values() for m in b.sends}
        self._seen = {name: _Seen() for name in boards}
        self._lock = threading.Lock()
        self.newest = -math.inf  # the newest receive time of any frame
        self._drives = ({db.get_message_by_name(n).frame_id:
                         FrameCheck(db.get_message_by_name(n), sequence=False)
                         for n in DRIVE_MESSAGES} if watch_release else {})
        self.release_at: float | None = None  # wall time of the first drive frame, gates on

    def on_message_received(self, msg: can.Message) -> None:
        t = msg.timestamp
        with self._lock:
            if t > self.newest:
                self.newest = t
            hit = self._by_id.get(msg.arbitration_id)
            if hit is not None:
                self._heard(self._seen[hit[0]], hit[1], msg, t)
        drive = self._drives.get(msg.arbitration_id)
        if drive is not None and self.release_at is None and not msg.is_remote_frame:
            values = drive.check(msg.data)  # a frame the plant would reject releases nothing
            if not isinstance(values, str) and values["GateEnable"]:
                self.release_at = t

    @staticmethod
    def _heard(seen: _Seen, check: FrameCheck, msg: can.Message, t: float) -> None:
        problem = _invalid(check, msg)
        if problem is not None:
            key = f"{check.name}: {problem}"
            seen.invalid[key] = seen.invalid.get(key, 0) + 1
            return
        last = seen.last
        if last is None:  # its first valid frame
            seen.first_valid = t
        elif t - last > seen.longest_gap_s:
            seen.longest_gap_s, seen.longest_gap_from = t - last, last
        seen.frames += 1
        seen.last = t if last is None else max(t, last)

    def missing(self) -> list[str]:
        """The external boards no valid frame of which came yet."""
        with self._lock:
            return [n for n, s in self._seen.items() if s.first_valid is None]

    def silent(self) -> tuple[str, float] | None:
        """(board, its last valid frame's wall time) of a board that joined and has now sent
        nothing for longer than its silence limit, or None."""
        with self._lock:
            for name, s in self._seen.items():
                if s.last is not None and self.newest - s.last > self.boards[name].silence_s:
                    return name, s.last
        return None

    def quiet(self) -> bool:
        """Whether a board that joined has sent nothing for its quiet limit: a fall seen now
        may be the doing of a board going silent, which its silence limit will tell."""
        with self._lock:
            return any(s.last is not None and self.newest - s.last > self.boards[n].quiet_s
                       for n, s in self._seen.items())

    def never_came(self, timeout_s: float) -> str:
        """One line: what never came, and what came that was not valid."""
        parts = []
        with self._lock:
            for name in (n for n, s in self._seen.items() if s.first_valid is None):
                wanted = ", ".join(f"{m.name} (0x{m.frame_id:03X})" for m in self.boards[name].sends
                                   if not can_dbc.only_when_active(m))
                text = (f"no valid frame from the external {name} within {timeout_s:g} s "
                        f"(expected any of {wanted})")
                bad = self._seen[name].invalid
                if bad:
                    text += "; invalid: " + ", ".join(f"{n} x {k}" for k, n in sorted(bad.items()))
                parts.append(text)
        return "; ".join(parts)

    def report(self, wall_start: float | None) -> dict[str, dict]:
        """Per external board, for summary.json (times in board time when the start is known)."""
        def board_time(t):
            return round(t - wall_start, 4) if t is not None and wall_start is not None else None

        with self._lock:
            return {name: {"frames": s.frames,
                           "first_valid_frame_s": board_time(s.first_valid),
                           "last_frame_s": board_time(s.last),
                           "longest_gap_ms": round(s.longest_gap_s * 1e3, 3),
                           "longest_gap_from_s": board_time(s.longest_gap_from),
                           "invalid_frames": dict(s.invalid),
                           "silence_limit_ms": round(self.boards[name].silence_s * 1e3, 3)}
                    for name, s in self._seen.items()}


_PROBLEMS = {BAD_CRC: "bad CRC", UNDECODABLE: "undecodable"}


def _invalid(check: FrameCheck, msg: can.Message) -> str | None:
    """Why a frame cannot count as the board's, or None: a wrong length, a remote or extended
    frame, a value the layout cannot hold, a CRC that does not match where the message is
    E2E-protected."""
    verdict = check.check(msg.data)
    if verdict == WRONG_LENGTH:
        return f"length {len(msg.data)} (DLC {check.length})"
    if msg.is_extended_id or msg.is_remote_frame:
        return "not a data frame"
    return _PROBLEMS.get(verdict) if isinstance(verdict, str) else None


class ExternalSeats:
    def __init__(self, boards: dict[str, ExternalBoard], timeout_s: float, db):
        self.boards = boards
        self.timeout_s = timeout_s
        self.watch = ExternalWatch(boards, "plant" in boards, db)
        self.joined_at: float | None = None  # monotonic: every external board sent a valid frame
        self.missing: list[str] = []  # never came within the timeout

    @property
    def plant(self) -> bool:
        """The physics is the user's."""
        return "plant" in self.boards

    def wait_joined(self, meanwhile: Callable[[], None]) -> None:
        """Until every external board's first valid frame (the others are running: a board
        may wait for their frames before it sends), calling ``meanwhile`` (the run's own
        supervision); past the timeout, the run stops."""
        deadline = time.monotonic() + self.timeout_s
        while self.watch.missing():
            meanwhile()
            if time.monotonic() > deadline:
                self.missing = self.watch.missing()
                raise RunError(self.watch.never_came(self.timeout_s))
        self.joined_at = time.monotonic()

    def release_time(self, wall_start: float) -> float | None:
        """An external plant's release, board time: its first gates-on drive frame."""
        if self.plant and self.watch.release_at:
            return round(self.watch.release_at - wall_start, 6)
        return None

    def check_silence(self, wall_start: float, release_time: float | None) -> None:
        silent = self.watch.silent()
        if silent is None:
            return
        board, last = silent
        limit = self.boards[board].silence_s
        raise RunError(f"the external {board} went silent at t = "
                       f"{_after_release(last - wall_start, release_time)}: no valid frame for over "
                       f"{limit * 1e3:g} ms, the longest timeout on its frames (its doing, not the "
                       "emulator's)")

    def quiet(self) -> bool:
        return self.watch.quiet()

    def heard_up_to(self, wall: float) -> bool:
        """Whether the tap has heard a frame sent at ``wall`` or later (from anyone)."""
        return self.watch.newest >= wall

    def report(self, wall_start: float | None) -> dict:
        return self.watch.report(wall_start)


def _after_release(board_time: float, release_time: float | None) -> str:
    """A board time as the summary's t (after release), or before release."""
    if release_time is None or board_time < release_time:
        return f"{board_time:.3f} s after the start (before release)"
    return f"{board_time - release_time:.3f} s"
