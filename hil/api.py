"""A small Python API for fault tests: run a lockstep scenario with fault rules, then look.

    from hil import api as sil

    result = sil.run("rest_10s", faults=["drop message=PLANT_SENSORS p=0.1"])
    assert not result.fell and result.max_abs_pitch_deg < 2
    assert result.frames("EMERGENCY") == []

With the pytest plugin installed (it comes with escooter-sil), a test asks for the ``sil``
fixture instead and each run goes into the test's own tmp folder::

    def test_rides_out_sensor_loss(sil):
        result = sil.run("rest_10s", faults=["drop message=PLANT_SENSORS p=0.1"])
        assert not result.fell

Faults use the grammar of ``escooter-sil run --fault`` (``hil.faults.rules``); a bad rule or
scenario raises ``hil.errors.ScenarioError`` with the same one-line message the CLI prints.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from functools import cached_property
from pathlib import Path

import can
import numpy as np

import can_dbc
from firmware.hal.can_port import FrameCheck
from hil import scenarios as scenario_mod
from hil.evidence import run_folder
from hil.evidence.run_folder import BUS_LOG, LOGS_DIR, STATES_CSV
from hil.evidence.states import read_states
from hil.faults.record import FAULTS_LOG
from hil.running.lockstep import run_lockstep
from hil.running.plan import RunPlan
from plant.board import STATE_COLUMNS


class Result:
    """One run's outputs: its summary, plant truth, frames, faults and logs."""

    def __init__(self, out: Path, summary: dict, db):
        self.out = Path(out)
        self.summary = summary
        self._db = db

    @property
    def verdict(self) -> str:
        return self.summary["verdict"]

    @property
    def fell(self) -> bool:
        return self.summary["fell"]

    @property
    def max_abs_pitch_deg(self) -> float:
        rad = self.summary["max_abs_pitch_rad"]
        return math.degrees(rad) if rad is not None else float("nan")

    @property
    def master_fault(self) -> str | None:
        return self.summary.get("master_fault")

    @cached_property
    def states(self) -> dict[str, np.ndarray]:
        """states.csv by column (t, theta, theta_dot, x, x_dot, delta, delta_dot, C_L, C_R,
        theta_hat, g1_hat, tau_hat), t = 0 at release."""
        rows = np.array(read_states(self.out / STATES_CSV), dtype=float).reshape(-1, len(STATE_COLUMNS))
        return {name: rows[:, i] for i, name in enumerate(STATE_COLUMNS)}

    def frames(self, message: str) -> list[dict]:
        """Every frame of a DBC message on the wire that a receiving board would take (its
        length, its CRC where E2E-protects it; ``FrameCheck``), decoded, with its time ``t``
        (board time, as in bus.log) and choices by name (``FaultCode: 'SENSOR_TIMEOUT'``)."""
        msg = self._db.get_message_by_name(message)
        check = FrameCheck(msg, sequence=False)  # every frame as it is, not its place in a sequence
        out = []
        with can.LogReader(str(self.out / BUS_LOG)) as reader:
            for frame in reader:
                if frame.arbitration_id == msg.frame_id and not frame.is_remote_frame:
                    values = check.check(frame.data)
                    if not isinstance(values, str):
                        out.append({"t": frame.timestamp, **can_dbc.named(msg, values)})
        return out

    @property
    def faults(self) -> list[dict]:
        """Per rule: ``rule``, ``fault`` (as written), ``matched``, ``injected``."""
        return self.summary.get("faults", [])

    @property
    def fault_events(self) -> list[str]:
        """The lines of faults.log, one per injected fault."""
        path = self.out / FAULTS_LOG
        return path.read_text(encoding="utf-8").splitlines() if path.exists() else []

    def dtcs(self, board: str) -> list[dict]:
        """The DTCs ``board`` held at the end of the run, as a tester read them through UDS
        after the ride (``code``, ``name``, ``status_bits``, ``confirmed``, ``occurrences``,
        ``aging``, ``snapshot``); a DiagError when the board did not answer."""
        from hil.diag import ECU_NAMES
        from hil.diag.client import DiagError

        if board not in ECU_NAMES:
            raise ValueError(f"{board!r} is no ECU; ECUs: {', '.join(ECU_NAMES)}")
        read = (self.summary.get("dtcs") or {}).get(board)
        if not isinstance(read, list):
            raise DiagError(f"{board}: {read or 'not read'}")
        return read

    def log(self, board: str) -> str:
        """A board's debug log (its state transitions with cause and evidence)."""
        return (self.out / LOGS_DIR / f"{board}.log").read_text(encoding="utf-8")


