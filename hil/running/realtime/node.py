"""One board's process in real time: its peripherals, its bus, its schedule, its report.

``escooter-sil node`` (``hil.cli.node``) resolves the command line into a ``NodeSetup`` and
calls ``run_node``. Started by hand, a node aligns its periods to the next whole second of the
monotonic clock, so nodes started separately still share one schedule, and runs until SIGINT or
SIGTERM (the plant also stops when its scenario is over). Supervised (``escooter-sil run``), it
reports on stdout in the protocol's lines (``hil.running.realtime.protocol``), waits for the
orchestrator's start time and stops when it goes away. Nothing here knows which board it runs:
the board reports its own fields (``Board.report_fields``), and the board that keeps the
scenario's clock (the plant) is recognised by what it offers (``ScenarioClock``).
"""

from __future__ import annotations

import cProfile
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, closing, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TextIO, runtime_checkable

import can

from firmware.hal.display import Display, LogDisplay, TerminalDisplay
from hil.evidence.run_folder import STATES_CSV, logs_dir
from hil.evidence.states import StatesWriter
from hil.evidence.summary import receive_errors
from hil.evidence.verdict import TimeoutLimit, tightest_timeouts
from hil.faults import kills
from hil.faults.record import FaultRecord
from hil.faults.rules import resolve
from hil.running.boards import BOARD_NAMES, Peripherals, build_board
from hil.running.realtime import protocol
from hil.running.realtime.host import (
    RT_PRIORITY,
    Collector,
    rate_monotonic_priority,
    use_normal_scheduling,
    use_scheduling,
)
from hil.running.realtime.journal import TxJournal, journal_path
from hil.running.realtime.runner import SLEEP_SLICE_S, NodeRunner
from hil.scenarios.scenario import Scenario
from hil.signals import StopSignals
from hil.transport.candump import iface_label
from hil.transport.spec import BusSpec, open_bus

STATUS_INTERVAL_S = 1.0
GC_BUDGET_PERIODS = 0.5  # collect only when half a period is left before the next release


@runtime_checkable
class ScenarioClock(Protocol):
    """The board whose release starts the scenario's time and whose end ends it (the plant)."""

    release_time: float | None

    @property
    def finished(self) -> bool: ...

    @property
    def fell(self) -> bool: ...

    @property
    def scenario_time(self) -> float: ...


@dataclass(frozen=True)
class NodeSetup:
    board: str
    scenario: Scenario  # the variant this run is
    db: object  # cantools Database
    spec: BusSpec
    out: Path | None  # the run's folder (None: nothing is written)
    scheduling: str  # "fifo" or "normal" (hil.running.realtime.host)
    supervised: bool
    instance: int = 0  # which power-up of the board this process is (hil.faults.kills)
    stall: tuple[float, float] | None = None  # test hook: (board time, seconds) to sleep once


def run_node(setup: NodeSetup) -> int:
    with ExitStack() as files:
        node = _Node(setup, files)
        node.run()
    return 0


