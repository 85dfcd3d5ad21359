"""A tester on a real bus (udp_multicast, vcan, can0): udsoncan's client over can-isotp's
threaded stack over a python-can bus handle of its own.

``escooter-sil diag`` uses it as a tool beside any run; a real-time run uses it at the end, to
read every ECU's fault memory before the boards stop, and for its scenario's ``[[diag]]``
requests. In a run its frames are journalled (``tx-tester.log``), so bus.log has them as it has
every board's.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import isotp
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection

import can_dbc
from firmware.diag.isotp_link import PADDING
from hil.diag.client import ECU_NAMES, DiagError, client_config
from hil.running.realtime.journal import TxJournal, journal_path
from hil.transport.candump import iface_label
from hil.transport.edge import EdgeBus
from hil.transport.spec import BusSpec, open_bus

TESTER = "tester"
TIMEOUT_S = 2.0  # a request's answer, on the wall clock (the HMI's ticks are 100 ms apart)
PARAMS = {"tx_padding": PADDING, "tx_data_min_length": 8, "blocking_send": False}


class BusTester:
    """Opens its bus handle at its first request, and empties it before each: between requests
    nobody reads it, and a socket's buffer full of the boards' frames would drop the answer."""

    def __init__(self, spec: BusSpec, db, logs: Path | None = None):
        self.spec, self.db, self.logs = spec, db, logs
        self.journal: TxJournal | None = None
        self._bus: EdgeBus | None = None

    @property
    def opened(self) -> EdgeBus | None:
        """Its bus handle, if a request ever opened it."""
        return self._bus

    @property
    def bus(self) -> EdgeBus:
        if self._bus is None:
            if self.logs is not None:
                self.journal = TxJournal(journal_path(self.logs, TESTER), iface_label(self.spec))
            requests = {can_dbc.diag_ids(self.db, node)[i] for node in ECU_NAMES.values() for i in (0, 2)}
            # its own frames, which udp_multicast hands back, are not answers
            self._bus = EdgeBus(open_bus(self.spec), drop_ids={i for i in requests if i is not None},
                                journal=self.journal)
        return self._bus

    @contextmanager
    def client(self, board: str, timeout_s: float = TIMEOUT_S) -> Iterator[Client]:
        """udsoncan's client on the board's physical addresses, for the ``with`` block."""
        if board not in ECU_NAMES:
            raise DiagError(f"{board} is no ECU; ECUs: {', '.join(ECU_NAMES)}")
        request, response, _ = can_dbc.diag_ids(self.db, ECU_NAMES[board])
        while self.bus.recv(0) is not None:
            pass  # what the boards sent while nobody listened
        stack = isotp.CanStack(self.bus, address=isotp.Address(
            isotp.AddressingMode.Normal_11bits, txid=request, rxid=response), params=PARAMS)
        with Client(PythonIsoTpConnection(stack), config=client_config(timeout_s)) as client:
            yield client
        if self.journal is not None:
            self.journal.flush()

    def close(self) -> None:
        if self._bus is not None:
            self._bus.shutdown()
        if self.journal is not None:
            self.journal.close()
