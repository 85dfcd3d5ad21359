"""The lockstep's CAN segment: the bus model, a controller per board wired into it, and what the
run's summary says of them (``--bus-model can``, the default; ``ideal`` runs without).

Each board gets a controller of its own (a fresh one after a power cycle: a killed board's is
gone with it) and a ``ModelledBus``: its vehicle frames go through its controller and the bus,
its bench I/O frames, which stand for wiring, straight to their receivers. The recorder listens
on the bus as a node without a controller, so bus.log has every frame at its end of frame, and
the error frames a bit error brings.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict

import can
import numpy as np

import can_dbc
from hil.canbus.controller import CanController, ControllerFigures
from hil.canbus.model import CanBusModel, ModelledBus, Node, frames_for
from hil.canbus.timing import deadline_s
from hil.canbus.wire import WireFaults
from hil.evidence.summary import BusEvidence
from hil.faults.plan import FaultPlan
from hil.faults.record import FaultRecord
from hil.faults.rules import BABBLER


class Segment:
    def __init__(self, db, bitrate: int, control_rate_hz: float, faults: FaultPlan,
                 record: FaultRecord, iface: str, release: Callable[[], float | None],
                 ride_end: Callable[[], float | None] = lambda: None):
        self.db, self.bitrate, self.control_rate_hz = db, bitrate, control_rate_hz
        self.names = can_dbc.frame_names(db)
        self._messages = {m.frame_id: m for m in db.messages}
        self.io_ids = frozenset(m.frame_id for m in db.messages if can_dbc.is_io(m))
        wire = WireFaults(faults.wire, faults.dominant, faults.seed, release, ride_end)
        self.model = CanBusModel(bitrate, wire, record, iface)
        self.silences = [t for t in faults.targets if t.rule.kind == "silence" and t.rule.message is None]
        self.recorder = self.model.attach("recorder", None, None)
        self.nodes: dict[str, Node] = {}
        self.retired: list[tuple[str, CanController]] = []  # the controllers of killed boards

    def controller_for(self, name: str) -> CanController:
        return CanController(name, self.names)

    def node_bus(self, name: str, rx_ids: frozenset[int], controller: CanController,
                 wiring: can.BusABC, clock: Callable[[], float]) -> ModelledBus:
        """A node on the modelled bus: a board, or a tester (its controller, its IDs)."""
        node = self.model.attach(name, controller, frozenset(rx_ids) - self.io_ids)
        self.nodes[name] = node
        return ModelledBus(wiring, node, self.io_ids, clock)

    def detach(self, name: str) -> None:
        node = self.nodes.pop(name)
        self.model.detach(node)
        assert node.controller is not None
        self.retired.append((name, node.controller))

    def advance(self, now: float) -> None:
        self._hold_silenced(now)
        self.model.advance(now)

    def _hold_silenced(self, now: float) -> None:
        """A silence rule's window: its board's controller held off the bus, as bus-off holds
        one, and not let back on before the window closes."""
        for t in self.silences:
            node = self.nodes.get(t.board)
            window = self.model.wire.window(t.rule)
            if node is None or node.controller is None or window is None:
                continue
            inside = window[0] - 1e-12 <= now < window[1] - 1e-12
            node.controller.held = inside
            if inside:
                node.controller.force_bus_off()

    def recorded(self, wired: list[can.Message]) -> list[can.Message]:
        """What bus.log gets since the last time: the wired frames and the bus's, in time order."""
        carried = frames_for(self.recorder)
        return sorted(wired + carried, key=lambda m: m.timestamp) if carried else wired

    # -- the summary -------------------------------------------------------------------------
    def describe(self) -> str:
        from hil.canbus.controller import TX_BUFFERS

        return (f"CAN at {self.bitrate / 1e3:g} kbit/s: arbitration, exact frame lengths, "
                f"{TX_BUFFERS} transmit buffers per controller")

    def controllers(self) -> dict[str, ControllerFigures]:
        """Per board its controller's figures (a killed board's last one, then its newest)."""
        out: dict[str, ControllerFigures] = {}
        live = [(n, node.controller) for n, node in self.nodes.items() if node.controller is not None]
        babblers = [(n, c) for n, c in self.model.controllers() if n == BABBLER]
        for name, controller in [*self.retired, *live, *babblers]:
            out[name] = _merged(out.get(name), controller.figures())
        return out

    def tx_overruns(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for figures in self.controllers().values():
            for message, n in figures.tx_overruns.items():
                total[message] = total.get(message, 0) + n
        return dict(sorted(total.items()))

    def response_times_ms(self) -> dict[str, dict[str, float]]:
        """Per message, from its board's giving it to its end of frame: the longest, and p99."""
        out = {}
        for frame_id, times in sorted(self.model.response_s.items()):
            t = np.asarray(times) * 1e3
            out[can_dbc.frame_label(self.names, frame_id)] = {
                "max": round(float(t.max()), 4), "p99": round(float(np.percentile(t, 99)), 4)}
        return out

    def frames_late(self) -> dict[str, int]:
        """Per message, the frames whose response passed its deadline (hil.canbus.timing)."""
        out = {}
        for frame_id, times in sorted(self.model.response_s.items()):
            msg = self._messages.get(frame_id)
            if msg is None or not can_dbc.cycle_s(msg, self.control_rate_hz):
                continue
            deadline = deadline_s(msg, self.control_rate_hz)
            late = sum(1 for t in times if t > deadline + 1e-12)
            if late:
                out[msg.name] = late
        return out

    def evidence(self) -> BusEvidence:
        return BusEvidence(
            bus_model=self.describe(), tx_overruns=self.tx_overruns(),
            frames_late=self.frames_late(), response_time_ms=self.response_times_ms(),
            can_controllers={n: asdict(f) for n, f in self.controllers().items()})


def _merged(before: ControllerFigures | None, now: ControllerFigures) -> ControllerFigures:
    """A board's controllers over its power-ups: the events summed, the state the last one's."""
    if before is None:
        return now
    overruns = dict(before.tx_overruns)
    for message, n in now.tx_overruns.items():
        overruns[message] = overruns.get(message, 0) + n
    return ControllerFigures(now.state, now.tec, now.rec,
                             before.error_passive_events + now.error_passive_events,
                             before.bus_off_events + now.bus_off_events,
                             before.transmit_errors + now.transmit_errors,
                             before.receive_errors + now.receive_errors,
                             before.lost_in_bus_off + now.lost_in_bus_off, overruns)
