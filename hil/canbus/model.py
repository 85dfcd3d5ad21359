"""The CAN bus of a lockstep run, modelled: one frame at a time, at the bitrate, by arbitration.

Each board's controller (``hil.canbus.controller``) holds the frames its board gave it. Whenever
the bus is free, every controller offers the highest-priority frame of its transmit buffers that
was queued by then, and the lowest ID wins. The frame holds the bus for its exact length
(``hil.canbus.frames``: its stuff bits counted on its real bits, CRC-15 included); its receivers
get it at its end of frame, with that time as its timestamp (the time bus.log shows), and the
bus is free again 3 bits of intermission later. A frame's response time is from when its board
gave it to its end of frame.

The model is lazy and exact: ``advance(now)`` carries out every arbitration that starts before
``now`` (the boards that tick at ``now`` have not given their frames yet, so they compete in
arbitrations from ``now`` on) and delivers every frame whose end of frame is not after ``now``.

Faults at the wire (``WireFaults``): a ``bit_error`` destroys a transmission at a bit drawn in
its length; an error frame follows (6 bits of flag, 8 of delimiter; an error-passive transmitter
also waits 8 bits before it tries again), the transmitter's TEC gains 8, every other node's REC
1, and the frame stays queued to be sent again. A ``babble`` node (a board, or one of the rule's
own) floods an ID at a rate. A ``bus_dominant`` window holds the bus dominant: no frame gets
through, and every controller counts errors, 8 per 8 dominant bits, as a transmitter while it
has a frame to send, as a receiver while not.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from hil.canbus.controller import RECESSIVE_RUN_BITS, CanController, Pending
from hil.canbus.frames import EOF_BITS, INTERMISSION_BITS, frame_time
from hil.faults.record import FaultRecord
from hil.faults.rules import FaultRule, Target
from hil.transport.inproc import FrozenMessage

ERROR_FLAG_BITS, ERROR_DELIMITER_BITS, SUSPEND_BITS = 6, 8, 8
DOMINANT_STEP_BITS = 8  # every 8 dominant bits after an error flag: +8 on each counter
BABBLER = "babbler"  # the node a babble rule brings when it names no board
ERROR_FRAME_ID = 0x20000080  # python-can's error frame (CAN_ERR_FLAG | CAN_ERR_BUSERROR), in bus.log


@dataclass
class Node:
    """One attachment to the segment: a board's controller and what it receives."""
    name: str
    controller: CanController | None  # None: the recorder, which only listens
    accept: frozenset[int] | None  # acceptance filter (None: every frame)
    inbox: deque = field(default_factory=deque)


class WireFaults:
    """The plan's rules at the wire, with their random streams (one per rule and sender)."""

    def __init__(self, targets: tuple[Target, ...], dominant: tuple[FaultRule, ...], seed: int,
                 release: Callable[[], float | None]):
        self.bit_errors = [t for t in targets if t.rule.kind == "bit_error"]
        self.babbles = [t for t in targets if t.rule.kind == "babble"]
        self.dominant = dominant
        self.release = release
        self._rng = {(t.rule.index, t.board): random.Random(
            f"{seed}:{t.rule.index}:{t.rule.identity}:{t.board}:wire") for t in targets}

    def window(self, rule: FaultRule) -> tuple[float, float] | None:
        """Board time a rule's window opens and closes (None before the release it counts from)."""
        release = self.release()
        if rule.start_s is not None and release is None:
            return None
        begins = (release or 0.0) + rule.start_s if rule.start_s is not None else -math.inf
        ends = (release or 0.0) + rule.end_s if rule.end_s is not None and release is not None else math.inf
        return begins, ends

    def bit_error(self, sender: str, frame_id: int, at: float, record: FaultRecord) -> Target | None:
        """The bit_error rule that destroys this transmission, if one draws it."""
        for t in self.bit_errors:
            if t.board != sender or frame_id not in t.frame_ids:
                continue
            window = self.window(t.rule)
            if window is None or not window[0] - 1e-12 <= at < window[1] - 1e-12:
                continue
            record.match(t.rule.index)
            if self._rng[(t.rule.index, t.board)].random() < t.rule.p:
                return t
        return None

    def draw(self, target: Target) -> random.Random:
        return self._rng[(target.rule.index, target.board)]


