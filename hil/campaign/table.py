"""The campaign's table for the terminal: one row per cell, the columns its figures need."""

from __future__ import annotations

import statistics

from hil.campaign.matrix import Matrix
from hil.campaign.results import Cell, cell_text, longest_survived


def format_table(matrix: Matrix, summary: list[Cell]) -> str:
    """The per-cell table for the terminal; with a sensor gap, its figures too, and the bus's
    where a frame of some cell waited past its deadline, was overrun or lost to a bus-off."""
    gaps = any(c.gap_pitches for c in summary)
    bus = any(c.bus_troubled for c in summary)
    ride = matrix.varies_controller
    pushes = ride and any(c.push_recoveries for c in summary)
    head = [*matrix.axis_names, "runs", "falls", "fall rate [95 % CI]", "max|theta| med/worst deg"]
    if ride:
        head += ["RMS med deg", *(["push settle med s"] if pushes else []), "torque RMS med N m"]
    head += ["detect med s"]
    if gaps:
        head += ["gap max|theta| med/worst deg", "gap |error| med deg", "back med s"]
    if bus:
        head += ["torque lat. max ms", "overruns/run", "late/run", "bus-offs/run"]
    head += ["stopped", "errors"]
    body = []
    for c in summary:
        low, high = c.interval
        rate = (f"{c.fall_rate:4.0%} [{low:.0%}-{high:.0%}]" if c.runs else "-")
        row = [v for _, v in c.values] + [str(c.runs), str(c.falls), rate,
                                          _pair(c.median_pitch, c.worst_pitch)]
        if ride:
            settle = c.median_push_recovery
            row += [_num(c.median_rms, 3)]
            if pushes:
                row += [_num(settle, 2) if settle is not None else ("never" if c.push_recoveries else "-")]
            row += [_num(c.median_torque_rms, 2)]
        row += [_num(c.median_detect, 3)]
        if gaps:
            back = c.median_gap_back
            row += [_pair(c.median_gap_pitch, c.worst_gap_pitch), _num(c.median_gap_error, 2),
                    _num(back, 3) if back is not None else ("never" if c.gap_backs else "-")]
        if bus:
            row += [_num(c.worst_torque_latency, 3), _num(_mean(c.tx_overruns), 1),
                    _num(_mean(c.frames_late), 1), _num(_mean(c.bus_offs), 1)]
        body.append(row + [str(c.stopped), str(c.errors)])
    return _table(head, body)


def format_quiet_bus(summary: list[Cell]) -> str | None:
    """One line for a campaign whose table leaves the bus out because nothing went wrong on it."""
    worst = max((t for c in summary for t in c.torque_latencies), default=None)
    if worst is None or any(c.bus_troubled for c in summary):
        return None
    return ("bus: no transmit overrun, no frame past its deadline, no bus-off in any cell; "
            f"torque commands on the bus within {worst:.3f} ms")


def format_longest(matrix: Matrix, summary: list[Cell]) -> str:
    """``longest_survived`` as a table: the map's y axis down, its x axis across."""
    table = longest_survived(matrix, summary)
    if not table:
        return ""
    x, y = (list(matrix.map_axes) + [None, None])[:2]
    xs = [cell_text(v) for v in dict(matrix.axes)[x]] if x else [""]
    ys = [cell_text(v) for v in dict(matrix.axes)[y]] if y else [""]
    pooled = [a for a in matrix.axis_names if a not in (*matrix.map_axes, matrix.map_longest)]
    head = [f"{y or ''} \\ {x or ''}".strip(), *xs]
    body = [[v, *[_longest_text(table.get((u, v))) for u in xs]] for v in ys]
    return (f"longest {matrix.map_longest} survived in every run"
            + (f" (pooled over {', '.join(pooled)} and seeds)" if pooled else " (all seeds)")
            + ":\n" + _table(head, body))


def _longest_text(value: str | None) -> str:
    return "none" if value is None else value or "-"


def _num(value: float | None, places: int) -> str:
    return "-" if value is None else f"{value:.{places}f}"


def _pair(median: float | None, worst: float | None) -> str:
    return "-" if median is None else f"{median:.2f} / {worst:.2f}"


def _table(head: list[str], body: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [head, *body]) for i in range(len(head))]
    lines = ["  ".join(v.ljust(w) for v, w in zip(r, widths)).rstrip() for r in [head, *body]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _mean(values) -> float | None:
    return statistics.fmean(values) if values else None
