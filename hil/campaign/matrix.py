"""A campaign matrix (TOML): a base scenario, axes and seeds; each cell x seed is one run.

    description = "Drop rate x control-critical message, from rest"
    scenario = "rest_10s"         # a shipped scenario's name, or a path (relative to this file)
    seeds = 5                     # runs per cell: seeds 0 .. 4; or a list, seeds = [3, 7, 11]

    [fault]                       # the fault rule under study, completed by the axes
    kind = "drop"

    [axes]                        # every combination is a cell
    "fault.p" = [0.0, 0.1, 0.2]   # fault.KEY: a key of the rule (the keys of [[fault]])
    "fault.message" = ["PLANT_SENSORS", "MOTOR_L_STATUS"]
    "rider.mass_kg" = [60, 120]   # section.key, or a top-level key: a scenario key
    # "fault" = ["none", "bit_error p=0.001", "babble message=0x001 load=0.1"]
    #                             # instead of [fault]: whole rules, "none" for a cell without

    [map]                         # the heat map's two axes (default: the first two)
    x = "fault.p"
    y = "fault.message"
    # longest = "fault.duration_s"  # instead of the fall rate: per map cell, the longest value
                                    # of this axis survived in every run up to it

Every cell is built and checked when the matrix loads (the scenario schema, the fault grammar,
the DBC), so a bad value is refused before any run starts. A run's index in matrix order,
under the matrix's fingerprint, is the key that lets an interrupted campaign resume; its cell
and seed name its folder.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import tomllib
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import can_dbc
from hil import scenarios as scenario_mod
from hil.errors import ScenarioError
from hil.faults.rules import fault_text, spell
from hil.running.plan import RunPlan
from hil.scenarios.schema import LAW_TABLES

SHIPPED = resources.files("hil.scenarios.campaigns")  # installed with the package
TOP_KEYS = ("name", "description", "scenario", "seeds", "fault", "axes", "case", "map")
CASE_AXIS = "case"  # the axis of [[case]] tables, by their names
MAX_RUNS = 100_000
RULE_AXIS = "fault"  # an axis of whole rules, as --fault takes them
NO_RULE = "none"  # its value for a cell without a rule


@dataclass(frozen=True)
class Run:
    """One lockstep run of the campaign: a cell (the axes' values) and a seed."""

    index: int  # in matrix order: cells in axis order, seeds innermost
    cell: str  # "fault.p=0.1,fault.message=PLANT_SENSORS"
    values: tuple[tuple[str, Any], ...]  # (axis, value) in axis order
    seed: int
    plan: RunPlan  # validated: seed set, fault rule added and placed

    @property
    def scenario(self) -> scenario_mod.Scenario:
        return self.plan.scenario

    @property
    def folder(self) -> str:
        """Relative folder of the run: one per cell, one sub-folder per seed."""
        return f"runs/{_folder_name(self.cell)}/seed{self.seed}"


@dataclass(frozen=True)
class Case:
    """One [[case]]: a named condition, its own base scenario, scenario keys and fault rules."""

    name: str
    base: scenario_mod.Scenario
    values: tuple[tuple[tuple[str, str], Any], ...]  # ((section, key), value)
    rules: tuple[str, ...]  # as --fault takes them


@dataclass(frozen=True)
class Matrix:
    path: Path | Traversable
    name: str
    description: str
    base: scenario_mod.Scenario
    fault: dict[str, Any] | None  # the [fault] table as written (without the axes)
    axes: tuple[tuple[str, tuple[Any, ...]], ...]
    seeds: tuple[int, ...]
    map_axes: tuple[str, ...]  # up to two axis names: x, then y
    map_longest: str | None  # the axis whose longest value survived the map shows, if any
    fingerprint: str  # of the matrix and its base scenarios: a resumed campaign must match
    cases: tuple[Case, ...] = ()  # [[case]]: the first axis, "case", when there are any

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.axes)

    @property
    def varies_controller(self) -> bool:
        """An axis of the master's control (a law, its parameters, the strategies): then the
        table shows the ride's figures a law is judged by."""
        return any(name.startswith("controller.") for name in self.axis_names)

    @cached_property
    def runs(self) -> tuple[Run, ...]:
        """Every cell x seed, built and checked once."""
        return tuple(_build_runs(self))


def load(path: str | Path) -> Matrix:
    """Read and check a matrix; a bare name (``drop_sweep``) is a shipped one."""
    p = scenario_mod.scenario_path(path, SHIPPED)
    try:
        raw = p.read_bytes()
        text = raw.decode("utf-8")
    except OSError as exc:
        names = (f"; shipped matrices: {', '.join(scenario_mod.shipped_names(SHIPPED))}"
                 if not Path(p.name).suffix else "")
        raise ScenarioError(f"{path}: cannot read the campaign matrix ({exc.strerror or exc}"
                            f"{names})") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{p}: not a text file (UTF-8 TOML expected)") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML ({exc})") from None
    return parse(data, p, raw)