class _Node:
    """A node from power-up to report; ``files`` closes what it opened, in reverse order."""

    def __init__(self, setup: NodeSetup, files: ExitStack):
        self.setup = setup
        sc, name = setup.scenario, setup.board
        self.joins_s, self.ends = kills.life(sc.outages, name, setup.instance)
        self.supervised = setup.supervised
        self.parent = os.getppid() if setup.supervised else None
        self.files = files
        self.states: StatesWriter | None = None
        self.board = build_board(name, sc, setup.db, Peripherals(
            log=sys.stderr, make_display=self._display, make_states=self._states))
        self.limit: TimeoutLimit | None = tightest_timeouts(setup.db, sc.control_rate_hz).get(
            self.board.node)
        self.stop_requested = StopSignals()
        self.policy = ""
        self.fault_log: TextIO | None = None
        self.fault_record = FaultRecord(None)  # stays empty when no rule acts at this board
        self.journal: TxJournal | None = None
        self.link: SupervisorLink | None = None
        self.collector = Collector(GC_BUDGET_PERIODS * self.board.period_s)

    # -- peripherals, made on demand by the board that has them --------------------------------
    def _display(self) -> Display:
        interactive = sys.stdout.isatty() and not self.supervised
        return TerminalDisplay(sys.stdout) if interactive else LogDisplay(sys.stderr)

    def _states(self) -> Callable[[tuple], None] | None:
        if self.setup.out is None:
            return None
        self.states = self.files.enter_context(closing(StatesWriter(self.setup.out / STATES_CSV)))
        return self.states.write

    # -- life ----------------------------------------------------------------------------------
    def run(self) -> None:
        setup, board = self.setup, self.board
        # a replacement has no bus until it is up
        bus = open_bus(setup.spec) if self.joins_s is None else None
        self.policy, why_not = use_scheduling(
            setup.scheduling,
            rate_monotonic_priority(board.period_s, setup.scenario.master_config().period_s))
        if why_not:
            print(f"{setup.board}: {why_not}; running under {self.policy}, host stalls are more likely",
                  file=sys.stderr)
        self.stop_requested.install()  # for the rest of the process
        epoch = self._wait_for_start(why_not)
        power_on_at = None
        if self.joins_s is not None:  # a replacement: powered off, and off the bus, until restart_at_s
            power_on_at, epoch = self._wait_for_power(epoch)
            bus = open_bus(setup.spec)
        assert bus is not None
        runner = self._runner(bus, epoch, power_on_at)
        if self.joins_s is None:
            # Everything built so far lives for the whole run: keep the cyclic GC from walking
            # it (a full collection over numpy/scipy's objects is a multi-millisecond pause).
            self.collector.start()
        cpu_at_start = time.process_time()
        try:
            with _profiled(setup.board):
                runner.run(_PeriodHooks(self, runner), self.parent)
        finally:
            use_normal_scheduling()
            self.collector.stop()
            runner.close()
            self.files.close()  # states.csv, the fault log, the journal: on disk before the report
            self._report(runner, cpu_at_start)

    def _wait_for_start(self, why_not: str | None) -> float | None:
        """The shared epoch: the orchestrator's start time, or the next whole second."""
        setup = self.setup
        if not self.supervised:
            print(f"{setup.board}: {setup.spec}, {self.board.period_s * 1e3:g} ms period, starting",
                  file=sys.stderr)
            return math.ceil(time.monotonic()) + 1.0
        _emit(protocol.Ready(setup.board, os.getpid(), self.policy, why_not))
        self.link = SupervisorLink(self.stop_requested)
        return self.link.wait_for_start()

    def _wait_for_power(self, epoch: float | None) -> tuple[float | None, float | None]:
        """A replacement sleeps, imported, until its kill's restart_at_s: (power-on, epoch)."""
        open_bus(self.setup.spec).shutdown()  # a first open imports the interface (ms): not at power-up
        self.collector.start()  # its start-up pause now, not in its first period
        assert self.joins_s is not None
        power_on_at = (self.link.wait_for_power(epoch, self.joins_s)
                       if epoch is not None and self.link is not None else None)
        # stopped, or the run ended, before it came back
        return power_on_at, (epoch if power_on_at is not None else None)

    def _runner(self, bus: can.BusABC, epoch: float | None, power_on_at: float | None) -> NodeRunner:
        setup = self.setup
        runner = NodeRunner(self.board, bus, epoch if epoch is not None else time.monotonic(),
                            self.limit, stall=setup.stall, collector=self.collector,
                            faults=self._faults(), journal=self._journal(),
                            power_off_after_s=self.ends.down_s if self.ends is not None else None,
                            on_power_off=self._power_off, power_on_at=power_on_at,
                            before_power_cut=self._above_every_board)
        self.runner = runner
        if epoch is None:  # stopped (or orphaned) before the start
            runner.stop.set()
        if self.link is not None:
            self.link.runner = runner
        return runner

    def _above_every_board(self) -> None:
        """The power cut is not the board's to delay: it preempts every board."""
        use_scheduling(self.setup.scheduling, RT_PRIORITY + 1)

    def _faults(self):
        setup = self.setup
        targets = resolve(setup.scenario.faults, setup.db, BOARD_NAMES)
        if not any(t.board == setup.board for t in targets):
            return None
        if setup.out is not None:  # merged into faults.log by `run`
            self.fault_log = self.files.enter_context(
                open(logs_dir(setup.out) / f"faults-{setup.board}.log", "a", encoding="utf-8"))
        self.fault_record = FaultRecord(self.fault_log, iface_label(setup.spec))
        return setup.board, targets, setup.scenario.seed, self.fault_record

    def _journal(self) -> TxJournal | None:
        """Supervised, the node journals what it sends: `run` merges the journals into bus.log."""
        setup = self.setup
        if not (self.supervised and setup.out is not None):
            return None
        self.journal = self.files.enter_context(
            closing(TxJournal(journal_path(logs_dir(setup.out), setup.board), iface_label(setup.spec))))
        return self.journal

    def _power_off(self, at_s: float) -> None:
        """A kill fault: what was sent and recorded is on disk, then the power goes."""
        if self.supervised and self.ends is not None:
            runner = self.runner
            due = (runner.release_time or 0.0) + self.ends.down_s
            aimed = runner.aimed_at_cut_s
            late = runner.stats.lateness
            _emit(protocol.Killed(self.ends.rule.index, round(at_s, 6), round(due, 6),
                                  round(aimed, 6) if aimed is not None else None,
                                  round(late[-1] * 1e3, 3) if late else 0.0,
                                  round(runner.stats.longest_gap_s * 1e3, 3)))
        for stream in (self.journal, self.states, self.fault_log):
            if stream is not None:
                stream.flush()
        # The process's teardown (unmapping ~150 MB) must not run at a real-time priority:
        # there it would hold off the boards still running, a host overrun of our own making.
        use_normal_scheduling()
        os.kill(os.getpid(), signal.SIGKILL)

    def _report(self, runner: NodeRunner, cpu_at_start: float) -> None:
        setup, board, edge, limit = self.setup, self.board, runner.edge, self.limit
        signal_name = self.stop_requested.signal_name
        if signal_name:  # on the node's log, which `run` quotes if it matters
            print(f"{setup.board}: stopped by {signal_name}", file=sys.stderr, flush=True)
        report = protocol.NodeReport(
            board=setup.board, **runner.stats.as_dict(), stopped_by=signal_name,
            scheduling=self.policy,
            timeout_limit=protocol.TimeoutLimitReport(
                limit.message, round(limit.timeout_s * 1e3, 3),
                round(runner.overrun_gap_s * 1e3, 3)) if limit else None,
            rejected_frames=board.port.stats.rejected, lost_frames=board.port.stats.lost,
            receive_errors=receive_errors(board.port.stats, edge.errors),
            sent=runner.sent_by_message(),
            journal_errors=self.journal.errors if self.journal is not None else None,
            faults=self.fault_record.counts(), gc_collections=self.collector.collections,
            dropped_own_frames=edge.dropped_own, cpu_s=round(time.process_time(), 3),
            cpu_in_loop_s=round(time.process_time() - cpu_at_start, 3),
            **board.report_fields())  # type: ignore[arg-type]  # the board's own, by name
        if setup.out is not None and runner.stats.periods:  # a replacement never up reports nothing
            (setup.out / f"node-{setup.board}.json").write_text(
                json.dumps(report.to_json(), indent=2) + "\n")
        if self.supervised:
            try:
                _emit(report)
            except (BrokenPipeError, OSError):
                pass


