"""A real-time run's summary: the nodes' reports, the merged bus.log and the plant's states.csv
made into one ``RunSummary`` (``hil.evidence.summary``), the verdict judged on all of it."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

import can_dbc
from firmware.boards.master import MasterReport
from hil.diag import TESTER
from hil.evidence.recorder import frame_counts
from hil.evidence.run_folder import STATES_CSV, logs_dir
from hil.evidence.states import figures_of_states, first_push, sensor_gap
from hil.evidence.summary import BusEvidence, ExternalEvidence, RealtimeEvidence, RunSummary
from hil.evidence.verdict import decide
from hil.faults.record import FAULTS_LOG, Counts, add_counts, merge_logs, summary_of
from hil.faults.rules import BABBLER
from hil.running.realtime.journal import MergeCounts
from hil.running.realtime.protocol import HostFigures, NodeReport, Ready, TimeoutLimitReport
from hil.scenarios.scenario import Scenario
from plant.board import PlantReport

BENCH = "bench"  # the live page's bench node (hil.drive.bench), by its journal's name

COMPLETED = ("scenario complete", "fell")  # stopped_because of a run that ran to its end


@dataclass
class RunRecord:
    """What the orchestrator saw of a run, besides the nodes' reports."""
    out: Path
    scenario: Scenario
    db: Any
    bus: str  # the bus spec, as printed
    bus_timing: str  # what its timing is (hil.transport.spec.timing_of)
    stopped_because: str
    window_s: float | None  # wall time from the start to the stop
    wall_start: float | None  # unix time of the start
    reports: dict[str, NodeReport | None]  # per board process last up (None: no report)
    ready: dict[str, Ready | None]
    exit_status: dict[str, int | None]
    injected: list[dict]  # what the kill faults did
    finished_fell: bool | None  # the plant's own word on a fall, when it finished
    release_time: float | None  # board time: the plant's word, or an external plant's first drive
    tap_undecodable: int | None  # datagrams the tap could not decode (None: no tap opened)
    evidence: MergeCounts | str  # the bus.log merge, or why it failed
    external: dict[str, Any] = field(default_factory=dict)  # name -> its ExternalBoard
    external_report: dict[str, Any] = field(default_factory=dict)
    external_missing: list[str] = field(default_factory=list)
    babbler: tuple[Counts, dict] | None = None  # a babble rule's own node: its counts, its controller
    dtcs: dict[str, list | str] | None = None  # the ECUs' fault memories, read after the ride
    diag: list[dict] = field(default_factory=list)  # the answers to the [[diag]] requests
    tester_sent: dict[str, int] = field(default_factory=dict)  # the run's tester's frames, per message
    bench_sent: dict[str, int] = field(default_factory=dict)  # the live page's bench's, per message


class _ReportsOverruns(Protocol):
    """What ``host_overruns`` reads of a node's report."""
    @property
    def timeout_limit(self) -> TimeoutLimitReport | None: ...

    @property
    def host(self) -> HostFigures: ...


def host_overruns(reports: Mapping[str, _ReportsOverruns | None], release_time_s: float | None,
                  duration_s: float) -> list[dict]:
    """Every scheduling gap the nodes reported as longer than their timeouts allow, the
    longest first, with its time after release (t_s) where the plant said when that was.
    Gaps that began after the scenario's end (nodes shutting down) judge nothing."""
    out = []
    for name, r in reports.items():
        if r is None:
            continue
        limit = r.timeout_limit
        for o in r.host.overruns:
            t = round(o["at_s"] - release_time_s, 4) if release_time_s is not None else None
            if t is not None and t >= duration_s:
                continue
            out.append({"board": name, "gap_ms": o["gap_ms"], "at_s": o["at_s"], "t_s": t,
                        "message": limit.message if limit else None,
                        "timeout_ms": limit.timeout_ms if limit else None})
    return sorted(out, key=lambda o: -o["gap_ms"])