def parse(data: dict, path: Path | Traversable, raw: bytes = b"") -> Matrix:
    where = str(path)
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        raise ScenarioError(f"{where}: unknown key {unknown[0]!r}; a campaign matrix has "
                            + ", ".join(TOP_KEYS))
    for key in ("name", "description", "scenario"):
        if key in data and not isinstance(data[key], str):
            raise ScenarioError(f"{where}: {key} must be a string")
    if "scenario" not in data:
        raise ScenarioError(f"{where}: scenario is missing: the base scenario's name or file")
    base_path = _scenario_path(data["scenario"], path)
    base = scenario_mod.load(base_path)
    if base.sweep:
        raise ScenarioError(f"{where}: scenario {data['scenario']!r} has a [sweep]; put its "
                            "values in [axes] instead")
    seeds = _seeds(data.get("seeds", 1), where)
    fault = data.get("fault")
    if fault is not None and (not isinstance(fault, dict) or "kind" not in fault):
        raise ScenarioError(f"{where}: [fault] must be a table with at least kind "
                            "(the keys of a scenario's [[fault]])")
    axes = _axes(data.get("axes", {}), fault, where)
    cases, case_files = _cases(data.get("case", []), base, path, where)
    if cases:
        if any(name in (RULE_AXIS, CASE_AXIS) for name, _ in axes):
            raise ScenarioError(f"{where}: [axes] {CASE_AXIS} or {RULE_AXIS} cannot go with [[case]] "
                                "tables (a case gives its own fault rules)")
        axes.insert(0, (CASE_AXIS, tuple(c.name for c in cases)))
    map_axes, map_longest = _map_axes(data.get("map"), axes, where)
    n_runs = len(seeds) * math.prod(len(v) for _, v in axes)
    if n_runs > MAX_RUNS:
        raise ScenarioError(f"{where}: {n_runs} runs; at most {MAX_RUNS} in one campaign")
    digest = hashlib.sha256(b"\0".join([raw, base_path.read_bytes(), *case_files])).hexdigest()[:16]
    matrix = Matrix(path, data.get("name", Path(path.name).stem), data.get("description", ""), base,
                    fault, tuple(axes), seeds, map_axes, map_longest, digest, tuple(cases))
    matrix.runs  # every cell built and checked now, before any run starts
    return matrix


def _scenario_path(name: str, matrix_path: Path | Traversable) -> Path | Traversable:
    """The base scenario: a shipped one's bare name, or a file relative to the matrix (whether
    the matrix is the user's or shipped: a resource that is no pathlib.Path, in a zip, is one
    of SHIPPED's)."""
    folder = matrix_path.parent if isinstance(matrix_path, Path) else SHIPPED
    return scenario_mod.shipped_file(name) or folder / name


def _seeds(value, where: str) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        if not 1 <= value <= MAX_RUNS:
            raise ScenarioError(f"{where}: seeds = {value} is out of range; allowed 1 .. {MAX_RUNS}")
        return tuple(range(value))
    if isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool)
                                                 and 0 <= s < 2**32 for s in value):
        if len(set(value)) != len(value):
            raise ScenarioError(f"{where}: seeds lists a seed twice")
        return tuple(value)
    raise ScenarioError(f"{where}: seeds must be a count (5) or a list of seeds ([3, 7, 11]) "
                        "in 0 .. 2**32-1")


def _axes(table, fault, where: str) -> list[tuple[str, tuple]]:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: [axes] must be a table of 'key' = [values]")
    out = []
    for name, values in table.items():
        if not isinstance(values, list) or not values:
            raise ScenarioError(f"{where}: [axes] {name} must be a non-empty list of values")
        if len({repr(v) for v in values}) != len(values):
            raise ScenarioError(f"{where}: [axes] {name} lists a value twice")
        section, _, key = name.rpartition(".")
        if name == RULE_AXIS:
            if fault is not None:
                raise ScenarioError(f"{where}: [axes] fault lists whole rules; it cannot go with "
                                    "a [fault] table")
            if not all(isinstance(v, str) for v in values):
                raise ScenarioError(f"{where}: [axes] fault: each value is a rule as --fault takes "
                                    f"it, or {NO_RULE!r}")
        elif section == "fault":
            if fault is None:
                raise ScenarioError(f"{where}: [axes] {name}: there is no [fault] rule to vary")
            if key in fault:
                raise ScenarioError(f"{where}: [axes] {name}: {key} is also set in [fault]")
            if key not in scenario_mod.SCHEMA["fault"]:
                raise ScenarioError(f"{where}: [axes] {name}: {key!r} is not a fault key; keys: "
                                    + ", ".join(scenario_mod.SCHEMA["fault"]))
        elif section in LAW_TABLES:
            pass  # a law's parameter: checked against the law with each cell (_build_runs)
        elif section in scenario_mod.SECTIONS_AS_ARRAY or section not in scenario_mod.SCHEMA \
                or key not in scenario_mod.SCHEMA[section]:
            raise ScenarioError(f"{where}: [axes] {name!r} is neither fault.KEY nor a scenario key "
                                "(section.key, e.g. rider.mass_kg, or a top-level key such as "
                                "duration_s)")
        elif (section, key) == ("", "seed"):
            raise ScenarioError(f"{where}: [axes] seed: give the seeds with seeds = ...")
        out.append((name, tuple(values)))
    return out


