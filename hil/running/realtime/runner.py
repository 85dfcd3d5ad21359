"""Real-time runner: one board, one process, a monotonic-clock periodic loop on a real bus.

The board code is the same as in lockstep; only the driver differs. Period k is released at
``epoch + (k + phase) * period`` on CLOCK_MONOTONIC, which every process on the machine shares,
so boards started with one epoch keep the lockstep's time-triggered order (plant, master, motors).
Between releases the runner sleeps; at the release it drains what the transport received
meanwhile, hands it to ``board.tick`` and sends the returned frames, stamped with wall-clock time
as a CAN controller would. Received frames carry the transport's receive time (the kernel's, on
the wall clock); the edge bus moves it onto the board's clock (seconds since the epoch), as a
CAN controller's timestamp counter runs on its board's clock: the plant applies each setpoint
from that instant, as in lockstep.

It measures the host, not the firmware: the lateness of every release, deadline misses (a tick
that ends after the next release, or releases skipped because the process was not scheduled),
and every scheduling gap (time between two ticks) longer than ``overrun_gap_s``: such a gap can
trip a receive timeout somewhere, so it is a host overrun and is written to the board's log.
A stall fault (``hil.faults.stalls``) holds the task up on purpose: the runner sleeps through
its window, and the periods it left out are the fault's, on record, not the host's.

Everything the runner needs is one ``RunnerSetup``. The scenario's release (board time), which
fault windows and a kill's power cut count from, is read through ``setup.release`` and written
by one party only: the plant's board itself, or the supervisor's line on the other nodes' stdin.
"""

from __future__ import annotations

import array
import errno
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

import can_dbc
from firmware.boards.base import Board
from hil.canbus.controller import CanController
from hil.canbus.realtime import ControllerBus
from hil.canbus.wire import WireFaults
from hil.evidence.verdict import TimeoutLimit
from hil.faults import stalls
from hil.faults.bus import FaultBus
from hil.faults.plan import FaultPlan
from hil.faults.record import FaultRecord
from hil.running.realtime.host import Collector
from hil.running.realtime.journal import TxJournal
from hil.running.realtime.protocol import HostFigures, Status
from hil.transport.edge import EdgeBus
from hil.transport.filters import acceptance_filters

SLEEP_SLICE_S = 0.05  # longest sleep, so a stop request is seen within this
MAX_OVERRUNS_KEPT = 20


@dataclass
class DeadlineStats:
    period_s: float
    periods: int = 0
    misses: int = 0
    skipped: int = 0
    tx_errors: int = 0
    longest_stall_s: float = 0.0  # largest lateness seen, skipped periods included
    longest_stall_at_s: float = 0.0  # when (release time since the epoch)
    longest_gap_s: float = 0.0  # largest time between two consecutive ticks
    longest_gap_at_s: float = 0.0
    frames_received: int = 0
    overruns: list = field(default_factory=list)  # (at_s since the epoch, gap_s), first ones
    overrun_count: int = 0

    def __post_init__(self) -> None:
        self.lateness = array.array("d")

    def status(self, board: str, faults_injected: int, can_state: str | None = None) -> Status:
        """Cheap enough to report from inside the loop (no percentiles: their first numpy call
        alone stalled the loop by ~30 ms)."""
        return Status(board, self.periods, self.misses, self.skipped,
                      round(self.longest_stall_s * 1e3, 3), self.overrun_count, faults_injected,
                      can_state)

    def report(self) -> HostFigures:
        late = np.frombuffer(self.lateness, dtype=float) if len(self.lateness) else np.zeros(1)
        return HostFigures(
            periods=self.periods,
            deadline_misses=self.misses,
            skipped_periods=self.skipped,
            misses_per_10k=round(1e4 * self.misses / self.periods, 2) if self.periods else None,
            lateness_p50_ms=round(float(np.percentile(late, 50)) * 1e3, 4),
            lateness_p99_ms=round(float(np.percentile(late, 99)) * 1e3, 4),
            lateness_max_ms=round(float(late.max()) * 1e3, 4),
            # releases more than half a period late: what cyclictest's late wake-ups are
            # counted as in hil/bench/realtime_holds.py
            late_wakeups=int(np.count_nonzero(late > 0.5 * self.period_s)),
            longest_stall_ms=round(self.longest_stall_s * 1e3, 3),
            longest_stall_at_s=round(self.longest_stall_at_s, 3),
            longest_gap_ms=round(self.longest_gap_s * 1e3, 3),
            longest_gap_at_s=round(self.longest_gap_at_s, 3),
            host_overruns=self.overrun_count,
            overruns=[{"at_s": round(at, 4), "gap_ms": round(gap * 1e3, 3)} for at, gap in self.overruns],
            frames_received=self.frames_received,
            tx_errors=self.tx_errors,
        )


