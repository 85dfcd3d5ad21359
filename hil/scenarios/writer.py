"""A ``Scenario`` written back as a scenario file: ``to_toml`` gives the TOML text that
``hil.scenarios.files.load`` reads as the same scenario (the live page's "Save this ride").

Top-level keys first, then one ``[section]`` per section in the schema's order (a law's
parameters as ``[controller.params]`` after ``[controller]``), ``[[push]]``, ``[[fault]]`` (kills
too: a kill is a fault of kind ``kill``, which keeps the rules' order and their ``restart_at_s``),
``[[diag]]`` and ``[sweep]``. Floats are written in their shortest exact form (``repr``), so that
they read back bit for bit. A small emitter for these shapes: no TOML writer is a dependency.
"""

from __future__ import annotations

import re
from dataclasses import MISSING, fields
from numbers import Integral, Real
from typing import Any

from hil.errors import ScenarioError
from hil.faults.rules import FaultRule, cli_table, from_values
from hil.scenarios.scenario import Scenario
from hil.scenarios.schema import LAW_TABLES, SCHEMA, SECTIONS_AS_ARRAY, check_table, dotted

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+\Z")
_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f",
            "\r": "\\r"}
_CONTROL = re.compile(r"[\x00-\x08\x0a-\x1f\x7f]")  # what a TOML comment may not hold
# A FaultRule's fields a [[fault]] table spells (index and text are the reader's).
_RULE_FIELDS = [f for f in fields(FaultRule) if f.name not in ("index", "text")]


def to_toml(scenario: Scenario, header: str | None = None) -> str:
    """The scenario file of ``scenario``; ``header``: comment lines at the top."""
    blocks = []
    if header:
        blocks.append([_comment(line) for line in header.splitlines()] or ["#"])
    top = _section_lines(scenario, "")
    if top:
        blocks.append(top)
    for section in _sections():
        lines = _section_lines(scenario, section)
        if lines:
            blocks.append([f"[{section}]", *lines])
    _check_all_written(scenario)
    for push in scenario.pushes:
        table: dict[str, Any] = {"t_s": push.t_start, "duration_s": push.duration,
                                 "force_n": push.force_n}
        if push.height_m is not None:
            table["height_m"] = push.height_m
        blocks.append(["[[push]]", *_lines(table)])
    for rule in scenario.faults:
        blocks.append([_comment(f"--fault {rule.text}"), "[[fault]]", *_lines(fault_table(rule))])
    for step in scenario.diag:
        blocks.append(["[[diag]]", *_lines({"t_s": step.t_s, "board": step.board,
                                            "request": step.request.text})])
    if scenario.sweep:
        blocks.append(["[sweep]", *_lines({dotted(*key): list(options)
                                           for key, options in scenario.sweep})])
    return "\n\n".join("\n".join(block) for block in blocks) + "\n"


def fault_table(rule: FaultRule) -> dict[str, Any]:
    """A rule's [[fault]] table: as its text spells it when that reads back as the same rule
    (a window by its ``duration_s`` stays one, and the rule's text reads back the same), else
    its kind and every key that differs from ``FaultRule``'s default."""
    spelled = _as_spelled(rule)
    if spelled is not None:
        return spelled
    table: dict[str, Any] = {"kind": rule.kind}
    for f in _RULE_FIELDS:
        value = getattr(rule, f.name)
        if f.name != "kind" and (f.default is MISSING or value != f.default):
            table[f.name] = value
    return table


def _as_spelled(rule: FaultRule) -> dict[str, Any] | None:
    try:
        table = cli_table(rule.text)
        values = {k: v for (_, k), v in check_table(table, "fault", "").items()}
        again = from_values(values, rule.index, rule.text, "")
    except ScenarioError:
        return None
    return values if again == rule else None


def _sections() -> list[str]:
    """The [section]s in the schema's order, each law table after the table it is a part of."""
    out = []
    for section in SCHEMA:
        if section and section not in SECTIONS_AS_ARRAY:
            out.append(section)
            out.extend(law for law in LAW_TABLES if law.rpartition(".")[0] == section)
    return out


def _section_keys(scenario: Scenario, section: str) -> list[str]:
    present = [key for (s, key) in scenario.values if s == section]
    if section in LAW_TABLES:
        return present  # the law's parameters, in the scenario's order
    return [key for key in SCHEMA[section] if key in present]


def _section_lines(scenario: Scenario, section: str) -> list[str]:
    return _lines({key: scenario.values[(section, key)] for key in _section_keys(scenario, section)})


def _check_all_written(scenario: Scenario) -> None:
    written = {(s, k) for s in ["", *_sections()] for k in _section_keys(scenario, s)}
    left = [dotted(*key) for key in scenario.values if key not in written]
    if left:
        raise ValueError(f"not scenario keys, no file can hold them: {', '.join(left)}")


def _lines(table: dict[str, Any]) -> list[str]:
    return [f"{_key(key)} = {_value(value)}" for key, value in table.items()]


def _key(key: str) -> str:
    return key if _BARE_KEY.match(key) else _string(key)


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Integral):
        return str(int(value))
    if isinstance(value, Real):
        return float.__repr__(float(value))  # shortest exact form: 0.1, 1e-05, 0.30000000000000004
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"a scenario file holds no {type(value).__name__} ({value!r})")


def _string(text: str) -> str:
    """A TOML basic string: quote, backslash and control characters escaped, the rest as is
    (the file is UTF-8)."""
    out = []
    for ch in text:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif _CONTROL.match(ch):
            out.append(f"\\u{ord(ch):04X}")
        elif 0xD800 <= ord(ch) <= 0xDFFF:
            raise ValueError(f"{text!r}: a lone surrogate is no Unicode character TOML can hold")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _comment(line: str) -> str:
    line = _CONTROL.sub(" ", line).rstrip()
    return f"# {line}" if line else "#"