def _cases(tables, base: scenario_mod.Scenario, path, where: str) -> tuple[list[Case], list[bytes]]:
    """[[case]] tables: name (required), scenario (default: the matrix's), fault (a rule or a
    list of rules), and any scenario key as "section.key" = value."""
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise ScenarioError(f"{where}: case must be [[case]] tables")
    cases, files, names = [], [], set()
    for i, table in enumerate(tables):
        at = f"{where} ([[case]] #{i + 1})"
        name = table.get("name")
        if not isinstance(name, str) or not name.strip():
            raise ScenarioError(f"{at}: a case needs a name")
        if name in names:
            raise ScenarioError(f"{at}: case {name!r} is named twice")
        names.add(name)
        case_base = base
        if "scenario" in table:
            if not isinstance(table["scenario"], str):
                raise ScenarioError(f"{at}: scenario must be a string")
            case_path = _scenario_path(table["scenario"], path)
            case_base = scenario_mod.load(case_path)
            files.append(case_path.read_bytes())
        rules = table.get("fault", [])
        rules = [rules] if isinstance(rules, str) else rules
        if not isinstance(rules, list) or not all(isinstance(r, str) for r in rules):
            raise ScenarioError(f"{at}: fault is a rule as --fault takes it, or a list of them")
        values = []
        for key, value in table.items():
            if key in ("name", "scenario", "fault"):
                continue
            section, _, field_name = key.rpartition(".")
            values.append(((section, field_name), value))
        case_base.with_values(dict(values), at)  # checked now, before any run
        cases.append(Case(name, case_base, tuple(values), tuple(rules)))
    return cases, files


def _map_axes(table, axes: list[tuple[str, tuple]], where: str) -> tuple[tuple[str, ...], str | None]:
    names = [a for a, _ in axes]
    if table is None:
        return tuple(names[:2]), None
    if not isinstance(table, dict) or set(table) - {"x", "y", "longest"}:
        raise ScenarioError(f"{where}: [map] takes x and y, each the name of an axis, and "
                            "optionally longest")
    chosen = tuple(table[k] for k in ("x", "y", "longest") if k in table)
    for name in chosen:
        if name not in names:
            raise ScenarioError(f"{where}: [map] {name!r} is not one of the axes: {', '.join(names)}")
    if len(set(chosen)) != len(chosen):
        raise ScenarioError(f"{where}: [map] x, y and longest must be different axes")
    longest = table.get("longest")
    if longest is not None:
        values = dict(axes)[longest]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values) \
                or list(values) != sorted(values):
            raise ScenarioError(f"{where}: [map] longest = {longest!r}: its values must be "
                                "numbers in increasing order")
    return tuple(table[k] for k in ("x", "y") if k in table), longest


def _build_runs(matrix: Matrix) -> list[Run]:
    runs: list[Run] = []
    db = can_dbc.default_database()
    names = matrix.axis_names
    for combo in itertools.product(*(values for _, values in matrix.axes)):
        cell = ",".join(f"{n}={_cell_spelling(v)}" for n, v in zip(names, combo)) or "all"
        where = f"{matrix.path} (cell {cell})"
        scenario_keys: dict[tuple[str, str], Any] = {}
        fault_keys: dict[str, Any] = {}  # fault.KEY axes exist only beside a [fault] (_axes)
        rules: list[str] = []  # the cell's rule: a [fault] completed by its axes, or the rule axis's
        base = matrix.base
        for name, value in zip(names, combo):
            section, _, key = name.rpartition(".")
            if name == CASE_AXIS and matrix.cases:
                case = next(c for c in matrix.cases if c.name == value)
                base, rules = case.base, list(case.rules)
                scenario_keys.update(case.values)
            elif name == RULE_AXIS:
                rules = [] if value == NO_RULE else [value]
            elif section == "fault":
                fault_keys[key] = value
            else:
                scenario_keys[(section, key)] = value
        sc = base.with_values(scenario_keys, where)
        if matrix.fault is not None:
            rules += [fault_text({**matrix.fault, **fault_keys})]
        if rules:
            sc = sc.with_faults(rules, where)
        for seed in matrix.seeds:
            try:
                plan = RunPlan.build(sc.with_overrides(seed=seed), db)
            except ScenarioError as exc:
                raise ScenarioError(f"{where}: {exc}") from None
            runs.append(Run(len(runs), cell, tuple(zip(names, combo)), seed, plan))
    return runs


def _cell_spelling(value) -> str:
    """A value in a cell's name, short (``fault.p=0``); the rule itself is spelled exactly."""
    return f"{value:g}" if isinstance(value, float) else spell(value)


def _folder_name(cell: str) -> str:
    return "".join(c if c.isalnum() or c in "._=-," else "_" for c in cell)
