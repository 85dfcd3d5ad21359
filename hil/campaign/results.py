"""results.csv (one row per run), summary.csv (one per cell), the printed table.

results.csv is appended to as runs finish, one flushed row at a time, so an interrupted
campaign keeps every finished run; at the end it is rewritten in matrix order (run index), so
two runs of one campaign give the same file but for the wall-time columns. Values are written
as text once (``cell_text``) and every figure is computed from that text, whether the row came
from a worker just now or from the file of an earlier, interrupted invocation.
"""

from __future__ import annotations

import csv
import math
import os
import statistics
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from hil.campaign.job import COLUMNS, NEVER, WALL_COLUMNS
from hil.campaign.matrix import Matrix
from hil.evidence.verdict import STOPPED

RESULTS_CSV = "results.csv"
SUMMARY_CSV = "summary.csv"
Z_95 = 1.959963984540054  # two-sided 95 % normal quantile
SUMMARY_COLUMNS = ("runs", "falls", "fall_rate", "fall_rate_low", "fall_rate_high",
                   "median_max_abs_pitch_deg", "worst_max_abs_pitch_deg", "median_pitch_rms_deg",
                   "median_push_recovery_s", "median_torque_rms_nm",
                   "median_time_to_detect_s", "median_gap_max_abs_pitch_deg",
                   "worst_gap_max_abs_pitch_deg", "median_abs_gap_pitch_error_deg",
                   "median_gap_back_within_s", "worst_torque_latency_ms", "mean_tx_overruns",
                   "mean_frames_late", "mean_bus_off_events", "stopped", "errors")


def columns(matrix: Matrix) -> list[str]:
    """run, cell, the axes, then the figures; the wall-time columns last."""
    return [*COLUMNS[:2], *matrix.axis_names, *COLUMNS[2:], *WALL_COLUMNS]


