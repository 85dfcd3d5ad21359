"""states.csv: the plant's truth and the master's estimates per control period, and the
summary's figures of merit read from it.

The plant board writes one row per period (``plant.board.STATE_COLUMNS``), floats in repr()
form, so one seed gives the same bytes; in lockstep the rows also feed the figures as they go
by (``hil.evidence.recorder.RunRecorder``), in real time the figures are read back from the file
the plant's process wrote (``figures_of_states``).
"""

from __future__ import annotations

import operator
from collections.abc import Iterator
from pathlib import Path

from hil.evidence import metrics
from plant.board import STATE_COLUMNS

SENSOR_MESSAGE = "PLANT_SENSORS"


class StatesWriter:
    """states.csv: one row per control period, floats in repr() form (exact, deterministic)."""

    def __init__(self, path: Path):
        self._file = open(path, "w", encoding="ascii", newline="")
        self._file.write(",".join(STATE_COLUMNS) + "\n")

    def write(self, row: tuple) -> None:
        self._file.write(",".join(map(repr, row)) + "\n")

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def iter_states(path: Path) -> Iterator[tuple]:
    """Rows of a states.csv (as floats), one at a time."""
    with open(path, encoding="ascii") as f:
        next(f, None)
        for line in f:
            if line.strip():
                yield tuple(float(v) for v in line.split(","))


def read_states(path: Path) -> list[tuple]:
    """Rows of a states.csv (as floats), e.g. the one a real-time plant process wrote."""
    return list(iter_states(path))


# What PitchFigures.add takes of a states row.
figure_values = operator.itemgetter(*(STATE_COLUMNS.index(c)
                                      for c in ("t", "theta", "C_L", "C_R", "theta_hat")))


def figures_of_states(path: Path, push_start: float | None = None,
                      gap: tuple[float, float] | None = None) -> metrics.PitchFigures:
    """The summary's figures of a states.csv written by another process, read line by line."""
    figures = metrics.PitchFigures(push_start, gap)
    if Path(path).exists():
        for row in iter_states(path):
            figures.add(*figure_values(row))
    return figures


def first_push(pushes) -> float | None:
    """When the first push starts: where push recovery counts from."""
    return min((p.t_start for p in pushes), default=None)


def sensor_gap(faults) -> tuple[float, float] | None:
    """The window of the first total PLANT_SENSORS gap among the fault rules (a drop of every
    frame, start and end given): what the summary's ``sensor_gap`` figures are about."""
    for rule in faults:
        if (rule.kind == "drop" and rule.message == SENSOR_MESSAGE and rule.p == 1.0
                and rule.burst is None and not rule.gilbert_elliott
                and rule.start_s is not None and rule.end_s is not None):
            return (rule.start_s, rule.end_s)
    return None
