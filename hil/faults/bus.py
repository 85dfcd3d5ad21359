"""``FaultBus``: the python-can bus wrapper that applies fault rules at one board's edge.

It wraps a board's bus (in lockstep the in-process bus, in real time the ``EdgeBus``) and sees
frames on the board's clock: ``send`` applies the ``tx`` rules before a frame reaches the wire,
``recv``/``drain`` the ``rx`` rules before the board gets it. Frames are never changed in place
(in lockstep a board's frame is one immutable ``FrozenMessage`` shared by every receiver): a
corrupted, delayed or stale frame is a new one, so a fault at one receiver stays local to it.

Per matching frame inside its window a rule first draws ``p`` (when below 1), then acts:

- ``drop``: the frame is gone; ``burst`` N: the first N from the window's start;
  Gilbert-Elliott: a two-state chain per rule, good -> bad with ``p_good_bad`` and back with
  ``p_bad_good`` per frame, frames lost with ``loss_bad`` in the bad state;
- ``delay``: due ``delay_ms`` + uniform(0, ``jitter_ms``) later, payload and counter kept (its
  timestamp is the late arrival: the plant applies a late setpoint from then);
- ``corrupt``: ``bits`` random bits flipped, so that the CRC fails; ``valid_crc``: one bit of a
  value (not the counter) flipped and the CRC recomputed, a change E2E cannot see;
- ``duplicate``: the frame twice; ``stale``: instead of the frame, the last one of that ID this
  rule let through, again (payload and counter: a sender or gateway stuck on old data);
  ``silence``: a board's vehicle frames (or the named one) are not sent.

Randomness comes from one generator per rule, board and direction, seeded from the run's
seed: one seed, the same faults. Frames delayed at the sender go out at ``poll(now)``, which
the runner calls before every tick (lockstep: every board's; real time: the node's own, so a
late frame leaves at the sender's first tick after it is due).
"""

from __future__ import annotations

import heapq
import itertools
import random
from collections import deque
from collections.abc import Callable

import can

from firmware.hal.can_port import is_protected
from firmware.hal.e2e import frame_crc
from hil.faults.record import FaultRecord
from hil.faults.rules import Target

E2E_SIGNALS = ("Counter", "CRC")


class _Active:
    """One target's state: its generator, burst, Gilbert-Elliott chain, last frames."""

    def __init__(self, target: Target, seed: int):
        self.target = target
        self.rule = target.rule
        # The whole rule (its message too), where it acts, and the run's seed: two rules that
        # differ draw independently; one rule and seed draw the same at every run.
        self.rng = random.Random(f"{seed}:{target.rule.index}:{target.rule.identity}:"
                                 f"{target.board}:{target.direction}")
        self.burst_left = target.rule.burst
        self.bad_state = False
        self.last: dict[int, can.Message] = {}  # stale: the previous frame per ID


