"""A tester in lockstep: one more node on the bench's bus, driving udsoncan's client on the
simulated clock.

The tester has its own bus (and its own controller where the bus is modelled, so its frames
arbitrate and count as any board's), its ISO-TP stack is can-isotp's, and its client is
udsoncan's. ``LockstepConnection`` is a udsoncan connection whose ``wait_frame`` runs the
simulation on, board tick by board tick, until the answer is there or its timeout has passed in
simulated time: a request takes the simulated time it would take on the bench, and one seed
still gives the same logs.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence

import can
import isotp
from udsoncan.client import Client
from udsoncan.connections import BaseConnection
from udsoncan.exceptions import TimeoutException

import can_dbc
from firmware.diag.isotp_link import PADDING, never_waits
from hil.diag import ECU_NAMES
from hil.diag.client import client_config
from hil.diag.requests import DiagStep, answer, not_sent

TIMEOUT_S = 2.0  # simulated seconds a request may take (an HMI answers at its 100 ms ticks)


class LockstepTester:
    """The tester's node: ``bus`` drained and sent on at the simulation's pace."""

    def __init__(self, db, bus, advance: Callable[[], bool], clock: Callable[[], float]):
        self.db, self.bus, self.advance, self.clock = db, bus, advance, clock
        self.connections: dict[str, LockstepConnection] = {}

    def client(self, board: str) -> Client:
        if board not in self.connections:
            request, response, _ = can_dbc.diag_ids(self.db, ECU_NAMES[board])
            self.connections[board] = LockstepConnection(self, request, response)
        return Client(self.connections[board], config=client_config(TIMEOUT_S))

    def pump(self) -> None:
        """Frames in to the connections' stacks, theirs out onto the bus."""
        frames = self.bus.drain()
        for conn in self.connections.values():
            conn.take([f for f in frames if f.arbitration_id == conn.response_id])
            for msg in conn.outgoing():
                self.bus.send(can.Message(timestamp=self.clock(), arbitration_id=msg.arbitration_id,
                                          data=bytes(msg.data), is_extended_id=False))

class ScenarioTester:
    """The scenario's ``[[diag]]`` requests as the simulation meets them, and the read after
    the ride. A request runs the simulation on from inside a tick; no other starts meanwhile."""

    def __init__(self, db, bus: Callable[[], object], advance: Callable[[], bool],
                 clock: Callable[[], float], steps: Sequence[DiagStep], answers: list[dict]):
        self.db, self.bus, self.advance, self.clock = db, bus, advance, clock
        self.steps = list(steps)
        self.answers = answers  # each request's record, appended as it is answered
        self._tester: LockstepTester | None = None
        self._asking = False

    @property
    def tester(self) -> LockstepTester:
        if self._tester is None:  # its node joins the bus at its first request
            self._tester = LockstepTester(self.db, self.bus(), self.advance, self.clock)
        return self._tester

    @property
    def waiting(self) -> bool:
        return bool(self.steps) and not self._asking

    @property
    def asking(self) -> bool:
        """A request is under way: the simulation runs on inside it."""
        return self._asking

    def due(self, now: float, release: float | None) -> None:
        """The requests due by ``now`` (their times count from the release)."""
        self._asking = True
        try:
            while self.steps and release is not None and now >= release + self.steps[0].t_s - 1e-9:
                result = answer(self.tester.client, self.steps.pop(0), release)
                result["answered_at_s"] = round(self.clock() - release, 6)
                self.answers.append(result)
        finally:
            self._asking = False

    def rest(self, release: float | None) -> None:
        """After the ride, the ECUs still up: the requests left, each at its time."""
        if release is None:  # their times count from a release that never came
            self.answers.extend(not_sent(step, "the scooter was never released") for step in self.steps)
            self.steps.clear()
            return
        while self.steps:
            while self.clock() < release + self.steps[0].t_s - 1e-9 and self.advance():
                pass
            self.due(self.clock(), release)


class LockstepConnection(BaseConnection):
    def __init__(self, tester: LockstepTester, request_id: int, response_id: int):
        super().__init__(f"lockstep 0x{request_id:03X}")
        self.tester, self.request_id, self.response_id = tester, request_id, response_id
        self._inbox: deque[isotp.CanMessage] = deque()
        self._out: deque[isotp.CanMessage] = deque()
        self._opened = False

        def next_frame(timeout: float) -> isotp.CanMessage | None:
            return self._inbox.popleft() if self._inbox else None

        self.stack = isotp.TransportLayerLogic(
            rxfn=next_frame, txfn=self._out.append,
            address=isotp.Address(isotp.AddressingMode.Normal_11bits, txid=request_id, rxid=response_id),
            params={"tx_padding": PADDING, "tx_data_min_length": 8, "blocking_send": False,
                    "wait_func": never_waits})

    def take(self, frames: list[can.Message]) -> None:
        for f in frames:
            self._inbox.append(isotp.CanMessage(arbitration_id=f.arbitration_id, dlc=len(f.data),
                                                data=bytes(f.data)))

    def outgoing(self) -> list[isotp.CanMessage]:
        self.stack.process()
        out = list(self._out)
        self._out.clear()
        return out

    # -- udsoncan's connection --------------------------------------------------------------------
    def open(self) -> LockstepConnection:
        self._opened = True
        return self

    def close(self) -> None:
        self._opened = False

    def is_open(self) -> bool:
        return self._opened

    def __enter__(self) -> LockstepConnection:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def empty_rxqueue(self) -> None:
        self._inbox.clear()
        while self.stack.recv() is not None:
            pass

    def specific_send(self, payload: bytes, timeout: float | None = None) -> None:
        self.stack.send(payload)
        self.tester.pump()

    def specific_wait_frame(self, timeout: float | None = None) -> bytes | None:
        tester = self.tester
        deadline = tester.clock() + (timeout if timeout is not None else TIMEOUT_S)
        while True:
            tester.pump()
            payload = self.stack.recv()
            if payload is not None:
                return bytes(payload)
            if tester.clock() >= deadline:
                raise TimeoutException(f"no response within {timeout:g} s of simulated time")
            if not tester.advance():
                raise TimeoutException("the simulation ended before the response")
