"""The wrapper between a board and its bus: where transport quirks (and, next, faults) live.

``EdgeBus`` wraps any python-can bus. It drops frames the board itself sent when the transport
hands them back (udp_multicast's multicast loopback; python-can 4.6 raises NotImplementedError
for ``receive_own_messages`` there): the DBC says which IDs a board sends, so those are the IDs
it never needs to receive. Fault injection (drop, delay, corrupt, duplicate, silence) is meant to
be another wrapper of this shape, seeded, stacked at the same place.
"""

from __future__ import annotations

import time

import can

from hil.transport.filters import exact_ids


class EdgeBus(can.BusABC):
    def __init__(self, inner: can.BusABC, drop_ids=(), can_filters=None, **kwargs):
        self.inner = inner
        self.drop_ids = frozenset(drop_ids)
        self._exact_ids: frozenset[int] | None = None
        self.channel_info = f"edge({inner.channel_info})"
        self.dropped_own = 0
        super().__init__(channel=getattr(inner, "channel", None), can_filters=can_filters, **kwargs)

    def _apply_filters(self, filters) -> None:
        # Push the acceptance filters down (SocketCAN filters in the kernel). Interfaces that
        # cannot filter (udp_multicast hands every process every frame) are filtered here; the
        # common case of exact 11-bit IDs is a set lookup per frame.
        if getattr(self.inner, "_is_filtered", None) is not None:  # SocketcanBus: kernel filters
            self.inner.set_filters(filters)
        self._exact_ids = exact_ids(filters)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self.inner.recv(left)
            if msg is None:
                return None, False
            if msg.arbitration_id in self.drop_ids:
                self.dropped_own += 1
            elif self._exact_ids is None:
                return msg, False  # the base class applies the general filters
            elif msg.arbitration_id in self._exact_ids:
                return msg, True
            # Not for us: try the next one. Once the time is up, inner.recv(0) still returns
            # what is already queued, so a drain with timeout 0 sees every pending frame.

    def fileno(self) -> int:
        return self.inner.fileno()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.inner.shutdown()
