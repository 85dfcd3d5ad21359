"""``escooter_inproc``: a python-can bus for boards living in one process (lockstep mode).

Registered under python-can's ``can.interface`` entry point, so ``can.Bus(interface=
"escooter_inproc", channel="run42")`` opens it. Unlike python-can's ``virtual`` interface it does
not deep-copy each frame per receiver: a sent ``can.Message`` is shared, read-only by contract,
by every receiving bus on the channel. Acceptance filters are applied at send time, as a CAN
controller's hardware filters would, so a board's queue only ever holds frames it listens to.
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
        with self._channel.lock:
            self._channel.buses.append(self)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def _apply_filters(self, filters: CanFilters | None) -> None:
        self._accept_all = not filters
        self._exact_ids = exact_ids(filters)  # the common case becomes a set lookup

    def _accepts(self, msg: can.Message) -> bool:
        if self._accept_all:
            return True
        if self._exact_ids is not None:
            return msg.arbitration_id in self._exact_ids
        return self._matches_filters(msg)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError("the in-process bus is shut down")
        if msg.channel is None:
            msg.channel = self.iface
        for bus in self._channel.buses:
            if (bus is not self or self.receive_own_messages) and bus._accepts(msg):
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
            empty = not self._channel.buses
        if empty:
            with _CHANNELS_LOCK:
                if _CHANNELS.get(self.channel) is self._channel and not self._channel.buses:
                    del _CHANNELS[self.channel]
        super().shutdown()
