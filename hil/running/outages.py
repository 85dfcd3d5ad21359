"""The kill and stall schedules as the lockstep simulation meets them (``hil.faults.kills``,
``hil.faults.stalls``: the same schedules as in real time): a board's power cut at its time and,
with ``restart_at_s``, a fresh board at its first tick from then; a board's ticks left out inside
a stall's window.
"""

from __future__ import annotations

import heapq
import math
from typing import TYPE_CHECKING

from hil.faults import kills, stalls
from hil.running.plan import RunPlan

if TYPE_CHECKING:
    from hil.running.lockstep import _Bench, _Progress


class Kills:
    """The kill schedule as the simulation meets it: a board's power cut at its time, and with
    ``restart_at_s`` a fresh board at its first tick from then."""

    def __init__(self, plan: RunPlan, bench: _Bench, state: _Progress):
        self.bench, self.state = bench, state
        self.pending = list(plan.faults.outages)  # in time order
        self.down: dict[str, tuple[kills.Outage, dict]] = {}  # board -> its outage, until back

    def power_up_if_back(self, name: str, now: float) -> bool:
        """The first tick from restart_at_s: a fresh board, as after a power cycle."""
        if name not in self.down:
            return False
        outage, record = self.down.pop(name)
        self.bench.attach(name)
        self.bench.boards[name].log(now, f"powered up again by the scenario (fault "
                                         f"{outage.rule.index}: {outage.rule.text})")
        record["restarted_at_s"] = now
        return True

    def cut_if_due(self, name: str, now: float, rank: int, queue: list) -> bool:
        """Cuts the board's power if its outage is due (and queues its restart's first tick);
        none after the ride (a board cut during it still comes back at restart_at_s)."""
        if self.state.ride is not None:
            return False
        release = self.bench.plant.release_time
        outage = _due(self.pending, name, release, now)
        if outage is None or release is None:
            return False
        self.pending.remove(outage)
        board = self.bench.boards[name]
        cut = release + outage.down_s  # its power goes at that instant
        board.log(cut, f"killed by the scenario (fault {outage.rule.index}: "
                       f"{outage.rule.text}): no more ticks, no more frames")
        record = kills.record(outage, cut)
        self.state.kills.append(record)
        self.bench.detach(name)
        if name == "plant":
            self.state.stopped_because = "plant killed (injected fault)"
        elif outage.up_s is not None:
            self.down[name] = (outage, record)
            first = math.ceil((release + outage.up_s) / board.period_s - board.phase - 1e-9)
            heapq.heappush(queue, ((first + board.phase) * board.period_s, rank, first, name))
        return True


class Stalls:
    """The stall schedule as the simulation meets it: a board's ticks due inside a stall's
    window are not run; the first of them puts the stall on record."""

    def __init__(self, plan: RunPlan, bench: _Bench):
        self.stalls, self.bench = plan.faults.stalls, bench
        self.recorded: set[int] = set()  # rule indices on record

    def holds(self, name: str, now: float) -> bool:
        if self.bench.state.ride is not None:
            return False  # the ride is over: no fault holds a task up any more
        stall = stalls.holding(self.stalls, name, self.bench.plant.release_time, now)
        if stall is None:
            return False
        if stall.rule.index not in self.recorded:
            self.recorded.add(stall.rule.index)
            record = self.bench.fault_record
            record.match(stall.rule.index)
            record.inject(now, stall.rule, name, "task", stall.action(), None)
            self.bench.boards[name].log(now, f"task held up by the scenario (fault "
                                             f"{stall.rule.index}: {stall.rule.text})")
        return True


def _due(pending, board: str, release: float | None, now: float) -> kills.Outage | None:
    """The outage of ``board`` whose power cut is due by ``now``, if any (none before release)."""
    if release is None:
        return None
    return next((o for o in pending if o.board == board and now >= release + o.down_s - 1e-9), None)
