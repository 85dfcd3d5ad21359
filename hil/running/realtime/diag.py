"""The tester of a real-time run: the scenario's ``[[diag]]`` requests at their times, and every
emulated ECU's fault memory read after the ride, before the boards stop (a fallen scooter's
ECUs are still powered, as on the road).

It is a thread of the supervisor with a bus handle of its own per session (``hil.diag.bus``),
its frames journalled so bus.log has them beside the boards'. It runs under SCHED_FIFO just
below every board (``GUEST_PRIORITY``), as the README advises for a tool beside a run: at normal
priority, on 2 cores beside five boards and a busy host, it was starved for seconds and missed
the answers (so was the tap, which is why it reads its own socket, filtered to its answers).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path

import can_dbc
from hil.diag import ECU_NAMES
from hil.diag.bus import BusTester
from hil.diag.client import read_fault_memories
from hil.diag.requests import DiagRequest, DiagStep, answer, not_sent
from hil.evidence.run_folder import logs_dir
from hil.running.plan import RunPlan
from hil.running.realtime.host import GUEST_PRIORITY, use_scheduling

POLL_S = 0.01


class RunTester:
    """Started once the boards have their start time (``epoch``, monotonic); ``release`` is the
    scenario's (board time, None before), which the requests' times count from."""

    def __init__(self, plan: RunPlan, out: Path, epoch: float, release: Callable[[], float | None]):
        assert plan.bus is not None
        self.plan, self.epoch, self.release = plan, epoch, release
        self.tester = BusTester(plan.bus, plan.db, logs_dir(out))
        self.answers: list[dict] = []
        self.dtcs: dict[str, list | str] | None = None
        self.finished = False
        self._steps = list(plan.scenario.diag)
        self._asked: queue.Queue[tuple[DiagStep, Future]] = queue.Queue()  # the live page's
        self._stop = threading.Event()  # the run stopped: no more requests
        self._read = threading.Event()  # the ride ended: the requests left, then the read
        self._thread = threading.Thread(target=self._run, name="tester", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        use_scheduling(self.plan.scheduling, GUEST_PRIORITY)  # this thread's, and its stacks'
        while not self._stop.is_set():
            release = self.release()
            if release is not None:
                self._due(release, time.monotonic() - self.epoch)
            self._answer_asked(release)
            if self._read.is_set() and not self._steps:
                ecus = [b for b in ECU_NAMES if b in self.plan.emulated]
                self.dtcs = read_fault_memories(self.tester.client, ecus, release)
                return
            self._stop.wait(POLL_S)

    def _due(self, release: float, now: float) -> None:
        while self._steps and now >= release + self._steps[0].t_s and not self._stop.is_set():
            result = answer(self.tester.client, self._steps.pop(0), release)
            result["answered_at_s"] = round(time.monotonic() - self.epoch - release, 4)
            self.answers.append(result)

    def ask(self, board: str, text: str) -> Future:
        """A request the live page asks now (``hil.diag.requests``' grammar; a bad one raises
        ``DiagRequestError``); the future's result is its record, as a [[diag]] step's, which
        summary.json keeps with theirs."""
        done: Future = Future()
        t = time.monotonic() - self.epoch - (self.release() or 0.0)
        step = DiagStep(round(max(0.0, t), 4), board, DiagRequest.parse(text))
        if self.finished:
            done.set_result(not_sent(step, "the run has ended"))
        else:
            self._asked.put((step, done))
        return done

    def _answer_asked(self, release: float | None) -> None:
        while not self._stop.is_set():
            try:
                step, done = self._asked.get_nowait()
            except queue.Empty:
                return
            result = answer(self.tester.client, step, release)
            result["asked_from"] = "page"
            self.answers.append(result)
            done.set_result(result)

    def sent_by_message(self) -> dict[str, int]:
        """The frames it put on the wire, per message: bus.log must have them all."""
        names = can_dbc.frame_names(self.plan.db)
        return {can_dbc.frame_label(names, i): n for i, n in sorted(self.tester.sent.items())}

    def finish(self, read: bool) -> tuple[dict[str, list | str] | None, list[dict]]:
        """The fault memories (when ``read``: the ride ended, the boards are up: the requests
        left are answered first, each at its time) and the answers to the requests; the
        tester's bus closed. A request the run stopped before is on record as not sent."""
        self.finished = True
        (self._read if read else self._stop).set()
        self._thread.join()
        self.answers.extend(not_sent(step, "the run stopped before its time") for step in self._steps)
        self._steps.clear()
        while not self._asked.empty():  # asked as the run ended: said so, never left waiting
            step, done = self._asked.get_nowait()
            done.set_result(not_sent(step, "the run has ended"))
        self.tester.close()
        return (self.dtcs if read else None), self.answers