@dataclass(frozen=True)
class _Ending:
    """How the run ended, from the plant's word (or the master's, beside an external plant)."""
    fell: bool
    fall_time_s: float | None
    release_time_s: float | None
    completed: bool


def _ending(run: RunRecord, plant: PlantReport | None, master: MasterReport | None) -> _Ending:
    if "plant" in run.external:  # the physics is the user's: a fall is what our master saw
        return _Ending(master is not None and master.fault == "TILT_LIMIT", None, run.release_time,
                       run.stopped_because in COMPLETED)
    fell = run.finished_fell if run.finished_fell is not None else bool(plant is not None and plant.fell)
    return _Ending(fell, plant.fall_time_s if plant is not None else None,
                   plant.release_time_s if plant is not None else None,
                   run.stopped_because in COMPLETED)


def summarise_realtime(run: RunRecord) -> dict[str, Any]:
    sc, reports = run.scenario, run.reports
    plant, master = _own(reports.get("plant"), PlantReport), _own(reports.get("master"), MasterReport)
    ending = _ending(run, plant, master)
    overruns = host_overruns(reports, ending.release_time_s, sc.duration_s)
    if sc.faults:
        merge_logs(sorted(logs_dir(run.out).glob("faults-*.log")), run.out / FAULTS_LOG)
    names = can_dbc.frame_names(run.db)
    merged = run.evidence if isinstance(run.evidence, MergeCounts) else MergeCounts()
    not_recorded, foreign, from_external = _accounted(run, merged, names)
    window = run.window_s
    figures = figures_of_states(run.out / STATES_CSV, first_push(sc.pushes), sensor_gap(sc.faults))
    plant_report = reports.get("plant")
    plant_periods = plant_report.host.periods if plant_report is not None else 0
    return RunSummary(
        figures,
        # An external board that never came: no firmware was asked anything, a host stall
        # meanwhile judges nothing.
        verdict=decide(ending.completed, ending.fell, [] if run.external_missing else overruns,
                       evidence_complete=not not_recorded and isinstance(run.evidence, MergeCounts)),
        fell=ending.fell, completed=ending.completed, stopped_because=run.stopped_because,
        fall_time_s=ending.fall_time_s, sim_time_s=round(figures.t_last or 0.0, 6),
        release_time_s=ending.release_time_s,
        wall_time_s=round(window, 3) if window else None,
        # simulated time the plant advanced (periods it ran) per wall second: 1.0 unless the
        # plant process skipped periods
        realtime_factor=round(plant_periods * sc.master_config().period_s / window, 3) if window else None,
        master_state=master.state if master is not None else None,
        master_fault=master.fault if master is not None else None,
        rejected_frames=_per_board(reports, lambda r: r.rejected_frames),
        lost_frames=_per_board(reports, lambda r: r.lost_frames),
        receive_errors=_receive_errors(run),
        faults=summary_of(sc.faults, _fault_counts(reports, run.babbler), run.injected),
        injected_faults=run.injected,
        frames_by_message=frame_counts(names, merged.in_bus_log),
        mode="realtime",
        scenario=sc,
        realtime=_evidence(run, overruns, merged, not_recorded, foreign, names),
        external=ExternalEvidence(list(run.external), run.external_report, run.external_missing,
                                  from_external) if run.external else None,
        bus=BusEvidence(run.bus_timing, can_controllers=_controllers(reports, run.babbler)),
        dtcs=run.dtcs,
        diag=run.diag or None,
    ).as_dict()


def _accounted(run: RunRecord, merged: MergeCounts, names: dict[int, str]
               ) -> tuple[dict[str, int], dict[str, int], dict[str, int]]:
    """What a board (or the run's tester) says it put on the wire and bus.log lacks, never
    silently; what bus.log has from elsewhere; and of that, what the external boards sent."""
    sent_by = {n: r.sent for n, r in run.reports.items() if r is not None}
    if run.tester_sent:
        sent_by[TESTER] = run.tester_sent
    if run.bench_sent:
        sent_by[BENCH] = run.bench_sent
    not_recorded, foreign = merged.account(sent_by, names)
    theirs = {m.name for b in run.external.values() for m in (*b.sends, *b.answers)}
    from_external = {m: n for m, n in foreign.items() if m in theirs}
    return not_recorded, {m: n for m, n in foreign.items() if m not in theirs}, from_external