@dataclass(frozen=True)
class Power:
    """A kill fault's power cut and a replacement's power-up, as the runner meets them."""

    cut_after_s: float | None = None  # after release: the power goes (None: it never does)
    on_cut: Callable[[float], None] | None = None  # at the cut, with its board time
    before_cut: Callable[[], None] | None = None  # once, when the cut is the next wake-up
    on_at: float | None = None  # board time a replacement's power came (its first period)


@dataclass(frozen=True)
class ControllerBusSpec:
    """A board's CAN controller, emulated over the transport (``hil.canbus.realtime``)."""

    controller: CanController
    io_ids: frozenset[int]
    bitrate: int
    loops_back: bool = False  # the transport hands a sender its own frames (udp_multicast)


@dataclass(frozen=True)
class RunnerSetup:
    """One board's loop: what it runs, on which bus, from when, with which faults."""

    name: str  # the board's command-line name: where fault rules act
    board: Board
    bus: can.BusABC  # the transport's; the runner puts the edge and the fault layer on it
    epoch: float  # on ``clock``: board time 0
    release: Callable[[], float | None]  # the scenario's release, board time (None: not yet)
    faults: FaultPlan | None = None
    record: FaultRecord = field(default_factory=lambda: FaultRecord(None))
    limit: TimeoutLimit | None = None  # the tightest receive timeout on its frames
    journal: TxJournal | None = None
    collector: Collector | None = None
    controller: ControllerBusSpec | None = None  # its CAN controller over a transport without one
    power: Power = Power()
    power_cycle: Callable[[], Board] | None = None  # a fresh board after an ECUReset
    live: bool = False  # the live page may add rules: the fault layer is there from the start
    clock: Callable[[], float] = time.monotonic
    wall: Callable[[], float] = time.time


