"""The board's CAN driver: what the firmware reads of its CAN controller, and what it does about
it, polled at every tick as a driver polls its controller's status registers.

The controller (hardware: ``hil.canbus.controller`` in the emulator) counts its transmit and
receive errors and changes state: error-active, error-passive at 128 errors, bus-off when the
transmit error counter passes 255. The driver reports each change on the board's debug port,
and owns the bus-off recovery, the way AUTOSAR's CanSM does it: after a bus-off it waits, then
asks the controller to start again (the controller itself then waits for 128 x 11 recessive bits
on the bus before it rejoins). The first ``FAST_ATTEMPTS`` recoveries wait ``FAST_RECOVERY_S``
each, the later ones ``SLOW_RECOVERY_S``: a node that keeps going bus-off stops disturbing the
bus; ``STABLE_S`` without a bus-off gives it its fast attempts back. While bus-off, the board's
frames are lost at the controller, and it receives nothing: the other boards' timeouts on its
frames are their reaction.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

ERROR_ACTIVE, ERROR_PASSIVE, BUS_OFF = "error-active", "error-passive", "bus-off"
FAST_RECOVERY_S = 0.010  # CanSM's CANSM_BOR_TIME_L1
FAST_ATTEMPTS = 5  # CANSM_BOR_COUNTER_L1_TO_L2
SLOW_RECOVERY_S = 1.0  # CANSM_BOR_TIME_L2
STABLE_S = 1.0  # this long without a bus-off: the fast attempts again (CANSM_BOR_TIME_TX_ENSURED)


class CanController(Protocol):
    """The controller's status and control, as its registers show them."""

    @property
    def state(self) -> str: ...

    @property
    def tec(self) -> int: ...

    @property
    def rec(self) -> int: ...

    @property
    def bus_off_events(self) -> int: ...  # the bus-off interrupt: how many so far

    def restart(self) -> None: ...


class IdealController:
    """A controller on an ideal bus: no error ever (``--bus-model ideal``, and boards built
    without one)."""

    state, tec, rec, bus_off_events = ERROR_ACTIVE, 0, 0, 0

    def restart(self) -> None:
        pass


class CanDriver:
    def __init__(self, controller: CanController, log: Callable[[float, str], None]):
        self.controller = controller
        self._log = log
        self.state = ERROR_ACTIVE
        self.bus_offs = 0  # since the last stable period: how far into the slow recoveries
        self.recover_at: float | None = None  # when the next restart is asked for
        self.last_bus_off_at: float | None = None
        self._bus_offs_seen = controller.bus_off_events

    def poll(self, now: float) -> str:
        """The controller's state at this tick; reported when it changed, recovered from when
        it went bus-off (every bus-off since the last tick: its interrupt counts them)."""
        c = self.controller
        state = c.state
        new_bus_offs = c.bus_off_events - self._bus_offs_seen
        self._bus_offs_seen = c.bus_off_events
        if state != self.state or new_bus_offs:
            plan = self._plan(now) if state == BUS_OFF else ""
            self._log(now, f"CAN controller {self.state} -> {state} (TEC {c.tec}, REC {c.rec}){plan}")
            self.state = state
        if state == BUS_OFF and self.recover_at is not None and now >= self.recover_at - 1e-9:
            self.recover_at = None
            c.restart()
        if (state != BUS_OFF and self.last_bus_off_at is not None
                and now - self.last_bus_off_at >= STABLE_S):
            self.bus_offs, self.last_bus_off_at = 0, None
        return state

    def _plan(self, now: float) -> str:
        """A bus-off: when to ask for the restart."""
        self.bus_offs += 1
        self.last_bus_off_at = now
        wait = FAST_RECOVERY_S if self.bus_offs <= FAST_ATTEMPTS else SLOW_RECOVERY_S
        self.recover_at = now + wait
        return f"; bus-off {self.bus_offs}: restart in {wait * 1e3:g} ms"