class CanBusModel:
    def __init__(self, bitrate: int, wire: WireFaults, record: FaultRecord, iface: str):
        self.bitrate = bitrate
        self.bit_s = 1.0 / bitrate
        self.wire, self.record, self.iface = wire, record, iface
        self.nodes: list[Node] = []
        self.free_at = 0.0  # the bus is free (idle) from here
        self.idle_counted_to = 0.0  # recessive runs of the idle bus counted up to here
        self.in_flight: tuple[Pending, Node, float, float] | None = None  # start, end of frame
        self.response_s: dict[int, list[float]] = {}  # per ID: given to the bus -> end of frame
        self.babble = Babble(self)
        self.stuck = Stuck(self)

    # -- the segment -------------------------------------------------------------------------
    def attach(self, name: str, controller: CanController | None,
               accept: frozenset[int] | None) -> Node:
        node = Node(name, controller, accept)
        self.nodes.append(node)
        return node

    def detach(self, node: Node) -> None:
        self.nodes.remove(node)

    def controllers(self) -> list[tuple[str, CanController]]:
        return [(n.name, n.controller) for n in self.nodes if n.controller is not None]

    # -- time --------------------------------------------------------------------------------
    def advance(self, now: float) -> None:
        """Every arbitration that starts before ``now``; every frame that ends by ``now``."""
        while True:
            if self.in_flight is not None:
                if not self._land(now):
                    return
                continue
            self.stuck.count(now)
            start = self._next_start()
            babble_at = self.babble.next_at()
            if babble_at is not None and babble_at < now - 1e-12 and (start is None or babble_at <= start):
                self.babble.queue(babble_at)
                continue
            if start is None or start >= now - 1e-12:
                self._count_idle(now if start is None else start)
                return
            held_until = self.stuck.holds(start)
            if held_until is not None:
                self.free_at = max(self.free_at, held_until)
                continue
            self._count_idle(start)
            self._arbitrate(start)

    def _land(self, now: float) -> bool:
        """The frame on the bus: delivered at its end, or destroyed by a stuck bus first.
        False while it is still on the bus at ``now``."""
        assert self.in_flight is not None
        pending, sender, start, eof = self.in_flight
        cut = self.stuck.begins_within(start, eof)
        if cut is not None:
            self.in_flight = None
            assert sender.controller is not None
            sender.controller.transmit_error(pending)
            self.free_at = cut
            return True
        if eof > now + 1e-12:
            return False
        self.in_flight = None
        self._deliver(pending, sender, eof)
        return True

    def _next_start(self) -> float | None:
        """When the next arbitration can start: the bus free and a frame queued by then."""
        earliest = min((p.queued_at for _, c in self.controllers() if c.on_bus
                        for p in c.hardware), default=None)
        if earliest is None:
            return None
        return max(self.free_at, earliest)

    def _arbitrate(self, start: float) -> None:
        offers = []
        for node in self.nodes:
            c = node.controller
            if c is None or not c.on_bus:
                continue
            ready = [p for p in c.hardware if p.queued_at <= start + 1e-12]
            if ready:
                offers.append((min(ready, key=lambda p: p.frame.arbitration_id), node))
        pending, sender = min(offers, key=lambda o: o[0].frame.arbitration_id)
        assert sender.controller is not None
        frame = pending.frame
        bits = frame_time(frame.arbitration_id, bytes(frame.data), frame.is_extended_id,
                          frame.is_remote_frame, frame.dlc)
        hit = self.wire.bit_error(sender.name, frame.arbitration_id, start, self.record)
        if hit is not None:
            self._destroyed(pending, sender, start, bits.to_eof, hit)
            return
        eof = start + bits.to_eof * self.bit_s
        self.free_at = eof + INTERMISSION_BITS * self.bit_s
        sender.controller.on_wire(pending)
        self.in_flight = (pending, sender, start, eof)

    def _deliver(self, pending: Pending, sender: Node, eof: float) -> None:
        frame = pending.frame
        assert sender.controller is not None
        sender.controller.sent(pending)
        out = FrozenMessage(eof, frame.arbitration_id, frame.is_extended_id, frame.is_remote_frame,
                            False, self.iface, frame.dlc, frame.data)
        for node in self.nodes:
            c = node.controller
            if node is sender or (c is not None and not c.on_bus):
                continue
            if c is not None:
                c.received()
            if node.accept is None or frame.arbitration_id in node.accept:
                node.inbox.append(out)
        self.response_s.setdefault(frame.arbitration_id, []).append(eof - pending.queued_at)
        self._recovering(1)  # a frame's end: 11 recessive bits (ACK delimiter, EOF, intermission)
        self.idle_counted_to = self.free_at

    def _destroyed(self, pending: Pending, sender: Node, start: float, to_eof: int,
                   hit: Target) -> None:
        """A bit error at a bit drawn in the frame: an error frame, the counters, a retry."""
        assert sender.controller is not None
        at_bit = self.wire.draw(hit).randrange(1, to_eof - EOF_BITS)
        passive = sender.controller.state == "error-passive"
        self.record.inject(start, hit.rule, sender.name, "tx", f"bit error at bit {at_bit}",
                           pending.frame)
        sender.controller.transmit_error(pending)
        for node in self.nodes:
            if node is not sender and node.controller is not None and node.controller.on_bus:
                node.controller.receive_error()
        bits = at_bit + ERROR_FLAG_BITS + ERROR_DELIMITER_BITS + INTERMISSION_BITS
        self.free_at = start + (bits + (SUSPEND_BITS if passive else 0)) * self.bit_s
        error = FrozenMessage(start + (at_bit + ERROR_FLAG_BITS) * self.bit_s, ERROR_FRAME_ID, True,
                              False, True, self.iface, 0, b"")
        for node in self.nodes:  # only the recorder takes error frames; boards' ports skip them
            if node.controller is None:
                node.inbox.append(error)
        self.idle_counted_to = self.free_at

    # -- the idle bus ------------------------------------------------------------------------
    def _count_idle(self, until: float) -> None:
        """The idle bus's runs of 11 recessive bits, for the controllers leaving bus-off."""
        begin = max(self.free_at, self.idle_counted_to)
        if until <= begin:
            return
        runs = int((until - begin) / (RECESSIVE_RUN_BITS * self.bit_s) + 1e-9)
        if runs:
            self._recovering(runs)
            self.idle_counted_to = begin + runs * RECESSIVE_RUN_BITS * self.bit_s

    def _recovering(self, runs: int) -> None:
        for _, c in self.controllers():
            c.recessive(runs)


