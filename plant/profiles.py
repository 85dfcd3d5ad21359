"""Time profiles for scenario inputs (rider lean, handlebar angle)."""

from __future__ import annotations

import bisect
from dataclasses import dataclass


@dataclass(frozen=True)
class Profile:
    """A value over time given by breakpoints ``(t, value)``, sorted by t.

    ``kind="linear"`` interpolates between breakpoints, ``kind="step"`` holds each value until the
    next breakpoint. Before the first breakpoint the first value holds, after the last the last.
    """

    times: tuple[float, ...]
    values: tuple[float, ...]
    kind: str = "linear"

    def __post_init__(self) -> None:
        if len(self.times) != len(self.values) or not self.times:
            raise ValueError("a profile needs one value per time and at least one point")
        if any(b < a for a, b in zip(self.times, self.times[1:])):
            raise ValueError("profile times must be non-decreasing")
        if self.kind not in ("linear", "step"):
            raise ValueError(f"profile kind must be 'linear' or 'step', got {self.kind!r}")

    @classmethod
    def constant(cls, value: float) -> Profile:
        return cls((0.0,), (float(value),))

    @classmethod
    def from_points(cls, points, kind: str = "linear") -> Profile:
        pts = [(float(t), float(v)) for t, v in points]
        return cls(tuple(t for t, _ in pts), tuple(v for _, v in pts), kind)

    def __call__(self, t: float) -> float:
        times, values = self.times, self.values
        if len(times) == 1 or t <= times[0]:
            return values[0]
        if t >= times[-1]:
            return values[-1]
        i = bisect.bisect_right(times, t) - 1
        if self.kind == "step":
            return values[i]
        t0, t1 = times[i], times[i + 1]
        if t1 == t0:
            return values[i + 1]
        return values[i] + (values[i + 1] - values[i]) * (t - t0) / (t1 - t0)

    def then(self, t: float, value: float) -> Profile:
        """This profile up to ``t``, ``value`` from ``t`` on (a step there, whatever the kind:
        a linear profile gets two points at ``t``, so that it does not ramp to the new value)."""
        kept = [(ti, vi) for ti, vi in zip(self.times, self.values) if ti < t]
        if self.kind == "linear" and kept:
            kept.append((t, self(t)))
        return Profile.from_points([*kept, (t, value)], self.kind)
