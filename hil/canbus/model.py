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

import operator
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from hil.canbus.controller import RECESSIVE_RUN_BITS, CanController, Pending
from hil.canbus.disturbances import ERROR_FLAG_BITS, Babble, Stuck
from hil.canbus.frames import EOF_BITS, INTERMISSION_BITS, eof_bits
from hil.canbus.wire import WireFaults
from hil.faults.record import FaultRecord
from hil.faults.rules import Target
from hil.transport.inproc import FrozenMessage

ERROR_DELIMITER_BITS, SUSPEND_BITS = 8, 8
BY_TIME = operator.attrgetter("timestamp")
ERROR_FRAME_ID = 0  # an error frame has no ID of its own (bus.log writes it as 20000080, CAN_ERR_FLAG)


@dataclass
class Node:
    """One attachment to the segment: a board's controller and what it receives."""
    name: str
    controller: CanController | None  # None: the recorder, which only listens
    accept: frozenset[int] | None  # acceptance filter (None: every frame)
    inbox: deque = field(default_factory=deque)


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
        self._counting = False  # a controller waits for recessive runs to leave bus-off
        self._errors = False  # an error was ever counted: receivers' RECs may need taking down
        self._rewired()

    # -- the segment -------------------------------------------------------------------------
    def attach(self, name: str, controller: CanController | None,
               accept: frozenset[int] | None) -> Node:
        node = Node(name, controller, accept)
        self.nodes.append(node)
        self._rewired()
        return node

    def detach(self, node: Node) -> None:
        self.nodes.remove(node)
        self._rewired()

    def _rewired(self) -> None:
        self._senders = [n for n in self.nodes if n.controller is not None]
        self._routes: dict[int, list[Node]] = {}  # ID -> the nodes whose filters take it

    def controllers(self) -> list[tuple[str, CanController]]:
        return [(n.name, n.controller) for n in self.nodes if n.controller is not None]

    # -- time --------------------------------------------------------------------------------
    def advance(self, now: float) -> None:
        """Every arbitration that starts before ``now``; every frame that ends by ``now``."""
        wire = self.wire
        self._counting = self._any_recovering()  # restarts are asked for at ticks, not in here
        while True:
            if self.in_flight is not None:
                if not self._land(now):
                    return
                continue
            if wire.dominant:
                self.stuck.count(now)
            start = self._next_start()
            babble_at = self.babble.next_at() if wire.babbles else None
            if babble_at is not None and babble_at < now - 1e-12 and (start is None or babble_at <= start):
                self.babble.queue(babble_at)
                continue
            if start is None or start >= now - 1e-12:
                self._count_idle(now if start is None else start)
                return
            held_until = self.stuck.holds(start) if wire.dominant else None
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
        cut = self.stuck.begins_within(start, eof) if self.wire.dominant else None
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
        earliest = None
        for node in self._senders:
            c = node.controller
            if c.hardware and not c.bus_off:  # type: ignore[union-attr]  # senders have one
                for p in c.hardware:  # type: ignore[union-attr]
                    if earliest is None or p.queued_at < earliest:
                        earliest = p.queued_at
        if earliest is None:
            return None
        return earliest if earliest > self.free_at else self.free_at

    def _arbitrate(self, start: float) -> None:
        best = sender = None
        limit = start + 1e-12
        for node in self._senders:  # the lowest ID queued by now, of every controller on the bus
            c = node.controller
            assert c is not None
            if c.bus_off:
                continue
            for p in c.hardware:
                if p.queued_at <= limit and (best is None
                                             or p.frame.arbitration_id < best.frame.arbitration_id):
                    best, sender = p, node
        assert best is not None and sender is not None and sender.controller is not None
        frame = best.frame
        to_eof = eof_bits(frame.arbitration_id, bytes(frame.data), frame.is_extended_id,
                          frame.is_remote_frame, frame.dlc)
        if self.wire.bit_errors:
            hit = self.wire.bit_error(sender.name, frame.arbitration_id, start, self.record)
            if hit is not None:
                self._destroyed(best, sender, start, to_eof, hit)
                return
        eof = start + to_eof * self.bit_s
        self.free_at = eof + INTERMISSION_BITS * self.bit_s
        best.on_wire = True
        self.in_flight = (best, sender, start, eof)

    def _deliver(self, pending: Pending, sender: Node, eof: float) -> None:
        frame = pending.frame
        assert sender.controller is not None
        sender.controller.sent(pending)
        frame_id = frame.arbitration_id
        out = FrozenMessage(eof, frame_id, frame.is_extended_id, frame.is_remote_frame,
                            False, self.iface, frame.dlc, frame.data)
        if self._errors:  # every receiver on the bus takes its REC down a frame received well
            for node in self._senders:
                c = node.controller
                if node is not sender and c is not None and not c.bus_off and c.rec:
                    c.received()
        route = self._routes.get(frame_id)
        if route is None:
            route = self._routes[frame_id] = [n for n in self.nodes
                                              if n.accept is None or frame_id in n.accept]
        for node in route:
            c = node.controller
            if node is not sender and (c is None or not c.bus_off):
                node.inbox.append(out)
        times = self.response_s.get(frame_id)
        if times is None:
            times = self.response_s[frame_id] = []
        times.append(eof - pending.queued_at)
        if self._counting:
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
        self._errors = True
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
        if not self._counting:
            if until > self.idle_counted_to:
                self.idle_counted_to = until  # nobody counts them
            return
        begin = max(self.free_at, self.idle_counted_to)
        if until <= begin:
            return
        runs = int((until - begin) / (RECESSIVE_RUN_BITS * self.bit_s) + 1e-9)
        if runs:
            self._recovering(runs)
            self.idle_counted_to = begin + runs * RECESSIVE_RUN_BITS * self.bit_s

    def _any_recovering(self) -> bool:
        for node in self._senders:
            if node.controller.restart_requested:  # type: ignore[union-attr]  # senders have one
                return True
        return False

    def _recovering(self, runs: int) -> None:
        for node in self.nodes:
            c = node.controller
            if c is not None and c.restart_requested:
                c.recessive(runs)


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
        inbox = self.node.inbox
        if not inbox:
            return wired
        carried = [inbox.popleft() for _ in range(len(inbox))]
        if not wired:
            return carried
        return sorted(wired + carried, key=BY_TIME)

    def _recv_internal(self, timeout: float | None):
        raise TypeError("a lockstep board's bus is drained at its ticks, not read with recv")

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.wiring.shutdown()
