"""Run one board as an OS process in real time (the same board code as lockstep).

Started by hand, a node aligns its periods to the next whole second of the monotonic clock, so
nodes started separately still share one schedule, and runs until SIGINT or SIGTERM (the plant
also stops when its scenario is over). `escooter-sil run` starts nodes with --supervised: they
then report on stdout, wait for the orchestrator's start time and stop when it goes away.
SIGINT/SIGTERM stop a node cleanly: motor slaves command zero torque first, logs are flushed.

The board's debug port (its state transitions with cause and evidence) is this process's
stderr, which `run` writes to logs/<board>.log. The node runs under SCHED_FIFO where it may
(``hil.host``) and says in one line when it may not.

Test-only: ESCOOTER_TEST_STALL=BOARD@T:MS makes that board's process sleep MS milliseconds once,
at board time T s (seconds since the start), like a host that did not schedule it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

from firmware.hal.display import LogDisplay, TerminalDisplay
from hil import run_folder
from hil.boards import BOARD_NAMES, build_board
from hil.cli.common import add_dbc_argument, load_dbc
from hil.candump import iface_label
from hil.cli.run import add_scenario_arguments, load_scenario
from hil.errors import EscooterError
from hil.faults import kills
from hil.faults.record import FaultRecord
from hil.faults.rules import resolve
from hil.host import (RT_PRIORITY, Collector, StopSignals, add_scheduling_argument,
                      rate_monotonic_priority, use_normal_scheduling, use_scheduling)
from hil.journal import TxJournal, journal_path
from hil.orchestrator import PROTOCOL_PREFIX
from hil.outputs import STATES_CSV, StatesWriter, logs_dir, receive_errors
from hil.realtime import SLEEP_SLICE_S, NodeRunner
from hil.transport.spec import add_bus_arguments, check_for_processes, open_bus, spec_from_args
from hil.verdict import tightest_timeouts

NAME = "node"
HELP = "run one board as a real-time process on a CAN bus"
STATUS_INTERVAL_S = 1.0
STALL_ENV = "ESCOOTER_TEST_STALL"
GC_BUDGET_PERIODS = 0.5  # collect only when half a period is left before the next release


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("board", choices=list(BOARD_NAMES), help="which board this process runs")
    add_bus_arguments(p)
    add_scenario_arguments(p)
    p.add_argument("--variant", type=int, default=0,
                   help="index of the [sweep] combination to run (default: 0)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="folder for the plant's states.csv and this node's report: new, empty, "
                        "or a run's (nodes of one run share it) (default: none, nothing is written)")
    add_dbc_argument(p)
    add_scheduling_argument(p)
    p.add_argument("--supervised", action="store_true", help=argparse.SUPPRESS)
    # Which power-up of the board this process is (hil.faults.kills): 0 starts the run, n > 0
    # is a replacement that waits, imported, until the n-th kill's restart_at_s.
    p.add_argument("--instance", type=int, default=0, help=argparse.SUPPRESS)


def _emit(kind: str, payload: dict | str = "") -> None:
    text = payload if isinstance(payload, str) else json.dumps(payload, separators=(",", ":"))
    sys.stdout.write(f"{PROTOCOL_PREFIX} {kind} {text}\n")
    sys.stdout.flush()


def _die_with_parent() -> None:
    """Linux: have the kernel send SIGTERM when the orchestrator dies (polling covers the rest)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def _test_stall(board: str) -> tuple[float, float] | None:
    """ESCOOTER_TEST_STALL=master@2.0:40 -> (2.0, 0.040) for the master, None otherwise."""
    text = os.environ.get(STALL_ENV, "")
    name, _, rest = text.partition("@")
    if name != board:
        return None
    at, _, ms = rest.partition(":")
    try:
        return float(at), float(ms) / 1e3
    except ValueError:
        raise EscooterError(f"{STALL_ENV}={text!r}: write BOARD@T_S:MS, e.g. master@2.0:40") from None


