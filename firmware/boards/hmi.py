"""HMI slave: shows speed, pitch, master state and fault, and which boards are alive."""

from __future__ import annotations

import cantools

from firmware.boards.base import Board
from firmware.boards.master import FaultCode, MasterState
from firmware.hal.display import Display, NullDisplay
from firmware.hal.timer import Every

REFRESH_S = 0.1
ALIVE_TIMEOUT_S = 0.35  # three missed 100 ms heartbeats
NODES = ("MASTER", "MOTOR_L", "MOTOR_R", "PLANT")


class HmiBoard(Board):
    node = "HMI"

    def __init__(self, db: cantools.database.Database, period_s: float = REFRESH_S,
                 display: Display | None = None, phase: float = 0.75):
        super().__init__(db, period_s, phase)
        self.display = display or NullDisplay()
        self.speed_m_s = 0.0
        self.pitch_deg = 0.0
        self.state = MasterState.BOOT
        self.fault = FaultCode.NONE
        self.emergency = False
        self.last_seen: dict[str, float] = {}
        self._refresh = Every(REFRESH_S)
        self._shown: tuple | None = None

    def on_frame(self, name: str, signals: dict, now: float) -> None:
        if name == "MASTER_HMI":
            self.speed_m_s = signals["Speed"]
            self.pitch_deg = signals["Pitch"]
            self.state = MasterState(signals["State"])
            self.fault = FaultCode(signals["FaultCode"])
        elif name == "EMERGENCY":
            self.emergency = True
            self.fault = FaultCode(signals["FaultCode"])
        elif name.endswith("_HEARTBEAT"):
            self.last_seen[name[: -len("_HEARTBEAT")]] = now

    def alive(self, now: float) -> dict[str, bool]:
        return {n: n in self.last_seen and now - self.last_seen[n] <= ALIVE_TIMEOUT_S for n in NODES}

    def screen(self, now: float) -> list[str]:
        alive = " ".join(f"{n}{'+' if ok else '-'}" for n, ok in self.alive(now).items())
        return [
            f"speed {self.speed_m_s * 3.6:6.1f} km/h   pitch {self.pitch_deg:+6.2f} deg",
            f"state {self.state.name:<9} fault {self.fault.name:<17}{' EMERGENCY' if self.emergency else ''}",
            f"boards {alive}",
        ]

    def step(self, now: float) -> list:
        if self._refresh.due(now):
            key = (self.state, self.fault, self.emergency, tuple(self.alive(now).values()))
            self.display.show(now, self.screen(now), key != self._shown)
            self._shown = key
        return []
