"""One board's process in real time: its peripherals, its bus, its schedule, its report.

``escooter-sil node`` (``hil.cli.node``) makes a ``NodeSetup`` and calls ``run_node``. A
supervised node (``escooter-sil run`` starts it) gets the run's ``RunPlan`` on its stdin
(``hil.running.realtime.link``), reports on stdout in the protocol's lines
(``hil.running.realtime.protocol``), waits for the orchestrator's start time and stops when it
goes away. Started by hand, a node builds its own plan from its command line, aligns its periods
to the next whole second of the monotonic clock (so nodes started separately still share one
schedule), and runs until SIGINT or SIGTERM (the plant also stops when its scenario is over).

Nothing here knows which board it runs: the board reports its own figures (``Board.report``),
and the board that keeps the scenario's clock (the plant) is recognised by what it offers
(``ScenarioClock``): it is the one party that knows the release first-hand; every other node
hears it from the orchestrator.
"""

from __future__ import annotations

import cProfile
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, closing, contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol, TextIO, runtime_checkable

import can

import can_dbc
from firmware.hal.display import Display, LogDisplay, TerminalDisplay
from hil.canbus.controller import CanController
from hil.diag import ECU_NAMES
from hil.diag.nvm import NVM_DIR, open_nvm
from hil.evidence.run_folder import STATES_CSV, logs_dir
from hil.evidence.states import StatesWriter
from hil.evidence.summary import receive_errors
from hil.evidence.verdict import TimeoutLimit, tightest_timeouts
from hil.faults import kills
from hil.faults.record import FaultRecord
from hil.running.boards import Peripherals, build_board
from hil.running.plan import RunPlan
from hil.running.realtime import protocol
from hil.running.realtime.host import (
    RT_PRIORITY,
    Collector,
    rate_monotonic_priority,
    use_normal_scheduling,
    use_scheduling,
)
from hil.running.realtime.journal import TxJournal, journal_path
from hil.running.realtime.link import SupervisorLink
from hil.running.realtime.runner import ControllerBusSpec, NodeRunner, Power, RunnerSetup
from hil.signals import StopSignals
from hil.transport.candump import iface_label
from hil.transport.spec import has_bus_timing, open_bus

STATUS_INTERVAL_S = 1.0
GC_BUDGET_PERIODS = 0.5  # collect only when half a period is left before the next release
PROFILE_ENV = "ESCOOTER_PROFILE_DIR"  # docs/performance.md: where each node's profile goes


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
    plan: RunPlan  # its bus is the node's (never None: a node is real time)
    board: str
    out: Path | None  # the run's folder (None: nothing is written)
    link: SupervisorLink | None = None  # supervised: the orchestrator's lines on stdin
    instance: int = 0  # which power-up of the board this process is (hil.faults.kills)


def run_node(setup: NodeSetup) -> int:
    with ExitStack() as files:
        node = _Node(setup, files)
        node.run()
    return 0


