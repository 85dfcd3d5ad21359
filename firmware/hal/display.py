"""The HMI slave's graphic screen, emulated: a live terminal view or plain log lines."""

from __future__ import annotations

import sys
from typing import TextIO


class Display:
    """What the HMI draws on. ``show`` gets the whole screen content each refresh."""

    def show(self, now: float, lines: list[str], changed: bool) -> None:
        raise NotImplementedError


class TerminalDisplay(Display):
    """Redraws in place with ANSI cursor movement (interactive terminals)."""

    def __init__(self, stream: TextIO | None = None):
        self.stream = stream or sys.stdout
        self._height = 0

    def show(self, now: float, lines: list[str], changed: bool) -> None:
        out = self.stream
        if self._height:
            out.write(f"\x1b[{self._height}F")
        for line in lines:
            out.write("\x1b[2K" + line + "\n")
        out.flush()
        self._height = len(lines)


class LogDisplay(Display):
    """One line per state change, and one per ``interval_s`` otherwise (logs, files, CI)."""

    def __init__(self, stream: TextIO | None = None, interval_s: float = 1.0):
        self.stream = stream or sys.stdout
        self.interval_s = interval_s
        self._next = 0.0

    def show(self, now: float, lines: list[str], changed: bool) -> None:
        if changed or now >= self._next - 1e-9:
            self.stream.write(f"[{now:9.3f}] " + " | ".join(lines) + "\n")
            self.stream.flush()
            self._next = now + self.interval_s


class NullDisplay(Display):
    def show(self, now: float, lines: list[str], changed: bool) -> None:
        pass
