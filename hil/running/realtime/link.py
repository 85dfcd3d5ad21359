"""A supervised node's side of the orchestrator's lines on its stdin (``hil.running.realtime.
protocol``): the run's plan first, then ``start EPOCH`` once, ``release T`` when the plant
lets go, and ``faults DATA`` whenever the live page adds a fault rule.

The plan is read before anything else, synchronously: the node is built from it. The rest is
read by one thread, which is the only writer of what it learns (the epoch, the release); the
node's loop reads them. When stdin ends, the orchestrator is gone.
"""

from __future__ import annotations

import threading
import time
from typing import TextIO

from hil.faults.plan import FaultPlan
from hil.running.plan import RunPlan
from hil.running.realtime import protocol
from hil.signals import StopSignals

POLL_S = 0.05  # how often a wait looks at a stop request


class SupervisorLink:
    def __init__(self, stdin: TextIO):
        self._stdin = stdin
        self.plan: RunPlan = protocol.read_plan(stdin)
        self.epoch: float | None = None
        self._release: float | None = None
        self._faults: FaultPlan | None = None  # the newest plan of faults, not taken yet
        self._started = threading.Event()
        self.gone = False
        threading.Thread(target=self._read, name="supervisor-link", daemon=True).start()

    def _read(self) -> None:
        for line in self._stdin:
            command = protocol.parse_command(line)
            if command is None:
                continue
            what, value = command
            if what == "start" and self.epoch is None and isinstance(value, float):
                self.epoch = value
                self._started.set()
            elif what == "release" and isinstance(value, float):
                self._release = value
            elif what == "faults" and isinstance(value, FaultPlan):
                self._faults = value
        self.gone = True
        self._started.set()  # EOF: the orchestrator is gone

    def take_faults(self) -> FaultPlan | None:
        """The fault plan the orchestrator sent last, once (None: nothing new since)."""
        faults, self._faults = self._faults, None
        return faults

    def release(self) -> float | None:
        """The plant's release (board time), once the orchestrator passed it on."""
        return self._release

    def wait_for_start(self, stop: StopSignals) -> float | None:
        """Block until 'start EPOCH'; None on EOF or a signal."""
        while not self._started.wait(POLL_S * 2):
            if stop.stopped:
                return None
        return self.epoch

    def wait_for_power(self, epoch: float, after_release_s: float, stop: StopSignals) -> float | None:
        """A replacement board: sleep until ``after_release_s`` after the plant's release
        (restart_at_s) and return that board time; None on EOF or a signal first."""
        while not (stop.stopped or self.gone):
            release = self._release
            if release is None:
                time.sleep(POLL_S)
                continue
            left = epoch + release + after_release_s - time.monotonic()
            if left <= 0:
                return release + after_release_s
            time.sleep(min(left, POLL_S))
        return None