class _Node:
    """A node from power-up to report; ``files`` closes what it opened, in reverse order."""

    def __init__(self, setup: NodeSetup, files: ExitStack):
        self.setup, self.plan, self.link = setup, setup.plan, setup.link
        plan, name = setup.plan, setup.board
        self.joins_s, self.ends = kills.life(plan.faults.outages, name, setup.instance)
        self.parent = os.getppid() if self.link is not None else None
        self.files = files
        self.states: StatesWriter | None = None
        # Over a transport with no controllers of its own, the board's is emulated.
        self.controller = (None if has_bus_timing(self._bus_spec)
                           else CanController(name, can_dbc.frame_names(plan.db)))
        # a replacement's NVM is read when its power comes (run), not while it waits for it
        self.board = build_board(name, plan.scenario, plan.db, self._peripherals(self.joins_s is None))
        self.limit: TimeoutLimit | None = tightest_timeouts(
            plan.db, plan.scenario.control_rate_hz).get(self.board.node)
        self.stop_requested = StopSignals()
        self.policy = ""
        self.fault_log: TextIO | None = None
        self.fault_record = self._fault_record()
        self.journal: TxJournal | None = self._journal()
        self.collector = Collector(GC_BUDGET_PERIODS * self.board.period_s)
        self.runner: NodeRunner | None = None

    def _peripherals(self, with_nvm: bool = True) -> Peripherals:
        return Peripherals(log=sys.stderr, make_display=self._display, make_states=self._states,
                           controller=self.controller, nvm=self._nvm() if with_nvm else None)

    def _nvm(self):
        """An ECU's NVM: a file (``--nvm DIR``, else the run folder's nvm/), so that the
        process of its next power-up reads what this one wrote; RAM only without a folder."""
        setup = self.setup
        if setup.board not in ECU_NAMES:
            return None
        folder = self.plan.nvm or (setup.out / NVM_DIR if setup.out is not None else None)
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
        return open_nvm(folder, setup.board)

    def _power_cycle(self):
        """A hard reset a tester asked for (UDS ECUReset): the board built afresh in this
        process, its NVM and controller kept (the process is the bench's, not the board's)."""
        self.board = build_board(self.setup.board, self.plan.scenario, self.plan.db, self._peripherals())
        return self.board

    # -- peripherals, made on demand by the board that has them --------------------------------
    def _display(self) -> Display:
        interactive = sys.stdout.isatty() and self.link is None
        return TerminalDisplay(sys.stdout) if interactive else LogDisplay(sys.stderr)

    def _states(self) -> Callable[[tuple], None] | None:
        if self.setup.out is None:
            return None
        self.states = self.files.enter_context(closing(StatesWriter(self.setup.out / STATES_CSV)))
        return self.states.write

    def _fault_record(self) -> FaultRecord:
        """Where this board's injected faults go: its own fault log, merged into faults.log by
        `run`; a record that stays empty when nothing of the plan acts at this board."""
        setup = self.setup
        if setup.out is not None and (self.plan.faults.acts_at(setup.board) or self.plan.live):
            self.fault_log = self.files.enter_context(
                open(logs_dir(setup.out) / f"faults-{setup.board}.log", "a", encoding="utf-8"))
        return FaultRecord(self.fault_log, iface_label(self._bus_spec))

    def _journal(self) -> TxJournal | None:
        """Supervised, the node journals what it sends: `run` merges the journals into bus.log."""
        setup = self.setup
        if self.link is None or setup.out is None:
            return None
        return self.files.enter_context(closing(
            TxJournal(journal_path(logs_dir(setup.out), setup.board), iface_label(self._bus_spec))))

    @property
    def _bus_spec(self):
        assert self.plan.bus is not None, "a node runs on a real bus"
        return self.plan.bus

    # -- life ----------------------------------------------------------------------------------
    def run(self) -> None:
        setup, board = self.setup, self.board
        # a replacement has no bus until it is up
        bus = open_bus(self._bus_spec) if self.joins_s is None else None
        self.policy, why_not = use_scheduling(
            self.plan.scheduling,
            rate_monotonic_priority(board.period_s, self.plan.scenario.master_config().period_s))
        if why_not:
            print(f"{setup.board}: {why_not}; running under {self.policy}, host stalls are more likely",
                  file=sys.stderr)
        self.stop_requested.install()  # for the rest of the process
        epoch = self._wait_for_start(why_not)
        power_on_at = None
        if self.joins_s is not None:  # a replacement: powered off, and off the bus, until restart_at_s
            power_on_at, epoch = self._wait_for_power(epoch)
            bus = open_bus(self._bus_spec)
            nvm = self._nvm()  # its NVM read at its power-up: what the killed board left in it
            if nvm is not None:
                self.board.connect_nvm(nvm)
        assert bus is not None
        runner = self.runner = self._runner(bus, epoch, power_on_at)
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
        if self.link is None:
            print(f"{setup.board}: {self._bus_spec}, {self.board.period_s * 1e3:g} ms period, "
                  "starting", file=sys.stderr)
            return math.ceil(time.monotonic()) + 1.0
        _emit(protocol.Ready(setup.board, os.getpid(), self.policy, why_not))
        return self.link.wait_for_start(self.stop_requested)

    def _wait_for_power(self, epoch: float | None) -> tuple[float | None, float | None]:
        """A replacement sleeps, imported, until its kill's restart_at_s: (power-on, epoch)."""
        open_bus(self._bus_spec).shutdown()  # a first open imports the interface (ms): not at power-up
        self.collector.start()  # its start-up pause now, not in its first period
        assert self.joins_s is not None
        power_on_at = (self.link.wait_for_power(epoch, self.joins_s, self.stop_requested)
                       if epoch is not None and self.link is not None else None)
        # stopped, or the run ended, before it came back
        return power_on_at, (epoch if power_on_at is not None else None)

    def _release(self) -> Callable[[], float | None]:
        """Where the scenario's release is read: the plant knows it, the others are told it."""
        board, link = self.board, self.link
        if isinstance(board, ScenarioClock):
            return lambda: board.release_time
        return link.release if link is not None else lambda: None

    def _runner(self, bus: can.BusABC, epoch: float | None, power_on_at: float | None) -> NodeRunner:
        power = Power(cut_after_s=self.ends.down_s if self.ends is not None else None,
                      on_cut=self._power_off, before_cut=self._above_every_board, on_at=power_on_at)
        runner = NodeRunner(RunnerSetup(
            name=self.setup.board, board=self.board, bus=bus,
            epoch=epoch if epoch is not None else time.monotonic(), release=self._release(),
            faults=self.plan.faults, record=self.fault_record, limit=self.limit,
            journal=self.journal, collector=self.collector, power=power, power_cycle=self._power_cycle,
            live=self.plan.live,
            controller=ControllerBusSpec(self.controller, self._io_ids(), self.plan.bitrate,
                                         self._bus_spec.interface == "udp_multicast")
            if self.controller is not None else None))
        if epoch is None:  # stopped (or orphaned) before the start
            runner.stop.set()
        return runner

    def adopt(self, faults) -> None:
        """The fault plan with the live page's rules: this power-up's outage (a kill the page
        added) and the rules that act here, from the next tick."""
        _, self.ends = kills.life(faults.outages, self.setup.board, self.setup.instance)
        if self.runner is not None:
            self.runner.adopt(faults, self.ends.down_s if self.ends is not None else None)

    def _io_ids(self) -> frozenset[int]:
        return frozenset(m.frame_id for m in self.plan.db.messages if can_dbc.is_io(m))

    def _above_every_board(self) -> None:
        """The power cut is not the board's to delay: it preempts every board."""
        use_scheduling(self.plan.scheduling, RT_PRIORITY + 1)

    def _power_off(self, at_s: float) -> None:
        """A kill fault: what was sent and recorded is on disk, then the power goes."""
        runner = self.runner
        if self.link is not None and self.ends is not None and runner is not None:
            due = (runner.release() or 0.0) + self.ends.down_s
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
            board=setup.board, host=runner.stats.report(), stopped_by=signal_name,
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
            can_controller=asdict(self.controller.figures()) if self.controller is not None else None,
            own=_board_report(board))
        if setup.out is not None and runner.stats.periods:  # a replacement never up reports nothing
            (setup.out / f"node-{setup.board}.json").write_text(
                json.dumps(report.to_json(), indent=2) + "\n")
        if self.link is not None:
            try:
                _emit(report)
            except (BrokenPipeError, OSError):
                pass


