"""The lines a supervised node and the orchestrator exchange, typed.

A node writes one line per event on its stdout, ``@escooter KIND {json}``; everything else it
prints is ignored. The orchestrator writes ``start EPOCH`` (once) and ``release T`` (the
plant's release, board time) on the node's stdin. Each event is a dataclass here; ``encode``
and ``decode`` are the only places that know the wire spelling, so a field read on one side
was written on the other.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar

PREFIX = "@escooter"  # marks the protocol's lines on a node's stdout


@dataclass(frozen=True)
class Ready:
    """Imported, on the bus, waiting for the start time."""
    kind: ClassVar[str] = "ready"
    board: str
    pid: int
    scheduling: str  # e.g. "SCHED_FIFO 80" or "SCHED_OTHER"
    scheduling_note: str | None  # why it could not have the policy asked for


@dataclass(frozen=True)
class Released:
    """The plant let go of the scooter at board time ``t``: fault windows count from here."""
    kind: ClassVar[str] = "released"
    t: float


@dataclass(frozen=True)
class Finished:
    """The plant's scenario is over: its time is up, or the scooter fell."""
    kind: ClassVar[str] = "finished"
    fell: bool
    t: float


@dataclass(frozen=True)
class Status:
    """Once a second: the host's figures so far, for the live view."""
    kind: ClassVar[str] = "status"
    board: str
    periods: int
    deadline_misses: int
    skipped_periods: int
    longest_stall_ms: float
    host_overruns: int
    faults_injected: int


@dataclass(frozen=True)
class Killed:
    """A kill fault cut the node's power at board time ``at_s`` (due at ``due_s``). The node
    slept to the cut from ``aimed_at_s`` (None: it never aimed at it, it came upon it), after
    its last tick, whose release woke ``last_release_late_ms`` late; ``longest_gap_ms``: the
    longest time between two of its ticks up to then."""
    kind: ClassVar[str] = "killed"
    rule: int
    at_s: float
    due_s: float
    aimed_at_s: float | None
    last_release_late_ms: float
    longest_gap_ms: float


@dataclass(frozen=True)
class Joined:
    """A replacement board (after a kill's restart) sent its first frame at board time ``at_s``."""
    kind: ClassVar[str] = "joined"
    at_s: float


@dataclass(frozen=True)
class TimeoutLimitReport:
    message: str  # the frame with the tightest receive timeout among the board's
    timeout_ms: float
    overrun_gap_ms: float  # a scheduling gap longer than this is a host overrun


@dataclass(frozen=True)
class NodeReport:
    """What a node ran and measured, at its exit (also written to ``node-<board>.json``).

    The host's figures come from ``hil.running.realtime.runner.DeadlineStats``; the last group is what
    the board itself reports (``Board.report_fields``): only the boards that have them set them.
    """
    kind: ClassVar[str] = "exit"
    board: str
    periods: int
    deadline_misses: int
    skipped_periods: int
    misses_per_10k: float | None
    lateness_p50_ms: float
    lateness_p99_ms: float
    lateness_max_ms: float
    late_wakeups: int
    longest_stall_ms: float
    longest_stall_at_s: float
    longest_gap_ms: float
    longest_gap_at_s: float
    host_overruns: int
    overruns: list[dict[str, float]]  # the first ones: {"at_s", "gap_ms"}
    frames_received: int
    tx_errors: int
    stopped_by: str | None  # the signal that stopped it, if one did
    scheduling: str
    timeout_limit: TimeoutLimitReport | None
    rejected_frames: int
    lost_frames: int
    receive_errors: dict[str, int]
    sent: dict[str, int]  # frames that reached the wire, per message
    journal_errors: int | None
    faults: dict[int, dict[str, Any]]  # per rule index: matched, injected, first_at_s
    gc_collections: int
    dropped_own_frames: int
    cpu_s: float
    cpu_in_loop_s: float
    # the board's own fields
    state: str | None = None  # master: its state machine's state at the end
    fault: str | None = None  # master: its latched fault
    release_time_s: float | None = None  # plant: when it let go (board time)
    fell: bool | None = None  # plant
    fall_time_s: float | None = None  # plant: after release

    def to_json(self) -> dict[str, Any]:
        """As written to node-<board>.json: the board's own fields only where it has them."""
        out = asdict(self)
        for group in BOARD_FIELDS:
            if all(out[name] is None for name in group):
                for name in group:
                    del out[name]
        return out

    @classmethod
    def from_json(cls, payload: dict[str, Any]) -> NodeReport:
        limit = payload.get("timeout_limit")
        faults = {int(k): v for k, v in (payload.get("faults") or {}).items()}
        return cls(**{**payload, "faults": faults,
                      "timeout_limit": TimeoutLimitReport(**limit) if limit else None})


# the boards' own fields, by the board that has them (the master, the plant)
BOARD_FIELDS = (("state", "fault"), ("release_time_s", "fell", "fall_time_s"))
EVENTS: dict[str, type] = {cls.kind: cls for cls in
                           (Ready, Released, Finished, Status, Killed, Joined, NodeReport)}
Event = Ready | Released | Finished | Status | Killed | Joined | NodeReport


@dataclass(frozen=True)
class Garbled:
    """A protocol line that did not parse (a node's bug): kept whole for the error."""
    kind: ClassVar[str] = "garbled"
    line: str


def encode(event: Event) -> str:
    payload = event.to_json() if isinstance(event, NodeReport) else asdict(event)
    return f"{PREFIX} {event.kind} {json.dumps(payload, separators=(',', ':'))}\n"


def decode(line: str) -> Event | Garbled | None:
    """The event of one stdout line; None for a line that is not the protocol's."""
    if not line.startswith(PREFIX + " "):
        return None
    _, kind, text = (line.rstrip("\n").split(" ", 2) + [""])[:3]
    cls = EVENTS.get(kind)
    try:
        payload = json.loads(text)
        if cls is NodeReport:
            return NodeReport.from_json(payload)
        if cls is None or set(payload) != {f.name for f in fields(cls)}:
            return Garbled(line)
        return cls(**payload)
    except (ValueError, TypeError):
        return Garbled(line)


def start_line(epoch: float) -> str:
    return f"start {epoch!r}"


def release_line(t: float) -> str:
    return f"release {t!r}"


def parse_command(line: str) -> tuple[str, float] | None:
    """An orchestrator's line on stdin: ("start", epoch) or ("release", t); None otherwise."""
    parts = line.split()
    if len(parts) == 2 and parts[0] in ("start", "release"):
        try:
            return parts[0], float(parts[1])
        except ValueError:
            return None
    return None
