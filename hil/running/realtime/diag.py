"""The tester of a real-time run: the scenario's ``[[diag]]`` requests at their times, from a
thread of the supervisor, and every emulated ECU's fault memory read after the ride, before the
boards stop (a fallen scooter's ECUs are still powered, as on the road).

Its frames go on the bus through a handle of its own (``hil.diag.bus.BusTester``) and into its
journal, so bus.log has them beside the boards'.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import can_dbc
from hil.diag.bus import BusTester
from hil.diag.client import ECU_NAMES, read_fault_memories
from hil.diag.requests import answer
from hil.evidence.run_folder import logs_dir
from hil.running.plan import RunPlan

POLL_S = 0.01


class RunTester:
    """Started once the boards have their start time (``epoch``, monotonic); ``release`` is the
    scenario's (board time, None before), which the requests' times count from."""

    def __init__(self, plan: RunPlan, out: Path, epoch: float, release: Callable[[], float | None]):
        assert plan.bus is not None
        self.plan, self.epoch, self.release = plan, epoch, release
        self.tester = BusTester(plan.bus, plan.db, logs_dir(out))
        self.answers: list[dict] = []
        self._steps = list(plan.scenario.diag)
        self._stop = threading.Event()
        self._lock = threading.Lock()  # one request on the bus at a time
        self._thread = threading.Thread(target=self._run, name="tester", daemon=True)
        if self._steps:
            self._thread.start()

    def _run(self) -> None:
        while self._steps and not self._stop.wait(POLL_S):
            release = self.release()
            if release is None:
                continue
            now = time.monotonic() - self.epoch
            while self._steps and now >= release + self._steps[0].t_s:
                with self._lock:
                    result = answer(self.tester.client, self._steps.pop(0), release)
                result["answered_at_s"] = round(time.monotonic() - self.epoch - release, 4)
                self.answers.append(result)

    def sent_by_message(self) -> dict[str, int]:
        """The frames it put on the wire, per message: bus.log must have them all."""
        bus = self.tester.opened
        if bus is None:
            return {}
        names = can_dbc.frame_names(self.plan.db)
        return {can_dbc.frame_label(names, i): n for i, n in sorted(bus.sent.items())}

    def finish(self, read: bool) -> tuple[dict[str, list | str] | None, list[dict]]:
        """The fault memories (when ``read``: the ride ended, the boards are up: the requests
        left are answered first, each at its time) and the answers to the requests; the
        tester's bus closed. A request the run stopped before is on record as not sent."""
        if not read:
            self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        for step in self._steps:
            self.answers.append({"t_s": step.t_s, "board": step.board, "request": step.request.text,
                                 "ok": False, "response": "not sent: the run stopped before its time"})
        self._steps.clear()
        try:
            if not read:
                return None, self.answers
            ecus = [b for b in ECU_NAMES if b in self.plan.emulated]
            with self._lock:
                return read_fault_memories(self.tester.client, ecus, self.release()), self.answers
        finally:
            self.tester.close()