def run(scenario: str | Path | scenario_mod.Scenario = "default", faults=(), *, seed: int | None = None,
        duration_s: float | None = None, rate_hz: float | None = None,
        bus_model: str | None = None, bitrate: int | None = None,
        out: str | Path | None = None, dbc: str | Path | None = None,
        overwrite: bool = False, nvm: str | Path | None = None,
        law: str | Callable | None = None, law_params: dict[str, float] | None = None) -> Result:
    """Run a scenario (a shipped name, a TOML file, or a ``Scenario`` already loaded, with
    ``Scenario.with_values`` say) in lockstep with fault rules, into ``out``
    (new or empty; with ``overwrite``, a folder an earlier run wrote) or a new temporary folder.
    ``bus_model`` ("can", "ideal") and ``bitrate`` override the scenario's ``[bus]``; ``nvm``
    is a folder keeping the ECUs' fault memory across runs (``--nvm``). ``law`` is the master's
    balance law (a built-in's name, ``"package.module:factory"``, or the factory itself, a
    module-level class or function), ``law_params`` its ``[controller.params]``."""
    from hil.running.boards import load_dbc

    if isinstance(scenario, scenario_mod.Scenario):
        sc, named = scenario, scenario.name
    else:
        sc, named = scenario_mod.load(scenario), str(scenario)
    sc = sc.with_overrides(seed=seed, duration_s=duration_s, control_rate_hz=rate_hz)
    if law is not None:
        sc = sc.with_law(law if isinstance(law, str) else _factory_name(law), "hil.api.run law")
    if law_params:
        sc = sc.with_values({("controller.params", k): v for k, v in law_params.items()},
                            "hil.api.run law_params")
    bus = {("bus", "model"): bus_model, ("bus", "bitrate"): bitrate}
    sc = sc.with_values({k: v for k, v in bus.items() if v is not None}, "hil.api.run")
    sc = sc.with_faults(list(faults))
    if sc.sweep:
        raise scenario_mod.ScenarioError(f"{named}: a scenario with a [sweep] runs several "
                                         "variants; run each with its overrides instead")
    db = load_dbc(Path(dbc)) if dbc else can_dbc.default_database()
    if out is None:
        out = tempfile.mkdtemp(prefix=f"escooter-{sc.name}-")
    out = run_folder.claim(out, run_folder.RUN, overwrite, option="out",
                           command=f"hil.api.run({named!r}, faults={list(faults)!r})")
    plan = RunPlan.build(sc, db, Path(dbc) if dbc else None, nvm=Path(nvm) if nvm is not None else None)
    return Result(out, run_lockstep(plan, out), db)


def _factory_name(factory: Callable) -> str:
    """``module:name`` of a law's factory, as the scenario's [controller] law spells it."""
    module, name = getattr(factory, "__module__", None), getattr(factory, "__qualname__", "")
    if not module or not name.isidentifier() or module == "__main__":
        raise scenario_mod.ScenarioError(f"hil.api.run law = {factory!r}: a law passed as an object "
                                         "must be a class or function at the top of an importable "
                                         "module; or give 'package.module:factory'")
    return f"{module}:{name}"


class Session:
    """What the pytest fixture ``sil`` hands a test: ``run`` into the test's tmp folder."""

    def __init__(self, base: Path):
        self.base = Path(base)
        self._n = 0

    def run(self, scenario: str | Path = "default", faults=(), **kwargs) -> Result:
        self._n += 1
        kwargs.setdefault("out", self.base / f"run{self._n}")
        return run(scenario, faults, **kwargs)
