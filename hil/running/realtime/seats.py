"""The user's own boards in their seats (``run --external BOARD``), as the run sees them.

The tap feeds ``ExternalWatch`` (``hil.running.realtime.external``) every frame; this is what the orchestrator
asks of it: have they all joined (their first valid frame), when did an external plant let go
(its first gates-on drive frame), and has one gone silent (which stops the run, named as its
doing)?
"""

from __future__ import annotations

import time
from collections.abc import Callable

from hil.errors import RunError
from hil.running.realtime.external import ExternalBoard, ExternalWatch


class ExternalSeats:
    def __init__(self, boards: dict[str, ExternalBoard], timeout_s: float, db):
        self.boards = boards
        self.timeout_s = timeout_s
        self.watch = ExternalWatch(boards, "plant" in boards, db)
        self.joined_at: float | None = None  # monotonic: every external board sent a valid frame
        self.missing: list[str] = []  # never came within the timeout

    @property
    def plant(self) -> bool:
        """The physics is the user's."""
        return "plant" in self.boards

    def wait_joined(self, meanwhile: Callable[[], None]) -> None:
        """Until every external board's first valid frame (the others are running: a board
        may wait for their frames before it sends), calling ``meanwhile`` (the run's own
        supervision); past the timeout, the run stops."""
        deadline = time.monotonic() + self.timeout_s
        while self.watch.missing():
            meanwhile()
            if time.monotonic() > deadline:
                self.missing = self.watch.missing()
                raise RunError(self.watch.never_came(self.timeout_s))
        self.joined_at = time.monotonic()

    def release_time(self, wall_start: float) -> float | None:
        """An external plant's release, board time: its first gates-on drive frame."""
        if self.plant and self.watch.release_at:
            return round(self.watch.release_at - wall_start, 6)
        return None

    def check_silence(self, wall_start: float, release_time: float | None) -> None:
        silent = self.watch.silent()
        if silent is None:
            return
        board, last = silent
        limit = self.boards[board].silence_s
        raise RunError(f"the external {board} went silent at t = "
                       f"{_after_release(last - wall_start, release_time)}: no valid frame for over "
                       f"{limit * 1e3:g} ms, the longest timeout on its frames (its doing, not the "
                       "emulator's)")

    def quiet(self) -> bool:
        return self.watch.quiet()

    def heard_up_to(self, wall: float) -> bool:
        """Whether the tap has heard a frame sent at ``wall`` or later (from anyone)."""
        return self.watch.newest >= wall

    def report(self, wall_start: float | None) -> dict:
        return self.watch.report(wall_start)


def _after_release(board_time: float, release_time: float | None) -> str:
    """A board time as the summary's t (after release), or before release."""
    if release_time is None or board_time < release_time:
        return f"{board_time:.3f} s after the start (before release)"
    return f"{board_time - release_time:.3f} s"