class NodeRunner:
    """Drives one board in real time until ``stop`` is set, or until its power is cut.

    A kill's power cut (``setup.power``, after release) is slept to as a release is, between
    ticks if need be; the loop then calls ``power.on_cut(board time)`` and ends without a
    shutdown frame (``power.before_cut()`` first, once it is the next wake-up).
    """

    def __init__(self, setup: RunnerSetup):
        self.setup = setup
        board, db, clock = setup.board, setup.board.port.db, setup.clock
        self.board, self.epoch, self.clock, self.release = board, setup.epoch, clock, setup.release
        # Wall-clock time of the epoch: receive timestamps minus this are on the board's clock.
        wall_epoch = setup.epoch + (setup.wall() - clock())
        # A babble rule's ID is the run's own doing, not a foreign frame: the acceptance filter
        # passes it by, as in lockstep.
        babbled = setup.faults.babbled_ids() if setup.faults is not None else frozenset()
        self.edge = EdgeBus(setup.bus, drop_ids=board.port.tx_ids,
                            can_filters=acceptance_filters(board.rx_ids),
                            known_ids={m.frame_id for m in db.messages} | babbled, clock_offset=wall_epoch,
                            journal=setup.journal, wall=setup.wall)
        self.now = 0.0  # board time of the current tick
        self.bus: can.BusABC = self.edge
        self.controller_bus = self._controller(setup)
        if self.controller_bus is not None:
            self.bus = self.controller_bus
        self.stalls: tuple[stalls.Stall, ...] = ()
        if setup.faults is not None:
            self.bus = setup.faults.layer(self.bus, setup.name, db, clock=lambda: self.now,
                                          release=setup.release, record=setup.record,
                                          live=setup.live)
            self.stalls = tuple(s for s in setup.faults.stalls if s.board == setup.name)
        self.fault_bus = self.bus if isinstance(self.bus, FaultBus) else None
        self.cut_after_s = setup.power.cut_after_s  # a kill the live page adds moves it
        self.limit = setup.limit
        self.overrun_gap_s = setup.limit.overrun_gap_s(board.period_s) if setup.limit else float("inf")
        self.stop = threading.Event()
        self.stats = DeadlineStats(board.period_s)
        self.powered_off_at: float | None = None  # board time of the power cut, once it came
        # board time the loop began to sleep to the cut: a cut that comes later than due, aimed
        # at in time, is a wake-up the host made late
        self.aimed_at_cut_s: float | None = None
        self.first_sent_at: float | None = None  # board time of the tick of its first frame
        self._last_start: float | None = None  # clock of the last tick's start
        self._first_error_logged = False

    def _controller(self, setup: RunnerSetup) -> ControllerBus | None:
        """The board's CAN controller between its fault layer and the edge, where it has one."""
        spec = setup.controller
        if spec is None:
            return None
        faults = setup.faults
        wire = WireFaults(faults.wire if faults else (), faults.dominant if faults else (),
                          faults.seed if faults else 0, setup.release)
        silences = [t for t in (faults.targets if faults else ()) if t.rule.kind == "silence"
                    and t.rule.message is None and t.board == setup.name]
        return ControllerBus(self.edge, setup.name, spec.controller, spec.io_ids, wire, silences,
                             setup.record, lambda: self.now, spec.bitrate, spec.loops_back)

    def _power_cut(self) -> float | None:
        """Board time of the power cut, once the release it counts from is known."""
        after, release = self.cut_after_s, self.release()
        if after is None or release is None:
            return None
        return release + after

    def adopt(self, faults: FaultPlan, cut_after_s: float | None) -> None:
        """The run's fault plan again with the rules the live page added (between ticks, in
        the loop's thread): the new ones act at this board from now; ``cut_after_s``: the power
        cut of this power-up as the plan's outages now say."""
        name = self.setup.name
        if self.fault_bus is not None:
            self.fault_bus.add(faults.at(name))
        if self.controller_bus is not None:
            self.controller_bus.wire.add(faults.wire, faults.dominant)
            known = {t.rule.index for t in self.controller_bus.silences}
            self.controller_bus.silences.extend(
                t for t in faults.targets if t.rule.kind == "silence" and t.rule.message is None
                and t.board == name and t.rule.index not in known)
        self.stalls = tuple(s for s in faults.stalls if s.board == name)
        self.cut_after_s = cut_after_s

    def _send(self, frames) -> None:
        for msg in frames:
            try:
                self.bus.send(msg)
                if self.first_sent_at is None:
                    self.first_sent_at = self.now
            except can.CanOperationError as exc:
                # ENOBUFS on a full SocketCAN queue (txqueuelen): the frame is lost, as on a
                # real controller whose mailbox is full; count it and go on.
                if getattr(exc, "error_code", None) not in (errno.ENOBUFS, None):
                    raise
                self.stats.tx_errors += 1
        if self.setup.journal is not None:
            self.setup.journal.flush()

    def _overrun(self, at: float, gap: float) -> None:
        stats = self.stats
        stats.overrun_count += 1
        if len(stats.overruns) < MAX_OVERRUNS_KEPT:
            stats.overruns.append((at, gap))
            lim = self.limit
            assert lim is not None  # without a limit no gap is an overrun
            self.board.log(at, f"host overrun: this process ran no period for {gap * 1e3:.1f} ms "
                               f"(limit {self.overrun_gap_s * 1e3:.0f} ms: {lim.message} times out "
                               f"after {lim.timeout_s * 1e3:.0f} ms); not the firmware's doing")

    def run(self, on_period: Callable[[], None] | None = None, parent_pid: int | None = None) -> None:
        """Ticks at every release until ``stop``, the power cut, or the parent's exit."""
        board, period, epoch = self.board, self.board.period_s, self.epoch
        # A replacement ticks from its first period since its power came, late by the ms its
        # set-up took; any other board started late joins at the next period, none missed.
        on_at = self.setup.power.on_at
        since = self.clock() - epoch if on_at is None else on_at
        k = max(0, math.ceil(since / period - board.phase - 1e-9))
        while not self.stop.is_set():
            release = epoch + (k + board.phase) * period
            if not self._sleep_to(release):
                break
            if self._cut_power_if_due():
                return  # the power is gone: no shutdown frame
            if self._held_up(release - epoch):
                k = max(k + 1, math.ceil((self.clock() - epoch) / period - board.phase - 1e-9))
                continue  # the periods inside the stall were the fault's: none is run
            skipped = self._measure(release)
            k += skipped
            self._tick(release + skipped * period)
            k += 1
            if parent_pid is not None and os.getppid() != parent_pid:
                break  # the orchestrator is gone: nobody will ever stop us
            if on_period is not None:
                on_period()
        # Leave the bus as a real board would on power-down (motors: zero torque first); a
        # board stopped before its first period was never on it.
        if self.stats.periods:
            self._send(board.shutdown(self.now))

    def _held_up(self, now: float) -> bool:
        """A stall fault due at board time ``now``: put on record, slept through (its CAN
        controller receiving meanwhile); the next tick's gap is not the host's."""
        stall = stalls.holding(self.stalls, self.setup.name, self.release(), now)
        if stall is None:
            return False
        record = self.setup.record
        record.match(stall.rule.index)
        record.inject(now, stall.rule, self.setup.name, "task", stall.action(), None)
        self.board.log(now, f"task held up by the scenario (fault {stall.rule.index}: "
                            f"{stall.rule.text})")
        _, ends = stall.window(self.release() or 0.0)
        while not self.stop.is_set() and (left := self.epoch + ends - self.clock()) > 0:
            time.sleep(min(left, SLEEP_SLICE_S))
        self._last_start = None  # the gap was the fault's: no host overrun, no longest gap
        return True

    def _sleep_to(self, release: float) -> bool:
        """Sleep to the release (or to a power cut before it); False when stopped meanwhile.
        Frames are only taken at ticks (time-triggered): waking per frame would cost every
        process a context switch per frame on the bus."""
        clock, epoch, power = self.clock, self.epoch, self.setup.power
        while not self.stop.is_set():
            cut = self._power_cut()
            if cut is not None and epoch + cut < release and self.aimed_at_cut_s is None:
                # the cut is the next wake-up: from now on the loop sleeps to it
                self.aimed_at_cut_s = clock() - epoch
                if power.before_cut is not None:
                    power.before_cut()  # e.g. a priority above every board's: on time
            left = (release if cut is None else min(release, epoch + cut)) - clock()
            if left <= 0:
                return True
            time.sleep(min(left, SLEEP_SLICE_S))
        return False

    def _cut_power_if_due(self) -> bool:
        cut, now = self._power_cut(), self.clock() - self.epoch
        if cut is None or now < cut:
            return False
        self.powered_off_at = now
        if self.setup.power.on_cut is not None:
            self.setup.power.on_cut(now)
        return True

    def _measure(self, release: float) -> int:
        """The host's figures of this release: lateness, the gap since the last tick, host
        overruns; returns the whole periods skipped (not scheduled for that long)."""
        stats, epoch, period = self.stats, self.epoch, self.board.period_s
        start = self.clock()
        late = start - release
        if late > stats.longest_stall_s:
            stats.longest_stall_s, stats.longest_stall_at_s = late, release - epoch
        last_start, self._last_start = self._last_start, start
        if last_start is not None:
            gap = start - last_start
            if gap > stats.longest_gap_s:
                stats.longest_gap_s, stats.longest_gap_at_s = gap, last_start - epoch
            if gap > self.overrun_gap_s:
                self._overrun(last_start - epoch, gap)
        skipped = 0
        if late >= period:  # not scheduled for whole periods: skip them, count them
            skipped = int(late // period)
            stats.skipped += skipped
            stats.misses += skipped
            late -= skipped * period
        stats.lateness.append(late)
        return skipped

    def _tick(self, release: float) -> None:
        """One period of the board: the frames received since the last, its tick, its frames out."""
        board, stats = self.board, self.stats
        now = self.now = release - self.epoch
        if self.controller_bus is not None:
            self.controller_bus.poll(now)  # its controller's recovery, a stuck bus, its babble
        if self.fault_bus is not None:
            self.fault_bus.poll(now)  # frames delayed at this sender (journalled with the tick's)
        inbox = []
        while (msg := self.bus.recv(0)) is not None:
            inbox.append(msg)
        edge = self.edge
        if edge.first_error is not None and not self._first_error_logged:
            board.log(now, f"receive error, dropped ({edge.first_error}); further ones are counted")
            self._first_error_logged = True
        stats.frames_received += len(inbox)
        self._send(board.tick(now, inbox))
        if board.power_cycle_requested and self.setup.power_cycle is not None:
            board.log(now, "ECUReset (hard reset) by a tester: power cycle")
            self.board = self.setup.power_cycle()
            self.board.log(now, "powered up again after the ECUReset")
        left = release + board.period_s - self.clock()
        if left < 0:
            stats.misses += 1
        elif self.setup.collector is not None:
            self.setup.collector.in_slack(left)
        stats.periods += 1

    def sent_by_message(self) -> dict[str, int]:
        """Frames that reached the wire, per message (a fault at this sender already applied)."""
        names = can_dbc.frame_names(self.board.port.db)
        return {can_dbc.frame_label(names, i): n for i, n in sorted(self.edge.sent.items())}

    def close(self) -> None:
        self.bus.shutdown()
