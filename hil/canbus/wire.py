"""The faults at the wire of a run: which transmissions a bit error destroys, where a babbling
node floods, when the bus is held dominant, each with its random stream (one per rule and
sender, from the run's seed). Lockstep's bus model and a real-time node's controller ask the
same questions of it."""

from __future__ import annotations

import math
import random
from collections.abc import Callable

from hil.faults.record import FaultRecord
from hil.faults.rules import FaultRule, Target


class WireFaults:
    """The plan's rules at the wire, with their random streams (one per rule and sender)."""

    def __init__(self, targets: tuple[Target, ...], dominant: tuple[FaultRule, ...], seed: int,
                 release: Callable[[], float | None],
                 ride_end: Callable[[], float | None] = lambda: None):
        self.seed = seed
        self.bit_errors: list[Target] = []
        self.babbles: list[Target] = []
        self.dominant = tuple(dominant)
        self.release, self.ride_end = release, ride_end  # a window closes with the ride at the latest
        self._rng: dict[tuple[int, str], random.Random] = {}
        self.add(targets)

    def add(self, targets, dominant: tuple[FaultRule, ...] = ()) -> None:
        """More rules at the wire (the live page's, while the run goes)."""
        for t in targets:
            if (t.rule.index, t.board) in self._rng or t.rule.kind not in ("bit_error", "babble"):
                continue
            (self.bit_errors if t.rule.kind == "bit_error" else self.babbles).append(t)
            self._rng[(t.rule.index, t.board)] = random.Random(
                f"{self.seed}:{t.rule.index}:{t.rule.identity}:{t.board}:wire")
        known = {r.index for r in self.dominant}
        self.dominant += tuple(r for r in dominant if r.index not in known)

    def window(self, rule: FaultRule) -> tuple[float, float] | None:
        """Board time a rule's window opens and closes (None before the release it counts from)."""
        release = self.release()
        if rule.start_s is not None and release is None:
            return None
        begins = (release or 0.0) + rule.start_s if rule.start_s is not None else -math.inf
        ends = (release or 0.0) + rule.end_s if rule.end_s is not None and release is not None else math.inf
        ended = self.ride_end()
        return begins, min(ends, ended) if ended is not None else ends

    def bit_error(self, sender: str, frame_id: int, at: float, record: FaultRecord) -> Target | None:
        """The bit_error rule that destroys this transmission, if one draws it."""
        for t in self.bit_errors:
            if t.board != sender or frame_id not in t.frame_ids:
                continue
            window = self.window(t.rule)
            if window is None or not window[0] - 1e-12 <= at < window[1] - 1e-12:
                continue
            record.match(t.rule.index)
            if self._rng[(t.rule.index, t.board)].random() < t.rule.p:
                return t
        return None

    def draw(self, target: Target) -> random.Random:
        return self._rng[(target.rule.index, target.board)]

    def babbles_of(self, board: str) -> list[Target]:
        return [t for t in self.babbles if t.board == board]

    def dominant_at(self, at: float) -> tuple[FaultRule, float, float] | None:
        """The bus_dominant rule whose window holds the bus at ``at``: (rule, begins, ends)."""
        for rule in self.dominant:
            window = self.window(rule)
            if window is not None and window[0] <= at < window[1]:
                return rule, *window
        return None
