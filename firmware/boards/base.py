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
from firmware.diag import identifiers as dids
from firmware.diag.dtc import BY_NAME as DTCS
from firmware.diag.dtc import Snapshot
from firmware.diag.nvm import Nvm
from firmware.diag.server import OUT_OF_RANGE, Ecu
from firmware.diag.stack import DiagnosticStack
from firmware.hal.can_driver import (
    BUS_OFF,
    ERROR_ACTIVE,
    ERROR_PASSIVE,
    CanController,
    CanDriver,
    IdealController,
)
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
        self.now = 0.0  # the time of its current (or last) tick
        self._can_state = self.can.state
        # Its diagnostics, if the DBC makes it an ECU (the plant is not): UDS over ISO-TP.
        self.diag: DiagnosticStack | None = None
        if self.node in can_dbc.ecus(db):
            self.diag = DiagnosticStack(db, self.node, self.port, Ecu(
                read=self.read_did, write=self.write_did, start_routine=self.start_routine,
                routine_results=self.routine_results, can_reset=self.can_reset), period_s)
        self._diag_ids = self.port.diag_rx_ids if self.diag is not None else frozenset()

    # -- fixed public loop ------------------------------------------------------------------
    def connect(self, controller: CanController) -> None:
        """Wire the board's CAN controller (hardware: the bench gives it), read by its driver."""
        self.can = CanDriver(controller, self.log)

    def connect_nvm(self, nvm: Nvm) -> None:
        """Fit the board's NVM (hardware: the bench keeps it across the board's power cycles);
        read at once, as at power-up."""
        if self.diag is not None:
            self.diag.power_up(nvm)

    def tick(self, now: float, frames: Iterable[can.Message] = ()) -> list[can.Message]:
        self.now = now
        can_state = self.can.poll(now)
        if can_state != self._can_state:
            self._can_state = can_state
            if can_state == BUS_OFF:
                self.dtc_failed("CAN_BUS_OFF", now)
            else:
                self.dtc_passed("CAN_BUS_OFF")
        decode, diag_ids = self.port.decode, self._diag_ids
        for frame in frames:
            if frame.arbitration_id in diag_ids:
                self.diag.receive(frame)  # type: ignore[union-attr]  # diag_ids: it has one
                continue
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
        if self.diag is not None:
            out.extend(self.diag.step(now))
        self.ticks += 1
        return out

    @property
    def power_cycle_requested(self) -> bool:
        """A hard reset (UDS 0x11 0x01) was accepted and answered: the runner power cycles the
        board now, as a kill with ``restart_at_s`` does."""
        return self.diag is not None and self.diag.reset_due

    # -- fault memory ---------------------------------------------------------------------------
    def dtc_failed(self, name: str, now: float) -> None:
        """A monitor of this board found its fault: the DTC's record, with its snapshot."""
        if self.diag is not None and self.diag.memory.fail(name, self.snapshot(now)):
            rec = self.diag.memory.records[DTCS[name].number]
            self.log(now, f"DTC {DTCS[name].code} {name} failed (occurrence {rec.occurrences})")

    def dtc_passed(self, name: str) -> None:
        if self.diag is not None:
            self.diag.memory.passed(name)

    def snapshot(self, now: float) -> Snapshot:
        """What the board knows at a DTC's first failure (pitch, speed, torque: none by default)."""
        return Snapshot(now, None, None, None)

    # -- diagnostic hooks: the board's data identifiers and routines -----------------------------
    def read_did(self, did: dids.Did):
        """A DID's value; the ones every ECU has are here, a board adds its own."""
        if did.name == "software_version":
            return _software_version()
        if did.name == "dbc_hash":
            return can_dbc.digest(self.port.db)
        if did.name == "frame_counters":
            s = self.port.stats
            return tuple(min(v, 0xFFFFFFFF) for v in (s.accepted, s.lost, s.rejected, s.wrong_dlc))
        if did.name == "can_controller":
            c = self.can.controller
            state = {ERROR_ACTIVE: 0, ERROR_PASSIVE: 1, BUS_OFF: 2}[c.state]
            return state, min(c.tec, 255), min(c.rec, 255), min(c.bus_off_events, 0xFFFF)
        raise AssertionError(f"{self.node} lists DID {did.name} but does not read it")

    def write_did(self, did: dids.Did, value) -> int | None:
        """Write a calibration DID; an NRC when the value is refused (None: written)."""
        return OUT_OF_RANGE

    def start_routine(self, rid: int, now: float) -> int | None:
        return OUT_OF_RANGE

    def routine_results(self, rid: int) -> bytes | None:
        return None

    def can_reset(self) -> int | None:
        """Whether a hard reset may happen now: None, or the NRC that refuses it."""
        return None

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


def _software_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("escooter-sil")  # the firmware ships in the emulator's wheel
    except metadata.PackageNotFoundError:
        return "dev"
