"""A board's CAN controller, as hardware: its transmit buffers and its fault confinement.

**Fault confinement** (ISO 11898-1): a transmit error counter (TEC) and a receive error counter
(REC). A transmitter whose frame is destroyed by an error gains 8, one whose frame went out loses
1; a receiver that sees an error gains 1, a frame received well takes 1 off (from above 127 it
falls back to 127). At 128 or more in either counter the controller is error-passive; past 255
in the TEC it is bus-off: off the bus, sending and receiving nothing. It leaves bus-off only when
its driver asks it to (``restart``, as an AUTOSAR CanSM does), and then after 128 occurrences of
11 consecutive recessive bits on the bus (every frame's end gives one; an idle bus one per 11
bit times), error-active with both counters at 0. The firmware reads all of it as a driver reads
its controller's registers (``firmware.hal.can_driver``).

**Transmit buffers**: the dsPIC30F's CAN module has three. The driver keeps the frames the board
gives it in priority order and fills the buffers as they free; at each arbitration the
controller offers the highest-priority frame of its buffers (a lower ID). The next instance of
an ID given while the previous one is still queued, in the driver or a buffer, replaces it and
is a transmit overrun, counted per message (an AUTOSAR CanIf overwrites the same way).

The controller knows nothing of time: the bus model (``hil.canbus.model``, lockstep) or the
real-time wrapper (``hil.canbus.realtime``) tells it what happened on the wire.
"""

from __future__ import annotations

import bisect
from collections import Counter
from dataclasses import dataclass, field

import can

TX_BUFFERS = 3  # the dsPIC30F CAN module's transmit buffers
PASSIVE_AT = 128  # either counter at or above this: error-passive
BUS_OFF_ABOVE = 255  # the TEC past this: bus-off
REC_AFTER_PASSIVE = 127  # a frame received well brings a REC above 127 back to this
RECOVERY_OCCURRENCES = 128  # of 11 consecutive recessive bits, to leave bus-off
RECESSIVE_RUN_BITS = 11
TRANSMIT_ERROR, RECEIVE_ERROR = 8, 1

ERROR_ACTIVE, ERROR_PASSIVE, BUS_OFF = "error-active", "error-passive", "bus-off"


@dataclass
class Pending:
    """A frame given to the controller: when, and where it waits."""
    frame: can.Message
    queued_at: float
    attempts: int = 0  # transmissions destroyed by an error so far
    on_wire: bool = False  # being transmitted: no longer the driver's to replace


@dataclass
class ControllerFigures:
    """What a controller did over a run, for the summary."""
    state: str
    tec: int
    rec: int
    error_passive_events: int
    bus_off_events: int
    transmit_errors: int
    receive_errors: int
    lost_in_bus_off: int  # frames the board gave while bus-off: never sent
    tx_overruns: dict[str, int] = field(default_factory=dict)  # per message


