"""A board's diagnostics: its ISO-TP link, its UDS server and its fault memory in its NVM.

The board hands its stack the diagnostic frames its controller received and calls ``step`` once
per tick, after its control task: requests complete by then are answered, the fault memory is
written to the NVM when it changed, and at most one diagnostic frame goes out. A hard reset
the server accepted becomes ``reset_due`` once its response has left: the runner then power
cycles the board, as ``restart_at_s`` does.
"""

from __future__ import annotations

from collections.abc import Sequence

import can
import cantools

import can_dbc
from firmware.diag.dtc import FaultMemory
from firmware.diag.isotp_link import IsoTpLink
from firmware.diag.nvm import Nvm, NvmCorrupt
from firmware.diag.server import DEFAULT, Ecu, UdsServer
from firmware.hal.can_port import CanPort

NOTHING: tuple[can.Message, ...] = ()  # what an idle tick adds to the board's frames


class DiagnosticStack:
    def __init__(self, db: cantools.database.Database, node: str, port: CanPort, ecu: Ecu,
                 period_s: float, nvm: Nvm | None = None):
        request, response, functional = can_dbc.diag_ids(db, node)
        self.node = node
        self.link = IsoTpLink(request, response, functional, port.raw)
        self.memory = FaultMemory(node)
        self.server = UdsServer(node, self.memory, ecu, period_s)
        self._reset_answered = self._reset_due = False
        self.nvm = Nvm()  # a blank one in RAM until the bench fits its own (power_up)
        if nvm is not None:
            self.power_up(nvm)

    def power_up(self, nvm: Nvm) -> None:
        """The board's NVM read at power-up: its fault memory, one operation cycle older."""
        self.nvm = nvm
        stored = nvm.read()
        if stored is not None:
            where = nvm.path or "the board's NVM"
            if stored.get("node") != self.node:
                raise NvmCorrupt(f"{where}: holds the memory of {stored.get('node')!r}, not of {self.node}")
            try:
                self.memory.load(stored.get("dtcs", {}))
            except (KeyError, TypeError, ValueError) as exc:
                raise NvmCorrupt(f"{where}: corrupted fault memory ({exc})") from None
            self.memory.start_operation_cycle()
        self._store()

    def _store(self) -> None:
        self.nvm.write({"node": self.node, "dtcs": self.memory.as_dict()})
        self.memory.changed = False

    def receive(self, frame: can.Message) -> None:
        self.link.receive(frame)

    def step(self, now: float) -> Sequence[can.Message]:
        server, link = self.server, self.link
        if server.session != DEFAULT:
            server.poll(now)
        if not (link.active or self.memory.changed or self._reset_answered or self._reset_due):
            return NOTHING  # the common tick: nothing asked, nothing to store (~0.3 us)
        frames: Sequence[can.Message] = NOTHING
        if link.active:
            for request, functional in link.requests():
                response = server.handle(request, now, functional)
                if response is not None:
                    link.respond(response)
            frames = link.transmit(now)
        if self.memory.changed:
            self._store()
        # a hard reset: one tick after its response left the link, so that the controller has
        # put it on the wire before the power goes
        self._reset_due = self._reset_answered
        self._reset_answered = server.reset_pending and not link.busy
        return frames

    @property
    def reset_due(self) -> bool:
        return self._reset_due
