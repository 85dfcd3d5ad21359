"""The master's control laws as a scenario chooses them: ``[controller] law`` and ``yaw_law``,
their parameters in ``[controller.params]`` and ``[controller.yaw_params]``, and the design model
they are built with.

A law is a built-in one's name or ``"package.module:factory"`` (``firmware.app.laws``). The
module is looked for on the Python path, then in the scenario file's folder, then in the current
folder; the folder it was found in travels with the plan (``LawSpec.search_path``), so that
every process that builds the master (real-time nodes, Dask workers) imports the same file.
Everything is checked when the scenario is read, by building the laws once: a module that
cannot be imported, a factory that raises, an unknown or out-of-range parameter is a
``ScenarioError`` naming the key, before any run starts.

The design model is ``plant.dynamics.linearise`` at theta = 0 for the rider the law is
designed for: ``[controller] design_rider_mass_kg`` and ``design_rider_cog_height_m``, by
default the scenario's own rider (a campaign sets them apart to give a law a rider it does not
expect).
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from firmware.app.laws import LawSpec, PitchModel, factory_of
from firmware.app.laws.catalogue import (
    PAPER_LAW,
    PITCH_LAWS,
    YAW_LAWS,
    YAW_PD,
    build_pitch_law,
    build_yaw_law,
)
from firmware.config import MasterConfig
from hil.errors import ScenarioError
from hil.scenarios.schema import LAW_TABLES, Field, check_value
from plant.dynamics import linearise

if TYPE_CHECKING:
    from hil.scenarios.scenario import Scenario

SHIPPED = Path(__file__).parent  # the shipped scenarios' folder (hil.scenarios.files.SHIPPED)

BUILT_INS = {"law": PITCH_LAWS, "yaw_law": YAW_LAWS}
PAPER_KEYS = {"law": ("k1", "k2", "c1", "k4", "k5", "g1_hat0"), "yaw_law": ("yaw_zeta", "yaw_omega_n")}
PAPER_NAMES = {"law": PAPER_LAW, "yaw_law": YAW_PD}


def law_spec(scenario: Scenario, key: str) -> LawSpec:
    """The LawSpec of ``[controller] key`` (``law`` or ``yaw_law``), its parameters checked."""
    name = scenario.get("controller", key)
    table = next(t for t, k in LAW_TABLES.items() if k == key)
    given = {k: v for (section, k), v in scenario.values.items() if section == table}
    where = f"[controller] {key} = {name!r}"
    built_ins = BUILT_INS[key]
    if name == PAPER_NAMES[key]:
        if given:
            raise ScenarioError(f"{where} takes its parameters as [controller] "
                                f"{', '.join(PAPER_KEYS[key])}, not in [{table}]")
        return LawSpec(name)
    paper_given = [k for k in PAPER_KEYS[key] if ("controller", k) in scenario.values]
    if paper_given:
        raise ScenarioError(f"{where}: [controller] {paper_given[0]} is the {PAPER_NAMES[key]} "
                            f"law's; this law's parameters go in [{table}]")
    if name not in built_ins and not _is_factory_name(name):
        raise ScenarioError(f"{where} is not a law: built-in {', '.join(built_ins)}, or "
                            "'package.module:factory' for your own (hil.scenarios.laws)")
    spec = LawSpec(name, search_path=None if name in built_ins else _search_path(name, scenario, where))
    try:
        _, declared = factory_of(spec, built_ins)
    except Exception as exc:  # the user's module is a guest: anything it raises is refused here
        raise ScenarioError(f"{where}: cannot load it: {_said(exc)}") from None
    for k, v in given.items():
        if k not in declared:
            allowed = ", ".join(declared) or "none"
            raise ScenarioError(f"{where}: unknown parameter [{table}] {k!r}; its parameters: {allowed}")
        p = declared[k]
        check_value(Field("float", p.default, p.lo, p.hi, p.unit), table, k, v, where)
    return replace(spec, params=tuple(sorted(given.items())))


def pitch_model(scenario: Scenario) -> PitchModel:
    """theta'' = a theta + b C_theta at theta = 0, for the rider the law is designed for."""
    g = scenario.get
    mass = g("controller", "design_rider_mass_kg")
    height = g("controller", "design_rider_cog_height_m")
    params = replace(scenario.scooter_params(), pushes=(),
                     rider_mass=g("rider", "mass_kg") if mass is None else mass,
                     rider_cog_height=g("rider", "cog_height_m") if height is None else height)
    a, b = linearise(params)  # states theta, theta', ...; inputs C_L, C_R (C_theta = C_L + C_R)
    return PitchModel(float(a[1, 0]), float(b[1, 0]))


def check_laws(config: MasterConfig) -> None:
    """Build both laws once, as the master will: a factory that fails is refused now."""
    for key, spec, build in (("law", config.law, build_pitch_law),
                             ("yaw_law", config.yaw_law, build_yaw_law)):
        try:
            build(config)
        except Exception as exc:  # the user's factory is a guest: refused in one line
            raise ScenarioError(f"[controller] {key} = {spec.name!r}: building it failed: "
                                f"{_said(exc)}") from None


def _is_factory_name(name: str) -> bool:
    module, sep, attr = name.partition(":")
    return bool(sep) and attr.isidentifier() and all(p.isidentifier() for p in module.split("."))


def _search_path(name: str, scenario: Scenario, where: str) -> str:
    """The folder the module's top-level package is imported from."""
    top = name.partition(":")[0].split(".")[0]
    spec = importlib.util.find_spec(top)
    if spec is not None and spec.origin not in (None, "built-in", "frozen"):
        origin = Path(spec.origin)
        return str(origin.parent.parent if origin.name == "__init__.py" else origin.parent)
    if spec is not None:
        raise ScenarioError(f"{where}: {top} is a built-in module, not a law's")
    shipped = SHIPPED
    folders = [Path(str(scenario.path)).parent] if isinstance(scenario.path, Path) else []
    folders = [f for f in folders if f.resolve() != shipped.resolve()]  # ours hold no laws
    folders.append(Path(os.getcwd()))
    for folder in folders:
        if (folder / f"{top}.py").is_file() or (folder / top / "__init__.py").is_file():
            return str(folder.resolve())
    looked = ", ".join(str(f) for f in folders)
    raise ScenarioError(f"{where}: no module {top!r} on the Python path, nor in {looked}")


def _said(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".splitlines()[0]
