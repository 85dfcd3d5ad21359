"""The supervisor's own handle on the bus (the tap), and bus.log made from the boards' journals.

The tap hears every frame: into logs/tap.log, the live view, the external-board watch and any
more listeners (``run --watch``'s page). It can lose datagrams on a busy host, so bus.log is not
the tap's log: each node journals what it sent (``hil.running.realtime.journal``), and at the end bus.log (and
the --record file) is merged from the journals plus what only the tap heard (another sender).
"""

from __future__ import annotations

import threading
from collections.abc import Iterable
from pathlib import Path

import can

from hil.evidence.recorder import BusRecorder
from hil.evidence.run_folder import BUS_LOG, logs_dir
from hil.running.realtime.journal import JOURNAL_PREFIX, TAP_LOG, MergeCounts, convert, merge
from hil.running.realtime.status import BusMonitor
from hil.transport.candump import iface_label
from hil.transport.edge import EdgeBus
from hil.transport.spec import BusSpec, open_bus


class BatchingNotifier:
    """Feeds every received frame to listeners, like can.Notifier, but drains the bus every
    ``interval_s`` instead of waking once per frame: at ~3700 frames/s the per-frame wake-ups
    of can.Notifier cost a good part of a core on a 2-core machine. Frames keep the receive
    timestamps the transport gave them, so batching changes no recorded time."""

    def __init__(self, bus: can.BusABC, listeners: Iterable[can.Listener], interval_s: float = 0.01):
        self.bus = bus
        self.listeners = list(listeners)
        self.interval_s = interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        # The bus is an EdgeBus: a datagram that is no CAN frame is counted there, not raised.
        while (msg := self.bus.recv(0)) is not None:
            for listener in self.listeners:
                listener.on_message_received(msg)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._drain()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self._drain()


class Tap:
    """Opened once every board is ready; ``close`` stops it and returns the recorder's count of
    datagrams it could not decode (the summary's receive errors of the "recorder")."""

    def __init__(self, out_dir: Path, spec: BusSpec, db, listeners: Iterable[can.Listener]):
        self.bus = EdgeBus(open_bus(spec))
        self.recorder = BusRecorder(logs_dir(out_dir) / TAP_LOG, db, channel=iface_label(spec))
        self.monitor = BusMonitor(db)
        self.notifier = BatchingNotifier(self.bus, [self.recorder, self.monitor, *listeners])

    def stop(self) -> None:
        self.notifier.stop()
        self.recorder.stop()

    @property
    def undecodable(self) -> int:
        return self.bus.errors["undecodable"]

    def shutdown(self) -> None:
        self.bus.shutdown()


def write_bus_log(out_dir: Path, record: Path | None) -> MergeCounts | str:
    """bus.log (and the --record file) from the boards' journals and the tap; the journals and
    the tap's log are removed once bus.log holds them. A failure is returned as its text (the
    journals are kept): the evidence is then incomplete."""
    logs = logs_dir(out_dir)
    journals = {path.stem[len(JOURNAL_PREFIX):]: path
                for path in sorted(logs.glob(f"{JOURNAL_PREFIX}*.log"))}
    try:
        counts = merge(journals, logs / TAP_LOG, out_dir / BUS_LOG)
        if record is not None:
            convert(out_dir / BUS_LOG, record)
    except (OSError, ValueError, can.CanError) as exc:
        return f"bus.log could not be written ({exc}); the journals stay in {logs}"
    for path in (*journals.values(), logs / TAP_LOG):
        path.unlink(missing_ok=True)
    return counts
