"""``escooter_inproc``: a python-can bus for boards living in one process (lockstep mode).

Registered under python-can's ``can.interface`` entry point, so ``can.Bus(interface=
"escooter_inproc", channel="run42")`` opens it. Like python-can's ``virtual`` interface, every
receiving bus on the channel gets its own ``can.Message``, ``data`` included: what a receiver
does to its message changes nothing for the other receivers, and the sender's message is never
touched. Received copies carry ``is_rx`` True, or False for a bus hearing its own frame
(``receive_own_messages``), as python-can's ``virtual`` and ``socketcan`` interfaces set it.

The exception is a ``FrozenMessage`` that carries its channel: nobody can change one (no
attribute can be set, ``data`` is ``bytes``), so the bus hands that one instance to every other
receiver instead of copying it (a bus hearing its own frame still gets a copy, marked sent). The
lockstep's boards send those (``hil.running.lockstep``), which spares a copy per frame and receiver in
its hot path.

Acceptance filters are applied at send time, as a CAN controller's hardware filters would, so a
board's queue only ever holds frames it listens to; with exact-ID filters (every board's) the
receivers of an ID are worked out once, not per frame. Frames carry ``iface`` as their channel,
the interface name a candump log shows (default: the channel), unless the sender set one.

Where it differs from python-can's interfaces: a received frame keeps the timestamp the sender
gave it instead of the time it arrived, because the lockstep runs on a simulated clock
(python-can's back-to-back tests ``test_timestamp``, ``test_timestamp_is_absolute`` and
``test_sub_second_timestamp_resolution`` fail for that reason, as they would on ``virtual`` with
``preserve_timestamps=True``).
"""

from __future__ import annotations

import threading
from collections import deque

import can
from can.typechecking import CanFilters

from hil.transport.filters import exact_ids

# can.Message's constructor parameters in their order, ``check`` left out: what a
# FrozenMessage is rebuilt from when unpickled.
_MESSAGE_FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
                   "is_error_frame", "channel", "dlc", "data", "is_fd", "is_rx", "bitrate_switch",
                   "error_state_indicator")


class FrozenMessage(can.Message):
    """A ``can.Message`` that cannot be changed once built: setting or deleting an attribute
    raises AttributeError, and ``data`` is ``bytes``. Built like a can.Message (the same
    parameters); ``copy.copy()`` gives an ordinary, changeable can.Message."""

    __slots__ = ()

    # can.Message's parameters, passed on by position (it binds keywords ~0.2 us slower): one
    # is built per frame in the lockstep's hot path.
    def __new__(cls, timestamp=0.0, arbitration_id=0, is_extended_id=True, is_remote_frame=False,
                is_error_frame=False, channel=None, dlc=None, data=None, is_fd=False, is_rx=True,
                bitrate_switch=False, error_state_indicator=False, check=False):
        msg = can.Message(timestamp, arbitration_id, is_extended_id, is_remote_frame,
                          is_error_frame, channel, dlc, data, is_fd, is_rx, bitrate_switch,
                          error_state_indicator, check)
        # Immutable data (python-can types it bytearray, and takes bytes as well).
        msg.data = bytes(msg.data)  # type: ignore[assignment]
        msg.__class__ = cls  # the same slots: the message just built becomes a frozen one
        return msg

    # Built by __new__; can.Message.__init__ would set the attributes again (and raise).
    __init__ = object.__init__

    def __setattr__(self, name: str, value) -> None:
        raise AttributeError(f"a FrozenMessage cannot be changed ({name}); "
                             "copy.copy() gives a can.Message that can")

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"a FrozenMessage cannot be changed ({name})")

    def __reduce__(self):
        return type(self), tuple(getattr(self, name) for name in _MESSAGE_FIELDS)


def _received_copy(msg: can.Message, channel, is_rx: bool) -> can.Message:
    """One receiver's own message: a new ``data`` buffer too (can.Message keeps a bytearray
    it is given, and copy.copy shares it)."""
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                       is_error_frame=msg.is_error_frame, channel=channel, dlc=msg.dlc,
                       data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=is_rx,
                       bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator)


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
        channel = self._channel
        route = channel.routes.get(msg.arbitration_id) if not msg.is_extended_id else None
        # A FrozenMessage that already is what a receiver gets (a channel, marked received) is
        # handed on as it is; any other message is copied for each receiver.
        shared = msg if type(msg) is FrozenMessage and msg.channel is not None and msg.is_rx \
            else None
        name = self.iface if msg.channel is None else msg.channel
        for bus in channel.route(msg) if route is None else route:
            if bus is self:
                if not self.receive_own_messages:
                    continue
                frame = _received_copy(msg, name, False)
            else:
                frame = shared if shared is not None else _received_copy(msg, name, True)
            bus._queue.append(frame)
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
