"""HMI slave: shows speed, pitch, master state and fault, and which boards are alive.

A board counts as alive while its heartbeat is younger than the DBC's timeout of that
heartbeat; losing and regaining one is written to the debug port.
"""

from __future__ import annotations

from enum import IntEnum

import cantools

from firmware.boards.base import Board
from firmware.boards.master import FaultCode, MasterState, MasterWarning
from firmware.diag import identifiers as dids
from firmware.diag.dtc import Snapshot
from firmware.hal.display import Display, NullDisplay
from firmware.hal.timer import Every, Timeout

REFRESH_S = 0.1
NODES = ("MASTER", "MOTOR_L", "MOTOR_R", "PLANT")
#: a lost heartbeat of a peer ECU is a U-code (the plant is the bench, not a peer)
LOST_DTCS = {n: f"LOST_COMMUNICATION_{n}" for n in ("MASTER", "MOTOR_L", "MOTOR_R")}


class HmiState(IntEnum):
    """NodeState of HMI_HEARTBEAT (the DBC's value table)."""
    INIT = 0  # nothing of the master shown yet
    READY = 1  # shows the master's data; the master is not balancing (yet)
    RUNNING = 2  # shows a balancing master
    FAULT = 3  # shows a fault: EMERGENCY, the master in FAULT, or a peer ECU's heartbeat lost


class HmiBoard(Board):
    node = "HMI"

    def __init__(self, db: cantools.database.Database, period_s: float = REFRESH_S,
                 display: Display | None = None, phase: float = 0.75, log=None):
        super().__init__(db, period_s, phase, log)
        self.display = display or NullDisplay()
        self.speed_m_s = 0.0
        self.pitch_deg = 0.0
        self.state = MasterState.BOOT
        self.fault = FaultCode.NONE
        self.warnings = MasterWarning.NONE
        self.emergency = False
        # Heartbeats are not control-loop frames: their timeout does not depend on the rate.
        self._heartbeats = {n: Timeout(self.port.rx_timeout_s(f"{n}_HEARTBEAT", period_s))
                            for n in NODES}
        self._was_alive = dict.fromkeys(NODES, False)
        self._refresh = Every(REFRESH_S)
        self._shown: tuple | None = None
        self._master_heard = False
        self._lost: set[str] = set()  # peer ECUs heard once, whose heartbeat has gone

    def on_frame(self, name: str, signals: dict, now: float, stamp: float) -> None:
        if name == "MASTER_HMI":
            # Enums first: a value this firmware does not know raises before anything changes.
            state, fault = MasterState(signals["State"]), FaultCode(signals["FaultCode"])
            self.speed_m_s, self.pitch_deg = signals["Speed"], signals["Pitch"]
            self.state, self.fault = state, fault
            self.warnings = MasterWarning(signals["Warnings"])
            self._master_heard = True
        elif name == "EMERGENCY":
            self.fault = FaultCode(signals["FaultCode"])
            self.emergency = True
        elif name.endswith("_HEARTBEAT") and name[: -len("_HEARTBEAT")] in self._heartbeats:
            self._heartbeats[name[: -len("_HEARTBEAT")]].kick(now)

    def alive(self, now: float) -> dict[str, bool]:
        return {n: w.started and not w.expired(now) for n, w in self._heartbeats.items()}

    def node_state(self) -> int:
        if self.emergency or self.state == MasterState.FAULT or self._lost:
            return HmiState.FAULT
        if not self._master_heard:
            return HmiState.INIT
        return HmiState.RUNNING if self.state == MasterState.BALANCE else HmiState.READY

    def snapshot(self, now: float) -> Snapshot:
        """What the screen shows: the master's pitch and speed (the HMI applies no torque)."""
        return Snapshot(now, self.pitch_deg, self.speed_m_s, None)

    def read_did(self, did: dids.Did):
        if did.name == "shown_speed":
            return self.speed_m_s
        if did.name == "shown_pitch":
            return self.pitch_deg
        if did.name == "boards_alive":
            return sum(1 << i for i, ok in enumerate(self.alive(self.now).values()) if ok)
        return super().read_did(did)

    def screen(self, now: float) -> list[str]:
        alive = " ".join(f"{n}{'+' if ok else '-'}" for n, ok in self.alive(now).items())
        return [
            f"speed {self.speed_m_s * 3.6:6.1f} km/h   pitch {self.pitch_deg:+6.2f} deg",
            f"state {self.state.name:<9} fault {self.fault.name:<17}{' EMERGENCY' if self.emergency else ''}"
            + (f" warn {self.warnings.name}" if self.warnings else ""),
            f"boards {alive}",
        ]

    def step(self, now: float) -> list:
        if self._refresh.due(now):
            alive = self.alive(now)
            for n, ok in alive.items():
                if ok != self._was_alive[n]:
                    self.log(now, f"{n} alive" if ok else
                             f"{n} lost: {self._heartbeats[n].missing(now, f'{n}_HEARTBEAT')}")
                    self._was_alive[n] = ok
                    if n in LOST_DTCS:
                        if ok:
                            self._lost.discard(n)
                            self.dtc_passed(LOST_DTCS[n])
                        else:
                            self._lost.add(n)
                            self.dtc_failed(LOST_DTCS[n], now)
            key = (self.state, self.fault, self.warnings, self.emergency, tuple(alive.values()))
            self.display.show(now, self.screen(now), key != self._shown)
            self._shown = key
        return []
