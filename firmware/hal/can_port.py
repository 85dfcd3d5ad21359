"""The board's CAN peripheral as the application sees it: DBC encode/decode plus E2E checks.

Messages are resolved once from the DBC at construction; the hot path calls
``encode(..., strict=False)``, and a value beyond a signal's raw range is saturated to the DBC
range rather than wrapped (firmware saturates). In this DBC every declared range is the full raw
range, except TorqueCmd (bounded upstream by the torque limit) and the enum signals.

Received frames of E2E-protected messages (those with ``Counter`` and ``CRC`` signals) are
rejected on a bad CRC or a bad counter; a frame whose length is not its message's DLC is
rejected before any decoding. All of it is counted in ``stats``, never raised.

``FrameCheck`` is the one judge of a received frame's payload (length, CRC, decoding, counter):
the boards' ports, the live dashboard (``hil.watch.live``) and the external-board watch
(``hil.running.realtime.external``) each count its verdicts their own way.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import cantools

import can_dbc
from firmware.hal.e2e import COUNTER_MODULO, CounterCheck, ErrorScore, frame_crc


def is_protected(msg: cantools.database.Message) -> bool:
    names = {s.name for s in msg.signals}
    return {"Counter", "CRC"} <= names


@dataclass
class RxStats:
    accepted: int = 0
    crc_errors: int = 0
    counter_errors: int = 0  # repeated or out-of-sequence counters
    lost: int = 0  # frames missing between two accepted ones (counter gaps)
    wrong_dlc: int = 0  # a frame of one of our messages with another length than the DBC's
    undecodable: int = 0  # the right length, yet cantools cannot decode it
    bad_values: int = 0  # decoded, but a value the firmware cannot take (counted by the board)
    implausible: int = 0  # decoded and valid, but physically impossible (the board's own check)
    tx_nonfinite: int = 0  # NaN or infinite values this board tried to send (sent saturated)

    @property
    def rejected(self) -> int:
        """Frames the E2E checks refused (CRC or counter)."""
        return self.crc_errors + self.counter_errors


class _Tx:
    __slots__ = ("msg", "protected", "counter", "limits", "frame_id")

    def __init__(self, msg):
        self.msg = msg
        self.frame_id = msg.frame_id
        self.protected = is_protected(msg)
        self.counter = 0
        self.limits = {s.name: (s.minimum, s.maximum) for s in msg.signals}


WRONG_LENGTH = "wrong_length"  # not its message's DLC (cantools would decode a longer one)
BAD_CRC = "crc"
UNDECODABLE = "undecodable"  # right length, yet cantools cannot decode it
# and e2e.CounterCheck's "repeated" and "out_of_sequence"


class FrameCheck:
    """Whether a received data frame of one DBC message is valid, and what it decodes to.

    ``check`` judges the payload in the order a receiver does: its length, its CRC where the
    message is E2E-protected, its decoding, then (with ``sequence``) its counter. Which IDs
    and frame kinds (remote, extended) reach it is the caller's policy."""

    __slots__ = ("msg", "frame_id", "name", "length", "protected", "sequence", "lost")

    def __init__(self, msg: cantools.database.Message, sequence: bool = True):
        self.msg = msg
        self.frame_id: int = msg.frame_id
        self.name: str = msg.name
        self.length: int = msg.length
        self.protected = is_protected(msg)
        self.sequence = CounterCheck() if sequence and self.protected else None
        self.lost = 0  # frames the counter skipped just before the last accepted one

    def check(self, data: bytes | bytearray) -> dict | str:
        """The frame's physical signal values, or why it is rejected: ``WRONG_LENGTH``,
        ``BAD_CRC``, ``UNDECODABLE``, "repeated" or "out_of_sequence"."""
        if len(data) != self.length:
            return WRONG_LENGTH
        if not self.crc_ok(data):
            return BAD_CRC
        signals = self.values(data)
        if isinstance(signals, str):
            return signals
        if self.sequence is not None:
            verdict, self.lost = self.sequence.check(signals["Counter"])
            if verdict != "ok":
                return verdict
        return signals


    def crc_ok(self, data: bytes | bytearray) -> bool:
        """Whether the CRC matches, where the message is E2E-protected (always, where not)."""
        return not self.protected or frame_crc(self.frame_id, data) == data[-1]

    def values(self, data: bytes | bytearray) -> dict | str:
        """What the payload decodes to, its CRC and counter left unjudged (a bus tool shows a
        frame its receivers reject), or ``WRONG_LENGTH`` / ``UNDECODABLE``."""
        if len(data) != self.length:
            return WRONG_LENGTH
        try:
            # cantools' types say bytes only (it decodes a bytearray as well) and a result that
            # may be a container message's list (ours are plain messages: a dict).
            signals: dict = self.msg.decode(data, decode_choices=False)  # type: ignore[arg-type,assignment]
        except (cantools.database.DecodeError, ValueError, KeyError, IndexError):
            return UNDECODABLE  # e.g. a multiplexer selector the DBC does not list
        return signals


class _Rx(FrameCheck):
    __slots__ = ("score",)

    def __init__(self, msg: cantools.database.Message):
        super().__init__(msg)
        self.score = ErrorScore()  # bad frames of this message (DLC, CRC, counter, plausibility)


