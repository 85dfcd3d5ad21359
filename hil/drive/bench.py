"""The test bench's rider as a node on the bus: BENCH_RIDER frames (bench I/O, ``SilRole`` io).

The page sets the rider's lean and the handlebar, or starts a push; each change goes out at once
(the click's first frame), and the frame repeats at its DBC cycle (100 ms) so that a late
listener, or a replay, learns the inputs. Nothing is sent before the first change: until then
the plant follows the scenario's profiles. The node is a thread of the supervisor with a bus
handle of its own; what it sends is journalled into bus.log as a board's frames are.
"""

from __future__ import annotations

import threading
import time
from contextlib import closing
from pathlib import Path
from typing import NamedTuple

import can

import can_dbc
from hil.evidence.run_folder import logs_dir
from hil.running.plan import RunPlan
from hil.running.realtime.journal import TxJournal, journal_path
from hil.running.realtime.report import BENCH as NODE
from hil.transport.candump import iface_label
from hil.transport.edge import EdgeBus
from hil.transport.spec import open_bus
from plant.rider import MESSAGE

PUSH_COUNT_MODULO = 256  # PushCount is 8 bits


class Sent(NamedTuple):
    """A frame the bench sent: when (monotonic) and what it said."""

    at: float
    lean_deg: float
    handlebar_deg: float
    push: tuple[float, float] | None  # (force N, duration s) when it started a push


class BenchRiderNode:
    def __init__(self, plan: RunPlan, out: Path):
        assert plan.bus is not None, "the bench's rider is a real-time run's"
        spec = plan.bus
        self.message = plan.db.get_message_by_name(MESSAGE)
        self.cycle_s = can_dbc.cycle_s(self.message) or 0.1
        self.journal = TxJournal(journal_path(logs_dir(out), NODE), iface_label(spec))
        # It listens to nothing: a filter on its own ID keeps its receive queue empty.
        self.bus = EdgeBus(open_bus(spec, can_filters=[{"can_id": self.message.frame_id,
                                                          "can_mask": 0x7FF}]),
                           journal=self.journal)
        self.lean_deg = 0.0
        self.handlebar_deg = 0.0
        self.push_force_n = 0.0
        self.push_duration_s = 0.0
        self.pushes = 0
        self.sent = 0
        self.active = False  # something was set: the frame cycles from then on
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._cycle, name=NODE, daemon=True)
        self._thread.start()

    def set(self, lean_deg: float | None = None, handlebar_deg: float | None = None) -> Sent:
        """New rider inputs (None: unchanged), sent now."""
        with self._lock:
            if lean_deg is not None:
                self.lean_deg = lean_deg
            if handlebar_deg is not None:
                self.handlebar_deg = handlebar_deg
            return self._send()

    def push(self, force_n: float, duration_s: float) -> Sent:
        """A push of ``force_n`` for ``duration_s`` from the frame's arrival; sent now."""
        with self._lock:
            self.push_force_n, self.push_duration_s = force_n, duration_s
            self.pushes += 1
            return self._send()._replace(push=(force_n, duration_s))

    def _send(self) -> Sent:
        self.active = True
        data = self.message.encode({
            "Lean": self.lean_deg, "Handlebar": self.handlebar_deg,
            "PushForce": self.push_force_n, "PushDuration": self.push_duration_s,
            "PushCount": self.pushes % PUSH_COUNT_MODULO})
        sent_at = time.monotonic()
        self.bus.send(can.Message(arbitration_id=self.message.frame_id, is_extended_id=False,
                                  data=data))
        self.journal.flush()
        self.sent += 1
        return Sent(sent_at, self.lean_deg, self.handlebar_deg, None)

    def _cycle(self) -> None:
        while not self._stop.wait(self.cycle_s):
            with self._lock:
                if self.active:
                    self._send()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        with closing(self.journal):
            self.bus.shutdown()