def cell_text(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(round(value, 6))
    return str(value)


class ResultsFile:
    """results.csv, opened for appending rows as they come."""

    def __init__(self, path: Path, matrix: Matrix):
        self.path = Path(path)
        self.columns = columns(matrix)

    def readable(self) -> bool:
        """No file yet, or one with this matrix's columns."""
        if not self.path.exists():
            return True
        with open(self.path, newline="", encoding="utf-8") as f:
            return csv.DictReader(f).fieldnames in (None, self.columns)

    def read(self) -> list[dict[str, str]]:
        if not self.path.exists():
            return []
        with open(self.path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames != self.columns:
                return []  # not ours (open_folder refuses that earlier)
            return [row for row in reader if row.get("run", "").isdigit()]

    def rewrite(self, rows: Iterable[dict[str, str]]) -> None:
        """All rows, in run order, replacing the file atomically."""
        tmp = self.path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, self.columns)
            writer.writeheader()
            writer.writerows(sorted(rows, key=lambda r: int(r["run"])))
        os.replace(tmp, self.path)

    def append(self, row: dict[str, str]) -> None:
        with open(self.path, "a", newline="", encoding="utf-8") as f:
            csv.DictWriter(f, self.columns).writerow(row)


def as_text(row: dict, matrix: Matrix) -> dict[str, str]:
    return {c: cell_text(row.get(c)) for c in columns(matrix)}


def wilson(falls: int, runs: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion: sound at 0 and n falls, unlike the
    normal approximation, which is what a handful of seeds per cell needs."""
    if runs == 0:
        return (float("nan"), float("nan"))
    p = falls / runs
    denom = 1 + z * z / runs
    centre = (p + z * z / (2 * runs)) / denom
    half = z * math.sqrt(p * (1 - p) / runs + z * z / (4 * runs * runs)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class Cell:
    values: tuple[tuple[str, str], ...]  # (axis, value as text)
    runs: int  # that ran to their end or fell: what the fall rate counts
    falls: int
    stopped: int  # did not complete (the master never balanced...): neither up nor fallen
    errors: int
    pitches: tuple[float, ...]
    detects: tuple[float, ...]
    # A sensor gap's figures, of the runs that have them: pitch from the gap's start to 1 s
    # after it, |estimate error| at its end, time back within the settling band (None: never).
    gap_pitches: tuple[float, ...] = ()
    gap_errors: tuple[float, ...] = ()
    gap_backs: tuple[float | None, ...] = ()
    # The modelled bus's figures per run (none on the ideal bus): hil.campaign.job.BUS_COLUMNS.
    torque_latencies: tuple[float, ...] = ()
    tx_overruns: tuple[int, ...] = ()
    frames_late: tuple[int, ...] = ()
    bus_offs: tuple[int, ...] = ()
    # The ride's figures (hil.campaign.job.RIDE_COLUMNS), of the runs that have them.
    rms: tuple[float, ...] = ()
    push_recoveries: tuple[float | None, ...] = ()  # None: a push the pitch never settled after
    torque_rms: tuple[float, ...] = ()

    @property
    def worst_torque_latency(self) -> float | None:
        return max(self.torque_latencies, default=None)

    @property
    def bus_troubled(self) -> bool:
        """Whether a frame of the cell waited too long or never went: its table shows why."""
        return any(self.tx_overruns) or any(self.frames_late) or any(self.bus_offs)

    @property
    def fall_rate(self) -> float:
        return self.falls / self.runs if self.runs else float("nan")

    @property
    def interval(self) -> tuple[float, float]:
        return wilson(self.falls, self.runs)

    @property
    def median_pitch(self) -> float | None:
        return _median(self.pitches)

    @property
    def worst_pitch(self) -> float | None:
        return max(self.pitches) if self.pitches else None

    @property
    def median_rms(self) -> float | None:
        return _median(self.rms)

    @property
    def median_push_recovery(self) -> float | None:
        return _median_or_never(self.push_recoveries)

    @property
    def median_torque_rms(self) -> float | None:
        return _median(self.torque_rms)

    @property
    def median_detect(self) -> float | None:
        return _median(self.detects)

    @property
    def median_gap_pitch(self) -> float | None:
        return _median(self.gap_pitches)

    @property
    def worst_gap_pitch(self) -> float | None:
        return max(self.gap_pitches, default=None)

    @property
    def median_gap_error(self) -> float | None:
        return _median(self.gap_errors)

    @property
    def median_gap_back(self) -> float | None:
        """Median time back within the band; a run never back counts as longer than any."""
        return _median_or_never(self.gap_backs)

    def row(self) -> dict[str, str]:
        low, high = self.interval
        figures = {
            "runs": self.runs, "falls": self.falls, "fall_rate": self.fall_rate,
            "fall_rate_low": low, "fall_rate_high": high,
            "median_max_abs_pitch_deg": self.median_pitch, "worst_max_abs_pitch_deg": self.worst_pitch,
            "median_pitch_rms_deg": self.median_rms,
            "median_push_recovery_s": _never_if_none(self.median_push_recovery, self.push_recoveries),
            "median_torque_rms_nm": self.median_torque_rms,
            "median_time_to_detect_s": self.median_detect,
            "median_gap_max_abs_pitch_deg": self.median_gap_pitch,
            "worst_gap_max_abs_pitch_deg": self.worst_gap_pitch,
            "median_abs_gap_pitch_error_deg": self.median_gap_error,
            "median_gap_back_within_s": _never_if_none(self.median_gap_back, self.gap_backs),
            "worst_torque_latency_ms": self.worst_torque_latency,
            "mean_tx_overruns": _mean(self.tx_overruns), "mean_frames_late": _mean(self.frames_late),
            "mean_bus_off_events": _mean(self.bus_offs),
            "stopped": self.stopped, "errors": self.errors,
        }
        return {**dict(self.values), **{k: cell_text(v) for k, v in figures.items()}}


def _never_if_none(median: float | None, times: tuple) -> float | str | None:
    """A median time for summary.csv: "never" where there were times but the median is never
    (empty only where nothing was timed: no push, no gap)."""
    return NEVER if median is None and times else median


def _median(values) -> float | None:
    return statistics.median(values) if values else None


def _median_or_never(values) -> float | None:
    """Median of times where None is never (longer than any); None when the median is never."""
    if not values:
        return None
    ranked = sorted(values, key=lambda v: math.inf if v is None else v)
    n = len(ranked)
    middle = ranked[(n - 1) // 2: n // 2 + 1]
    known = [v for v in middle if v is not None]
    return statistics.fmean(known) if len(known) == len(middle) else None


def _ride_figures(ok: list[dict[str, str]]) -> dict:
    pushed = [r["push_recovery_s"] for r in ok if r.get("push_recovery_s")]  # "": not pushed
    return {"rms": tuple(float(r["pitch_rms_deg"]) for r in ok if r.get("pitch_rms_deg")),
            "push_recoveries": tuple(None if v == NEVER else float(v) for v in pushed),
            "torque_rms": tuple(float(r["torque_rms_nm"]) for r in ok if r.get("torque_rms_nm"))}


def _mean(values) -> float | None:
    return statistics.fmean(values) if values else None


def _gap_figures(ok: list[dict[str, str]]) -> dict:
    gap = [r for r in ok if r.get("gap_max_abs_pitch_deg")]
    return {"gap_pitches": tuple(float(r["gap_max_abs_pitch_deg"]) for r in gap),
            "gap_errors": tuple(abs(float(r["gap_pitch_error_deg"])) for r in gap
                                if r["gap_pitch_error_deg"]),
            "gap_backs": tuple(float(r["gap_back_within_s"]) if r["gap_back_within_s"] else None
                               for r in gap)}


def _bus_figures(ok: list[dict[str, str]]) -> dict:
    bus = [r for r in ok if r.get("tx_overruns")]  # empty on the ideal bus
    return {"torque_latencies": tuple(float(r["torque_latency_max_ms"]) for r in bus
                                      if r["torque_latency_max_ms"]),
            "tx_overruns": tuple(int(r["tx_overruns"]) for r in bus),
            "frames_late": tuple(int(r["frames_late"]) for r in bus),
            "bus_offs": tuple(int(r["bus_off_events"]) for r in bus)}


def cells(matrix: Matrix, rows: list[dict[str, str]]) -> list[Cell]:
    """Per cell of the matrix, in matrix order, what its finished runs say."""
    by_cell: dict[str, list[dict[str, str]]] = {}
    for row in rows:
        by_cell.setdefault(row["cell"], []).append(row)
    out, seen = [], set()
    for run in matrix.runs:
        if run.cell in seen:
            continue
        seen.add(run.cell)
        done = by_cell.get(run.cell, [])
        finished = [r for r in done if not r["error"]]
        ok = [r for r in finished if r["verdict"] != STOPPED]
        out.append(Cell(tuple((k, cell_text(v)) for k, v in run.values), len(ok),
                        sum(r["fell"] == "true" for r in ok), len(finished) - len(ok),
                        len(done) - len(finished),
                        tuple(float(r["max_abs_pitch_deg"]) for r in ok if r["max_abs_pitch_deg"]),
                        tuple(float(r["time_to_detect_s"]) for r in ok if r["time_to_detect_s"]),
                        **_gap_figures(ok), **_bus_figures(ok), **_ride_figures(ok)))
    return out


def write_summary(path: Path, matrix: Matrix, summary: list[Cell]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, [*matrix.axis_names, *SUMMARY_COLUMNS])
        writer.writeheader()
        writer.writerows(c.row() for c in summary)


def longest_survived(matrix: Matrix, summary: list[Cell]) -> dict[tuple[str, str], str | None]:
    """With ``[map] longest``: per map cell (x value, y value), the longest value of that axis
    up to which every run stayed up, the other axes and the seeds pooled; None if even the
    shortest fell, "" if a value up to it has no finished run."""
    axis = matrix.map_longest
    if axis is None:
        return {}
    lengths = [cell_text(v) for v in dict(matrix.axes)[axis]]
    x, y = (list(matrix.map_axes) + ["", ""])[:2]  # "": no such axis, every cell's value ""
    pooled: dict[tuple[str, str], dict[str, list[Cell]]] = {}
    for c in summary:
        values = dict(c.values)
        key = (values.get(x, ""), values.get(y, ""))
        pooled.setdefault(key, {}).setdefault(values[axis], []).append(c)
    out = {}
    for key, by_length in pooled.items():
        best = None
        for length in lengths:
            group = by_length.get(length, [])
            if not group or not all(c.runs for c in group):
                best = best if best is not None else ""
                break
            if any(c.falls for c in group):
                break
            best = length
        out[key] = best
    return out


def onsets(matrix: Matrix, summary: list[Cell]) -> list[str]:
    """Per combination of the other axes, the first value of the map's longest axis (else its
    x axis), in the axis's order, at which the scooter falls (``MASTER_TORQUE_CMD_L: falls from
    fault.p = 0.3 (2 of 5 runs)``) or a run stops (the master never balanced: it does not
    ride), or that it never does up to the last value tried. Where a frame of some cell came
    late or not at all, also the first value with one: the bus's own limit. Empty without an x
    axis."""
    if not matrix.map_axes and matrix.map_longest is None:
        return []
    x = matrix.map_longest or matrix.map_axes[0]
    xs = [cell_text(v) for v in dict(matrix.axes)[x]]
    groups: dict[tuple, dict[str, Cell]] = {}
    for c in summary:
        values = dict(c.values)
        others = tuple((k, v) for k, v in c.values if k != x)
        groups.setdefault(others, {})[values[x]] = c
    bus = any(c.bus_troubled for c in summary)
    lines = []
    for others, by_x in groups.items():
        label = ", ".join(f"{k} = {v}" for k, v in others) or "all cells"
        cells_in_order = [(v, by_x[v]) for v in xs if v in by_x]
        line = f"{label}: {_ride_onset(x, cells_in_order)}"
        if bus:
            line += f"; {_bus_onset(x, cells_in_order)}"
        lines.append(line)
    return lines


def _ride_onset(x: str, cells_in_order: list[tuple[str, Cell]]) -> str:
    # A run that stopped (the master never balanced) did not ride either.
    falling = [(v, c) for v, c in cells_in_order if c.falls or c.stopped]
    if falling:
        v, c = falling[0]
        return (f"falls from {x} = {v} ({c.falls} of {c.runs} runs)" if not c.stopped else
                f"does not ride from {x} = {v} ({c.falls} fell, {c.stopped} stopped of "
                f"{c.runs + c.stopped} runs)")
    tried = [v for v, c in cells_in_order if c.runs]
    return f"never falls up to {x} = {tried[-1]}" if tried else "no finished run"


def _bus_onset(x: str, cells_in_order: list[tuple[str, Cell]]) -> str:
    late = [(v, c) for v, c in cells_in_order if c.bus_troubled or not c.tx_overruns]
    if late:
        v, c = late[0]
        if not c.tx_overruns:
            return f"frames on time: not known from {x} = {v} (no finished run)"
        return (f"frames late from {x} = {v} ({_mean(c.frames_late):.1f} late, "
                f"{_mean(c.tx_overruns):.1f} overruns, {_mean(c.bus_offs):.1f} bus-offs per run)")
    return f"every frame on time up to {x} = {cells_in_order[-1][0]}"
