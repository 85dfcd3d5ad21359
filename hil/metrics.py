"""Figures of merit of a run, computed from its pitch trace (used by tests and summary.json)."""

from __future__ import annotations

import math

import numpy as np

SETTLE_BAND_RAD = math.radians(0.5)


def settle_time(t, theta, band: float = SETTLE_BAND_RAD) -> float | None:
    """First time after which |theta| stays inside the band to the end; None if it never does."""
    t = np.asarray(t)
    outside = np.flatnonzero(np.abs(np.asarray(theta)) >= band)
    if outside.size == 0:
        return float(t[0]) if t.size else None
    last = outside[-1]
    if last == t.size - 1:
        return None
    return float(t[last + 1])


def rms(values) -> float:
    v = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(v * v))) if v.size else float("nan")


def value_at(t, values, when: float) -> float:
    """Sample of values at the first time >= when."""
    t = np.asarray(t)
    i = int(np.searchsorted(t, when - 1e-12))
    return float(np.asarray(values)[min(i, t.size - 1)])


def max_abs_after(t, values, when: float) -> float:
    t = np.asarray(t)
    sel = np.abs(np.asarray(values))[t >= when - 1e-12]
    return float(sel.max()) if sel.size else float("nan")
