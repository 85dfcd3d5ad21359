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


class Settling:
    """``settle_time`` one sample at a time: the first time after which |value| stays inside
    the band, from the samples at or after ``from_t`` (None: all). The same figure as
    ``settle_time`` over the whole trace, without holding it."""

    def __init__(self, band: float = SETTLE_BAND_RAD, from_t: float | None = None):
        self.band, self.from_t = band, from_t
        self._first: float | None = None
        self._left_band = False  # some sample was outside
        self._outside_now = False  # the latest sample was outside
        self._back_at: float | None = None  # the first sample after the latest outside one

    def add(self, t: float, value: float) -> None:
        if self.from_t is not None and t < self.from_t:
            return
        if self._first is None:
            self._first = t
        if abs(value) >= self.band:
            self._left_band = self._outside_now = True
            self._back_at = None
        elif self._outside_now:
            self._outside_now = False
            self._back_at = t

    @property
    def time(self) -> float | None:
        if not self._left_band:
            return self._first
        return None if self._outside_now else self._back_at


class GapFigures:
    """What a total sensor gap did, from the states rows: the pitch excursion from the gap's
    start to ``AFTER_GAP_S`` after its end, the estimate's error when the samples return, and
    how long after the gap the pitch takes to be back within the settling band for good."""

    AFTER_GAP_S = 1.0

    def __init__(self, start: float, end: float):
        self.start, self.end = start, end
        self.max_abs_pitch = 0.0
        self.pitch_error_at_end: float | None = None  # theta_hat - theta, last row of the gap
        self._settling = Settling(from_t=end)

    def add(self, t: float, theta: float, theta_hat: float) -> None:
        if t < self.start - 1e-9:
            return
        if t <= self.end + self.AFTER_GAP_S + 1e-9 and abs(theta) > self.max_abs_pitch:
            self.max_abs_pitch = abs(theta)
        if t < self.end - 1e-9:
            self.pitch_error_at_end = theta_hat - theta
        self._settling.add(t, theta)

    @property
    def back_within_s(self) -> float | None:
        settled = self._settling.time
        return None if settled is None else max(settled - self.end, 0.0)

    def summary(self) -> dict:
        err = self.pitch_error_at_end
        return {"start_s": round(self.start, 9), "end_s": round(self.end, 9),
                "max_abs_pitch_deg": math.degrees(self.max_abs_pitch),
                "pitch_error_at_end_deg": math.degrees(err) if err is not None else None,
                "back_within_s": self.back_within_s}


class PitchFigures:
    """The summary's figures of a states trace, row by row (t, theta, C_L, C_R, theta_hat): a
    run of any length holds none of its rows."""

    def __init__(self, push_start: float | None = None, gap: tuple[float, float] | None = None):
        self.n = 0
        self.t_last: float | None = None
        self._sum_sq = 0.0
        self.max_abs_pitch = 0.0
        self.final_abs_pitch: float | None = None
        self.peak_abs_torque = 0.0
        self._torque_sum_sq = 0.0  # of both wheels' torques: C_L^2 + C_R^2
        self.settling = Settling()
        self.push_start = push_start
        self.after_push = Settling(from_t=push_start) if push_start is not None else None
        self.gap = GapFigures(*gap) if gap is not None else None

    def add(self, t: float, theta: float, c_left: float, c_right: float,
            theta_hat: float = math.nan) -> None:
        self.n += 1
        self.t_last = t
        self._sum_sq += theta * theta
        a = abs(theta)
        if a > self.max_abs_pitch:
            self.max_abs_pitch = a
        self.final_abs_pitch = a
        self._torque_sum_sq += c_left * c_left + c_right * c_right
        torque = abs(c_left) + abs(c_right)
        if torque > self.peak_abs_torque:
            self.peak_abs_torque = torque
        self.settling.add(t, theta)
        if self.after_push is not None:
            self.after_push.add(t, theta)
        if self.gap is not None:
            self.gap.add(t, theta, theta_hat)

    @property
    def rms(self) -> float:
        return math.sqrt(self._sum_sq / self.n) if self.n else float("nan")

    @property
    def torque_rms(self) -> float:
        """RMS of one wheel's torque, both wheels pooled: what heats the motors (I^2 R, I ~ C)."""
        return math.sqrt(self._torque_sum_sq / (2 * self.n)) if self.n else float("nan")

    @property
    def push_recovery_s(self) -> float | None:
        """From the first push until |theta| stays within the band (the paper's Fig. 19 sway)."""
        if self.push_start is None or self.after_push is None or self.after_push.time is None:
            return None
        return self.after_push.time - self.push_start
