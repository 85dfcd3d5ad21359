"""Base class of every board: a fixed periodic loop with two hooks, like python-can's BusABC.

A runner (lockstep scheduler or real-time process) calls ``tick(now, frames)`` once per period
with the frames its CAN controller received since the last tick. ``tick`` is fixed: it hands
every frame the board listens to (per the DBC) to ``on_frame`` and then calls ``step``, whose
returned frames the runner sends. Subclasses fill ``on_frame`` and ``step``; they get the time
only through ``now`` (and each frame's receive timestamp, on the same clock), own all their
state, and never touch the bus themselves.

A board has a debug port (``log``, a text stream the runner gives it: ``logs/<board>.log``)
where it writes its state transitions with their cause and evidence. No frame can raise out of
``tick``: frames that fail the checks are counted by the CAN port, and a frame whose values the
board cannot take (an enum value the DBC allows but the firmware does not know) is counted as a
bad value and dropped.
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections.abc import Iterable
from typing import TextIO

import can
import cantools

import can_dbc
from firmware.hal.can_driver import CanController, CanDriver, IdealController
from firmware.hal.can_port import CanPort
from firmware.hal.timer import Every

HEARTBEAT_INTERVAL_S = 0.1
#: a line of a board's debug port: time, node, text (``Board.log`` writes them)
DEBUG_LINE = re.compile(r"^\[\s*(-?[\d.]+)\] (\S+) (.*)$")


class Board(ABC):
    #: DBC node name of the board; also the name used on the command line (lower-case, dashed).
    node: str = ""

    def __init__(self, db: cantools.database.Database, period_s: float, phase: float = 0.0,
                 log: TextIO | None = None):
        if period_s <= 0:
            raise ValueError("board period must be > 0")
        self.period_s = period_s
        #: offset of this board's tick inside the period, as a fraction (lockstep schedule)
        self.phase = phase
        self.port = CanPort(db, self.node)
        self.debug_port = log
        # Its CAN controller: none of its own until the bench wires one (an ideal one so far).
        self.can = CanDriver(IdealController(), self.log)
        self._heartbeat = Every(HEARTBEAT_INTERVAL_S)
        self._heartbeat_name = f"{self.node}_HEARTBEAT"
        self._alive = 0
        self.ticks = 0

    # -- fixed public loop ------------------------------------------------------------------
    def connect(self, controller: CanController) -> None:
        """Wire the board's CAN controller (hardware: the bench gives it), read by its driver."""
        self.can = CanDriver(controller, self.log)

    def tick(self, now: float, frames: Iterable[can.Message] = ()) -> list[can.Message]:
        self.can.poll(now)
        decode = self.port.decode
        for frame in frames:
            decoded = decode(frame)
            if decoded is not None:
                try:
                    self.on_frame(decoded[0], decoded[1], now, frame.timestamp)
                except ValueError as exc:  # e.g. an enum value this firmware does not know
                    stats = self.port.stats
                    stats.bad_values += 1
                    if stats.bad_values == 1:
                        self.log(now, f"dropped a {decoded[0]} frame with a value the firmware "
                                      f"cannot take ({exc}); further ones are only counted")
        out = self.step(now)
        if self._heartbeat.due(now):
            out.append(self.port.encode(self._heartbeat_name,
                                        {"NodeState": self.node_state(), "AliveCounter": self._alive},
                                        now))
            self._alive = (self._alive + 1) % 256
        self.ticks += 1
        return out

    def log(self, now: float, text: str) -> None:
        """One line on the board's debug port: its time, its name, what happened (read back
        with ``DEBUG_LINE``)."""
        if self.debug_port is not None:
            self.debug_port.write(f"[{now:10.4f}] {self.node} {text}\n")
            self.debug_port.flush()

    @property
    def rx_ids(self) -> frozenset[int]:
        return self.port.rx_ids

    def cycle_timer(self, name: str) -> Every:
        """A timer due once per the GenMsgCycleTime of message ``name`` (for the frames that
        do not go once per control period)."""
        cycle = can_dbc.cycle_s(self.port.db.get_message_by_name(name))
        if cycle is None:
            raise ValueError(f"{name} has no GenMsgCycleTime in the DBC")
        return Every(cycle)

    # -- hooks ------------------------------------------------------------------------------
    @abstractmethod
    def on_frame(self, name: str, signals: dict, now: float, stamp: float) -> None:
        """A received, E2E-checked frame of a message this board listens to; ``stamp`` is
        when the board's controller received it, on the clock of ``now``."""

    @abstractmethod
    def step(self, now: float) -> list[can.Message]:
        """The periodic task: returns the frames to send this period."""

    def node_state(self) -> int:
        """Value of NodeState in this board's heartbeat."""
        return 0

    def shutdown(self, now: float) -> list[can.Message]:
        """Frames to send before the board stops (e.g. zero torque); nothing by default."""
        return []

    def report(self) -> object | None:
        """What the board says about itself in the run's report when it stops, as a frozen
        dataclass of its own (the master its state and fault); nothing by default."""
        return None