class Stuck:
    """The bus_dominant rules' windows: nothing gets through, every controller counts errors."""

    def __init__(self, bus: CanBusModel):
        self.bus = bus
        self.counted_to: dict[int, float] = {}  # rule index -> board time its errors are counted to

    def _windows(self):
        for rule in self.bus.wire.dominant:
            window = self.bus.wire.window(rule)
            if window is not None:
                yield rule, window

    def holds(self, at: float) -> float | None:
        """The end of the window that holds the bus at ``at``, if one does."""
        return next((ends for _, (begins, ends) in self._windows() if begins <= at < ends), None)

    def begins_within(self, start: float, eof: float) -> float | None:
        """A window that begins while a frame is on the bus: when it does."""
        return next((begins for _, (begins, _) in self._windows() if start < begins < eof), None)

    def count(self, now: float) -> None:
        """Every 8 dominant bits after the first error flag, up to ``now``: +8 on each counter
        (a transmitter's TEC while it has a frame to send, a receiver's REC while not)."""
        bus = self.bus
        step = DOMINANT_STEP_BITS * bus.bit_s
        for rule, (begins, ends) in self._windows():
            if now <= begins:
                continue
            first = begins + (ERROR_FLAG_BITS + DOMINANT_STEP_BITS) * bus.bit_s
            if rule.index not in self.counted_to:
                self.counted_to[rule.index] = first
                bus.record.match(rule.index)
                bus.record.inject(begins, rule, "bus", "wire", "bus dominant", None)
            at = self.counted_to[rule.index]
            while at <= min(now, ends) - 1e-12:
                for _, c in bus.controllers():
                    if c.on_bus:
                        if c.hardware:
                            c.transmit_error(None)
                        else:
                            c.receive_error(DOMINANT_STEP_BITS)
                at += step
            self.counted_to[rule.index] = at
            bus.idle_counted_to = max(bus.idle_counted_to, min(now, ends))  # no recessive run in it


