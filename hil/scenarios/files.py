"""Scenario files (TOML): read, validated before anything runs, and the shipped ones by name.

``[sweep]`` lists keys with several values: the run repeats once per combination
(``paper_fig11`` sweeps the yaw damping). ``[[fault]]`` tables are fault rules
(``hil.faults.rules``), the same grammar as ``run --fault``; ``[[kill]]`` (board, t_s) is short
for a kill fault; ``[[push]]`` a horizontal force on the body.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from hil.diag.requests import DiagRequest, DiagRequestError, DiagStep
from hil.errors import ScenarioError
from hil.faults import rules as fault_rules
from hil.faults.rules import FaultRule, fault_text
from hil.scenarios.scenario import Scenario, check_fields, check_schedules
from hil.scenarios.schema import SCHEMA, SECTIONS_AS_ARRAY, check_table, check_value
from plant.params import Push

REQUIRED_KEYS = {"push": ("t_s", "force_n"), "kill": ("board", "t_s"), "diag": ("t_s", "board", "request")}
SHIPPED = resources.files("hil.scenarios")  # installed with the package, wherever that is


def parse(data: dict, where: str = "<scenario>", path: Path | Traversable | None = None) -> Scenario:
    values: dict[tuple[str, str], Any] = {}
    pushes: list[Push] = []
    faults: list[FaultRule] = []  # [[fault]] and [[kill]] in the file's order: their indices
    steps: list[DiagStep] = []  # [[diag]]
    sweep: list[tuple[tuple[str, str], tuple[Any, ...]]] = []
    top = {}
    for key, value in data.items():
        if key == "sweep":
            sweep = _sweep(value, where)
        elif key in SECTIONS_AS_ARRAY:
            _add_array(key, value, where, pushes, faults, steps)
        elif key in SCHEMA and key != "":
            values.update(check_table(value, key, where))
        else:
            top[key] = value
    values.update(check_table(top, "", where))
    if ("initial", "theta_deg") in values and ("initial", "theta_rad") in values:
        raise ScenarioError(f"{where}: give [initial] theta_deg or theta_rad, not both")
    try:
        check_schedules(faults)
    except ScenarioError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    scenario = Scenario(path, values, tuple(pushes), tuple(faults), tuple(sweep),
                        diag=tuple(sorted(steps, key=lambda s: s.t_s)))
    for variant in scenario.variants():
        check_fields(variant, where)
    return scenario


def _sweep(table: Any, where: str) -> list[tuple[tuple[str, str], tuple[Any, ...]]]:
    """[sweep]: each 'section.key' with its values, each value checked like the file's."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: [sweep] must be a table of 'section.key' = [values]")
    sweep = []
    for dotted, options in table.items():
        section, _, name = dotted.rpartition(".")
        if section not in SCHEMA or section in SECTIONS_AS_ARRAY or name not in SCHEMA[section]:
            raise ScenarioError(f"{where}: [sweep] key {dotted!r} is not a scenario key "
                                "(write it as 'section.key', e.g. 'controller.yaw_zeta')")
        if not isinstance(options, list) or not options:
            raise ScenarioError(f"{where}: [sweep] {dotted} must be a non-empty list of values")
        checked = tuple(check_value(SCHEMA[section][name], section, name, v, where)
                        for v in options)
        sweep.append(((section, name), checked))
    return sweep


def _add_array(key: str, tables: Any, where: str, pushes: list[Push], faults: list[FaultRule],
               steps: list[DiagStep]) -> None:
    """[[push]], [[fault]], [[kill]] or [[diag]] tables, appended to ``pushes``, ``faults`` (a
    kill is a kill fault) or ``steps``."""
    if not isinstance(tables, list):
        raise ScenarioError(f"{where}: '{key}' must be an array of tables ([[{key}]])")
    for i, item in enumerate(tables):
        entry = check_table(item, key, f"{where} ([[{key}]] #{i + 1})")
        g = {k: v for (_, k), v in entry.items()}
        if key == "fault":
            faults.append(fault_rules.from_values(g, len(faults) + 1, fault_text(g),
                                                  f"{where} ([[fault]] #{i + 1})"))
            continue
        required = REQUIRED_KEYS[key]
        missing = [k for k in required if k not in g]
        if missing:
            raise ScenarioError(f"{where}: [[{key}]] #{i + 1} lacks {', '.join(missing)}")
        if key == "diag":
            try:
                steps.append(DiagStep(g["t_s"], g["board"], DiagRequest.parse(g["request"])))
            except DiagRequestError as exc:
                raise ScenarioError(f"{where}: [[diag]] #{i + 1}: {exc}") from None
        elif key == "push":
            pushes.append(Push(g["t_s"], g.get("duration_s", SCHEMA["push"]["duration_s"].default),
                               g["force_n"], g.get("height_m")))
        else:
            kill = {"kind": "kill", "board": g["board"], "start_s": g["t_s"]}
            faults.append(fault_rules.from_values(kill, len(faults) + 1, fault_text(kill), where))


def load(path: str | Path | Traversable) -> Scenario:
    """Read and validate a scenario file; a bare name (``push_recovery``) is a shipped one."""
    p = scenario_path(path) if isinstance(path, (str, Path)) else path
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        names = f"; shipped scenarios: {', '.join(shipped_names())}" if not Path(p.name).suffix else ""
        raise ScenarioError(f"{path}: cannot read scenario ({exc.strerror or exc}{names})") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{p}: not UTF-8 text (byte {exc.start}); a scenario is a TOML file") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML ({exc})") from None
    return parse(data, str(p), p)


def scenario_path(path: str | Path, shipped: Traversable = SHIPPED) -> Path | Traversable:
    """A path as given, or the shipped file a bare name (``push_recovery``) names."""
    p = Path(path)
    if p.is_file() or p.suffix:  # a folder of that name is no scenario: the shipped one is meant
        return p
    return shipped_file(str(path), shipped) or p


def shipped_file(name: str, shipped: Traversable = SHIPPED) -> Traversable | None:
    """The shipped ``NAME.toml`` of a bare name (no folder, no suffix); None if there is none."""
    if Path(name).name != name or Path(name).suffix:
        return None
    found = shipped / f"{name}.toml"
    return found if found.is_file() else None


def shipped_names(shipped: Traversable = SHIPPED) -> list[str]:
    return sorted(Path(f.name).stem for f in shipped.iterdir() if f.name.endswith(".toml"))


DEFAULT_NAME = "default"


def default() -> Scenario:
    """The shipped ``default.toml``: the ride ``escooter-sil run`` makes without --scenario."""
    return load(SHIPPED / f"{DEFAULT_NAME}.toml")
