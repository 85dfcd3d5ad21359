"""A progress bar for long runs on a terminal; plain percentage lines when not on one.

The real-time factor it shows counts from the release (the last update at sim time 0): the
calibration hold and start-up (filterpy's scipy import) before it are not simulation speed.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    def __init__(self, total_s: float, label: str = "", stream: TextIO | None = None,
                 width: int = 30, clock=time.perf_counter):
        self.total_s = max(total_s, 1e-9)
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = self.stream.isatty()
        self.clock = clock
        self._wall0 = clock()
        self._last_draw = 0.0
        self._last_decile = -1

    def update(self, sim_s: float, final: bool = False) -> None:
        now = self.clock()
        if sim_s <= 0.0:
            self._wall0 = now  # still held: the clock of the rate starts at the release
        frac = min(max(sim_s / self.total_s, 0.0), 1.0)
        wall = now - self._wall0
        rate = sim_s / wall if wall > 0 else 0.0
        if self.tty:
            if not final and now - self._last_draw < 0.1:
                return
            filled = int(frac * self.width)
            bar = "#" * filled + "." * (self.width - filled)
            self.stream.write(f"\r{self.label} [{bar}] {sim_s:6.2f}/{self.total_s:.2f} s sim "
                              f"{rate:6.1f}x real time" + ("\n" if final else ""))
            self.stream.flush()
            self._last_draw = now
        else:
            decile = int(frac * 10)
            if decile > self._last_decile or final:
                if not (final and decile == self._last_decile):
                    self.stream.write(f"{self.label} {frac:4.0%} ({sim_s:.2f}/{self.total_s:.2f} s "
                                      f"sim, {rate:.1f}x real time)\n")
                    self.stream.flush()
                self._last_decile = decile