class Babble:
    """The babble rules' frames, given to their node's controller at their rate as time goes."""

    def __init__(self, bus: CanBusModel):
        self.bus = bus
        self._next: dict[int, float] = {}  # rule index -> board time of its next frame
        self._nodes: dict[int, Node] = {}

    def next_at(self) -> float | None:
        """The board time of the next babble frame of any rule, once their windows are known."""
        times = []
        for t in self.bus.wire.babbles:
            window = self.bus.wire.window(t.rule)
            if window is None:
                continue
            at = self._next.setdefault(t.rule.index, max(window[0], 0.0))
            if at < window[1]:
                times.append(at)
        return min(times, default=None)

    def queue(self, until: float) -> None:
        """Every babble frame due by ``until``, given to its node's controller."""
        for t in self.bus.wire.babbles:
            at = self._next.get(t.rule.index)
            window = self.bus.wire.window(t.rule)
            if at is None or window is None:
                continue
            node, every = self._node(t), self._every(t)
            assert node.controller is not None
            while at <= until + 1e-12 and at < window[1]:
                dlc = t.rule.dlc if t.rule.dlc is not None else 8
                frame = FrozenMessage(at, next(iter(t.frame_ids)), False, False, False,
                                      self.bus.iface, dlc, bytes(dlc))
                node.controller.give(frame, at)
                self.bus.record.match(t.rule.index)
                self.bus.record.inject(at, t.rule, node.name, "tx", "babble", frame)
                at += every
            self._next[t.rule.index] = at

    def _every(self, target: Target) -> float:
        rule = target.rule
        if rule.rate_hz:
            return 1.0 / rule.rate_hz
        dlc = rule.dlc if rule.dlc is not None else 8
        bits = frame_time(next(iter(target.frame_ids)), bytes(dlc)).total  # its share of the bus
        assert rule.load is not None
        return bits * self.bus.bit_s / rule.load

    def _node(self, target: Target) -> Node:
        node = self._nodes.get(target.rule.index)
        if node is None:
            node = next((n for n in self.bus.nodes if n.name == target.board), None)
            if node is None:  # an extra node of the rule's own
                node = self.bus.attach(target.board, CanController(target.board), frozenset())
            self._nodes[target.rule.index] = node
        return node


def frames_for(node: Node) -> list[can.Message]:
    """What a node received since its last tick, oldest first."""
    inbox = node.inbox
    return [inbox.popleft() for _ in range(len(inbox))]


class ModelledBus(can.BusABC):
    """A board's bus in lockstep with the model: its vehicle frames go to its controller (and on
    over the modelled bus), its bench I/O frames (wiring, no CAN) through the in-process bus at
    once; ``drain`` hands it both, in time order."""

    def __init__(self, wiring: can.BusABC, node: Node, io_ids: frozenset[int],
                 clock: Callable[[], float], **kwargs):
        self.wiring, self.node, self.io_ids, self.clock = wiring, node, io_ids, clock
        self.channel = getattr(wiring, "channel", node.name)
        self.channel_info = f"can-model({node.name})"
        assert node.controller is not None
        self.controller = node.controller
        super().__init__(channel=self.channel_info, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id in self.io_ids and not msg.is_extended_id:
            self.wiring.send(msg, timeout)
        else:
            self.controller.give(msg, self.clock())

    def drain(self) -> list[can.Message]:
        wired = self.wiring.drain()  # type: ignore[attr-defined]
        carried = frames_for(self.node)
        if not carried:
            return wired
        if not wired:
            return carried
        return sorted(wired + carried, key=lambda m: m.timestamp)

    def _recv_internal(self, timeout: float | None):
        raise TypeError("a lockstep board's bus is drained at its ticks, not read with recv")

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.wiring.shutdown()
