"""Fault rules: one grammar for a scenario's ``[[fault]]`` tables and ``run --fault "..."``,
read (``cli_table``) and written (``fault_text``) here.

    --fault "drop message=PLANT_SENSORS p=0.1"
    [[fault]]
    kind = "drop"
    message = "PLANT_SENSORS"
    p = 0.1

A rule's keys are validated by the scenario schema (``hil.scenarios.schema.SCHEMA["fault"]``); which
keys a kind takes, and which it needs, is here. ``resolve`` then checks a rule against the DBC
(the message exists, the board sends or receives it) and says, per board and direction, which
frame IDs it looks at: every vehicle message when no message is named; an I/O frame (bench
wiring) only when the rule names it.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields

import can_dbc
from firmware.hal.can_port import is_protected
from hil.errors import ScenarioError

KINDS = ("drop", "delay", "corrupt", "duplicate", "stale", "silence", "kill", "stall", "bit_error",
         "babble", "bus_dominant")
COMMON_KEYS = ("kind", "message", "board", "direction", "start_s", "end_s", "duration_s", "p")
KIND_KEYS = {
    "drop": ("burst", "p_good_bad", "p_bad_good", "loss_bad"),
    "delay": ("delay_ms", "jitter_ms"),
    "corrupt": ("bits", "valid_crc"),
    "duplicate": (),
    "stale": (),
    "silence": (),
    "kill": ("restart_at_s",),
    "stall": ("duration_ms",),
    "bit_error": (),
    "babble": ("rate_hz", "load", "dlc"),
    "bus_dominant": (),
}
# Every key a rule may have, in the order --fault's help lists them.
KEYS = COMMON_KEYS + tuple(key for keys in KIND_KEYS.values() for key in keys)
DIRECTIONS = ("rx", "tx")  # at the receiving board, at the sender
NOT_FOR = {"silence": ("direction",), "kill": ("message", "direction", "p", "end_s", "duration_s"),
           "stall": ("message", "direction", "p", "end_s", "duration_s"),
           "bit_error": ("direction",), "babble": ("direction", "p"),
           "bus_dominant": ("message", "board", "direction", "p")}
REQUIRED = {"delay": ("delay_ms",), "silence": ("board",), "kill": ("board", "start_s"),
            "stall": ("board", "start_s", "duration_ms"), "babble": ("message",),
            "bus_dominant": ("start_s",)}
# The board's task, not its frames: placed by their schedules (hil.faults.kills, .stalls).
TASK_KINDS = ("kill", "stall")
# Keys added to the grammar since seeded runs were first recorded: spelled in a rule's identity
# only when given, so that a new key never changes the faults of an existing seeded run.
KEYS_WHEN_GIVEN = ("duration_ms", "rate_hz", "load", "dlc")
# On the wire: the CAN controllers' and the bus's business (hil.canbus), not a board's edge's.
WIRE_KINDS = ("bit_error", "babble", "bus_dominant")
BABBLER = "babbler"  # the node a babble rule brings onto the bus when it names no board
GILBERT_ELLIOTT = ("p_good_bad", "p_bad_good", "loss_bad")
# Keys whose value is a name, taken as written (message=0x080 stays the text "0x080").
NAME_KEYS = ("kind", "message", "board", "direction")


@dataclass(frozen=True)
class FaultRule:
    index: int  # 1-based: the scenario's [[fault]] tables first, then each --fault
    text: str  # as the user wrote it, for faults.log and the summary
    kind: str
    message: str | None = None
    board: str | None = None
    direction: str = "rx"
    start_s: float | None = None  # after release; None: from the start of the run
    end_s: float | None = None  # after release; None: to the end
    p: float = 1.0
    burst: int | None = None
    p_good_bad: float | None = None
    p_bad_good: float | None = None
    loss_bad: float | None = None
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    bits: int = 1
    valid_crc: bool = False
    restart_at_s: float | None = None  # kill: when a fresh board starts, after release
    duration_ms: float | None = None  # stall: how long the board's task is held up
    rate_hz: float | None = None  # babble: frames per second
    load: float | None = None  # babble: its share of the bus instead of a rate
    dlc: int | None = None  # babble: its frames' length (8)

    @property
    def gilbert_elliott(self) -> bool:
        return self.p_good_bad is not None

    @property
    def identity(self) -> str:
        """The whole rule, every key and value (not how it was spelled): what its random
        stream is drawn from, so that two rules that differ in anything draw independently."""
        return " ".join(f"{f.name}={getattr(self, f.name)!r}" for f in fields(self) if f.name != "text"
                        and not (f.name in KEYS_WHEN_GIVEN and getattr(self, f.name) is None))

    def active(self, now: float, release: float | None) -> bool:
        """Inside the window at board time ``now`` (release: the plant's, board time). Without
        start_s the window opens at start-up; without end_s it never closes."""
        if self.start_s is not None and (release is None or now < release + self.start_s - 1e-9):
            return False
        return self.end_s is None or release is None or now < release + self.end_s - 1e-9


def cli_table(text: str) -> dict:
    """``"drop message=PLANT_SENSORS p=0.1"`` -> {"kind": "drop", "message": ..., "p": 0.1};
    values are read as TOML values (numbers, true/false), names as written."""
    words = text.split()
    if not words:
        raise ScenarioError("--fault '': write KIND key=value ..., e.g. --fault \"drop "
                            "message=PLANT_SENSORS p=0.1\"")
    table: dict = {"kind": words[0]}
    for word in words[1:]:
        key, sep, value = word.partition("=")
        if not sep or not key or not value:
            raise ScenarioError(f"--fault {text!r}: {word!r} is not key=value")
        if key in table:
            raise ScenarioError(f"--fault {text!r}: {key} given twice")
        if key in NAME_KEYS:
            table[key] = value
            continue
        try:
            table[key] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            table[key] = value  # the schema says what it should have been
    return table


def spell(value) -> str:
    """A value as written after key=, so that ``cli_table`` reads back the same value and type:
    true/false, a float in its shortest exact form (``1.0``, ``0.123456789``: not ``:g``, which
    rounds to 6 digits and reads 1.0 back as the integer 1), anything else as str."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def fault_text(table: dict) -> str:
    """A [[fault]] table in the --fault spelling: ``drop message=PLANT_SENSORS p=0.1``."""
    return " ".join([str(table.get("kind"))] + [f"{k}={spell(v)}" for k, v in table.items()
                                                 if k != "kind"])


def from_values(values: dict, index: int, text: str, where: str) -> FaultRule:
    """A rule from a table the schema has validated; the per-kind checks."""
    kind = values["kind"] if "kind" in values else None
    if kind is None:
        raise ScenarioError(f"{where}: a fault needs kind, one of {', '.join(KINDS)}")
    allowed = (set(COMMON_KEYS) | set(KIND_KEYS[kind])) - set(NOT_FOR.get(kind, ()))
    extra = sorted(set(values) - allowed)
    if extra:
        raise ScenarioError(f"{where}: {', '.join(extra)} not allowed for a {kind} fault; "
                            f"it takes {', '.join(sorted(allowed))}")
    missing = [k for k in REQUIRED.get(kind, ()) if k not in values]
    if missing:
        raise ScenarioError(f"{where}: a {kind} fault needs {', '.join(missing)}")
    ge = [k for k in GILBERT_ELLIOTT if k in values]
    if ge and len(ge) != len(GILBERT_ELLIOTT):
        raise ScenarioError(f"{where}: a Gilbert-Elliott drop needs all of "
                            f"{', '.join(GILBERT_ELLIOTT)}")
    if ge and "burst" in values:
        raise ScenarioError(f"{where}: give burst or the Gilbert-Elliott keys, not both")
    if kind == "babble" and ("rate_hz" in values) == ("load" in values):
        raise ScenarioError(f"{where}: a babble fault needs rate_hz (frames per second) or load "
                            "(its share of the bus), one of them")
    if kind == "bus_dominant" and "end_s" not in values and "duration_s" not in values:
        raise ScenarioError(f"{where}: a bus_dominant fault needs its window's end: end_s or duration_s")
    if "valid_crc" in values and "bits" in values:
        raise ScenarioError(f"{where}: give bits (the CRC fails) or valid_crc = true, not both")
    if "duration_s" in values:  # the window by its length: what a gap sweep varies
        if "end_s" in values or "start_s" not in values:
            raise ScenarioError(f"{where}: duration_s needs start_s and replaces end_s; give "
                                "start_s with end_s or with duration_s")
        values = {**values, "end_s": values["start_s"] + values["duration_s"]}
    start, end = values.get("start_s"), values.get("end_s")
    if start is not None and end is not None and end <= start:
        raise ScenarioError(f"{where}: end_s ({end}) must be after start_s ({start})")
    restart = values.get("restart_at_s")
    if restart is not None and restart <= values["start_s"]:
        raise ScenarioError(f"{where}: restart_at_s ({restart}) must be after start_s "
                            f"({values['start_s']}): both are times after release")
    known = {f.name for f in fields(FaultRule)}
    return FaultRule(index=index, text=text, **{k: v for k, v in values.items() if k in known})


@dataclass(frozen=True)
class Target:
    """A rule where it acts: one board, one direction, the frame IDs it looks at."""

    rule: FaultRule
    board: str  # command-line name
    direction: str
    frame_ids: frozenset[int]


def resolve(rules, db, boards: dict[str, str]) -> list[Target]:
    """Check each rule against the DBC and place it; ``boards``: CLI name -> DBC node.

    Raises ScenarioError naming the rule when a message or board does not fit."""
    by_node = {node: name for name, node in boards.items()}
    out = []
    for rule in rules:
        if rule.kind in TASK_KINDS or rule.kind == "bus_dominant":
            continue  # the runner's business, or the whole bus's: no board's frames
        where = f"fault {rule.index} ({rule.text})"
        if rule.kind == "babble":
            out.append(_babbler(rule, db, where))
            continue
        direction = "tx" if rule.kind in ("silence", "bit_error") else rule.direction
        crc_must_fail = rule.kind == "corrupt" and not rule.valid_crc
        if rule.message is None:
            # The control's frames; diagnostics only when a rule names them (a tester's read at
            # the end of a run must not be what a rule meant to hit).
            msgs = [m for m in db.messages if not can_dbc.is_io(m) and not can_dbc.is_diag(m)]
            if crc_must_fail:  # the messages a CRC protects: the others' flips go unseen
                msgs = [m for m in msgs if is_protected(m)]
        else:
            msgs = [_message(db, rule.message, where)]
            if crc_must_fail and not is_protected(msgs[0]):
                raise ScenarioError(
                    f"{where}: {msgs[0].name} has no CRC (no E2E protection), so no flip of its "
                    "bits can make a CRC fail and every receiver takes it; for a change "
                    "nothing can detect, give valid_crc=true")
        node = boards[rule.board] if rule.board else None
        placed: dict[str, set[int]] = {}
        for m in msgs:
            nodes = m.senders if direction == "tx" else m.receivers
            for n in nodes:
                if (node is None or n == node) and n in by_node:  # the tester is no board
                    placed.setdefault(by_node[n], set()).add(m.frame_id)
        if not placed:
            what = rule.message or ("any vehicle message a CRC protects" if crc_must_fail
                                    else "any vehicle message")
            role = "send" if direction == "tx" else "receive"
            raise ScenarioError(f"{where}: {rule.board or 'no board'} does not {role} {what} "
                                f"(see escooter-sil dbc)")
        for board, ids in placed.items():
            out.append(Target(rule, board, direction, frozenset(ids)))
    return out


def _babbler(rule: FaultRule, db, where: str) -> Target:
    """A babble rule where it acts: its board (or a node of its own) and the ID it floods,
    a DBC message or any 11-bit ID."""
    assert rule.message is not None
    if rule.message.lower().startswith("0x"):
        try:
            frame_id = int(rule.message, 16)
        except ValueError:
            raise ScenarioError(f"{where}: message {rule.message!r} is no hexadecimal ID") from None
        if not 0 <= frame_id <= 0x7FF:
            raise ScenarioError(f"{where}: {rule.message} is no 11-bit ID (0x000 .. 0x7FF)")
    else:
        frame_id = _message(db, rule.message, where).frame_id
    return Target(rule, rule.board or BABBLER, "tx", frozenset({frame_id}))


def _message(db, text: str, where: str):
    try:
        if text.lower().startswith("0x"):
            return db.get_message_by_frame_id(int(text, 16))
        return db.get_message_by_name(text)
    except (KeyError, ValueError):
        names = ", ".join(m.name for m in db.messages)
        raise ScenarioError(f"{where}: message {text!r} is not in the DBC; messages: {names}") from None