R = TypeVar("R", MasterReport, PlantReport)


def _own(report: NodeReport | None, kind: type[R]) -> R | None:
    """What a board said of itself, when it reported and said that kind of thing."""
    own = report.own if report is not None else None
    return own if isinstance(own, kind) else None


def _evidence(run: RunRecord, overruns: list[dict], merged: MergeCounts, not_recorded: dict[str, int],
              foreign: dict[str, int], names: dict[int, str]) -> RealtimeEvidence:
    reports, window = run.reports, run.window_s
    sent: dict[str, int] = {}
    for counts in [r.sent for r in reports.values() if r is not None] + [run.tester_sent,
                                                                         run.bench_sent]:
        for name, n in counts.items():
            sent[name] = sent.get(name, 0) + n
    return RealtimeEvidence(
        host_overruns=overruns,
        scheduling={n: r.scheduling if r is not None else None for n, r in run.ready.items()},
        deadline_misses=_per_board(reports, lambda r: r.host.deadline_misses),
        lateness_ms={n: _lateness(r) for n, r in reports.items()},
        longest_gap_ms=_per_board(reports, lambda r: r.host.longest_gap_ms),
        periods=_per_board(reports, lambda r: r.host.periods),
        tx_errors=_per_board(reports, lambda r: r.host.tx_errors),
        exit_status=run.exit_status,
        frames_sent_by_message=sent,
        frames_not_recorded=not_recorded,
        frames_from_elsewhere=foreign,
        frames_missed_by_tap=frame_counts(names, merged.tap_missed),
        bus_log_error=None if isinstance(run.evidence, MergeCounts) else run.evidence,
        journal_errors={n: r.journal_errors if r is not None else None for n, r in reports.items()},
        frame_window_s=round(window, 3) if window else None,
        recording_started_unix=run.wall_start,
        bus=run.bus,
    )


def _receive_errors(run: RunRecord) -> dict[str, dict[str, int] | None]:
    out = _per_board(run.reports, lambda r: r.receive_errors)
    if run.tap_undecodable is not None:  # what the recorder's own handle could not decode
        out["recorder"] = {"undecodable": run.tap_undecodable}
    return out


def _fault_counts(reports: Mapping[str, NodeReport | None],
                  babbler: tuple[Counts, dict] | None) -> Counts:
    counts: Counts = {}
    for r in reports.values():
        if r is not None:
            add_counts(counts, r.faults)
    if babbler is not None:
        add_counts(counts, babbler[0])
    return counts


def _controllers(reports: Mapping[str, NodeReport | None],
                 babbler: tuple[Counts, dict] | None) -> dict[str, dict] | None:
    """Every emulated controller's figures: the boards', and a babble rule's own node's."""
    out = {n: r.can_controller for n, r in reports.items() if r is not None and r.can_controller}
    if babbler is not None:
        out[BABBLER] = babbler[1]
    return out or None


def _lateness(r: NodeReport | None) -> dict[str, float | None]:
    if r is None:
        return {"p50": None, "p99": None, "max": None}
    host = r.host
    return {"p50": host.lateness_p50_ms, "p99": host.lateness_p99_ms, "max": host.lateness_max_ms}


T = TypeVar("T")


def _per_board(reports: Mapping[str, NodeReport | None], get: Callable[[NodeReport], T]
               ) -> dict[str, T | None]:
    """One figure of every board's report; None for a board that did not report (killed)."""
    return {n: get(r) if r is not None else None for n, r in reports.items()}
