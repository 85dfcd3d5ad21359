"""A tester on a real bus (udp_multicast, vcan, can0): udsoncan's client over can-isotp's
threaded stack over a python-can bus handle of its own.

``escooter-sil diag`` uses it as a tool beside any run; a real-time run uses it at the end, to
read every ECU's fault memory before the boards stop, and for its scenario's ``[[diag]]``
requests. In a run its frames are journalled (``tx-tester.log``), so bus.log has them as it has
every board's.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import isotp
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection

import can_dbc
from firmware.diag.isotp_link import PADDING
from hil.diag import ECU_NAMES, TESTER
from hil.diag.client import DiagError, client_config
from hil.running.realtime.journal import TxJournal, journal_path
from hil.transport.candump import iface_label
from hil.transport.edge import EdgeBus
from hil.transport.spec import BusSpec, open_bus

TIMEOUT_S = 2.0  # a request's answer, on the wall clock (the HMI's ticks are 100 ms apart)
PARAMS = {"tx_padding": PADDING, "tx_data_min_length": 8, "blocking_send": False}


class BusTester:
    """Each session (a ``client`` block) opens a fresh bus handle, filtered to its answers:
    between sessions nobody would read one, and a socket's buffer full of the boards' frames
    would delay the answer or drop it (a second of udp_multicast backlog takes half a second
    to read)."""

    def __init__(self, spec: BusSpec, db, logs: Path | None = None):
        self.spec, self.db, self.logs = spec, db, logs
        self.journal: TxJournal | None = None
        self.sent: Counter[int] = Counter()  # its frames on the wire, by ID, over its sessions
        requests = {can_dbc.diag_ids(db, node)[i] for node in ECU_NAMES.values() for i in (0, 2)}
        self._own = {i for i in requests if i is not None}

    @contextmanager
    def client(self, board: str, timeout_s: float = TIMEOUT_S) -> Iterator[Client]:
        """udsoncan's client on the board's physical addresses, for the ``with`` block."""
        if board not in ECU_NAMES:
            raise DiagError(f"{board} is no ECU; ECUs: {', '.join(ECU_NAMES)}")
        request, response, _ = can_dbc.diag_ids(self.db, ECU_NAMES[board])
        if self.journal is None and self.logs is not None:
            self.journal = TxJournal(journal_path(self.logs, TESTER), iface_label(self.spec))
        # Only its answers pass (on SocketCAN the kernel's filter; on udp_multicast python-can's,
        # before can-isotp spends anything on the other frames); its own frames, which
        # udp_multicast hands back, are not answers.
        only = [{"can_id": response, "can_mask": 0x7FF, "extended": False}]
        bus = EdgeBus(open_bus(self.spec, can_filters=only), drop_ids=self._own, journal=self.journal)
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=request, rxid=response)
        try:
            stack = isotp.CanStack(bus, address=address, params=PARAMS)
            with Client(PythonIsoTpConnection(stack), config=client_config(timeout_s)) as client:
                yield client
        finally:
            self.sent.update(bus.sent)
            bus.shutdown()
            if self.journal is not None:
                self.journal.flush()

    def close(self) -> None:
        if self.journal is not None:
            self.journal.close()
