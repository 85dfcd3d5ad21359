"""``FaultPlan``: a run's fault rules, checked once, and the one place a board's bus gets its
fault layer.

``build`` checks every rule against the DBC and places it (``rules.resolve``: per board and
direction, the frame IDs it looks at), refuses a rule that needs control of a board the run
does not emulate (``--external``: its power, what it sends, what it receives inside it), and
lays the kill and stall rules out as schedules (``hil.faults.kills``, ``hil.faults.stalls``).
Lockstep, the orchestrator and every real-time node take the plan as built: nobody places a
rule again. ``layer`` stacks the ``FaultBus`` on a board's bus where a rule acts at that board,
in both modes; elsewhere the bus is the board's own.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

from hil.errors import ScenarioError
from hil.faults import kills, stalls
from hil.faults.bus import FaultBus
from hil.faults.record import FaultRecord
from hil.faults.rules import WIRE_KINDS, FaultRule, Target, resolve


@dataclass(frozen=True)
class FaultPlan:
    rules: tuple[FaultRule, ...]
    seed: int  # every rule's random stream is drawn from it (and the rule)
    targets: tuple[Target, ...]  # the frame rules, placed at the boards' edges
    outages: tuple[kills.Outage, ...]  # the kill rules, in time order
    stalls: tuple[stalls.Stall, ...]  # the stall rules, in time order
    wire: tuple[Target, ...] = ()  # bit errors at their senders, babble at its node
    dominant: tuple[FaultRule, ...] = ()  # a stuck bus: the whole bus's

    @classmethod
    def build(cls, rules: Iterable[FaultRule], seed: int, db, boards: dict[str, str],
              external: Iterable[str] = ()) -> FaultPlan:
        """The rules placed on ``db``'s boards (``boards``: CLI name -> DBC node); a rule that
        does not fit, or that needs control of an ``external`` board, is a ``ScenarioError``
        naming it."""
        rules = tuple(rules)
        placed = tuple(resolve(rules, db, boards))
        _refuse_control(rules, placed, set(external))
        return cls(rules, seed, tuple(t for t in placed if t.rule.kind not in WIRE_KINDS),
                   kills.schedule(rules), stalls.schedule(rules),
                   tuple(t for t in placed if t.rule.kind in WIRE_KINDS),
                   tuple(r for r in rules if r.kind == "bus_dominant"))

    def at(self, board: str) -> tuple[Target, ...]:
        """The frame rules that act at ``board`` (as receiver or sender)."""
        return tuple(t for t in self.targets if t.board == board)

    def acts_at(self, board: str) -> bool:
        """Whether anything of the plan happens at ``board`` (a record is kept there)."""
        return (bool(self.at(board)) or any(s.board == board for s in self.stalls)
                or any(t.board == board for t in self.wire))

    def babbled_ids(self) -> frozenset[int]:
        """The IDs babble rules flood (some of them in no DBC)."""
        return frozenset(i for t in self.wire if t.rule.kind == "babble" for i in t.frame_ids)

    def layer(self, bus: can.BusABC, board: str, db, clock: Callable[[], float],
              release: Callable[[], float | None], record: FaultRecord,
              ride_end: Callable[[], float | None] = lambda: None, live: bool = False) -> can.BusABC:
        """``bus`` with the fault layer on it where a frame rule acts at ``board``, or on every
        board when ``live`` (rules may come later: ``FaultBus.add``); else ``bus``.
        ``clock`` is the board's time, ``release`` the scenario's (board time, None before),
        ``ride_end`` when the ride ended (None: not yet), which closes every rule's window."""
        mine = self.at(board)
        if not mine and not live:
            return bus
        return FaultBus(bus, board, list(mine), self.seed, db, clock=clock, release=release,
                        record=record, ride_end=ride_end)


def _refuse_control(rules: tuple[FaultRule, ...], targets: tuple[Target, ...],
                    external: set[str]) -> None:
    """A rule that needs control of an external board (kill, stall or silence it, act on what
    it sends or receives inside it) is refused in one line; rules at emulated receivers stay."""
    if not external:
        return
    for rule in rules:
        if rule.kind in ("kill", "stall") and rule.board in external:
            what = "cut its power" if rule.kind == "kill" else "hold its task up"
            raise ScenarioError(f"fault {rule.index} ({rule.text}): {rule.board} is external "
                                f"(--external {rule.board}); this run cannot {what}")
    for target in targets:
        if target.board not in external:
            continue
        where = f"fault {target.rule.index} ({target.rule.text})"
        inside = "what it sends" if target.direction == "tx" else "what it receives"
        hint = ("; name an emulated receiver with board=..." if target.direction == "rx"
                and target.rule.board is None and target.rule.message is None else "")
        raise ScenarioError(f"{where}: acts on {inside} inside {target.board}, which is external "
                            f"(--external {target.board}): this run has no control of it{hint}")
