"""``escooter_inproc``: a python-can bus for boards living in one process (lockstep mode).

Registered under python-can's ``can.interface`` entry point, so ``can.Bus(interface=
"escooter_inproc", channel="run42")`` opens it. Unlike python-can's ``virtual`` interface it does
not deep-copy each frame per receiver: a sent ``can.Message`` is shared, read-only by contract,
by every receiving bus on the channel. Acceptance filters are applied at send time, as a CAN
controller's hardware filters would, so a board's queue only ever holds frames it listens to;
with exact-ID filters (every board's) the receivers of an ID are worked out once, not per frame.
Frames keep the timestamp the sender gave them (the simulated clock in lockstep) and carry
``iface`` as their channel, the interface name a candump log shows (default: the channel).
"""

from __future__ import annotations

import threading
from collections import deque

import can
from can.typechecking import CanFilters

from hil.transport.filters import exact_ids


class _Channel:
    def __init__(self) -> None:
        self.buses: list[InProcessBus] = []
        self.lock = threading.Lock()
        # 11-bit ID -> the buses whose filters pass it: the acceptance test once per ID rather
        # than once per frame and bus. Rebuilt (emptied) whenever a bus or a filter changes.
        self.routes: dict[int, tuple[InProcessBus, ...]] = {}

    def route(self, msg: can.Message) -> tuple[InProcessBus, ...]:
        with self.lock:  # not kept if a bus joins or leaves meanwhile (another thread)
            buses = tuple(bus for bus in self.buses if bus._accepts(msg))
            if not msg.is_extended_id and all(b._exact_ids is not None or b._accept_all
                                              for b in self.buses):
                self.routes[msg.arbitration_id] = buses  # exact-ID filters: the ID decides
        return buses

    def forget_routes(self) -> None:
        with self.lock:
            self.routes = {}


_CHANNELS: dict[str, _Channel] = {}
_CHANNELS_LOCK = threading.Lock()


class InProcessBus(can.BusABC):
    def __init__(self, channel: str = "escooter", can_filters: CanFilters | None = None,
                 receive_own_messages: bool = False, iface: str | None = None, **kwargs):
        self.channel = str(channel)
        self.iface = iface or self.channel
        self.channel_info = f"escooter in-process channel {self.channel!r}"
        self.receive_own_messages = receive_own_messages
        self._queue: deque[can.Message] = deque()
        self._cond = threading.Condition()
        self._waiting = False
        self._exact_ids: frozenset[int] | None = None
        self._accept_all = True
        with _CHANNELS_LOCK:
            self._channel = _CHANNELS.setdefault(self.channel, _Channel())
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        with self._channel.lock:
            self._channel.buses.append(self)
            self._channel.routes = {}

    def _apply_filters(self, filters: CanFilters | None) -> None:
        self._accept_all = not filters
        self._exact_ids = exact_ids(filters)  # the common case becomes a set lookup
        self._channel.forget_routes()

    def _accepts(self, msg: can.Message) -> bool:
        if self._accept_all:
            return True
        if self._exact_ids is not None:
            return not msg.is_extended_id and msg.arbitration_id in self._exact_ids
        return self._matches_filters(msg)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError("the in-process bus is shut down")
        if msg.channel is None:
            msg.channel = self.iface
        channel = self._channel
        route = channel.routes.get(msg.arbitration_id) if not msg.is_extended_id else None
        for bus in channel.route(msg) if route is None else route:
            if bus is not self or self.receive_own_messages:
                bus._queue.append(msg)
                if bus._waiting:
                    with bus._cond:
                        bus._cond.notify()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        queue = self._queue
        if queue:
            return queue.popleft(), True
        if timeout == 0:
            return None, True
        with self._cond:
            self._waiting = True
            try:
                self._cond.wait_for(lambda: bool(queue), timeout)
            finally:
                self._waiting = False
        return (queue.popleft() if queue else None), True

    def pending(self) -> int:
        return len(self._queue)

    def drain(self) -> list[can.Message]:
        """Every frame received so far, oldest first, without waiting.

        What ``[recv(0) for _ in range(pending())]`` gives, minus BusABC.recv's per-frame
        software filtering (already done at send) and debug logging: lockstep's hot path.
        """
        pop = self._queue.popleft  # pop, not clear: a sender on another thread may append meanwhile
        return [pop() for _ in range(len(self._queue))]

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        with self._channel.lock:
            if self in self._channel.buses:
                self._channel.buses.remove(self)
                self._channel.routes = {}
            empty = not self._channel.buses
        if empty:
            with _CHANNELS_LOCK:
                if _CHANNELS.get(self.channel) is self._channel and not self._channel.buses:
                    del _CHANNELS[self.channel]
        super().shutdown()
