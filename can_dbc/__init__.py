"""The CAN matrix of the scooter (``escooter.dbc``), the single source of truth for the bus.

Besides loading it, this module reads the DBC attributes the emulator needs, so that none of
them is copied into code: the bitrate (``Baudrate``), each message's cycle time
(``GenMsgCycleTime``, or the control period for ``SilControlLoop`` messages), its receive
timeout (``SilTimeoutCycles`` cycle times) and its role (``SilRole``: the scooter's own CAN, or
bench I/O standing for wiring between a board's pins and the physical world).
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path

DBC_PATH = resources.files(__name__) / "escooter.dbc"  # package data, wherever it is installed
ROLE_VEHICLE = "vehicle"
ROLE_IO = "io"
DEFAULT_BITRATE = 1_000_000  # classic CAN's highest, when a DBC does not say
NO_RECEIVER = "no board (watched and recorded only)"


def load(path: str | Path | None = None, strict: bool = True):
    """Load a DBC, by default the shipped one, with cantools (strict: overlapping or
    out-of-frame signals are errors)."""
    import cantools

    if path is not None:
        return cantools.database.load_file(str(path), strict=strict)
    with resources.as_file(DBC_PATH) as dbc_file:  # cantools reads a file on disk
        return cantools.database.load_file(str(dbc_file), strict=strict)


@lru_cache(maxsize=1)
def default_database():
    """The shipped DBC, loaded once per process."""
    return load()


def message_attribute(msg, name: str):
    """A message attribute's value, the DBC's default when the message does not set it, or
    None when the DBC does not define it. ENUM values come back as their names."""
    specifics = msg.dbc
    if specifics is None:
        return None
    attr = specifics.attributes.get(name)
    if attr is not None:
        definition, value = attr.definition, attr.value
        if definition.type_name == "ENUM" and isinstance(value, int):
            return definition.choices[value]
        return value
    definition = specifics.attribute_definitions.get(name)
    return None if definition is None else definition.default_value


def frame_names(db) -> dict[int, str]:
    """Frame ID -> message name, for labelling counts."""
    return {m.frame_id: m.name for m in db.messages}


def frame_label(names: dict[int, str], frame_id: int) -> str:
    """A frame's message name, or its ID in hex when the DBC does not know it."""
    return names.get(frame_id) or f"0x{frame_id:03X}"


def receivers_label(msg) -> str:
    """Who receives ``msg``, for a table: its receivers, or that no board does (telemetry and the
    bench's instruments, sent to be watched)."""
    return ", ".join(sorted(msg.receivers)) or NO_RECEIVER


def bitrate(db) -> int:
    """The bus bitrate the DBC declares (``Baudrate``)."""
    attr = db.dbc.attributes.get("Baudrate") if db.dbc is not None else None
    return int(attr.value) if attr is not None else DEFAULT_BITRATE


def is_control_loop(msg) -> bool:
    """Frames sent once per control period (``SilControlLoop`` = 1)."""
    return bool(message_attribute(msg, "SilControlLoop"))


def only_when_active(msg) -> bool:
    """Sent only while its condition holds (``GenMsgSendType`` CyclicIfActive: EMERGENCY)."""
    return message_attribute(msg, "GenMsgSendType") == "CyclicIfActive"


def role(msg) -> str:
    """``vehicle`` (the scooter's own CAN) or ``io`` (bench wiring carried on the bus)."""
    return message_attribute(msg, "SilRole") or ROLE_VEHICLE


def is_io(msg) -> bool:
    return role(msg) == ROLE_IO


def cycle_s(msg, control_rate_hz: float | None = None) -> float | None:
    """The message's period: the control period for control-loop frames (when the rate is
    given), else GenMsgCycleTime; None for a message without one."""
    if control_rate_hz is not None and is_control_loop(msg):
        return 1.0 / control_rate_hz
    return msg.cycle_time / 1000.0 if msg.cycle_time else None


def timeout_s(msg, control_rate_hz: float | None = None) -> float | None:
    """How long a receiver waits for this message before declaring it missing:
    ``SilTimeoutCycles`` cycle times; None when the message is not supervised."""
    cycles = message_attribute(msg, "SilTimeoutCycles") or 0
    cycle = cycle_s(msg, control_rate_hz)
    return cycles * cycle if cycles and cycle else None


def choice_names(signal) -> dict[int, str]:
    """A signal's value table (DBC ``VAL_``), value -> name; empty when it has none."""
    return {int(value): str(name) for value, name in (signal.choices or {}).items()}


def named(msg, values: dict) -> dict:
    """A frame's raw signal values (a receiver's check gives them) with each value of a signal
    that has a value table by its name (``State``: ``BALANCE``); a value the table lacks stays
    the number."""
    out = dict(values)
    for sig in msg.signals:
        if sig.choices and sig.name in out:
            out[sig.name] = choice_names(sig).get(int(out[sig.name]), out[sig.name])
    return out


def is_diag_request(msg) -> bool:
    """A UDS request to the ECUs (``DiagRequest`` Yes: physical or functional), ISO-TP framed."""
    return message_attribute(msg, "DiagRequest") == "Yes"


def is_diag_response(msg) -> bool:
    """A UDS response of an ECU (``DiagResponse`` Yes), ISO-TP framed."""
    return message_attribute(msg, "DiagResponse") == "Yes"


def is_diag(msg) -> bool:
    """A diagnostic frame: ISO-TP, of any length up to 8, decoded by no board's port."""
    return is_diag_request(msg) or is_diag_response(msg)


def diag_ids(db, node: str) -> tuple[int, int, int | None]:
    """An ECU's diagnostic IDs from the DBC: (physical request, response, functional request);
    a ValueError when the DBC gives ``node`` no diagnostic request and response."""
    physical = [m for m in db.messages if is_diag_request(m) and set(m.receivers) == {node}]
    response = [m for m in db.messages if is_diag_response(m) and node in m.senders]
    functional = [m for m in db.messages if is_diag_request(m) and node in m.receivers
                  and len(m.receivers) > 1]
    if len(physical) != 1 or len(response) != 1 or len(functional) > 1:
        raise ValueError(f"the DBC gives {node} no single diagnostic request and response "
                         "(messages with DiagRequest / DiagResponse Yes)")
    return (physical[0].frame_id, response[0].frame_id,
            functional[0].frame_id if functional else None)


def ecus(db) -> list[str]:
    """The DBC nodes that answer diagnostics (send a DiagResponse message), in DBC order."""
    return [m.senders[0] for m in db.messages if is_diag_response(m) and m.senders]


def digest(db) -> bytes:
    """The matrix a firmware was built against, as 8 bytes: SHA-256 of every message's ID, name,
    length, senders and signal layout, in ID order (what a board reports under DID 0xF1A0, and
    ``escooter-sil dbc`` prints, so a tester can tell which DBC a board runs)."""
    import hashlib

    parts = []
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        signals = ";".join(f"{s.name}:{s.start}:{s.length}:{s.byte_order}:{int(s.is_signed)}:"
                           f"{s.scale}:{s.offset}" for s in m.signals)
        parts.append(f"{m.frame_id:X}|{m.name}|{m.length}|{','.join(m.senders)}|{signals}")
    return hashlib.sha256("\n".join(parts).encode()).digest()[:8]
