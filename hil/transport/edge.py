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


class EdgeBus(can.BusABC):
    def __init__(self, inner: can.BusABC, drop_ids=(), can_filters=None, **kwargs):
        self.inner = inner
        self.drop_ids = frozenset(drop_ids)
        self.channel_info = f"edge({inner.channel_info})"
        self.dropped_own = 0
        super().__init__(channel=getattr(inner, "channel", None), can_filters=can_filters, **kwargs)

    def _apply_filters(self, filters) -> None:
        # Push the acceptance filters down (SocketCAN filters in the kernel); the base class
        # filters again in software, which is cheap and covers interfaces that cannot.
        self.inner.set_filters(filters)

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
                if deadline is not None and time.monotonic() >= deadline:
                    return None, False
                continue
            return msg, False

    def fileno(self) -> int:
        return self.inner.fileno()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.inner.shutdown()