class CanPort:
    """One board's view of the bus: the messages it sends and the ones it listens to."""

    def __init__(self, db: cantools.database.Database, node: str):
        if node not in {n.name for n in db.nodes}:
            raise ValueError(f"node {node!r} is not in the DBC (nodes: {[n.name for n in db.nodes]})")
        self.node = node
        self.db = db
        self._tx = {m.name: _Tx(m) for m in db.messages if node in m.senders}
        received = [m for m in db.messages if node in m.receivers]
        # Diagnostic frames are ISO-TP, of any length: the board's diagnostic stack takes them,
        # no DBC decoding or E2E check.
        self._rx = {m.frame_id: _Rx(m) for m in received if not can_dbc.is_diag(m)}
        self.diag_rx_ids = frozenset(m.frame_id for m in received if can_dbc.is_diag(m))
        self._rx_by_name = {rx.name: rx for rx in self._rx.values()}
        self.stats = RxStats()
        # What encode builds frames of (a can.Message subclass taking its parameters) and the
        # channel they carry (None: the bus names it). The lockstep gives its boards immutable
        # frames, which its in-process bus shares among receivers instead of copying.
        self.frame_type: type[can.Message] = can.Message
        self.frame_channel: str | None = None

    def error_score(self, name: str) -> int:
        """The leaky bad-frame score of a received message (``e2e.ErrorScore``)."""
        return self._rx_by_name[name].score.value

    def reject_implausible(self, name: str) -> None:
        """The board found a frame that passed every check physically impossible: it counts
        as a bad frame of that message."""
        self.stats.implausible += 1
        self._rx_by_name[name].score.bad()
    def rx_timeout_s(self, name: str, control_period_s: float) -> float:
        """How long this board waits for message ``name`` before it is missing: the DBC's
        SilTimeoutCycles cycle times (control-loop messages cycle at the control period)."""
        timeout = can_dbc.timeout_s(self.db.get_message_by_name(name), 1.0 / control_period_s)
        if timeout is None:
            raise ValueError(f"the DBC gives {name} no receive timeout (SilTimeoutCycles)")
        return timeout

    @property
    def rx_ids(self) -> frozenset[int]:
        """IDs for the controller's acceptance filters."""
        return frozenset(self._rx) | self.diag_rx_ids

    @property
    def tx_ids(self) -> frozenset[int]:
        """IDs this board sends (the DBC names it among their senders)."""
        return frozenset(tx.frame_id for tx in self._tx.values())

    def encode(self, name: str, signals: dict, timestamp: float = 0.0) -> can.Message:
        """Frame of message ``name``; takes ownership of ``signals`` (adds Counter and CRC)."""
        tx = self._tx[name]
        if tx.protected:
            signals["Counter"] = tx.counter
            signals["CRC"] = 0
            tx.counter = (tx.counter + 1) % COUNTER_MODULO
        try:
            data = tx.msg.encode(signals, strict=False)
        except (OverflowError, ValueError):
            # Slow path, rare: saturate to the DBC range (NaN -> 0) and encode again.
            data = tx.msg.encode(self._saturated(tx, signals), strict=False)
        if tx.protected:
            data = bytearray(data)
            data[-1] = frame_crc(tx.frame_id, data)
        # can.Message's parameters by position (by keyword they cost ~0.2 us more per frame):
        # timestamp, arbitration_id, is_extended_id, is_remote_frame, is_error_frame, channel,
        # dlc (None: from the data), data.
        return self.frame_type(timestamp, tx.frame_id, False, False, False, self.frame_channel,
                               None, data)

    def raw(self, frame_id: int, data: bytes, timestamp: float = 0.0) -> can.Message:
        """A frame of bytes the board built itself (ISO-TP), of its frame type and channel."""
        return self.frame_type(timestamp, frame_id, False, False, False, self.frame_channel,
                               None, data)

    def _saturated(self, tx: _Tx, signals: dict) -> dict:
        out = {}
        for key, value in signals.items():
            lo, hi = tx.limits[key]
            if value != value or value in (float("inf"), float("-inf")):
                self.stats.tx_nonfinite += 1  # the board should never get here: counted
            out[key] = 0 if value != value else lo if value < lo else hi if value > hi else value
        return out

    def decode(self, frame: can.Message) -> tuple[str, dict] | None:
        """(message name, physical signal values) or None if not ours or rejected."""
        rx = self._rx.get(frame.arbitration_id)
        if rx is None or frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame:
            return None
        signals = rx.check(frame.data)
        if isinstance(signals, str):
            self._count_rejected(signals)
            rx.score.bad()
            return None
        self.stats.lost += rx.lost
        self.stats.accepted += 1
        rx.score.good()
        return rx.name, signals

    def _count_rejected(self, reason: str) -> None:
        stats = self.stats
        if reason == WRONG_LENGTH:
            stats.wrong_dlc += 1
        elif reason == BAD_CRC:
            stats.crc_errors += 1
        elif reason == UNDECODABLE:
            stats.undecodable += 1
        else:
            stats.counter_errors += 1
