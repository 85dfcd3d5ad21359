"""The wrapper between a board (or the recorder) and its bus: where transport quirks live.

``EdgeBus`` wraps any python-can bus. It

- drops frames the board itself sent when the transport hands them back (udp_multicast's
  multicast loopback; python-can 4.6 raises NotImplementedError for ``receive_own_messages``
  there): the DBC says which IDs a board sends, so those are the IDs it never needs to receive;
- applies the board's acceptance filters (pushed down to the kernel on SocketCAN);
- survives whatever arrives: a datagram that is no python-can frame (python-can raises
  ``CanOperationError: could not unpack received message``) and a frame whose ID is not in the
  DBC are counted in ``errors`` and skipped, never raised into the board's loop. Only a failure
  of the transport itself (the socket is gone) is raised;
- moves receive timestamps (the kernel's, on the wall clock) onto the board's clock by
  subtracting ``clock_offset``, as a CAN controller's timestamp counter runs on its board's clock;
- stamps every frame it sends with the wall-clock time it goes on the wire, counts it per ID
  (``sent``: what reached the wire, after any fault at the sender) and writes it to the board's
  ``journal`` (``hil.running.realtime.journal.TxJournal``), which bus.log is merged from.

The fault layer (``hil.faults.bus.FaultBus``) stacks on top of it.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable

import can
from can.interfaces.socketcan import SocketcanBus

from hil.transport.filters import exact_ids

MAX_ERRORS_PER_CALL = 10_000  # a socket that only ever yields errors is broken, not noisy


def is_transport_failure(exc: can.CanOperationError) -> bool:
    """A failure of the socket itself (raised), not of one bad datagram (counted)."""
    return isinstance(exc.__cause__, OSError)


class EdgeBus(can.BusABC):
    def __init__(self, inner: can.BusABC, drop_ids=(), can_filters=None, known_ids=None,
                 clock_offset: float = 0.0, journal=None, wall: Callable[[], float] = time.time,
                 **kwargs):
        self.inner = inner
        self.clock_offset = clock_offset
        self.journal = journal
        self.wall = wall
        self.sent: Counter[int] = Counter()
        self.drop_ids = frozenset(drop_ids)
        #: IDs of the DBC (11-bit); a frame with another ID, or a 29-bit one, is counted
        self.known_ids = None if known_ids is None else frozenset(known_ids)
        self._exact_ids: frozenset[int] | None = None
        self.channel_info = f"edge({inner.channel_info})"
        self.dropped_own = 0
        self.errors: Counter[str] = Counter()  # undecodable, unknown_id
        self.first_error: str | None = None
        # BusABC keeps no channel: the name it is given is only what the inner bus is.
        super().__init__(channel=self.channel_info, can_filters=can_filters, **kwargs)

    def _apply_filters(self, filters) -> None:
        # Push the acceptance filters down (SocketCAN filters in the kernel). Interfaces that
        # cannot filter (udp_multicast hands every process every frame) are filtered here; the
        # common case of exact 11-bit IDs is a set lookup per frame.
        if isinstance(self.inner, SocketcanBus):  # the kernel filters: pushed down
            self.inner.set_filters(filters)
        self._exact_ids = exact_ids(filters)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        msg.timestamp = self.wall()  # as a CAN controller stamps a frame it transmits
        self.inner.send(msg, timeout)  # raises when the frame could not go out: not journalled
        if not msg.is_error_frame:  # an error frame is no message's: journalled, not counted
            self.sent[msg.arbitration_id] += 1
        if self.journal is not None:
            self.journal.write(msg)

    def _count(self, kind: str, detail: str) -> None:
        self.errors[kind] += 1
        if self.first_error is None:
            self.first_error = f"{kind}: {detail}"

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        known = self.known_ids
        errors_here = 0
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                msg = self.inner.recv(left)
            except can.CanOperationError as exc:
                errors_here += 1
                if is_transport_failure(exc) or errors_here > MAX_ERRORS_PER_CALL:
                    raise
                cause = exc.__cause__
                self._count("undecodable", f"{exc}" + (f" ({cause})" if cause else ""))
                continue
            if msg is None:
                return None, False
            if known is not None and (msg.is_extended_id or msg.arbitration_id not in known) \
                    and not msg.is_error_frame:
                self._count("unknown_id", f"frame {msg.arbitration_id:X}, not in the DBC")
                continue
            if msg.arbitration_id in self.drop_ids:
                self.dropped_own += 1
                continue
            if msg.is_error_frame:  # every controller sees an error, whatever its filters
                msg.timestamp -= self.clock_offset
                return msg, True
            if self._exact_ids is not None and msg.arbitration_id not in self._exact_ids:
                continue
            msg.timestamp -= self.clock_offset  # each process has its own Message objects
            # With exact IDs the filtering is done; otherwise the base class applies the filters.
            return msg, self._exact_ids is not None
            # Not for us: try the next one. Once the time is up, inner.recv(0) still returns
            # what is already queued, so a drain with timeout 0 sees every pending frame.

    def fileno(self) -> int:
        return self.inner.fileno()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.inner.shutdown()
