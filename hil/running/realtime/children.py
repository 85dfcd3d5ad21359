"""The board processes of a real-time run: started, heard, told, stopped.

Each board runs as ``escooter-sil node <board> --supervised`` (stderr -> logs/<board>.log). A
reader thread per process turns its protocol lines (``hil.running.realtime.protocol``) into events on
one queue; ``next_event`` hands them to the orchestrator one at a time.
"""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from hil.faults import kills
from hil.running.plan import RunPlan
from hil.running.realtime import protocol

LOG_TAIL_LINES = 8


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path
    instance: int = 0  # which power-up of the board (hil.faults.kills): 0 starts the run
    ready: protocol.Ready | None = None  # what the node said when ready
    report: protocol.NodeReport | None = None  # its exit report
    killed_on_purpose: bool = False

    def tail(self, n: int = LOG_TAIL_LINES) -> list[str]:
        try:
            return self.log_path.read_text(errors="replace").splitlines()[-n:]
        except OSError:
            return []

    def tell(self, line: str) -> None:
        """One line on the node's stdin, if it is still running."""
        if self.proc.poll() is None and self.proc.stdin is not None:
            try:
                self.proc.stdin.write(line + "\n")
                self.proc.stdin.flush()
            except (BrokenPipeError, OSError):
                pass  # it died meanwhile: supervision reports that

    def death(self) -> str:
        """How its process ended, and the last lines of its log, for the error that stops a run."""
        rc = self.proc.poll()
        stopped_by = self.report.stopped_by if self.report is not None else None
        if stopped_by:  # it shut down cleanly on a signal that did not come from this run
            how = f"was stopped by {stopped_by} from outside this run (exit status {rc})"
        elif rc is not None and rc < 0:
            how = f"was killed by {signal.Signals(-rc).name}"
        else:
            how = f"died (exit status {rc})"
        lines = self.tail()
        tail = ("; last lines of " + str(self.log_path) + ":\n" + "\n".join(f"    {line}" for line in lines)
                if lines else f"; {self.log_path} is empty")
        return f"board {self.name} {how}{tail}"


Event = tuple[Child, protocol.Event | protocol.Garbled]


class BoardProcesses:
    """Every process of the run: the boards that are (or were last) up, by name, and the
    replacements waiting for a kill's restart_at_s (``hil.faults.kills``). Each is handed the
    run's plan as its first line on stdin."""

    def __init__(self, out_dir: Path, plan: RunPlan):
        self.out = out_dir
        self.plan_line = protocol.plan_line(plan)
        self.up: dict[str, Child] = {}
        self.replacements: list[Child] = []
        self.events: queue.Queue[Event] = queue.Queue()

    def command(self, name: str, instance: int = 0) -> list[str]:
        return [sys.executable, "-m", "hil.cli.main", "node", name, "--out", str(self.out),
                "--supervised", "--instance", str(instance)]

    def start(self, name: str, instance: int = 0) -> Child:
        log_path = self.out / "logs" / f"{name}.log"
        with open(log_path, "a") as log:  # every power-up of a board writes the one log
            proc = subprocess.Popen(self.command(name, instance), stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, stderr=log, text=True, bufsize=1)
        child = Child(name, proc, log_path, instance)
        child.tell(self.plan_line)
        threading.Thread(target=self._read, args=(child,), daemon=True).start()
        if instance == 0:
            self.up[name] = child
        else:
            self.replacements.append(child)
        return child

    def adopt(self, plan: RunPlan, epoch: float, release: float | None) -> None:
        """The plan with the live page's rules: every process is told its faults; a kill with
        a restart gets its replacement now (imported and waiting when its time comes), started
        with the new plan and told the run's start and release."""
        self.plan_line = protocol.plan_line(plan)
        self.tell_all(protocol.faults_line(plan.faults))
        have = {(c.name, c.instance) for c in self.all()}
        for name, instance in kills.restarts(plan.faults.outages):
            if (name, instance) not in have:
                child = self.start(name, instance)
                child.tell(protocol.start_line(epoch))
                if release is not None:
                    child.tell(protocol.release_line(release))

    def joined(self, child: Child) -> None:
        """A replacement sent its first frame: it is the board's process from now on."""
        self.replacements.remove(child)
        self.up[child.name] = child

    def all(self) -> list[Child]:
        return [*self.up.values(), *self.replacements]

    def tell_all(self, line: str) -> None:
        for child in self.all():
            child.tell(line)

    def next_event(self, timeout: float) -> Event | None:
        try:
            return self.events.get(timeout=timeout) if timeout > 0 else self.events.get_nowait()
        except queue.Empty:
            return None

    def _read(self, child: Child) -> None:
        assert child.proc.stdout is not None
        for line in child.proc.stdout:
            event = protocol.decode(line)
            if event is not None:
                self.events.put((child, event))

    def stop(self, grace_s: float) -> None:
        """SIGTERM to every process still running (they shut down cleanly), SIGKILL past
        ``grace_s``; every one reaped. Replacements never up end without a frame or a report."""
        for child in self.all():
            if child.proc.poll() is None:
                child.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for child in self.all():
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

    def reports_from_files(self) -> None:
        """A node whose exit line was lost still wrote node-<board>.json."""
        for child in self.up.values():
            path = self.out / f"node-{child.name}.json"
            if child.report is None and path.exists():
                child.report = protocol.NodeReport.from_json(json.loads(path.read_text()))
