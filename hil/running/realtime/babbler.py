"""A babble rule's own node in real time: a babbling idiot the run brings onto the bus.

A ``babble`` rule that names no board floods its ID from a node of its own (``babbler``, as in
lockstep's bus model). In real time that node is a thread of the supervisor with a bus handle of
its own and an emulated CAN controller (``hil.canbus.realtime.ControllerBus``) like every
board's: its frames are journalled into bus.log, its injections go to faults.log, its
controller's figures to the summary. It does not recover from bus-off: a babbling idiot has no
driver that asks for a restart (lockstep's keeps the same rule).
"""

from __future__ import annotations

import threading
import time
from contextlib import closing
from dataclasses import asdict
from pathlib import Path
from typing import TextIO

import can_dbc
from hil.canbus.controller import CanController
from hil.canbus.realtime import ControllerBus
from hil.canbus.wire import WireFaults
from hil.evidence.run_folder import logs_dir
from hil.faults.record import Counts, FaultRecord
from hil.faults.rules import BABBLER
from hil.running.plan import RunPlan
from hil.running.realtime.journal import TxJournal, journal_path
from hil.transport.candump import iface_label
from hil.transport.edge import EdgeBus
from hil.transport.spec import open_bus

POLL_S = 0.001  # the thread's tick: a babble at up to 1 kHz per tick goes out in its own time


class BabblingNode:
    """Started once the boards have their start time (``epoch``, on the monotonic clock);
    ``release`` is the scenario's (board time, None before), which rule windows count from."""

    def __init__(self, plan: RunPlan, out: Path, epoch: float, release):
        assert plan.bus is not None
        spec, logs = plan.bus, logs_dir(out)
        self.epoch = epoch
        self._fault_log: TextIO = open(logs / f"faults-{BABBLER}.log", "a", encoding="utf-8")
        self.record = FaultRecord(self._fault_log, iface_label(spec))
        self.journal = TxJournal(journal_path(logs, BABBLER), iface_label(spec))
        self.controller = CanController(BABBLER, can_dbc.frame_names(plan.db))
        edge = EdgeBus(open_bus(spec), journal=self.journal)
        faults = plan.faults
        wire = WireFaults(faults.wire, faults.dominant, faults.seed, release)
        io_ids = frozenset(m.frame_id for m in plan.db.messages if can_dbc.is_io(m))
        self.bus = ControllerBus(edge, BABBLER, self.controller, io_ids, wire, [], self.record,
                                 self._now, plan.bitrate, spec.interface == "udp_multicast")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=BABBLER, daemon=True)

    @classmethod
    def bring(cls, babbler: BabblingNode | None, plan: RunPlan, out: Path, epoch: float,
              release) -> BabblingNode | None:
        """The run's babbling node once a babble rule of ``plan`` needs one (at the start, or
        when the live page adds one): ``babbler`` itself when it runs already (it learns the new
        rules), a new one started, or None."""
        if not cls.needed(plan):
            return babbler
        if babbler is not None:
            babbler.bus.wire.add(plan.faults.wire, plan.faults.dominant)
            return babbler
        babbler = cls(plan, out, epoch, release)
        babbler.start()
        return babbler

    @staticmethod
    def needed(plan: RunPlan) -> bool:
        """Whether a babble rule of the plan brings its own node."""
        return any(t.board == BABBLER for t in plan.faults.wire)

    def _now(self) -> float:
        return time.monotonic() - self.epoch

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(POLL_S):
            while self.bus.recv(0) is not None:  # what it hears: error frames move its REC
                pass
            self.bus.poll(self._now())
            self.journal.flush()

    def stop(self) -> tuple[Counts, dict]:
        """Its fault counts and its controller's figures; its journal and fault log closed."""
        self._stop.set()
        self._thread.join()
        with closing(self._fault_log), closing(self.journal):
            self.bus.shutdown()
        return self.record.counts(), asdict(self.controller.figures())
