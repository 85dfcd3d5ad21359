"""What the nodes of a real-time run say, as the orchestrator keeps it: their status, the
plant's release and end, what the kill faults did, and why a process ended.

The board processes' reader threads queue each protocol line as an event
(``hil.running.realtime.children``); ``NodeEvents`` takes them one at a time in the
orchestrator's own thread, so everything here has one writer. The plant's release is passed on
to every node as it comes (their fault windows count from it).
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable

from hil.errors import RunError
from hil.faults import kills
from hil.running.realtime import protocol
from hil.running.realtime.children import BoardProcesses, Child, Event

KILL_SLACK_S = 0.05  # a SIGKILLed node whose kill was due this close by: its own cut


class NodeEvents:
    def __init__(self, boards: BoardProcesses, outages: tuple[kills.Outage, ...],
                 say: Callable[[str], None]):
        self.boards, self.outages, self.say = boards, outages, say
        self.status: dict[str, protocol.Status] = {}
        self.finished: protocol.Finished | None = None
        self.finished_seen_at: float | None = None  # monotonic
        self.injected: list[dict] = []  # what the kill faults did (hil.faults.kills.record)
        self.release_time: float | None = None  # board time, from the plant (or an external one)
        self.epoch: float | None = None  # monotonic time of board time 0, once started

    # -- taking them ----------------------------------------------------------------------------
    def next(self, timeout: float) -> bool:
        """One event of a node, if one comes within ``timeout``; whether one came."""
        event: Event | None = self.boards.next_event(timeout)
        if event is not None:
            self._handle(*event)
        return event is not None

    def drain(self) -> None:
        """Every event queued by now."""
        while self.next(0):
            pass

    def until(self, done: Callable[[], bool], within_s: float) -> None:
        deadline = time.monotonic() + within_s
        while not done() and time.monotonic() < deadline:
            self.next(0.05)

    def released(self, t: float) -> None:
        """The scenario's release at board time ``t``: every node is told."""
        self.release_time = t
        self.boards.tell_all(protocol.release_line(t))

    def _handle(self, child: Child, event: protocol.Event | protocol.Garbled) -> None:
        if isinstance(event, protocol.Ready):
            child.ready = event
        elif isinstance(event, protocol.Released):
            self.released(event.t)
        elif isinstance(event, protocol.Status):
            self.status[child.name] = event
        elif isinstance(event, protocol.NodeReport):
            child.report = event
        elif isinstance(event, protocol.Finished):
            self.finished, self.finished_seen_at = event, time.monotonic()
        elif isinstance(event, protocol.Killed):  # a kill fault: the node cut its own power
            self._killed(child, event)
        elif isinstance(event, protocol.Joined):  # a replacement is up: its first frame went out
            self.boards.joined(child)
            record = next(r for r in reversed(self.injected) if r["kill"] == child.name)
            record["restarted_at_s"] = event.at_s
            self.say(f"injected fault: {child.name} back at t = {record['restart_at_s']:g} s")
        elif isinstance(event, protocol.Garbled):  # a node's bug: named, not a crash of ours
            self.say(f"board {child.name} wrote a protocol line that does not parse: {event.line!r}")

    def _killed(self, child: Child, event: protocol.Killed) -> None:
        child.killed_on_purpose = True
        outage = kills.of_board(self.outages, child.name)[child.instance]
        record = kills.record(outage, event.at_s)
        # how late the cut came, when the node began to sleep to it (in time: a late cut is a
        # wake-up the host made late), and its longest scheduling gap before it
        record.update(late_ms=round((event.at_s - event.due_s) * 1e3, 3),
                      aimed_at_s=event.aimed_at_s,
                      last_release_late_ms=event.last_release_late_ms,
                      longest_gap_ms=event.longest_gap_ms)
        self.injected.append(record)
        self.say(f"injected fault: killed {child.name} at t = {outage.down_s:g} s")

    # -- a process that ended -------------------------------------------------------------------
    def check_alive(self) -> None:
        """A board process that ended, but for its kill fault, stops the run (RunError)."""
        for child in self.boards.all():
            if child.proc.poll() is not None and not child.killed_on_purpose:
                error = self.died(child)
                if error is not None:
                    raise error

    def died(self, child: Child) -> RunError | None:
        """Why a board's process ended, as the error that stops the run; None when a kill
        fault ended it (its "killed" line may come just after its exit is seen)."""
        if child.proc.poll() == -signal.SIGKILL and self._kill_due(child):
            self.until(lambda: child.killed_on_purpose, 0.5)
            if child.killed_on_purpose:
                return None
        self.until(lambda: child.report is not None, 0.5)  # its exit report may be queued
        return RunError(child.death())

    def _kill_due(self, child: Child) -> bool:
        """Whether the kill schedule cuts this process's power by now (give or take 50 ms)."""
        _, ends = kills.life(self.outages, child.name, child.instance)
        if ends is None or self.release_time is None or self.epoch is None:
            return False
        return time.monotonic() - self.epoch >= self.release_time + ends.down_s - KILL_SLACK_S

    # -- for the live view ----------------------------------------------------------------------
    def misses(self) -> dict[str, int]:
        return {n: s.deadline_misses for n, s in sorted(self.status.items())}

    def overruns(self) -> dict[str, int]:
        return {n: s.host_overruns for n, s in sorted(self.status.items())}

    def faults_injected(self) -> int:
        return sum(s.faults_injected for s in self.status.values()) + len(self.injected)