class CanController:
    def __init__(self, name: str, names: dict[int, str] | None = None, buffers: int = TX_BUFFERS):
        self.name = name
        self._names = names or {}
        self.buffers = buffers
        self.tec = 0
        self.rec = 0
        self.bus_off = False
        self.restart_requested = False
        self.held = False  # held off the bus (a silence rule's window): no restart completes
        self.recovery_seen = 0  # occurrences of 11 recessive bits since the restart request
        self.queue: list[Pending] = []  # the driver's, in priority order
        self.hardware: list[Pending] = []  # in the transmit buffers
        self.passive_events = self.bus_off_events = 0  # bus_off_events: its interrupt, for the driver
        self.transmit_errors = self.receive_errors = self.lost_in_bus_off = 0
        self.overruns: Counter[int] = Counter()
        self._was_passive = False

    # -- the state a driver reads ------------------------------------------------------------
    @property
    def state(self) -> str:
        if self.bus_off:
            return BUS_OFF
        return ERROR_PASSIVE if self.tec >= PASSIVE_AT or self.rec >= PASSIVE_AT else ERROR_ACTIVE

    @property
    def on_bus(self) -> bool:
        """Whether it takes part in the bus (sends, receives, counts errors): not bus-off."""
        return not self.bus_off

    def restart(self) -> None:
        """The driver's request to leave bus-off; the bus decides when it has (``recessive``)."""
        if self.bus_off:
            self.restart_requested = True

    # -- the board's frames ------------------------------------------------------------------
    def give(self, frame: can.Message, now: float) -> bool:
        """A frame to send; False when it cannot be (bus-off: lost, counted)."""
        if self.bus_off:
            self.lost_in_bus_off += 1
            return False
        frame_id = frame.arbitration_id
        for place in (self.queue, self.hardware):
            for i, p in enumerate(place):
                if p.frame.arbitration_id == frame_id and not p.on_wire:
                    self.overruns[frame_id] += 1
                    place[i] = Pending(frame, now)  # the newest instance replaces the stale one
                    return True
        if not self.queue and len(self.hardware) < self.buffers:
            self.hardware.append(Pending(frame, now))  # a buffer is free: straight into it
            return True
        bisect.insort(self.queue, Pending(frame, now), key=lambda p: p.frame.arbitration_id)
        self._fill()
        return True

    def _fill(self) -> None:
        while self.queue and len(self.hardware) < self.buffers:
            self.hardware.append(self.queue.pop(0))

    def on_wire(self, pending: Pending) -> None:
        """It won arbitration: it is on the wire until it is sent or destroyed."""
        pending.on_wire = True

    # -- what happened on the wire -----------------------------------------------------------
    def sent(self, pending: Pending) -> None:
        self.hardware.remove(pending)
        if self.queue:
            self._fill()
        self.transmitted()

    def transmitted(self) -> None:
        """A frame of its own went out well."""
        if self.tec:
            self.tec -= 1
            self._track()

    def transmit_error(self, pending: Pending | None = None, n: int = TRANSMIT_ERROR) -> None:
        """Its own transmission destroyed (or, with no frame, errors counted as a transmitter:
        a stuck bus); the frame stays queued, to be sent again."""
        self.transmit_errors += 1
        if pending is not None:
            pending.attempts += 1
            pending.on_wire = False
        self.tec += n
        if self.tec > BUS_OFF_ABOVE and not self.bus_off:
            self._go_bus_off()
        self._track()

    def received(self) -> None:
        """A frame on the bus received well (whoever it was for)."""
        self.rec = REC_AFTER_PASSIVE if self.rec > REC_AFTER_PASSIVE else max(0, self.rec - 1)
        self._track()

    def receive_error(self, n: int = RECEIVE_ERROR) -> None:
        self.receive_errors += 1
        self.rec = min(self.rec + n, BUS_OFF_ABOVE)  # REC never takes a node off the bus
        self._track()

    def recessive(self, occurrences: int) -> bool:
        """Runs of 11 recessive bits on the bus; True when they bring it back from bus-off."""
        if not (self.bus_off and self.restart_requested) or self.held:
            return False
        self.recovery_seen += occurrences
        if self.recovery_seen < RECOVERY_OCCURRENCES:
            return False
        self.bus_off = self.restart_requested = False
        self.tec = self.rec = self.recovery_seen = 0
        self._track()
        return True

    def _go_bus_off(self) -> None:
        self.bus_off, self.restart_requested, self.recovery_seen = True, False, 0
        self.bus_off_events += 1
        for p in (*self.hardware, *self.queue):  # its buffers are aborted: the frames are lost
            self.lost_in_bus_off += 1
        self.hardware.clear()
        self.queue.clear()

    def force_bus_off(self) -> None:
        """Off the bus as a bus-off takes it (a silence rule), its counters as they are."""
        if not self.bus_off:
            self._go_bus_off()

    def _track(self) -> None:
        passive = self.state == ERROR_PASSIVE
        if passive and not self._was_passive:
            self.passive_events += 1
        self._was_passive = passive

    def figures(self) -> ControllerFigures:
        return ControllerFigures(
            self.state, self.tec, self.rec, self.passive_events, self.bus_off_events,
            self.transmit_errors, self.receive_errors, self.lost_in_bus_off,
            {self._names.get(i, f"0x{i:03X}"): n for i, n in sorted(self.overruns.items())})
