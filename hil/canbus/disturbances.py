"""The wire's disturbances on lockstep's modelled bus, as time goes: a babbling node's frames
given at their rate, and a bus held dominant, its errors counted."""

from __future__ import annotations

from typing import TYPE_CHECKING

from hil.canbus.controller import CanController
from hil.canbus.frames import frame_time
from hil.faults.rules import Target
from hil.transport.inproc import FrozenMessage

if TYPE_CHECKING:
    from hil.canbus.model import CanBusModel, Node

ERROR_FLAG_BITS = 6
DOMINANT_STEP_BITS = 8  # every 8 dominant bits after an error flag: +8 on each counter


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
            bus._errors = True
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