def main(args: argparse.Namespace) -> int:
    sc = load_scenario(args)
    variants = sc.variants()
    if not 0 <= args.variant < len(variants):
        raise EscooterError(f"--variant {args.variant}: the scenario has {len(variants)} variant(s)")
    sc = variants[args.variant]
    joins_s, ends = kills.life(sc.outages, args.board, args.instance)
    if args.instance and joins_s is None:
        raise EscooterError(f"--instance {args.instance}: {args.board} does not come back that often")
    db = load_dbc(args.dbc)
    spec = spec_from_args(args)
    check_for_processes(spec, "a node")
    parent = os.getppid() if args.supervised else None
    if args.supervised:
        _die_with_parent()

    out = run_folder.join(args.out, command=args.command_line) if args.out is not None else None
    states = None
    if args.board == "plant" and out is not None:
        states = StatesWriter(out / STATES_CSV)
    display = None
    if args.board == "hmi":
        interactive = sys.stdout.isatty() and not args.supervised
        display = TerminalDisplay(sys.stdout) if interactive else LogDisplay(sys.stderr)
    board = build_board(args.board, sc, db, states.write if states else None, display, sys.stderr)
    limit = tightest_timeouts(db, sc.control_rate_hz).get(board.node)
    stall = _test_stall(args.board)
    bus = open_bus(spec) if joins_s is None else None  # a replacement has none until it is up
    policy, why_not = use_scheduling(
        args.scheduling, rate_monotonic_priority(board.period_s, sc.master_config().period_s))
    if why_not:
        print(f"{args.board}: {why_not}; running under {policy}, host stalls are more likely",
              file=sys.stderr)

    stop_requested = StopSignals().install()  # for the rest of the process

    link = None
    if args.supervised:
        _emit("ready", {"board": args.board, "pid": os.getpid(), "scheduling": policy,
                        "scheduling_note": why_not})
        link = SupervisorLink(stop_requested)
        epoch = link.wait_for_start()
    else:
        epoch = math.ceil(time.monotonic()) + 1.0
        print(f"{args.board}: {spec}, {board.period_s * 1e3:g} ms period, starting", file=sys.stderr)
    collector = Collector(GC_BUDGET_PERIODS * board.period_s)
    power_on_at = None
    if joins_s is not None:  # a replacement: powered off, and off the bus, until restart_at_s
        open_bus(spec).shutdown()  # a first open imports the interface (ms): not at power-up
        collector.start()  # its start-up pause now, not in its first period
        power_on_at = link.wait_for_power(epoch, joins_s) if epoch is not None else None
        if power_on_at is None:
            epoch = None  # stopped, or the run ended, before it came back
        bus = open_bus(spec)
    fault_log = None
    faults = None
    fault_record = FaultRecord(None)  # stays empty when no rule acts at this board
    targets = resolve(sc.faults, db, BOARD_NAMES)
    if any(t.board == args.board for t in targets):
        if out is not None:  # merged into faults.log by `run`
            fault_log = open(logs_dir(out) / f"faults-{args.board}.log", "a", encoding="utf-8")
        fault_record = FaultRecord(fault_log, iface_label(spec))
        faults = (args.board, targets, sc.seed, fault_record)
    # Supervised, the node journals what it sends: `run` merges the journals into bus.log.
    journal = (TxJournal(journal_path(logs_dir(out), args.board), iface_label(spec))
               if args.supervised and out is not None else None)
    def power_off(at_s: float) -> None:
        """A kill fault: what was sent and recorded is on disk, then the power goes."""
        if args.supervised:
            _emit("killed", {"rule": ends.rule.index, "at_s": round(at_s, 6)})
        for stream in (journal, states, fault_log):
            if stream is not None:
                stream.flush()
        # The process's teardown (unmapping ~150 MB) must not run at a real-time priority:
        # there it would hold off the boards still running, a host overrun of our own making.
        use_normal_scheduling()
        os.kill(os.getpid(), signal.SIGKILL)

    runner = NodeRunner(board, bus, epoch if epoch is not None else time.monotonic(), limit,
                        stall=stall, collector=collector, faults=faults, journal=journal,
                        power_off_after_s=ends.down_s if ends is not None else None,
                        on_power_off=power_off, power_on_at=power_on_at,
                        # the power cut is not the board's to delay: it preempts every board
                        before_power_cut=lambda: use_scheduling(args.scheduling, RT_PRIORITY + 1))
    if epoch is None:  # stopped (or orphaned) before the start
        runner.stop.set()
    if link is not None:
        link.runner = runner

    next_status = [time.monotonic() + STATUS_INTERVAL_S]
    finished_told = [False]
    release_told = [False]
    joined_told = [joins_s is None]

    def on_period() -> None:
        if stop_requested.stopped:
            runner.stop.set()
        if not joined_told[0] and runner.first_sent_at is not None:
            _emit("joined", {"at_s": round(runner.first_sent_at, 6)})  # the restart's first frame
            joined_told[0] = True
        if args.board == "plant" and not release_told[0] and board.release_time is not None:
            runner.release_time = board.release_time  # the plant knows it first-hand
            if args.supervised:
                _emit("released", {"t": board.release_time})  # the other nodes' fault windows
            release_told[0] = True
        if args.board == "plant" and board.finished:
            if args.supervised:
                if not finished_told[0]:
                    _emit("finished", {"fell": board.plant.fall.fell, "t": board.plant.t})
                    finished_told[0] = True
            else:
                runner.stop.set()
        if args.supervised and time.monotonic() >= next_status[0]:
            next_status[0] += STATUS_INTERVAL_S
            _emit("status", {"board": args.board, **runner.stats.counters(),
                             "faults_injected": sum(fault_record.injected.values())})

    # Everything built so far lives for the whole run: keep the cyclic GC from walking it
    # (a full collection over numpy/scipy's objects is a multi-millisecond pause).
    if joins_s is None:
        collector.start()
    cpu_at_start = time.process_time()
    profile_dir = os.environ.get("ESCOOTER_PROFILE_DIR")  # developers: where the time goes
    profiler = None
    if profile_dir:
        import cProfile

        profiler = cProfile.Profile()
        profiler.enable()
    try:
        runner.run(on_period, parent)
    finally:
        use_normal_scheduling()
        if profiler is not None:
            profiler.disable()
            Path(profile_dir).mkdir(parents=True, exist_ok=True)
            profiler.dump_stats(str(Path(profile_dir) / f"{args.board}.prof"))
        collector.stop()
        runner.close()
        if states is not None:
            states.close()
        if fault_log is not None:
            fault_log.close()
        if journal is not None:
            journal.close()
        edge = runner.edge
        if stop_requested.signal_name:  # on the node's log, which `run` quotes if it matters
            print(f"{args.board}: stopped by {stop_requested.signal_name}", file=sys.stderr, flush=True)
        report = {"board": args.board, **runner.stats.as_dict(),
                  "stopped_by": stop_requested.signal_name,
                  "scheduling": policy,
                  "timeout_limit": ({"message": limit.message, "timeout_ms": round(limit.timeout_s * 1e3, 3),
                                     "overrun_gap_ms": round(runner.overrun_gap_s * 1e3, 3)}
                                    if limit else None),
                  "rejected_frames": board.port.stats.rejected,
                  "lost_frames": board.port.stats.lost,
                  "receive_errors": receive_errors(board.port.stats, edge.errors),
                  "sent": runner.sent_by_message(),
                  "journal_errors": journal.errors if journal is not None else None,
                  "faults": fault_record.counts(),
                  "gc_collections": collector.collections,
                  "dropped_own_frames": edge.dropped_own,
                  "cpu_s": round(time.process_time(), 3),
                  "cpu_in_loop_s": round(time.process_time() - cpu_at_start, 3)}
        if args.board == "master":
            report["state"], report["fault"] = board.state.name, board.fault.name
        if args.board == "plant":
            report["release_time_s"] = board.release_time
            report["fell"] = board.plant.fall.fell
            report["fall_time_s"] = board.plant.fall.time_s
        if out is not None and runner.stats.periods:  # a replacement never up reports nothing
            (out / f"node-{args.board}.json").write_text(json.dumps(report, indent=2) + "\n")
        if args.supervised:
            try:
                _emit("exit", report)
            except (BrokenPipeError, OSError):
                pass
    return 0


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
            parts = line.split()
            if len(parts) == 2 and parts[0] == "start" and self.epoch is None:
                self.epoch = float(parts[1])
                self._started.set()
            elif len(parts) == 2 and parts[0] == "release":
                self._release = float(parts[1])
                if self.runner is not None:
                    self.runner.release_time = self._release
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
            left = SLEEP_SLICE_S if self._release is None else \
                epoch + self._release + after_release_s - time.monotonic()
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
