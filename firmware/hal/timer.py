"""Software timers inside a board's periodic task (heartbeats, displays, timeouts).

Boards never read wall time: the runner hands each ``tick`` the current time of the clock it
drives them with (simulated in lockstep, monotonic in real time), and timers compare against it.
"""

from __future__ import annotations


class Every:
    """True once per interval: ``due(now)`` fires at the first call and then every interval."""

    def __init__(self, interval_s: float):
        if interval_s <= 0:
            raise ValueError("timer interval must be > 0")
        self.interval_s = interval_s
        self._next: float | None = None

    def due(self, now: float) -> bool:
        if self._next is None or now >= self._next - 1e-9:
            # Advance on the grid, not from now, so jitter does not accumulate; skip missed slots.
            self._next = now + self.interval_s if self._next is None else max(
                self._next + self.interval_s, now)
            return True
        return False


class Timeout:
    """Watchdog: ``expired(now)`` when ``kick`` has not been called for longer than limit_s."""

    def __init__(self, limit_s: float):
        self.limit_s = limit_s
        self.last: float | None = None

    def kick(self, now: float) -> None:
        self.last = now

    def expired(self, now: float) -> bool:
        # 1 ns of slack: period multiples on a float clock must not expire at exactly the limit.
        return self.last is not None and now - self.last > self.limit_s + 1e-9

    @property
    def started(self) -> bool:
        return self.last is not None

    def missing(self, now: float, name: str) -> str:
        """The evidence a board logs: ``no NAME for 22 ms, limit 20 ms`` (once expired)."""
        assert self.last is not None, "a timeout never kicked has not expired"
        return f"no {name} for {(now - self.last) * 1e3:.0f} ms, limit {self.limit_s * 1e3:.0f} ms"