class FaultBus(can.BusABC):
    def __init__(self, inner: can.BusABC, board: str, targets: list[Target], seed: int,
                 db, clock: Callable[[], float], release: Callable[[], float | None],
                 record: FaultRecord, ride_end: Callable[[], float | None] = lambda: None, **kwargs):
        self.inner = inner
        self.ride_end = ride_end  # the rules' windows close with the ride (a tester's read goes on)
        # The inner bus's drain where it has one: the lockstep's buses do (hil.running.lockstep checks
        # it); the real-time EdgeBus is read with recv.
        self._inner_drain: Callable[[], list[can.Message]] | None = getattr(inner, "drain", None)
        self.board = board
        self.clock = clock
        self.release = release
        self.record = record
        self.channel_info = f"faults({inner.channel_info})"
        self.seed = seed
        self._tx: list[_Active] = []
        self._rx: list[_Active] = []
        self.add(targets)
        self._messages = {m.frame_id: m for m in db.messages}
        self._value_bits = {m.frame_id: _value_bit_positions(m) for m in db.messages}
        self._held_rx: list = []  # heap of (due, order, frame)
        self._held_tx: list = []
        self._ready: deque[can.Message] = deque()  # rx frames due, waiting to be received
        self._order = itertools.count()
        # BusABC keeps no channel: the name it is given is only what the inner bus is.
        super().__init__(channel=self.channel_info, **kwargs)

    def add(self, targets) -> None:
        """More rules at this board (the live page's, while the run goes); each draws from its
        own stream, as if it had been there from the start. A target it has already is kept as
        it is (its stream goes on), so the whole plan can be handed over again."""
        have = {(a.rule.index, a.target.direction) for a in (*self._tx, *self._rx)}
        for t in targets:
            if t.board == self.board and (t.rule.index, t.direction) not in have:
                (self._tx if t.direction == "tx" else self._rx).append(_Active(t, self.seed))

    # -- the wire ---------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        now = self.clock()
        for frame, due in self._apply(self._tx, "tx", msg, now):
            if due is None:
                self.inner.send(frame, timeout)
            else:
                heapq.heappush(self._held_tx, (due, next(self._order), frame))

    def poll(self, now: float) -> None:
        """Send the frames delayed at this sender that are due by now."""
        held = self._held_tx
        while held and held[0][0] <= now + 1e-12:
            _, _, frame = heapq.heappop(held)
            self.inner.send(frame)

    def drain(self) -> list[can.Message]:
        """What the board receives this tick (the in-process bus's ``drain``, faults applied)."""
        if self._inner_drain is None:
            raise TypeError(f"{type(self.inner).__name__} has no drain(): read it with recv")
        now = self.clock()
        out = self._due_rx(now)
        for msg in self._inner_drain():
            out.extend(self._received(msg, now))
        return out

    def _recv_internal(self, timeout: float | None):
        while True:
            if self._ready:
                return self._ready.popleft(), True
            now = self.clock()
            self._ready.extend(self._due_rx(now))
            if self._ready:
                continue
            msg = self.inner.recv(timeout)
            if msg is None:
                return None, True
            self._ready.extend(self._received(msg, self.clock()))
            timeout = 0  # what is queued still comes out; no more waiting

    def _received(self, msg: can.Message, now: float) -> list[can.Message]:
        out = []
        for frame, due in self._apply(self._rx, "rx", msg, now):
            if due is None:
                out.append(frame)
            else:
                heapq.heappush(self._held_rx, (due, next(self._order), frame))
        return out

    def _due_rx(self, now: float) -> list[can.Message]:
        held, out = self._held_rx, []
        while held and held[0][0] <= now + 1e-12:
            out.append(heapq.heappop(held)[2])
        return out

    # -- the rules --------------------------------------------------------------------------
    def _apply(self, actives, direction: str, msg: can.Message, now: float):
        """[(frame, due or None)] after every rule of this direction."""
        frames = [(msg, None)]
        if not actives:
            return frames
        ended = self.ride_end()
        if ended is not None and now >= ended - 1e-12:
            return frames  # frames delayed before still come out; no rule acts any more
        release = self.release()
        for active in actives:
            rule = active.rule
            if msg.arbitration_id not in active.target.frame_ids or not rule.active(now, release):
                continue
            nxt = []
            for frame, due in frames:
                if due is not None:  # already delayed by an earlier rule: it passes
                    nxt.append((frame, due))
                    continue
                nxt.extend(self._act(active, direction, frame, now))
            frames = nxt
        return frames

    def _act(self, active: _Active, direction: str, msg: can.Message, now: float):
        rule, rng, record = active.rule, active.rng, self.record
        record.match(rule.index)
        previous = active.last.get(msg.arbitration_id)
        if rule.kind != "stale" or previous is None:
            active.last[msg.arbitration_id] = msg
        if rule.p < 1.0 and rng.random() >= rule.p:
            active.last[msg.arbitration_id] = msg
            return [(msg, None)]
        kind = rule.kind
        if kind == "drop" and not self._drops(active):
            return [(msg, None)]
        if kind == "stale":
            if previous is None:
                return [(msg, None)]
            record.inject(now, rule, self.board, direction, "stale", msg)
            return [(_copy(previous, timestamp=msg.timestamp), None)]
        if kind in ("drop", "silence"):
            record.inject(now, rule, self.board, direction, "drop" if kind == "drop" else "silence", msg)
            return []
        if kind == "delay":
            late = (rule.delay_ms + rng.uniform(0.0, rule.jitter_ms)) * 1e-3
            # Received: late after it arrived (its timestamp). Sent: late after now.
            due = (msg.timestamp if direction == "rx" else now) + late
            record.inject(now, rule, self.board, direction, f"delay {late * 1e3:.3f} ms", msg)
            return [(_copy(msg, timestamp=msg.timestamp + late), due)]
        if kind == "duplicate":
            record.inject(now, rule, self.board, direction, "duplicate", msg)
            return [(msg, None), (_copy(msg), None)]
        if kind == "corrupt":
            bad, action = self._corrupt(rule, rng, msg)
            record.inject(now, rule, self.board, direction, action, msg)
            return [(bad, None)]
        raise AssertionError(kind)

    @staticmethod
    def _drops(active: _Active) -> bool:
        rule, rng = active.rule, active.rng
        if rule.burst is not None:
            if active.burst_left:
                active.burst_left -= 1
                return True
            return False
        good_bad, bad_good, loss_bad = rule.p_good_bad, rule.p_bad_good, rule.loss_bad
        if good_bad is not None and bad_good is not None and loss_bad is not None:
            # Gilbert-Elliott (a rule gives all three or none)
            if active.bad_state:
                active.bad_state = rng.random() >= bad_good
            else:
                active.bad_state = rng.random() < good_bad
            return active.bad_state and rng.random() < loss_bad
        return True

    def _corrupt(self, rule, rng: random.Random, msg: can.Message) -> tuple[can.Message, str]:
        data = bytearray(msg.data)
        if not data:
            return msg, "corrupt (no data)"
        spec = self._messages.get(msg.arbitration_id)
        protected = spec is not None and is_protected(spec) and len(data) == spec.length
        if rule.valid_crc:
            positions = self._value_bits.get(msg.arbitration_id) or list(range(8 * len(data)))
            pos = rng.choice(positions)
            data[pos // 8] ^= 1 << (pos % 8)
            if protected:
                data[-1] = frame_crc(msg.arbitration_id, data)
            return _copy(msg, data=data), f"corrupt bit {pos}, CRC valid"
        positions = rng.sample(range(8 * len(data)), min(rule.bits, 8 * len(data)))
        for pos in positions:
            data[pos // 8] ^= 1 << (pos % 8)
        if protected and frame_crc(msg.arbitration_id, data) == data[-1]:
            data[-1] ^= 0x01  # a flip pattern the CRC happens to miss: make it fail, as asked
        return _copy(msg, data=data), f"corrupt {len(positions)} bit{'s' if len(positions) > 1 else ''}"

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.inner.shutdown()


def _copy(msg: can.Message, timestamp: float | None = None,
          data: bytes | bytearray | None = None) -> can.Message:
    """A new frame like ``msg``, at another ``timestamp`` or with other ``data`` (and its DLC)."""
    return can.Message(timestamp=msg.timestamp if timestamp is None else timestamp,
                       arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                       channel=msg.channel, dlc=msg.dlc if data is None else len(data),
                       data=msg.data if data is None else data, is_fd=msg.is_fd,
                       bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator)


def _value_bit_positions(msg) -> list[int]:
    """Bit positions of a message's values (not its Counter and CRC), Intel byte order."""
    out: list[int] = []
    for sig in msg.signals:
        if sig.name in E2E_SIGNALS or sig.byte_order != "little_endian":
            continue
        out.extend(range(sig.start, sig.start + sig.length))
    return out
