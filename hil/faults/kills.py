"""The kill faults of a run as one schedule of outages, the same in lockstep and in real time.

A kill rule cuts a board's power ``start_s`` after release and, with ``restart_at_s``, powers a
fresh board up then (as after a power cycle: it boots from INIT). Lockstep: the board ticks no
more and a new one joins the bus at its first tick from ``restart_at_s``. Real time: the board's
process SIGKILLs itself at its time (a timer, not the supervisor's poll), and a replacement
process, started with the others, imported and waiting, joins at its first period from
``restart_at_s``. A board may be killed again once it is back; a kill while it is down, or a
restart of the plant (the world: killing it ends the run), is refused when the scenario loads.

Each board's ``instance`` counts its power-ups: 0 is the one that starts the run, n the one
that comes back after its n-th outage.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.errors import ScenarioError
from hil.faults.rules import FaultRule


@dataclass(frozen=True)
class Outage:
    """One kill: the board is down from ``down_s`` to ``up_s`` (after release; None: for
    good). ``instance`` is the power-up it ends."""

    rule: FaultRule
    board: str
    instance: int
    down_s: float
    up_s: float | None


def schedule(rules) -> tuple[Outage, ...]:
    """The outages of ``rules`` in time order; ScenarioError naming the rule when one cannot
    happen (its board is down already, or it would restart the plant)."""
    out: list[Outage] = []
    kills = sorted((r for r in rules if r.kind == "kill"), key=lambda r: (r.start_s, r.index))
    for rule in kills:
        where = f"fault {rule.index} ({rule.text})"
        if rule.board == "plant" and rule.restart_at_s is not None:
            raise ScenarioError(f"{where}: the plant is the world; killing it ends the run, so it "
                                "takes no restart_at_s")
        before = [o for o in out if o.board == rule.board]
        if before and (before[-1].up_s is None or rule.start_s < before[-1].up_s - 1e-9):
            last = before[-1]
            back = "never comes back" if last.up_s is None else f"is back at {last.up_s:g} s"
            raise ScenarioError(f"{where}: {rule.board} is down then (fault {last.rule.index} "
                                f"kills it at {last.down_s:g} s and it {back}); kill it again "
                                "once it is back")
        out.append(Outage(rule, rule.board, len(before), rule.start_s, rule.restart_at_s))
    return tuple(sorted(out, key=lambda o: (o.down_s, o.rule.index)))


def of_board(outages, board: str) -> tuple[Outage, ...]:
    return tuple(o for o in outages if o.board == board)


def life(outages, board: str, instance: int) -> tuple[float | None, Outage | None]:
    """When power-up ``instance`` of ``board`` starts (after release; None: at start-up) and
    the outage that ends it (None: it runs to the end)."""
    mine = of_board(outages, board)
    joins = None if instance == 0 else mine[instance - 1].up_s
    ends = mine[instance] if instance < len(mine) else None
    return joins, ends


def restarts(outages) -> list[tuple[str, int]]:
    """(board, instance) of every replacement a run needs."""
    return [(o.board, o.instance + 1) for o in outages if o.up_s is not None]


def record(outage: Outage, at_s: float) -> dict:
    """What summary.json's ``injected_faults`` says of a kill (board time; the restart's
    first frame is added as ``restarted_at_s`` when it comes)."""
    return {"kill": outage.board, "rule": outage.rule.index, "t_s": outage.down_s,
            "at_s": round(at_s, 6), "restart_at_s": outage.up_s}
