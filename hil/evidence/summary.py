"""summary.json, typed: one ``RunSummary`` that lockstep and real time both build.

Both modes fill the same core (the figures of merit, the verdict, how the run ended, what the
master and the fault rules did, the frames per message); real time adds what it measured of
the host and of its recording (``RealtimeEvidence``), lockstep the simulated time it ran
(``total_sim_time_s``), a run with an external board what that board did. ``as_dict`` lays
them out in one fixed key order, the one summary.json has always had.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from hil.evidence import metrics
from hil.evidence.run_folder import SUMMARY_JSON

KEY_ORDER = (
    "fell", "max_abs_pitch_rad", "final_abs_pitch_rad", "settle_time_s", "pitch_rms_deg",
    "peak_abs_torque_nm", "torque_rms_nm", "push_recovery_s", "sensor_gap",
    "verdict", "completed", "stopped_because", "fall_time_s", "host_overruns", "sim_time_s",
    "total_sim_time_s", "release_time_s", "wall_time_s", "realtime_factor", "master_state",
    "master_fault", "scheduling", "deadline_misses", "lateness_ms", "longest_gap_ms", "periods",
    "rejected_frames", "lost_frames", "receive_errors", "tx_errors", "exit_status", "faults",
    "injected_faults", "frames_by_message", "frames_sent_by_message", "frames_not_recorded",
    "frames_from_elsewhere", "frames_missed_by_tap", "bus_log_error", "journal_errors",
    "frame_window_s", "recording_started_unix", "mode", "bus", "bus_model", "tx_overruns",
    "frames_late", "response_time_ms", "can_controllers", "dtcs", "dtc_read_s", "diag", "seed", "scenario",
    "control_rate_hz", "paper", "external", "external_boards", "external_missing",
    "frames_from_external",
)


@dataclass
class RealtimeEvidence:
    """What a real-time run measured of the host and of its recording, per board."""
    host_overruns: list[dict]  # longest first (``host_overruns``)
    scheduling: dict[str, str | None]
    deadline_misses: dict[str, int | None]
    lateness_ms: dict[str, dict[str, float | None]]  # p50, p99, max
    longest_gap_ms: dict[str, float | None]
    periods: dict[str, int | None]
    tx_errors: dict[str, int | None]
    exit_status: dict[str, int | None]
    frames_sent_by_message: dict[str, int]
    frames_not_recorded: dict[str, int]  # sent by a board, missing from bus.log
    frames_from_elsewhere: dict[str, int]  # in bus.log, sent by no board of ours
    frames_missed_by_tap: dict[str, int]
    bus_log_error: str | None
    journal_errors: dict[str, int | None]
    frame_window_s: float | None
    recording_started_unix: float | None
    bus: str


@dataclass
class BusEvidence:
    """What the bus did: lockstep's modelled CAN bus (``hil.canbus``), or what a real-time run's
    transport is."""
    bus_model: str
    tx_overruns: dict[str, int] | None = None  # per message: an instance replaced before it went out
    frames_late: dict[str, int] | None = None  # per message: end of frame past its deadline
    response_time_ms: dict[str, dict[str, float]] | None = None  # per message: max, p99
    can_controllers: dict[str, dict[str, Any]] | None = None  # per board: its controller's figures


@dataclass
class ExternalEvidence:
    """A run with the user's own board in a seat (``hil.running.realtime.external``)."""
    external: list[str]
    external_boards: dict[str, Any]
    external_missing: list[str]  # never came within --external-timeout
    frames_from_external: dict[str, int]


@dataclass
class RunSummary:
    figures: metrics.PitchFigures
    verdict: str
    fell: bool
    completed: bool
    stopped_because: str
    fall_time_s: float | None
    sim_time_s: float
    release_time_s: float | None
    wall_time_s: float | None
    realtime_factor: float | None
    master_state: str | None
    master_fault: str | None
    rejected_frames: dict[str, int | None]
    lost_frames: dict[str, int | None]
    receive_errors: dict[str, dict[str, int] | None]
    faults: list[dict]  # each rule as written, with what it did (hil.faults.record.summary_of)
    injected_faults: list[dict]  # what the kill faults did, when
    frames_by_message: dict[str, int]
    mode: str  # "lockstep" or "realtime"
    scenario: Any  # hil.scenarios.scenario.Scenario
    total_sim_time_s: float | None = None  # lockstep: the simulated time, calibration included
    realtime: RealtimeEvidence | None = None
    external: ExternalEvidence | None = None
    bus: BusEvidence | None = None
    # each ECU's fault memory as a tester read it through UDS at the end (a board that did not
    # answer: why), and the answers to the scenario's [[diag]] requests
    dtcs: dict[str, list | str] | None = None
    dtc_read_s: float | None = None  # how long the read took, after the ride (bus.log has it)
    diag: list[dict] | None = None

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {**_figures(self.figures)}
        for name in ("verdict", "completed", "stopped_because", "fall_time_s", "sim_time_s",
                     "release_time_s", "wall_time_s", "realtime_factor", "master_state",
                     "master_fault", "rejected_frames", "lost_frames", "receive_errors", "faults",
                     "injected_faults", "frames_by_message", "mode"):
            d[name] = getattr(self, name)
        d["fell"] = bool(self.fell)
        if self.total_sim_time_s is not None:
            d["total_sim_time_s"] = self.total_sim_time_s
        sc = self.scenario
        d.update(seed=sc.seed, scenario=sc.title, control_rate_hz=sc.control_rate_hz)
        if sc.paper:
            d["paper"] = sc.paper
        for group in (self.realtime, self.external):
            if group is not None:
                d.update(asdict(group))
        for name in ("dtcs", "dtc_read_s", "diag"):
            if getattr(self, name) is not None:
                d[name] = getattr(self, name)
        if self.bus is not None:  # what a bus without a model cannot say, it does not
            d.update({k: v for k, v in asdict(self.bus).items() if v is not None})
        unknown = set(d) - set(KEY_ORDER)
        if unknown:
            raise ValueError(f"summary keys without a place in KEY_ORDER: {sorted(unknown)}")
        return {k: d[k] for k in KEY_ORDER if k in d}


