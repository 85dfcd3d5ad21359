"""The real-time main job: five board processes on one bus, supervised, recorded, summarised.

1. Start ``escooter-sil node <board> --supervised`` for every board (stderr -> logs/<board>.log).
2. Wait until each reports ``ready`` (imports and bus set-up are slow in emulated VMs).
3. Open our own handle on the bus, the tap: every frame -> logs/tap.log and the live view.
4. Send every node the same start time on the shared monotonic clock.
5. Supervise: a node that dies is reported with its name, exit status and last log lines and the
   run stops, unless the scenario killed it on purpose ([[kill]]); the plant says when it is done.
6. Stop all nodes (SIGTERM: they shut down cleanly), reap them, write summary.json with the
   verdict (``hil.evidence.verdict``): a node that reports a scheduling gap longer than its frames'
   tightest timeout allows makes it "host overrun", whatever the scooter did. bus.log (and the
   --record file) is merged from what each node journalled it sent and what the tap heard from
   elsewhere (``hil.running.realtime.journal``): a frame a node sent that bus.log lacks makes it "evidence
   incomplete". Ctrl-C or SIGTERM at any point keeps what was recorded. Nodes also stop by
   themselves if this process dies.

With ``--external BOARD`` that board's seat is left empty for the user's own
(``hil.running.realtime.external``): the run prints what it must do, starts the others, waits
for its first valid frame, then runs as above; its frames are the tap's, and a silence of it
stops the run, named as its doing.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

from hil.errors import RunError, Terminated
from hil.evidence.run_folder import logs_dir
from hil.evidence.summary import write_summary
from hil.faults import kills
from hil.running.boards import BOARD_NAMES
from hil.running.lockstep import RELEASE_TIMEOUT_S
from hil.running.realtime import protocol
from hil.running.realtime.children import BoardProcesses, Child, Event
from hil.running.realtime.external import DEFAULT_TIMEOUT_S, ExternalBoard, instructions
from hil.running.realtime.journal import MergeCounts
from hil.running.realtime.report import RunRecord, summarise_realtime
from hil.running.realtime.seats import ExternalSeats
from hil.running.realtime.status import BusMonitor, Dashboard
from hil.running.realtime.tap import Tap, write_bus_log
from hil.scenarios.scenario import Scenario
from hil.signals import StopSignals
from hil.transport.spec import BusSpec

START_DELAY_S = 0.3  # between sending the start time and the first period
STOP_GRACE_S = float(os.environ.get("ESCOOTER_STOP_GRACE_S", "20"))
TAP_CATCH_UP_S = 3.0  # longest wait, after the plant's end, for the tap to hear the bus up to it


class Orchestrator:
    def __init__(self, scenario: Scenario, scenario_args: list[str], out_dir: Path, spec: BusSpec,
                 db, record: Path | None = None, ready_timeout_s: float = 120.0,
                 stream=None, external: dict[str, ExternalBoard] | None = None,
                 external_timeout_s: float = DEFAULT_TIMEOUT_S, listeners=()):
        self.sc = scenario
        self.out = Path(out_dir)
        self.spec = spec
        self.db = db
        self.record = record
        self.ready_timeout_s = ready_timeout_s
        self.stream = stream or sys.stderr
        self.boards = BoardProcesses(self.out, spec, scenario_args)
        self.outages = scenario.outages
        self.status: dict[str, protocol.Status] = {}
        self.finished: protocol.Finished | None = None
        self.finished_seen_at: float | None = None  # monotonic
        self.injected: list[dict] = []  # what the kill faults did (hil.faults.kills.record)
        self.epoch: float | None = None
        self.release_time: float | None = None  # board time, from the plant
        self.stop_signals = StopSignals()
        self.external = external or {}
        self.external_timeout_s = external_timeout_s
        self.seats = ExternalSeats(self.external, external_timeout_s, db)
        self.wall_start: float | None = None
        self.listeners = tuple(listeners)  # more of the tap's listeners (run --watch's page)

    # -- life cycle ---------------------------------------------------------------------------
    def run(self) -> dict:
        """Runs the scenario; returns the summary (a run that could not complete, because a
        board died or the master never balanced, has the verdict "stopped" and the reason in
        ``stopped_because``). Ctrl-C / SIGTERM write the summary and propagate: the
        supervision loops take them at their next poll (``StopSignals``), and a signal during
        the clean-up does not cut it short."""
        with self.stop_signals:
            return self._run()

    def _run(self) -> dict:
        self.out.mkdir(parents=True, exist_ok=True)
        logs_dir(self.out)
        tap: Tap | None = None
        stopped_because = "not started"
        stop_time = None
        try:
            self._spawn()
            self._wait_ready()
            self._say_scheduling()
            tap = Tap(self.out, self.spec, self.db, [self.seats.watch, *self.listeners])
            self._start()
            stopped_because = self._supervise(tap.monitor)
        except KeyboardInterrupt as exc:
            stopped_because = ("terminated (SIGTERM)" if isinstance(exc, Terminated)
                               else "interrupted (Ctrl-C)")
            raise
        except RunError as exc:
            stopped_because = str(exc)
        finally:
            stop_time = time.monotonic()
            self._stop_all()
            if tap is not None:
                tap.stop()
            self._say("writing bus.log from the boards' journals ...")
            evidence = write_bus_log(self.out, self.record)
            summary = summarise_realtime(self._record(evidence, tap, stop_time, stopped_because))
            if tap is not None:
                tap.shutdown()
            write_summary(self.out, summary)
        return summary

    def _start(self) -> None:
        """Every node gets the same start time on the shared monotonic clock."""
        self._say(f"all boards ready on {self.spec}; watch it from another terminal with:\n"
                  f"  escooter-sil dump {' '.join(self.spec.cli_args)} --decode")
        if self.external:
            fifo = any(c.ready is not None and c.ready.scheduling.startswith("SCHED_FIFO")
                       for c in self.boards.up.values())
            self._say(instructions(self.external, self.spec, self.sc.control_rate_hz,
                                   self.external_timeout_s, fifo))
        self.epoch = time.monotonic() + START_DELAY_S
        self.wall_start = time.time() + START_DELAY_S
        self.boards.tell_all(protocol.start_line(self.epoch))
        self._wait_external()

    def _record(self, evidence: MergeCounts | str, tap: Tap | None, stop_time: float,
                stopped_because: str) -> RunRecord:
        up = self.boards.up
        return RunRecord(
            out=self.out, scenario=self.sc, db=self.db, bus=str(self.spec),
            stopped_because=stopped_because,
            window_s=stop_time - self.epoch if self.epoch is not None else None,
            wall_start=self.wall_start,
            reports={n: c.report for n, c in up.items()},
            ready={n: c.ready for n, c in up.items()},
            exit_status={n: c.proc.returncode for n, c in up.items()},
            injected=self.injected,
            finished_fell=self.finished.fell if self.finished is not None else None,
            release_time=self.release_time,
            tap_undecodable=tap.undecodable if tap is not None else None,
            evidence=evidence,
            external=self.external,
            external_report=self.seats.report(self.wall_start) if self.external else {},
            external_missing=self.seats.missing)

    def _say_scheduling(self) -> None:
        """One line when a board could not have SCHED_FIFO (the control boards' reason)."""
        notes = [c.ready.scheduling_note for c in self.boards.up.values()
                 if c.ready is not None and c.ready.scheduling_note]
        if notes:
            self._say(f"boards run under the normal scheduler: {notes[0]}; a busy host may then "
                      "stall them (a host overrun, named in the verdict)")

    def _say(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def _spawn(self) -> None:
        """Every board, and a replacement for every kill with a restart: started now, so that
        it is imported and waiting when its time comes."""
        for name in BOARD_NAMES:
            if name not in self.external:
                self.boards.start(name)
        for name, instance in kills.restarts(self.outages):
            self.boards.start(name, instance)

    def _tell_release(self) -> None:
        assert self.release_time is not None
        self.boards.tell_all(protocol.release_line(self.release_time))

    # -- what the nodes say ---------------------------------------------------------------------
    def _handle(self, child: Child, event: protocol.Event | protocol.Garbled) -> None:
        name = child.name
        if isinstance(event, protocol.Ready):
            child.ready = event
        elif isinstance(event, protocol.Released):
            self.release_time = event.t
            self._tell_release()
        elif isinstance(event, protocol.Status):
            self.status[name] = event
        elif isinstance(event, protocol.NodeReport):
            child.report = event
        elif isinstance(event, protocol.Finished):
            self.finished, self.finished_seen_at = event, time.monotonic()
        elif isinstance(event, protocol.Killed):  # a kill fault: the node cut its own power
            child.killed_on_purpose = True
            outage = kills.of_board(self.outages, name)[child.instance]
            record = kills.record(outage, event.at_s)
            # how late the cut came, when the node began to sleep to it (in time: a late cut is
            # a wake-up the host made late), and its longest scheduling gap before it
            record.update(late_ms=round((event.at_s - event.due_s) * 1e3, 3),
                          aimed_at_s=event.aimed_at_s,
                          last_release_late_ms=event.last_release_late_ms,
                          longest_gap_ms=event.longest_gap_ms)
            self.injected.append(record)
            self._say(f"injected fault: killed {name} at t = {outage.down_s:g} s")
        elif isinstance(event, protocol.Joined):  # a replacement is up: its first frame went out
            self.boards.joined(child)
            record = next(r for r in reversed(self.injected) if r["kill"] == name)
            record["restarted_at_s"] = event.at_s
            self._say(f"injected fault: {name} back at t = {record['restart_at_s']:g} s")
        elif isinstance(event, protocol.Garbled):  # a node's bug: named, not a crash of ours
            self._say(f"board {name} wrote a protocol line that does not parse: {event.line!r}")

    def _handle_next(self, timeout: float) -> bool:
        """One event of a node, if one comes within ``timeout``; whether one came."""
        event: Event | None = self.boards.next_event(timeout)
        if event is not None:
            self._handle(*event)
        return event is not None

    def _died(self, child: Child) -> RunError | None:
        """Why a board's process ended, as the error that stops the run; None when a kill
        fault ended it (its "killed" line may come just after its exit is seen)."""
        if child.proc.poll() == -signal.SIGKILL and self._kill_due(child):
            self._handle_until(lambda: child.killed_on_purpose, 0.5)
            if child.killed_on_purpose:
                return None
        self._handle_until(lambda: child.report is not None, 0.5)  # its exit report may be queued
        return RunError(child.death())

    def _handle_until(self, done, within_s: float) -> None:
        deadline = time.monotonic() + within_s
        while not done() and time.monotonic() < deadline:
            self._handle_next(0.05)

    def _kill_due(self, child: Child) -> bool:
        """Whether the kill schedule cuts this process's power by now (give or take 50 ms)."""
        _, ends = kills.life(self.outages, child.name, child.instance)
        if ends is None or self.release_time is None or self.epoch is None:
            return False
        return time.monotonic() - self.epoch >= self.release_time + ends.down_s - 0.05

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        while not all(c.ready for c in self.boards.all()):
            self.stop_signals.raise_if_stopped()
            self._handle_next(0.1)
            for child in self.boards.all():
                if not child.ready and child.proc.poll() is not None:
                    raise self._died(child) or RunError(f"board {child.name} ended before it was ready")
            if time.monotonic() > deadline:
                late = [c.name for c in self.boards.all() if not c.ready]
                raise RunError(f"boards not ready after {self.ready_timeout_s:g} s: {', '.join(late)}")

    def _check_alive(self) -> None:
        for child in self.boards.all():
            if child.proc.poll() is not None and not child.killed_on_purpose:
                error = self._died(child)
                if error is not None:
                    raise error

    # -- an external board in a seat ------------------------------------------------------------
    def _wait_external(self) -> None:
        if not self.external:
            return

        def meanwhile() -> None:
            self.stop_signals.raise_if_stopped()
            self._handle_next(0.05)
            self._check_alive()

        self.seats.wait_joined(meanwhile)
        self._say(f"external {', '.join(self.external)} joined; the run goes on")

    def _check_external(self, epoch: float) -> str | None:
        """The release, when the plant is external; a silent external board stops the run.
        Returns "scenario complete" once an external plant's scenario time is over."""
        assert self.wall_start is not None
        if self.release_time is None:
            self.release_time = self.seats.release_time(self.wall_start)
            if self.release_time is not None:
                self._tell_release()
        self.seats.check_silence(self.wall_start, self.release_time)
        if (self.seats.plant and self.release_time is not None
                and time.monotonic() > epoch + self.release_time + self.sc.duration_s):
            return "scenario complete"
        return None

    # -- supervision ----------------------------------------------------------------------------
    def _supervise(self, monitor: BusMonitor) -> str:
        """Until the scenario ends; returns why it did (a board's death raises RunError)."""
        assert self.epoch is not None
        epoch = self.epoch
        dashboard = Dashboard(monitor, self.stream)
        # An external board may calibrate from when it joined, not from our start.
        held_from = self.seats.joined_at if self.seats.joined_at is not None else epoch
        hold_limit = held_from + self.sc.master_config().calibration_s + RELEASE_TIMEOUT_S
        next_draw = 0.0
        while True:
            self.stop_signals.raise_if_stopped()
            if self._handle_next(0.05):
                while self._handle_next(0):
                    pass
            ended = self._ended(epoch)
            if ended is not None:
                return ended
            self._check_alive()
            self._check_progress(time.monotonic(), epoch, hold_limit)
            now = time.monotonic()
            if now >= next_draw:
                dashboard.show(max(0.0, now - epoch), self._misses(), overruns=self._overruns(),
                               faults=self._faults_injected())
                next_draw = now + 0.2

    def _ended(self, epoch: float) -> str | None:
        if self.external:
            ended = self._check_external(epoch)
            if ended is not None:
                return ended
        if self.finished is not None and not (self.external and self._external_may_be_why()):
            return "fell" if self.finished.fell else "scenario complete"
        plant = self.boards.up.get("plant")
        if plant is not None and plant.killed_on_purpose and plant.proc.poll() is not None:
            return "plant killed (injected fault)"  # the world stopped: nothing more to see
        return None

    def _external_may_be_why(self) -> bool:
        """A fall while an external board is quiet waits for its silence limit to tell; and
        until the tap has heard the bus up to the plant's end (a tap behind on a busy host
        has not heard the silence yet), for at most TAP_CATCH_UP_S."""
        assert self.finished is not None and self.wall_start is not None
        if self.seats.quiet():
            return True
        if self.release_time is None or self.finished_seen_at is None:
            return False
        ended_wall = self.wall_start + self.release_time + self.finished.t
        return (not self.seats.heard_up_to(ended_wall)
                and time.monotonic() < self.finished_seen_at + TAP_CATCH_UP_S)

    def _check_progress(self, now: float, epoch: float, hold_limit: float) -> None:
        """The master must start balancing, and the plant finish, in time."""
        release = self.release_time
        if release is None and now > hold_limit:
            where = ("the external master's own log" if "master" in self.external
                     else self.out / "logs" / "master.log")
            raise RunError("the master never started balancing (plant still held after "
                           f"{hold_limit - epoch:g} s); see {where}")
        if release is not None and now > epoch + release + self.sc.duration_s + 10.0:
            raise RunError("the plant did not finish its scenario in time; "
                           f"see {self.out / 'logs' / 'plant.log'}")

    def _misses(self) -> dict[str, int]:
        return {n: s.deadline_misses for n, s in sorted(self.status.items())}

    def _overruns(self) -> dict[str, int]:
        return {n: s.host_overruns for n, s in sorted(self.status.items())}

    def _faults_injected(self) -> int | None:
        if not self.sc.faults:
            return None
        return sum(s.faults_injected for s in self.status.values()) + len(self.injected)

    def _stop_all(self) -> None:
        self.boards.stop(STOP_GRACE_S)
        while self._handle_next(0):  # the last protocol lines (exit reports) the readers queued
            pass
        self.boards.reports_from_files()
