"""The real-time main job: five board processes on one bus, supervised, recorded, summarised.

1. Start ``escooter-sil node <board> --supervised`` for every board (stderr -> logs/<board>.log).
2. Wait until each reports ``ready`` (imports and bus set-up are slow in emulated VMs).
3. Open our own handle on the bus, the tap: every frame -> logs/tap.log and the live view.
4. Send every node the same start time on the shared monotonic clock.
5. Supervise: a node that dies is reported with its name, exit status and last log lines and the
   run stops, unless the scenario killed it on purpose ([[kill]]); the plant says when it is done.
6. Stop all nodes (SIGTERM: they shut down cleanly), reap them, write summary.json with the
   verdict (``hil.verdict``): a node that reports a scheduling gap longer than its frames'
   tightest timeout allows makes it "host overrun", whatever the scooter did. bus.log (and the
   --record file) is merged from what each node journalled it sent and what the tap heard from
   elsewhere (``hil.journal``): a frame a node sent that bus.log lacks makes it "evidence
   incomplete". Ctrl-C or SIGTERM at any point keeps what was recorded. Nodes also stop by
   themselves if this process dies.

With ``--external BOARD`` that board's seat is left empty for the user's own (``hil.external``):
the run prints what it must do, starts the others, waits for its first valid frame, then runs
as above; its frames are the tap's, and a silence of it stops the run, named as its doing.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import can

import can_dbc
from hil.boards import BOARD_NAMES
from hil.candump import iface_label
from hil.dashboard import BusMonitor, Dashboard
from hil.errors import RunError, Terminated
from hil.external import DEFAULT_TIMEOUT_S, ExternalBoard, ExternalWatch, instructions
from hil.faults import kills
from hil.faults.record import FAULTS_LOG, add_counts, merge_logs, summary_of
from hil.host import StopSignals
from hil.journal import JOURNAL_PREFIX, TAP_LOG, MergeCounts, convert, merge
from hil.lockstep import RELEASE_TIMEOUT_S
from hil.outputs import (BUS_LOG, STATES_CSV, BusRecorder, figures_of_states, first_push,
                         frame_counts, logs_dir, scenario_fields, sensor_gap, summarise,
                         write_summary)
from hil.scenario import Scenario
from hil.transport.edge import EdgeBus
from hil.transport.spec import BusSpec, open_bus
from hil.verdict import decide

PROTOCOL_PREFIX = "@escooter"  # marks the lines of the node <-> orchestrator protocol on stdout
START_DELAY_S = 0.3  # between sending the start time and the first period
STOP_GRACE_S = float(os.environ.get("ESCOOTER_STOP_GRACE_S", "20"))
LOG_TAIL_LINES = 8


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path
    instance: int = 0  # which power-up of the board (hil.faults.kills): 0 starts the run
    ready: bool = False
    report_ready: dict = field(default_factory=dict)  # what the node said when ready
    report: dict = field(default_factory=dict)
    killed_on_purpose: bool = False

    def tail(self, n: int = LOG_TAIL_LINES) -> list[str]:
        try:
            return self.log_path.read_text(errors="replace").splitlines()[-n:]
        except OSError:
            return []


class BatchingNotifier:
    """Feeds every received frame to listeners, like can.Notifier, but drains the bus every
    ``interval_s`` instead of waking once per frame: at ~3700 frames/s the per-frame wake-ups
    of can.Notifier cost a good part of a core on a 2-core machine. Frames keep the receive
    timestamps the transport gave them, so batching changes no recorded time."""

    def __init__(self, bus: can.BusABC, listeners, interval_s: float = 0.01):
        self.bus = bus
        self.listeners = list(listeners)
        self.interval_s = interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        # The bus is an EdgeBus: a datagram that is no CAN frame is counted there, not raised.
        while (msg := self.bus.recv(0)) is not None:
            for listener in self.listeners:
                listener.on_message_received(msg)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._drain()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self._drain()


def node_command(name: str, spec: BusSpec, out_dir: Path, scenario_args: list[str],
                 instance: int = 0) -> list[str]:
    return [sys.executable, "-m", "hil.cli.main", "node", name, *spec.cli_args,
            "--out", str(out_dir), "--supervised", "--instance", str(instance), *scenario_args]


def _reader(child: Child, events: queue.Queue) -> None:
    for line in child.proc.stdout:
        if line.startswith(PROTOCOL_PREFIX):
            _, kind, *rest = line.rstrip("\n").split(" ", 2)
            try:
                payload = json.loads(rest[0]) if rest else {}
            except json.JSONDecodeError:
                payload = {"raw": rest[0]}
            events.put((child, kind, payload))
    events.put((child, "eof", {}))


class Orchestrator:
    def __init__(self, scenario: Scenario, scenario_args: list[str], out_dir: Path, spec: BusSpec,
                 db, record: Path | None = None, ready_timeout_s: float = 120.0,
                 stream=None, external: dict[str, ExternalBoard] | None = None,
                 external_timeout_s: float = DEFAULT_TIMEOUT_S, listeners=()):
        self.sc = scenario
        self.scenario_args = scenario_args
        self.out = Path(out_dir)
        self.spec = spec
        self.db = db
        self.record = record
        self.ready_timeout_s = ready_timeout_s
        self.stream = stream or sys.stderr
        self.children: dict[str, Child] = {}  # each board's process that is (or was last) up
        self.replacements: list[Child] = []  # waiting for a kill's restart_at_s (hil.faults.kills)
        self.outages = scenario.outages
        self.events: queue.Queue = queue.Queue()
        self.status: dict[str, dict] = {}
        self.finished: dict | None = None
        self.injected: list[dict] = []  # what the kill faults did (hil.faults.kills.record)
        self.epoch: float | None = None
        self.release_time: float | None = None  # board time, from the plant
        self.stop_signals = StopSignals()
        self.external = external or {}
        self.external_timeout_s = external_timeout_s
        self.watch: ExternalWatch | None = None
        self.wall_start: float | None = None
        self.joined_at: float | None = None  # monotonic: every external board sent a valid frame
        self.external_missing: list[str] = []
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
        bus = notifier = recorder = None
        stopped_because = "not started"
        epoch = wall_start = None
        stop_time = None
        try:
            self._spawn()
            self._wait_ready()
            self._say_scheduling()
            bus = EdgeBus(open_bus(self.spec))
            recorder = BusRecorder(logs_dir(self.out) / TAP_LOG, self.db, channel=iface_label(self.spec))
            monitor = BusMonitor(self.db)
            self.watch = ExternalWatch(self.external, "plant" in self.external, self.db)
            notifier = BatchingNotifier(bus, [recorder, monitor, self.watch, *self.listeners])
            self._say(f"all boards ready on {self.spec}; watch it from another terminal with:\n"
                      f"  escooter-sil dump {' '.join(self.spec.cli_args)} --decode")
            if self.external:
                fifo = any(str(c.report_ready.get("scheduling")).startswith("SCHED_FIFO")
                           for c in self.children.values())
                self._say(instructions(self.external, self.spec, self.sc.control_rate_hz,
                                       self.external_timeout_s, fifo))
            epoch = self.epoch = time.monotonic() + START_DELAY_S
            wall_start = self.wall_start = time.time() + START_DELAY_S
            for child in self._all():
                self._tell(child, f"start {epoch!r}")
            self._wait_external()
            stopped_because = self._supervise(epoch, monitor)
            stop_time = time.monotonic()
        except KeyboardInterrupt as exc:
            stopped_because = ("terminated (SIGTERM)" if isinstance(exc, Terminated)
                               else "interrupted (Ctrl-C)")
            stop_time = time.monotonic()
            raise
        except RunError as exc:
            stopped_because = str(exc)
            stop_time = time.monotonic()
        finally:
            self._stop_all()
            if notifier is not None:
                notifier.stop()
            if recorder is not None:
                recorder.stop()
            evidence = self._write_bus_log()
            summary = self._summary(evidence, bus, epoch, wall_start, stop_time, stopped_because)
            if bus is not None:
                bus.shutdown()
            write_summary(self.out, summary)
            self.summary = summary
        return summary

    def _say_scheduling(self) -> None:
        """One line when a board could not have SCHED_FIFO (the control boards' reason)."""
        notes = [c.report_ready.get("scheduling_note") for c in self.children.values()]
        notes = [n for n in notes if n]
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
                self.children[name] = self._spawn_one(name, 0)
        for name, instance in kills.restarts(self.outages):
            self.replacements.append(self._spawn_one(name, instance))

    def _spawn_one(self, name: str, instance: int) -> Child:
        log_path = self.out / "logs" / f"{name}.log"
        with open(log_path, "a") as log:  # every power-up of a board writes the one log
            proc = subprocess.Popen(node_command(name, self.spec, self.out, self.scenario_args,
                                                 instance),
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log,
                                    text=True, bufsize=1)
        child = Child(name, proc, log_path, instance)
        threading.Thread(target=_reader, args=(child, self.events), daemon=True).start()
        return child

    def _all(self) -> list[Child]:
        return [*self.children.values(), *self.replacements]

    def _tell(self, child: Child, line: str) -> None:
        if child.proc.poll() is None:
            try:
                child.proc.stdin.write(line + "\n")
                child.proc.stdin.flush()
            except (BrokenPipeError, OSError):
                pass  # it died meanwhile: supervision reports that

    def _handle(self, child: Child, kind: str, payload: dict) -> None:
        name = child.name
        if kind == "ready":
            child.ready = True
            child.report_ready = payload
        elif kind == "released":
            self.release_time = float(payload["t"])
            for other in self._all():
                self._tell(other, f"release {self.release_time!r}")
        elif kind == "status":
            self.status[name] = payload
        elif kind == "exit":
            child.report = payload
        elif kind == "finished":
            self.finished = payload
        elif kind == "killed":  # a kill fault: the node cut its own power at its time
            child.killed_on_purpose = True
            outage = kills.of_board(self.outages, name)[child.instance]
            self.injected.append(kills.record(outage, float(payload["at_s"])))
            self._say(f"injected fault: killed {name} at t = {outage.down_s:g} s")
        elif kind == "joined":  # a replacement is up: its first frame went out
            self.replacements.remove(child)
            self.children[name] = child
            record = next(r for r in reversed(self.injected) if r["kill"] == name)
            record["restarted_at_s"] = float(payload["at_s"])
            self._say(f"injected fault: {name} back at t = {record['restart_at_s']:g} s")

    def _handle_next(self, timeout: float) -> None:
        """One event of a node, if one comes within ``timeout``."""
        try:
            self._handle(*self.events.get(timeout=timeout))
        except queue.Empty:
            pass

    def _died(self, child: Child) -> RunError | None:
        """Why a board's process ended, as the error that stops the run; None when a kill
        fault ended it (its "killed" line may come just after its exit is seen)."""
        rc = child.proc.poll()
        if rc == -signal.SIGKILL and self._kill_due(child):
            deadline = time.monotonic() + 0.5
            while not child.killed_on_purpose and time.monotonic() < deadline:
                self._handle_next(0.05)
            if child.killed_on_purpose:
                return None
        deadline = time.monotonic() + 0.5  # its last lines (the exit report) may still be queued
        while not child.report and time.monotonic() < deadline:
            self._handle_next(0.05)
        stopped_by = (child.report or {}).get("stopped_by")
        if stopped_by:  # it shut down cleanly on a signal that did not come from this run
            how = f"was stopped by {stopped_by} from outside this run (exit status {rc})"
        elif rc is not None and rc < 0:
            how = f"was killed by {signal.Signals(-rc).name}"
        else:
            how = f"died (exit status {rc})"
        lines = child.tail()
        tail = ("; last lines of " + str(child.log_path) + ":\n" + "\n".join(f"    {line}" for line in lines)
                if lines else f"; {child.log_path} is empty")
        return RunError(f"board {child.name} {how}{tail}")

    def _kill_due(self, child: Child) -> bool:
        """Whether the kill schedule cuts this process's power by now (give or take 50 ms)."""
        _, ends = kills.life(self.outages, child.name, child.instance)
        if ends is None or self.release_time is None or self.epoch is None:
            return False
        return time.monotonic() - self.epoch >= self.release_time + ends.down_s - 0.05

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        while not all(c.ready for c in self._all()):
            self.stop_signals.raise_if_stopped()
            self._handle_next(0.1)
            for child in self._all():
                if not child.ready and child.proc.poll() is not None:
                    raise self._died(child) or RunError(f"board {child.name} ended before it was ready")
            if time.monotonic() > deadline:
                late = [c.name for c in self._all() if not c.ready]
                raise RunError(f"boards not ready after {self.ready_timeout_s:g} s: {', '.join(late)}")

    def _wait_external(self) -> None:
        """Until every external board's first valid frame (the others are running: a board
        may wait for their frames before it sends); past the timeout, the run stops."""
        if not self.external:
            return
        deadline = time.monotonic() + self.external_timeout_s
        while self.watch.missing():
            self.stop_signals.raise_if_stopped()
            self._handle_next(0.05)
            self._check_alive()
            if time.monotonic() > deadline:
                self.external_missing = self.watch.missing()
                raise RunError(self.watch.never_came(self.external_timeout_s))
        self.joined_at = time.monotonic()
        self._say(f"external {', '.join(self.external)} joined; the run goes on")

    def _check_alive(self) -> None:
        for child in self._all():
            if child.proc.poll() is not None and not child.killed_on_purpose:
                error = self._died(child)
                if error is not None:
                    raise error

    def _check_external(self, epoch: float) -> str | None:
        """The release, when the plant is external (its first gates-on drive frame, board
        time); a silent external board stops the run. Returns "scenario complete" once an
        external plant's scenario time is over."""
        if "plant" in self.external and self.release_time is None and self.watch.release_at:
            self.release_time = round(self.watch.release_at - self.wall_start, 6)
            for other in self._all():
                self._tell(other, f"release {self.release_time!r}")
        silent = self.watch.silent()
        if silent is not None:
            board, last = silent
            limit = self.external[board].silence_s
            raise RunError(f"the external {board} went silent at t = {self._after_release(last)}: "
                           f"no valid frame for over {limit * 1e3:g} ms, the longest timeout on its "
                           "frames (its doing, not the emulator's)")
        if ("plant" in self.external and self.release_time is not None
                and time.monotonic() > epoch + self.release_time + self.sc.duration_s):
            return "scenario complete"
        return None

    def _after_release(self, wall: float) -> str:
        """A wall time as the summary's t (after release), or before release."""
        board_time = wall - self.wall_start
        if self.release_time is None or board_time < self.release_time:
            return f"{board_time:.3f} s after the start (before release)"
        return f"{board_time - self.release_time:.3f} s"

    def _supervise(self, epoch: float, monitor: BusMonitor) -> str:
        dashboard = Dashboard(monitor, self.stream)
        # An external board may calibrate from when it joined, not from our start.
        held_from = self.joined_at if self.joined_at is not None else epoch
        hold_limit = held_from + self.sc.master_config().calibration_s + RELEASE_TIMEOUT_S
        run_limit = None
        next_draw = 0.0
        while True:
            self.stop_signals.raise_if_stopped()
            try:
                while True:
                    self._handle(*self.events.get(timeout=0.05))
            except queue.Empty:
                pass
            now = time.monotonic()
            release = self.release_time
            if release is not None and run_limit is None:
                run_limit = epoch + release + self.sc.duration_s + 10.0
            if self.external:
                ended = self._check_external(epoch)
                if ended is not None:
                    return ended
            # A fall while an external board is quiet waits for its silence limit to tell.
            if self.finished is not None and not (self.external and self.watch.quiet()):
                return "fell" if self.finished.get("fell") else "scenario complete"
            plant = self.children.get("plant")
            if plant is not None and plant.killed_on_purpose and plant.proc.poll() is not None:
                return "plant killed (injected fault)"  # the world stopped: nothing more to see
            self._check_alive()
            if release is None and now > hold_limit:
                where = ("the external master's own log" if "master" in self.external
                         else self.out / "logs" / "master.log")
                raise RunError("the master never started balancing (plant still held after "
                               f"{hold_limit - epoch:g} s); see {where}")
            if run_limit is not None and now > run_limit:
                raise RunError("the plant did not finish its scenario in time; "
                               f"see {self.out / 'logs' / 'plant.log'}")
            if now >= next_draw:
                dashboard.show(max(0.0, now - epoch), self._misses(), overruns=self._overruns(),
                               faults=self._faults_injected())
                next_draw = now + 0.2

    def _misses(self) -> dict[str, int]:
        return {n: int(s.get("deadline_misses", 0)) for n, s in sorted(self.status.items())}

    def _overruns(self) -> dict[str, int]:
        return {n: int(s.get("host_overruns", 0)) for n, s in sorted(self.status.items())}

    def _faults_injected(self) -> int | None:
        if not self.sc.faults:
            return None
        return sum(int(s.get("faults_injected", 0)) for s in self.status.values()) + len(self.injected)

    def _stop_all(self) -> None:
        for child in self._all():  # replacements never up end without a frame or a report
            if child.proc.poll() is None:
                child.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for child in self._all():
            try:
                child.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait()
            if child.proc.stdin:
                try:
                    child.proc.stdin.close()
                except OSError:
                    pass
        # Drain the last protocol lines (exit reports) the readers queued.
        try:
            while True:
                self._handle(*self.events.get_nowait())
        except queue.Empty:
            pass
        for child in self.children.values():
            if not child.report:
                path = self.out / f"node-{child.name}.json"
                if path.exists():
                    child.report = json.loads(path.read_text())

    # -- results ------------------------------------------------------------------------------
    def _write_bus_log(self) -> MergeCounts | str:
        """bus.log (and the --record file) from the boards' journals and the tap; the
        journals and the tap are removed once bus.log holds them. A failure is returned as its
        text (the journals are kept): the evidence is then incomplete."""
        logs = logs_dir(self.out)
        journals = {path.stem[len(JOURNAL_PREFIX):]: path
                    for path in sorted(logs.glob(f"{JOURNAL_PREFIX}*.log"))}
        self._say("writing bus.log from the boards' journals ...")
        try:
            counts = merge(journals, logs / TAP_LOG, self.out / BUS_LOG)
            if self.record is not None:
                convert(self.out / BUS_LOG, self.record)
        except (OSError, ValueError, can.CanError) as exc:
            return f"bus.log could not be written ({exc}); the journals stay in {logs}"
        for path in (*journals.values(), logs / TAP_LOG):
            path.unlink(missing_ok=True)
        return counts

    def _summary(self, evidence, bus, epoch, wall_start, stop_time, stopped_because) -> dict:
        figures = figures_of_states(self.out / STATES_CSV, first_push(self.sc.pushes),
                                    sensor_gap(self.sc.faults))
        window = (stop_time - epoch) if (epoch is not None and stop_time is not None) else None
        sim_time = figures.t_last or 0.0
        reports = {n: c.report for n, c in self.children.items()}
        plant, master = reports.get("plant", {}), reports.get("master", {})
        if "plant" in self.external:  # the physics is the user's: a fall is what our master saw
            fell = master.get("fault") == "TILT_LIMIT"
            release_time_s = self.release_time
        else:
            fell = bool(self.finished.get("fell")) if self.finished else bool(plant.get("fell"))
            release_time_s = plant.get("release_time_s")
        completed = stopped_because in ("scenario complete", "fell")
        overruns = host_overruns(reports, release_time_s, self.sc.duration_s)
        receive = {n: r.get("receive_errors") for n, r in reports.items()}
        if bus is not None:  # what the recorder's own handle could not decode
            receive["recorder"] = {"undecodable": bus.errors["undecodable"]}
        sent: dict[str, int] = {}
        fault_counts: dict[int, dict[str, int]] = {}
        for r in reports.values():
            for name, n in (r.get("sent") or {}).items():
                sent[name] = sent.get(name, 0) + n
            add_counts(fault_counts, r.get("faults"))
        if self.sc.faults:
            merge_logs(sorted(logs_dir(self.out).glob("faults-*.log")), self.out / FAULTS_LOG)
        names = can_dbc.frame_names(self.db)
        merged = evidence if isinstance(evidence, MergeCounts) else MergeCounts()
        # What a board says it put on the wire and bus.log lacks: never silently.
        not_recorded, foreign = merged.account(
            {n: r["sent"] for n, r in reports.items() if r.get("sent") is not None}, names)
        theirs = {m.name for b in self.external.values() for m in b.sends}
        from_external = {m: n for m, n in foreign.items() if m in theirs}
        foreign = {m: n for m, n in foreign.items() if m not in theirs}
        summary = summarise(
            figures,
            # An external board that never came: no firmware was asked anything, a host stall
            # meanwhile judges nothing.
            verdict=decide(completed, fell, [] if self.external_missing else overruns,
                           evidence_complete=not not_recorded
                           and isinstance(evidence, MergeCounts)),
            fell=fell,
            completed=completed,
            stopped_because=stopped_because,
            fall_time_s=plant.get("fall_time_s"),
            host_overruns=overruns,
            sim_time_s=round(sim_time, 6),
            release_time_s=release_time_s,
            wall_time_s=round(window, 3) if window else None,
            # simulated time the plant advanced (periods it ran) per wall second: 1.0 unless the
            # plant process skipped periods
            realtime_factor=round(plant.get("periods", 0) * self.sc.master_config().period_s
                                  / window, 3) if window else None,
            master_state=master.get("state"),
            master_fault=master.get("fault"),
            scheduling={n: c.report_ready.get("scheduling") for n, c in self.children.items()},
            deadline_misses={n: r.get("deadline_misses") for n, r in reports.items()},
            lateness_ms={n: {k: r.get(f"lateness_{k}_ms") for k in ("p50", "p99", "max")}
                         for n, r in reports.items()},
            longest_gap_ms={n: r.get("longest_gap_ms") for n, r in reports.items()},
            periods={n: r.get("periods") for n, r in reports.items()},
            rejected_frames={n: r.get("rejected_frames") for n, r in reports.items()},
            lost_frames={n: r.get("lost_frames") for n, r in reports.items()},
            receive_errors=receive,
            tx_errors={n: r.get("tx_errors") for n, r in reports.items()},
            exit_status={n: c.proc.returncode for n, c in self.children.items()},
            faults=summary_of(self.sc.faults, fault_counts, self.injected),
            injected_faults=self.injected,
            frames_by_message=frame_counts(names, merged.in_bus_log),
            frames_sent_by_message=sent,
            frames_not_recorded=not_recorded,
            frames_from_elsewhere=foreign,
            frames_missed_by_tap=frame_counts(names, merged.tap_missed),
            bus_log_error=None if isinstance(evidence, MergeCounts) else evidence,
            journal_errors={n: r.get("journal_errors") for n, r in reports.items()},
            frame_window_s=round(window, 3) if window else None,
            recording_started_unix=wall_start,
            mode="realtime",
            bus=str(self.spec),
            **scenario_fields(self.sc),
            **self._external_fields(wall_start, from_external),
        )
        return summary

    def _external_fields(self, wall_start: float | None, frames: dict[str, int]) -> dict:
        if not self.external:
            return {}
        return {"external": list(self.external),
                "external_boards": self.watch.report(wall_start) if self.watch else {},
                "external_missing": self.external_missing,  # past --external-timeout
                "frames_from_external": frames}


def host_overruns(reports: dict[str, dict], release_time_s: float | None,
                  duration_s: float) -> list[dict]:
    """Every scheduling gap the nodes reported as longer than their timeouts allow, the
    longest first, with its time after release (t_s) where the plant said when that was.
    Gaps that began after the scenario's end (nodes shutting down) judge nothing."""
    out = []
    for name, r in reports.items():
        limit = r.get("timeout_limit") or {}
        for o in r.get("overruns") or ():
            t = round(o["at_s"] - release_time_s, 4) if release_time_s is not None else None
            if t is not None and t >= duration_s:
                continue
            out.append({"board": name, "gap_ms": o["gap_ms"], "at_s": o["at_s"], "t_s": t,
                        "message": limit.get("message"), "timeout_ms": limit.get("timeout_ms")})
    return sorted(out, key=lambda o: -o["gap_ms"])
