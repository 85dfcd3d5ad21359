"""``RunPlan``: everything one run is, built and checked once, before anything runs.

A plan holds the scenario variant, the DBC, the bus (None: lockstep's in-process one), which
boards the run emulates and which seats it leaves to the user's own boards (``--external``),
the fault rules placed on the boards with the kill and stall schedules (``FaultPlan``), and the
board processes' scheduling policy. ``build`` refuses what cannot run (a rule that does not fit
the DBC, a rule that needs control of an external board) in one ``ScenarioError``.

Lockstep (``run_lockstep``), the orchestrator and every real-time node take the plan as built:
a node receives it from the orchestrator on its stdin (``hil.running.realtime.protocol``),
pickled, never as command-line text to parse again. The DBC travels as its path and is loaded
once on the other side, so a node runs on exactly the plan its orchestrator checked.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can_dbc
from hil.diag.nvm import check_folder
from hil.faults.plan import FaultPlan
from hil.running.boards import BOARD_NAMES, load_dbc
from hil.scenarios.scenario import Scenario
from hil.transport.spec import BusSpec

SCHEDULING = "fifo"  # the board processes' policy unless told otherwise (hil.running.realtime.host)
# Both modes: time after calibration for the master to start balancing, or the run stops.
RELEASE_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class RunPlan:
    scenario: Scenario  # the variant this run is (no [sweep] left)
    faults: FaultPlan
    dbc: Path | None  # None: the shipped DBC
    bus: BusSpec | None = None  # None: lockstep's in-process bus
    external: tuple[str, ...] = ()  # boards whose seats the user's own take
    scheduling: str = SCHEDULING
    bus_model: str = "can"  # lockstep's bus: "can" (hil.canbus) or "ideal" (every frame at once)
    bitrate: int = 1_000_000  # the bus's, from the scenario or the DBC's Baudrate
    db: Any = field(default=None, compare=False, repr=False)  # the loaded DBC (cantools)
    nvm: Path | None = None  # the ECUs' NVM files' folder (--nvm): None, a fresh memory per run
    # The live page may add fault rules while it runs (run --watch): every board gets its fault
    # layer and its fault log from the start, so that a rule added later has a place to act.
    live: bool = False

    @classmethod
    def build(cls, scenario: Scenario, db, dbc: Path | None = None, bus: BusSpec | None = None,
              external: Iterable[str] = (), scheduling: str = SCHEDULING,
              nvm: Path | None = None) -> RunPlan:
        """The plan of one variant on ``db`` (loaded from ``dbc``, None: the shipped one)."""
        if scenario.sweep:
            raise ValueError(f"{scenario.name}: a plan is one variant; build one per variants()")
        external = tuple(dict.fromkeys(external))
        faults = FaultPlan.build(scenario.faults, scenario.seed, db, BOARD_NAMES, external)
        bitrate = scenario.get("bus", "bitrate") or can_dbc.bitrate(db)
        if nvm is not None:
            check_folder(nvm)  # a corrupted file refused now, not in the middle of the run
        return cls(scenario, faults, Path(dbc).resolve() if dbc is not None else None, bus,
                   external, scheduling, scenario.get("bus", "model"), bitrate, db,
                   Path(nvm).resolve() if nvm is not None else None)

    @property
    def emulated(self) -> tuple[str, ...]:
        """The boards this run runs, in tick order."""
        return tuple(name for name in BOARD_NAMES if name not in self.external)

    def on(self, bus: BusSpec) -> RunPlan:
        """The same plan on a real bus: a real-time run."""
        return replace(self, bus=bus)

    def driven(self) -> RunPlan:
        """The same plan, open to fault rules added while it runs (the live page's)."""
        return replace(self, live=True)

    def with_faults(self, texts: Iterable[str], where: str) -> RunPlan:
        """The plan with more fault rules (the live page's), checked and placed as the
        scenario's are: a rule that does not fit is a ``ScenarioError`` naming ``where``."""
        scenario = self.scenario.with_faults(list(texts), where)
        faults = FaultPlan.build(scenario.faults, scenario.seed, self.db, BOARD_NAMES, self.external)
        return replace(self, scenario=scenario, faults=faults)

    def __reduce__(self):
        # Pickled without the loaded DBC (cantools objects): the receiver loads it from its path.
        return (_restored, (self.scenario, self.faults, self.dbc, self.bus, self.external,
                            self.scheduling, self.bus_model, self.bitrate, self.nvm, self.live))


def _restored(scenario, faults, dbc, bus, external, scheduling, bus_model, bitrate, nvm,
              live) -> RunPlan:
    return RunPlan(scenario, faults, dbc, bus, external, scheduling, bus_model, bitrate,
                   load_dbc(dbc), nvm, live)
