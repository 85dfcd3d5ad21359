"""A real-time node's CAN controller, over a transport with no bus timing of its own.

udp_multicast and vcan carry a frame as fast as the host sends it: there is no arbitration to
model and no frame time to wait. What a controller does besides is the same as in lockstep
(``hil.canbus.controller``): ``ControllerBus`` sits between the board's fault layer and the edge
and keeps the board's controller's fault confinement as the wire faults move it, as close as a
host allows:

- a ``bit_error`` that draws a transmission destroys it: the controller's TEC gains 8, an error
  frame goes on the bus (every other node's controller counts it: REC + 1), and the frame is sent
  again at once, until it goes through or the controller is bus-off;
- bus-off: nothing sent (the board's frames are lost, counted), nothing received; after its
  driver's restart the controller rejoins when 128 x 11 bit times at the bitrate have passed
  (the bus it would have watched for recessive bits is not there);
- a ``babble`` of this board: its frames given at their rate, at the node's ticks;
- a ``bus_dominant`` window: every frame it tries to send is destroyed (TEC + 8 each), and every
  8 bit times of the window it counts an error as a receiver (REC + 8);
- a ``silence`` of this board holds its controller bus-off for the window.

Bench I/O frames stand for wiring and pass untouched. On a real interface (``can0``) the
hardware's controller does all of it, and this layer is not stacked.
"""

from __future__ import annotations

from collections.abc import Callable

import can

from hil.canbus.controller import (
    RECESSIVE_RUN_BITS,
    RECOVERY_OCCURRENCES,
    CanController,
    ControllerFigures,
)
from hil.canbus.disturbances import DOMINANT_STEP_BITS
from hil.canbus.model import ERROR_FRAME_ID
from hil.canbus.wire import WireFaults
from hil.faults.record import FaultRecord
from hil.faults.rules import Target


class ControllerBus(can.BusABC):
    def __init__(self, inner: can.BusABC, name: str, controller: CanController, io_ids: frozenset[int],
                 wire: WireFaults, silences: list[Target], record: FaultRecord,
                 clock: Callable[[], float], bitrate: int, loops_back: bool = False, **kwargs):
        self.inner, self.name, self.controller = inner, name, controller
        self.io_ids, self.wire, self.silences, self.record = io_ids, wire, silences, record
        self.clock, self.bit_s = clock, 1.0 / bitrate
        self.channel_info = f"controller({inner.channel_info})"
        self._restart_seen_at: float | None = None
        self._dominant_counted_to: float | None = None
        self._babble_next: dict[int, float] = {}
        # udp_multicast hands a sender its own datagrams back: its own error frames, not counted
        self.loops_back, self._own_errors = loops_back, 0
        super().__init__(channel=self.channel_info, **kwargs)

    # -- the wire ----------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id in self.io_ids and not msg.is_extended_id and not msg.is_error_frame:
            self.inner.send(msg, timeout)
            return
        c, now = self.controller, self.clock()
        while not c.bus_off:
            dominant = self.wire.dominant_at(now)
            hit = None if dominant else self.wire.bit_error(self.name, msg.arbitration_id, now,
                                                             self.record)
            if dominant is None and hit is None:
                self.inner.send(msg, timeout)
                c.transmitted()
                return
            if hit is not None:
                self.record.inject(now, hit.rule, self.name, "tx", "bit error", msg)
            c.transmit_error(None)
            if dominant is None:  # the others see its error frame; a stuck bus takes them all
                self.inner.send(can.Message(timestamp=now, arbitration_id=ERROR_FRAME_ID,
                                            is_extended_id=False, is_error_frame=True), timeout)
                self._own_errors += self.loops_back
        c.lost_in_bus_off += 1

    def _recv_internal(self, timeout: float | None):
        while True:
            msg = self.inner.recv(timeout)
            if msg is None:
                return None, True
            c = self.controller
            if msg.is_error_frame:
                if self._own_errors:
                    self._own_errors -= 1  # its own, handed back
                elif not c.bus_off:
                    c.receive_error()
            elif msg.arbitration_id in self.io_ids and not msg.is_extended_id:
                return msg, True  # wiring, not CAN
            elif not c.bus_off:
                if c.rec:
                    c.received()
                return msg, True
            timeout = 0  # what is queued still comes out; no more waiting

    # -- time: once per tick -----------------------------------------------------------------
    def poll(self, now: float) -> None:
        """What time does to the controller: a silence's hold, a stuck bus's errors, the end of
        a bus-off recovery, this board's babble."""
        c = self.controller
        self._hold_silenced(now)
        self._count_dominant(now)
        if c.bus_off and c.restart_requested:
            if self._restart_seen_at is None:
                self._restart_seen_at = now
            runs = int((now - self._restart_seen_at) / (RECESSIVE_RUN_BITS * self.bit_s))
            if runs >= RECOVERY_OCCURRENCES - c.recovery_seen:
                c.recessive(runs)
        if not c.bus_off or not c.restart_requested:
            self._restart_seen_at = None
        self._babble(now)

    def _hold_silenced(self, now: float) -> None:
        c = self.controller
        held = False
        for t in self.silences:
            window = self.wire.window(t.rule)
            if window is not None and window[0] - 1e-12 <= now < window[1] - 1e-12:
                held = True
        c.held = held
        if held:
            c.force_bus_off()

    def _count_dominant(self, now: float) -> None:
        found = self.wire.dominant_at(now)
        if found is None:
            self._dominant_counted_to = None
            return
        _, begins, _ = found
        at = self._dominant_counted_to if self._dominant_counted_to is not None else begins
        step = DOMINANT_STEP_BITS * self.bit_s
        while at + step <= now and not self.controller.bus_off:
            self.controller.receive_error(DOMINANT_STEP_BITS)
            at += step
        self._dominant_counted_to = at

    def _babble(self, now: float) -> None:
        for t in self.wire.babbles_of(self.name):
            window = self.wire.window(t.rule)
            if window is None:
                continue
            at = self._babble_next.setdefault(t.rule.index, max(window[0], 0.0))
            every = 1.0 / t.rule.rate_hz if t.rule.rate_hz else self._load_period(t)
            dlc = t.rule.dlc if t.rule.dlc is not None else 8
            while at <= now and at < window[1]:
                frame = can.Message(timestamp=at, arbitration_id=next(iter(t.frame_ids)),
                                    is_extended_id=False, data=bytes(dlc))
                self.record.match(t.rule.index)
                self.record.inject(at, t.rule, self.name, "tx", "babble", frame)
                self.send(frame)
                at += every
            self._babble_next[t.rule.index] = at

    def _load_period(self, target: Target) -> float:
        from hil.canbus.frames import frame_time

        dlc = target.rule.dlc if target.rule.dlc is not None else 8
        assert target.rule.load is not None
        return frame_time(next(iter(target.frame_ids)), bytes(dlc)).total * self.bit_s / target.rule.load

    def figures(self) -> ControllerFigures:
        return self.controller.figures()

    def fileno(self) -> int:
        return self.inner.fileno()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.inner.shutdown()