class _PeriodHooks:
    """Called by the runner after every period: stop requests, and what the supervisor is told."""

    def __init__(self, node: _Node, runner: NodeRunner):
        self.node, self.runner = node, runner
        self.next_status = time.monotonic() + STATUS_INTERVAL_S
        self.joined_told = node.joins_s is None
        self.release_told = self.finished_told = False
        self.clock = node.board if isinstance(node.board, ScenarioClock) else None

    def __call__(self) -> None:
        node, runner = self.node, self.runner
        if node.stop_requested.stopped:
            runner.stop.set()
        if not self.joined_told and runner.first_sent_at is not None:
            _emit(protocol.Joined(round(runner.first_sent_at, 6)))  # the restart's first frame
            self.joined_told = True
        if self.clock is not None:
            self._scenario_clock(self.clock)
        if node.supervised and time.monotonic() >= self.next_status:
            self.next_status += STATUS_INTERVAL_S
            _emit(protocol.Status(node.setup.board, **runner.stats.counters(),
                                  faults_injected=sum(node.fault_record.injected.values())))

    def _scenario_clock(self, clock: ScenarioClock) -> None:
        """The plant knows the release first-hand; the others hear it from the orchestrator."""
        node, runner = self.node, self.runner
        if not self.release_told and clock.release_time is not None:
            runner.release_time = clock.release_time
            if node.supervised:
                _emit(protocol.Released(clock.release_time))  # the other nodes' fault windows
            self.release_told = True
        if clock.finished:
            if not node.supervised:
                runner.stop.set()
            elif not self.finished_told:
                _emit(protocol.Finished(clock.fell, clock.scenario_time))
                self.finished_told = True


