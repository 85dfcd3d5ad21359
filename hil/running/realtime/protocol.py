"""The lines a supervised node and the orchestrator exchange, typed.

A node writes one line per event on its stdout, ``@escooter KIND {json}``; everything else it
prints is ignored. The orchestrator writes on the node's stdin first ``plan DATA`` (the run's
``RunPlan``, pickled and base64-encoded: the node runs on the plan the orchestrator checked, not
on text to parse again), then ``start EPOCH`` (once), ``release T`` (the plant's release,
board time) and, in a run driven from the live page, ``faults DATA`` (the fault plan with the
rules the page added, pickled like the plan). Each event is a dataclass here; ``encode`` and
``decode`` (and ``plan_line``, ``read_plan``, ``faults_line``) are the only places that know the
wire spelling, so a field read on one side was written on the other.
"""

from __future__ import annotations

import base64
import json
import pickle
from dataclasses import asdict, dataclass, fields
from typing import IO, TYPE_CHECKING, Any, ClassVar

from firmware.boards.master import MasterReport
from plant.board import PlantReport

if TYPE_CHECKING:
    from hil.faults.plan import FaultPlan
    from hil.running.plan import RunPlan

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
    can_state: str | None  # its emulated CAN controller's: "error-active (TEC 0, REC 0)"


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
class HostFigures:
    """What a node measured of its host (``hil.running.realtime.runner.DeadlineStats``)."""
    periods: int
    deadline_misses: int
    skipped_periods: int
    misses_per_10k: float | None
    lateness_p50_ms: float
    lateness_p99_ms: float
    lateness_max_ms: float
    late_wakeups: int  # releases more than half a period late
    longest_stall_ms: float
    longest_stall_at_s: float
    longest_gap_ms: float
    longest_gap_at_s: float
    host_overruns: int
    overruns: list[dict[str, float]]  # the first ones: {"at_s", "gap_ms"}
    frames_received: int
    tx_errors: int


# What a board says of itself (``Board.report``): the boards that have something to say.
BoardReport = MasterReport | PlantReport
BOARD_REPORTS: tuple[type[MasterReport] | type[PlantReport], ...] = (MasterReport, PlantReport)


@dataclass(frozen=True)
class NodeReport:
    """What a node ran and measured, at its exit (also written to ``node-<board>.json``, one
    flat object): its host's figures, the node's own counts, and what its board says of itself
    (``own``: None for a board with nothing to say)."""
    kind: ClassVar[str] = "exit"
    board: str
    host: HostFigures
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
    can_controller: dict[str, Any] | None = None  # its emulated controller's figures (none on can0)
    own: BoardReport | None = None

    def to_json(self) -> dict[str, Any]:
        """As written to node-<board>.json: the parts' fields side by side."""
        node = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _PARTS}
        limit = self.timeout_limit
        node["timeout_limit"] = asdict(limit) if limit is not None else None
        host = asdict(self.host)
        return {"board": node.pop("board"), **host, **node,
                **(asdict(self.own) if self.own is not None else {})}

    @classmethod
    def from_json(cls, payload: dict[str, Any]) -> NodeReport:
        host = {f.name for f in fields(HostFigures)}
        mine = {f.name for f in fields(cls)} - set(_PARTS)
        rest = set(payload) - host - mine
        own = next((c(**{k: payload[k] for k in rest}) for c in BOARD_REPORTS
                    if rest and {f.name for f in fields(c)} == rest), None)
        if rest and own is None:
            raise TypeError(f"fields no part of a node's report has: {sorted(rest)}")
        limit = payload.get("timeout_limit")
        values = {k: payload[k] for k in mine}
        values["faults"] = {int(k): v for k, v in (payload.get("faults") or {}).items()}
        values["timeout_limit"] = TimeoutLimitReport(**limit) if limit else None
        return cls(host=HostFigures(**{k: payload[k] for k in host}), own=own, **values)


_PARTS = ("host", "own")  # NodeReport's fields that are parts of their own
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
    except (ValueError, TypeError, KeyError):
        return Garbled(line)


def plan_line(plan: RunPlan) -> str:
    return "plan " + base64.b64encode(pickle.dumps(plan)).decode("ascii")


def read_plan(stream: IO[str]) -> RunPlan:
    """The plan a supervised node is started with: the first line on its stdin."""
    line = stream.readline()
    word, _, data = line.strip().partition(" ")
    if word != "plan" or not data:
        raise ValueError(f"a supervised node expects its plan first on stdin, not {line[:60]!r}")
    return pickle.loads(base64.b64decode(data))


def start_line(epoch: float) -> str:
    return f"start {epoch!r}"


def release_line(t: float) -> str:
    return f"release {t!r}"


def faults_line(faults: FaultPlan) -> str:
    """The run's fault plan again, with the rules the live page added (pickled, as the plan)."""
    return "faults " + base64.b64encode(pickle.dumps(faults)).decode("ascii")


def parse_command(line: str) -> tuple[str, float] | tuple[str, FaultPlan] | None:
    """An orchestrator's line on stdin: ("start", epoch), ("release", t) or ("faults",
    FaultPlan); None otherwise."""
    word, _, data = line.strip().partition(" ")
    if word == "faults" and data:
        return "faults", pickle.loads(base64.b64decode(data))
    parts = line.split()
    if len(parts) == 2 and parts[0] in ("start", "release"):
        try:
            return parts[0], float(parts[1])
        except ValueError:
            return None
    return None
