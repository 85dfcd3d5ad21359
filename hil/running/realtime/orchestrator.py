"""The real-time main job: five board processes on one bus, supervised, recorded, summarised.

1. Start ``escooter-sil node <board> --supervised`` for every board the plan emulates (stderr ->
   logs/<board>.log), each handed the run's plan on its stdin.
2. Wait until each reports ``ready`` (imports and bus set-up are slow in emulated VMs).
3. Open our own handle on the bus, the tap: every frame -> logs/tap.log and the live view.
4. Send every node the same start time on the shared monotonic clock.
5. Supervise: a node that dies is reported with its name, exit status and last log lines and the
   run stops, unless the scenario killed it on purpose; the plant says when it is done.
6. Stop all nodes (SIGTERM: they shut down cleanly; SIGKILL after ``STOP_GRACE_S``), reap
   them, write summary.json with the verdict (``hil.evidence.verdict``): a node that reports a
   scheduling gap longer than its frames' tightest timeout allows makes it "host overrun",
   whatever the scooter did. bus.log (and the --record file) is merged from what each node
   journalled it sent and what the tap heard from elsewhere (``hil.running.realtime.journal``):
   a frame a node sent that bus.log lacks makes it "evidence incomplete". Ctrl-C or SIGTERM at
   any point keeps what was recorded. Nodes also stop by themselves if this process dies.

With external boards in the plan (``run --external BOARD``), their seats are left empty for the
user's own (``hil.running.realtime.seats``): the run prints what they must do, starts the
others, waits for their first valid frame, then runs as above; their frames are the tap's, and
a silence of one stops the run, named as its doing.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from hil.errors import RunError, Terminated
from hil.evidence.run_folder import logs_dir
from hil.evidence.summary import write_summary
from hil.faults import kills
from hil.faults.record import Counts
from hil.running.plan import RELEASE_TIMEOUT_S, RunPlan
from hil.running.realtime import protocol
from hil.running.realtime.babbler import BabblingNode
from hil.running.realtime.children import BoardProcesses
from hil.running.realtime.diag import RunTester
from hil.running.realtime.events import NodeEvents
from hil.running.realtime.journal import MergeCounts
from hil.running.realtime.report import RunRecord, summarise_realtime
from hil.running.realtime.seats import DEFAULT_TIMEOUT_S, ExternalSeats, boards_of, instructions
from hil.running.realtime.status import BusMonitor, StatusLine
from hil.running.realtime.tap import Tap, write_bus_log
from hil.signals import StopSignals
from hil.transport.spec import timing_of

START_DELAY_S = 0.3  # between sending the start time and the first period
# SIGTERM, then this long for the nodes to write their reports and exit, then SIGKILL: a node
# of an emulated VM writing a 10 s run's figures takes seconds (docs/runs.md, stopping).
STOP_GRACE_S = 20.0
TAP_CATCH_UP_S = 3.0  # longest wait, after the plant's end, for the tap to hear the bus up to it
FINISH_SLACK_S = 10.0  # the plant must end its scenario within this of its duration
STATUS_EVERY_S = 0.2  # the live status line's redraws


class Orchestrator:
    def __init__(self, plan: RunPlan, out_dir: Path, record: Path | None = None,
                 ready_timeout_s: float = 120.0, stream=None,
                 external_timeout_s: float = DEFAULT_TIMEOUT_S, listeners=(), control=None):
        assert plan.bus is not None, "a real-time run needs a bus"
        self.plan, self.sc, self.spec, self.db = plan, plan.scenario, plan.bus, plan.db
        self.out = Path(out_dir)
        self.record = record
        self.ready_timeout_s = ready_timeout_s
        self.stream = stream or sys.stderr
        self.boards = BoardProcesses(self.out, plan)
        self.events = NodeEvents(self.boards, plan.faults.outages, self._say)
        self.stop_signals = StopSignals()
        self.external = boards_of(plan.external, self.db, self.sc.control_rate_hz)
        self.external_timeout_s = external_timeout_s
        self.seats = ExternalSeats(self.external, external_timeout_s, self.db)
        self.wall_start: float | None = None
        self.listeners = tuple(listeners)  # more of the tap's listeners (run --watch's page)
        self.tester: RunTester | None = None  # the run's tester, once the boards have started
        self.control = control  # the live page's (hil.drive.control.RunControl), or None
        self.babbler: BabblingNode | None = None

    @property
    def injected(self) -> list[dict]:
        """What the kill faults did so far (``hil.faults.kills.record``)."""
        return self.events.injected

    # -- life cycle ---------------------------------------------------------------------------
    def run(self) -> dict:
        """Runs the plan; returns the summary (a run that could not complete, because a board
        died or the master never balanced, has the verdict "stopped" and the reason in
        ``stopped_because``). Ctrl-C / SIGTERM write the summary and propagate: the
        supervision loops take them at their next poll (``StopSignals``), and a signal during
        the clean-up does not cut it short."""
        with self.stop_signals:
            return self._run()

    def _run(self) -> dict:
        logs_dir(self.out)
        tap: Tap | None = None
        read: tuple[dict[str, list | str] | None, list[dict]] = (None, [])
        stopped_because = "not started"
        try:
            self._spawn()
            self._wait_ready()
            if (note := scheduling_note(self.boards.up.values())) is not None:
                self._say(note)
            tap = Tap(self.out, self.spec, self.db, [self.seats.watch, *self.listeners])
            self._start()
            epoch, release = self.events.epoch, lambda: self.events.release_time
            assert epoch is not None  # set by _start
            self.babbler = BabblingNode.bring(None, self.plan, self.out, epoch, release)
            self.tester = RunTester(self.plan, self.out, epoch, release)
            if self.control is not None:
                self.control.attach(self)
            stopped_because = self._supervise(tap.monitor)
            if stopped_because in ("fell", "scenario complete"):  # the ECUs are still up
                self._say("reading the ECUs' fault memory (UDS) ...")
                read = self.tester.finish(read=True)
        except KeyboardInterrupt as exc:
            stopped_because = ("terminated (SIGTERM)" if isinstance(exc, Terminated)
                               else "interrupted (Ctrl-C)")
            raise
        except RunError as exc:
            stopped_because = str(exc)
        finally:
            if self.tester is not None and not self.tester.finished:
                read = self.tester.finish(read=False)
            if self.control is not None:
                self.control.detach(self._say)
            stop_time = time.monotonic()
            self.boards.stop(STOP_GRACE_S)
            self.events.drain()  # the last protocol lines (exit reports) the readers queued
            self.boards.reports_from_files()
            if tap is not None:
                tap.stop()
            babbled = self.babbler.stop() if self.babbler is not None else None
            self._say("writing bus.log from the boards' journals ...")
            evidence = write_bus_log(self.out, self.record)
            summary = summarise_realtime(self._record(evidence, tap, stop_time, stopped_because,
                                                      babbled, read))
            if tap is not None:
                tap.shutdown()
            write_summary(self.out, summary)
        return summary

    def _spawn(self) -> None:
        """Every emulated board, and a replacement for every kill with a restart: started now,
        so that it is imported and waiting when its time comes."""
        for name in self.plan.emulated:
            self.boards.start(name)
        for name, instance in kills.restarts(self.plan.faults.outages):
            self.boards.start(name, instance)

    def add_faults(self, texts: list[str]) -> None:
        """Rules the live page adds (in this thread), placed as the scenario's (a ScenarioError
        refuses them, nothing changed), then sent to every node (``BoardProcesses.adopt``)."""
        plan, events = self.plan.with_faults(texts, "the page's fault"), self.events
        self.plan, self.sc, events.outages = plan, plan.scenario, plan.faults.outages
        assert events.epoch is not None  # the page drives a started run
        self.boards.adopt(plan, events.epoch, events.release_time)
        self.babbler = BabblingNode.bring(self.babbler, plan, self.out, events.epoch,
                                          lambda: events.release_time)

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        while not all(c.ready for c in self.boards.all()):
            self.stop_signals.raise_if_stopped()
            self.events.next(0.1)
            for child in self.boards.all():
                if not child.ready and child.proc.poll() is not None:
                    raise (self.events.died(child)
                           or RunError(f"board {child.name} ended before it was ready"))
            if time.monotonic() > deadline:
                late = [c.name for c in self.boards.all() if not c.ready]
                raise RunError(f"boards not ready after {self.ready_timeout_s:g} s: {', '.join(late)}")

    def _start(self) -> None:
        """Every node gets the same start time on the shared monotonic clock."""
        self._say(f"all boards ready on {self.spec}; watch it from another terminal with:\n"
                  f"  escooter-sil dump {' '.join(self.spec.cli_args)} --decode")
        if self.external:
            fifo = any(c.ready is not None and c.ready.scheduling.startswith("SCHED_FIFO")
                       for c in self.boards.up.values())
            self._say(instructions(self.external, self.spec, self.sc.control_rate_hz,
                                   self.external_timeout_s, fifo))
        self.events.epoch = time.monotonic() + START_DELAY_S
        self.wall_start = time.time() + START_DELAY_S
        self.boards.tell_all(protocol.start_line(self.events.epoch))
        if self.external:
            self.seats.wait_joined(self._meanwhile)
            self._say(f"external {', '.join(self.external)} joined; the run goes on")

    def _meanwhile(self) -> None:
        """While waiting for an external board: the run's own supervision."""
        self.stop_signals.raise_if_stopped()
        self.events.next(0.05)
        self.events.check_alive()

    def _record(self, evidence: MergeCounts | str, tap: Tap | None, stop_time: float,
                stopped_because: str, babbled: tuple[Counts, dict] | None,
                read: tuple[dict[str, list | str] | None, list[dict]]) -> RunRecord:
        up, events, epoch = self.boards.up, self.events, self.events.epoch
        return RunRecord(
            out=self.out, scenario=self.sc, db=self.db, bus=str(self.spec), bus_timing=timing_of(self.spec),
            stopped_because=stopped_because,
            window_s=stop_time - epoch if epoch is not None else None,
            wall_start=self.wall_start,
            reports={n: c.report for n, c in up.items()},
            ready={n: c.ready for n, c in up.items()},
            exit_status={n: c.proc.returncode for n, c in up.items()},
            injected=events.injected,
            finished_fell=events.finished.fell if events.finished is not None else None,
            release_time=events.release_time,
            tap_undecodable=tap.undecodable if tap is not None else None,
            evidence=evidence,
            external=self.external,
            external_report=self.seats.report(self.wall_start) if self.external else {},
            external_missing=self.seats.missing,
            babbler=babbled, dtcs=read[0], diag=read[1],
            tester_sent=self.tester.sent_by_message() if self.tester is not None else {},
            bench_sent=self.control.bench_sent if self.control is not None else {})

    def _say(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    # -- supervision ----------------------------------------------------------------------------
    def _supervise(self, monitor: BusMonitor) -> str:
        """Until the scenario ends; returns why it did (a board's death raises RunError)."""
        events = self.events
        assert events.epoch is not None
        epoch = events.epoch
        status = StatusLine(monitor, self.stream)
        # An external board may calibrate from when it joined, not from our start.
        held_from = self.seats.joined_at if self.seats.joined_at is not None else epoch
        hold_limit = held_from + self.sc.master_config().calibration_s + RELEASE_TIMEOUT_S
        next_draw = 0.0
        while True:
            self.stop_signals.raise_if_stopped()
            if events.next(0.02 if self.control is not None else 0.05):  # the page: more often
                events.drain()
            if self.control is not None:
                self.control.serve()
            ended = self._ended(epoch)
            if ended is not None:
                return ended
            events.check_alive()
            self._check_progress(time.monotonic(), epoch, hold_limit)
            now = time.monotonic()
            if now >= next_draw:
                status.show(max(0.0, now - epoch), events.misses(), overruns=events.overruns(),
                            faults=events.faults_injected() if self.sc.faults else None)
                next_draw = now + STATUS_EVERY_S

    def _ended(self, epoch: float) -> str | None:
        finished = self.events.finished
        if self.external:
            ended = self._check_external(epoch)
            if ended is not None:
                return ended
        if finished is not None and not (self.external and self._external_may_be_why()):
            return "fell" if finished.fell else "scenario complete"
        plant = self.boards.up.get("plant")
        if plant is not None and plant.killed_on_purpose and plant.proc.poll() is not None:
            return "plant killed (injected fault)"  # the world stopped: nothing more to see
        return None

    def _check_external(self, epoch: float) -> str | None:
        """The release, when the plant is external; a silent external board stops the run.
        Returns "scenario complete" once an external plant's scenario time is over."""
        assert self.wall_start is not None
        events = self.events
        if events.release_time is None:
            release = self.seats.release_time(self.wall_start)
            if release is not None:
                events.released(release)
        self.seats.check_silence(self.wall_start, events.release_time)
        if (self.seats.plant and events.release_time is not None
                and time.monotonic() > epoch + events.release_time + self.sc.duration_s):
            return "scenario complete"
        return None

    def _external_may_be_why(self) -> bool:
        """A fall while an external board is quiet waits for its silence limit to tell; and
        until the tap has heard the bus up to the plant's end (a tap behind on a busy host
        has not heard the silence yet), for at most TAP_CATCH_UP_S."""
        events = self.events
        assert events.finished is not None and self.wall_start is not None
        if self.seats.quiet():
            return True
        if events.release_time is None or events.finished_seen_at is None:
            return False
        ended_wall = self.wall_start + events.release_time + events.finished.t
        return (not self.seats.heard_up_to(ended_wall)
                and time.monotonic() < events.finished_seen_at + TAP_CATCH_UP_S)

    def _check_progress(self, now: float, epoch: float, hold_limit: float) -> None:
        """The master must start balancing, and the plant finish, in time."""
        release = self.events.release_time
        if release is None and now > hold_limit:
            where = ("the external master's own log" if "master" in self.external
                     else self.out / "logs" / "master.log")
            raise RunError("the master never started balancing (plant still held after "
                           f"{hold_limit - epoch:g} s); see {where}")
        if release is not None and now > epoch + release + self.sc.duration_s + FINISH_SLACK_S:
            raise RunError("the plant did not finish its scenario in time; "
                           f"see {self.out / 'logs' / 'plant.log'}")


def scheduling_note(children) -> str | None:
    """One line when a board could not have SCHED_FIFO (the control boards' reason)."""
    notes = [c.ready.scheduling_note for c in children
             if c.ready is not None and c.ready.scheduling_note]
    if not notes:
        return None
    return (f"boards run under the normal scheduler: {notes[0]}; a busy host may then stall them "
            "(a host overrun, named in the verdict)")