def _emit(event: protocol.Event) -> None:
    sys.stdout.write(protocol.encode(event))
    sys.stdout.flush()


@contextmanager
def _profiled(board: str) -> Iterator[None]:
    """ESCOOTER_PROFILE_DIR=DIR: developers see where a node's time goes (DIR/<board>.prof)."""
    folder = os.environ.get("ESCOOTER_PROFILE_DIR")
    if not folder:
        yield
        return
    profiler = cProfile.Profile()
    profiler.enable()
    try:
        yield
    finally:
        profiler.disable()
        Path(folder).mkdir(parents=True, exist_ok=True)
        profiler.dump_stats(str(Path(folder) / f"{board}.prof"))


class SupervisorLink:
    """The orchestrator's lines on stdin: ``start EPOCH`` once, ``release T`` (the plant's
    release, board time) when it happens, which fault windows count from."""

    def __init__(self, stop_requested: StopSignals):
        self.stop_requested = stop_requested
        self.epoch: float | None = None
        self._runner: NodeRunner | None = None
        self._started = threading.Event()
        self._release: float | None = None
        self.gone = False
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in sys.stdin:
            command = protocol.parse_command(line)
            if command is None:
                continue
            what, value = command
            if what == "start" and self.epoch is None:
                self.epoch = value
                self._started.set()
            elif what == "release":
                self._release = value
                if self.runner is not None:
                    self.runner.release_time = value
        self.gone = True
        self._started.set()  # EOF: the orchestrator is gone

    def wait_for_start(self) -> float | None:
        """Block until 'start EPOCH'; None on EOF or a signal."""
        while not self._started.wait(0.1):
            if self.stop_requested.stopped:
                return None
        return self.epoch

    def wait_for_power(self, epoch: float, after_release_s: float) -> float | None:
        """A replacement board: sleep until ``after_release_s`` after the plant's release
        (restart_at_s) and return that board time; None on EOF or a signal first."""
        while not (self.stop_requested.stopped or self.gone):
            if self._release is None:
                time.sleep(SLEEP_SLICE_S)
                continue
            left = epoch + self._release + after_release_s - time.monotonic()
            if left <= 0:
                return self._release + after_release_s
            time.sleep(min(left, SLEEP_SLICE_S))
        return None

    @property
    def runner(self) -> NodeRunner | None:
        return self._runner

    @runner.setter
    def runner(self, runner: NodeRunner | None) -> None:
        self._runner = runner
        if runner is not None and self._release is not None:
            runner.release_time = self._release

