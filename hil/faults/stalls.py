"""The stall faults of a run as one schedule, the same in lockstep and in real time.

A stall rule holds a board's periodic task up: from ``start_s`` after release, for
``duration_ms``, the board runs no tick, as a long interrupt or a CPU overload would keep it
from running. It keeps its state and its power; its CAN controller goes on receiving, so its
first tick after the stall gets everything that arrived meanwhile, late. Lockstep leaves out
the ticks due inside the window; a real-time node sleeps through it. Either way the periods it
missed are the fault's doing: on record (``faults.log``), never a deadline miss or a host
overrun.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.errors import ScenarioError
from hil.faults.rules import FaultRule


@dataclass(frozen=True)
class Stall:
    rule: FaultRule
    board: str
    start_s: float  # after release
    duration_s: float

    def window(self, release: float) -> tuple[float, float]:
        """Board time the stall begins and ends."""
        return release + self.start_s, release + self.start_s + self.duration_s

    def action(self) -> str:
        """What faults.log says it did."""
        return f"stall {self.duration_s * 1e3:.3f} ms"


def schedule(rules) -> tuple[Stall, ...]:
    """The stalls of ``rules``, in time order; ScenarioError naming a rule that stalls the plant
    (the world: its time does not stop for a task of ours)."""
    out = []
    for rule in (r for r in rules if r.kind == "stall"):
        if rule.board == "plant":
            raise ScenarioError(f"fault {rule.index} ({rule.text}): the plant is the world, not a "
                                "board's task; stall a board (master, motor-left, motor-right, hmi)")
        out.append(Stall(rule, rule.board, rule.start_s, rule.duration_ms * 1e-3))
    return tuple(sorted(out, key=lambda s: (s.start_s, s.rule.index)))


def holding(stalls: tuple[Stall, ...], board: str, release: float | None, now: float) -> Stall | None:
    """The stall that holds ``board``'s tick at board time ``now`` up, if any (none before
    release: its window counts from it)."""
    if release is None:
        return None
    for stall in stalls:
        if stall.board == board:
            begins, ends = stall.window(release)
            if begins - 1e-9 <= now < ends - 1e-9:
                return stall
    return None