def _board_report(board) -> protocol.BoardReport | None:
    own = board.report()
    if own is not None and not isinstance(own, protocol.BOARD_REPORTS):
        raise TypeError(f"{type(board).__name__}.report() gave a {type(own).__name__}, which the "
                        "protocol cannot carry (hil.running.realtime.protocol.BOARD_REPORTS)")
    return own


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
        if node.link is not None and (faults := node.link.take_faults()) is not None:
            node.adopt(faults)
        if not self.joined_told and runner.first_sent_at is not None:
            _emit(protocol.Joined(round(runner.first_sent_at, 6)))  # the restart's first frame
            self.joined_told = True
        if self.clock is not None:
            self._scenario_clock(self.clock)
        if node.link is not None and time.monotonic() >= self.next_status:
            self.next_status += STATUS_INTERVAL_S
            c = node.controller
            _emit(runner.stats.status(node.setup.board, sum(node.fault_record.injected.values()),
                                      f"{c.state} (TEC {c.tec}, REC {c.rec})" if c is not None else None))

    def _scenario_clock(self, clock: ScenarioClock) -> None:
        """The plant knows the release first-hand: it tells the orchestrator, which tells the
        other nodes (their fault windows count from it)."""
        node, runner = self.node, self.runner
        supervised = node.link is not None
        if not self.release_told and clock.release_time is not None:
            if supervised:
                _emit(protocol.Released(clock.release_time))
            self.release_told = True
        if clock.finished:
            if not supervised:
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
    folder = os.environ.get(PROFILE_ENV)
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