def _figures(figures: metrics.PitchFigures) -> dict[str, Any]:
    """Figures of merit of the released part of a run (t = 0 at release)."""
    have = figures.n > 0
    out: dict[str, Any] = {
        "max_abs_pitch_rad": figures.max_abs_pitch if have else None,
        "final_abs_pitch_rad": figures.final_abs_pitch if have else None,
        "settle_time_s": figures.settling.time if have else None,
        "pitch_rms_deg": math.degrees(figures.rms) if have else None,
        "peak_abs_torque_nm": figures.peak_abs_torque if have else None,
        "torque_rms_nm": figures.torque_rms if have else None,
        "push_recovery_s": figures.push_recovery_s,
    }
    if figures.gap is not None:
        out["sensor_gap"] = figures.gap.summary() if have else None
    return out


def receive_errors(stats, transport: dict | None = None) -> dict[str, int]:
    """What a board received but could not use, by kind: datagrams that were no CAN frame and
    IDs not in the DBC (seen by the transport edge), frames of a DBC message with the wrong
    length or that cantools cannot decode, and decoded values the firmware rejects (counted by
    the CAN port and the board)."""
    transport = transport or {}
    return {"undecodable": transport.get("undecodable", 0) + stats.undecodable,
            "unknown_id": transport.get("unknown_id", 0),
            "wrong_dlc": stats.wrong_dlc, "bad_value": stats.bad_values}


def write_summary(out_dir: Path, summary: dict) -> Path:
    path = Path(out_dir) / SUMMARY_JSON
    path.write_text(json.dumps(summary, indent=2, sort_keys=False) + "\n", encoding="utf-8")
    return path


def format_table(summary: dict) -> str:
    """The summary as a short two-column table for the terminal."""
    def show(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        if v is None:
            return "-"
        if isinstance(v, dict):  # per-kind counts of one board: only what happened
            nonzero = {k: n for k, n in v.items() if n}
            return "0" if not nonzero else "(" + " ".join(f"{k}={show(n)}" for k, n in nonzero.items()) + ")"
        return str(v)

    rows = []
    for key, value in summary.items():
        if key == "dtcs" and isinstance(value, dict):
            rows.append((key, ", ".join(f"{board}={_dtcs_shown(held)}" for board, held in value.items())))
        elif key == "diag" and isinstance(value, list):
            rows.append((key, "; ".join(f"{d['t_s']:g} s {d['board']} {d['request']}: {d.get('response')}"
                                        for d in value)))
        elif isinstance(value, dict):
            if key == "frames_by_message":
                total = sum(value.values())
                rows.append((key, f"{total} frames in {len(value)} messages"))
            elif key in ("frames_sent_by_message", "frames_not_recorded", "frames_from_elsewhere",
                         "frames_missed_by_tap"):
                rows.append((key, f"{sum(value.values())} frames"))
            else:
                rows.append((key, ", ".join(f"{k}={show(v)}" for k, v in value.items())))
        elif isinstance(value, list) and key == "host_overruns":
            rows.append((key, f"{len(value)}" + (f" (longest: {value[0]['board']} "
                                                f"{value[0]['gap_ms']:.1f} ms)" if value else "")))
        else:
            rows.append((key, show(value)))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def _dtcs_shown(held: list | str) -> str:
    """An ECU's DTCs for the terminal: code, name and confirmed; a board that did not answer, why."""
    if isinstance(held, str):
        return f"({held})"
    if not held:
        return "none"
    return " ".join(f"{d['dtc']}:{d['name']}{'(confirmed)' if d['confirmed'] else ''}" for d in held)
