"""bus.log and the --record file: every frame on the wire, as python-can's writers put it.

- ``bus.log``: every frame in candump ``-L`` format, written by python-can's ``Logger``; the
  ``--record FILE`` option adds a second log whose suffix picks python-can's writer (.asc, .blf,
  .csv, .trc...). In lockstep ``RunRecorder`` writes both as the frames go by, with states.csv
  (``hil.evidence.states``); in real time bus.log is merged from the boards' journals
  (``hil.running.realtime.journal``) and ``BusRecorder`` writes the tap's log.

Files are flushed and closed on every exit path, so an interrupted run keeps what it recorded.
"""

from __future__ import annotations

import copy
from collections import Counter
from pathlib import Path

import can
from can.io import MESSAGE_WRITERS

import can_dbc
from hil.errors import OutputError
from hil.evidence import metrics
from hil.evidence.run_folder import BUS_LOG, STATES_CSV, check_new_file
from hil.evidence.states import StatesWriter, figure_values
from hil.extras import require
from hil.tools.replay import log_suffix
from hil.transport.inproc import FrozenMessage


def record_suffixes(verb: str = "writes") -> str:
    """The log suffixes python-can writes (or reads), for --help: '.asc, .blf, ... .mf4 (needs
    the [mf4] extra) ...'."""
    from can.io import MESSAGE_READERS, MESSAGE_WRITERS

    known = MESSAGE_WRITERS if verb == "writes" else MESSAGE_READERS
    return ", ".join(s + (" (needs the [mf4] extra)" if s == MF4 else "") for s in sorted(known))


MF4 = ".mf4"  # ASAM MDF4: python-can reads and writes it through asammdf, an extra


def check_record(path: Path, option: str = "--record") -> None:
    """A log file to write: a suffix python-can writes, its extra installed (.mf4), not a
    folder. Where it may go (its folder, whether it exists) is the caller's check."""
    suffix = log_suffix(Path(path))
    if suffix not in MESSAGE_WRITERS:
        raise OutputError(f"{option} {path}: python-can writes no {suffix or 'suffix-less'} log; "
                          f"use one of {', '.join(sorted(MESSAGE_WRITERS))} (optionally .gz)")
    if suffix == MF4:
        require("mf4", f"{option} {path}: an ASAM MDF4 log")
    if Path(path).is_dir():
        raise OutputError(f"{option} {path}: is a folder")


def check_record_outside(path: Path, option: str = "--record") -> None:
    """A log file outside any folder of ours: its folder exists and the file does not."""
    folder = Path(path).parent
    if not folder.is_dir():
        raise OutputError(f"{option} {path}: no folder {folder}")
    check_new_file(path, option)


def frame_counts(names: dict[int, str], counts: Counter[int]) -> dict[str, int]:
    """Counts by frame ID as counts by DBC message name (unknown IDs as hex), in ID order."""
    return {can_dbc.frame_label(names, i): n for i, n in sorted(counts.items())}


class BusRecorder(can.Listener):
    """Every frame into a candump log (and the --record file), counted per message: bus.log in
    lockstep, the tap of a real-time run (``hil.running.realtime.journal``). ``channel`` names
    the interface on every line (a udp_multicast frame carries none).

    A python-can Listener: lockstep calls it directly, real-time runs hang it on a Notifier.
    """

    def __init__(self, path: Path, db, record: Path | None = None, listeners=(),
                 channel: str | None = None):
        self._names = can_dbc.frame_names(db)
        self._counts: Counter[int] = Counter()
        self._channel = channel
        self._writers: list[can.Listener] = [can.Logger(path)]
        self._writers.extend(listeners)  # e.g. a campaign's watch on the firmware's reactions
        self._record = can.Logger(record) if record is not None else None
        self._stopped = False

    def on_message_received(self, msg: can.Message) -> None:
        if self._channel is not None:
            msg.channel = self._channel
        for w in self._writers:
            w.on_message_received(msg)
        if self._record is not None:
            # python-can's writers are written for can.Message, whose data is a bytearray (the
            # MF4 writer fills a numpy array from it): a frozen lockstep frame goes as a copy.
            self._record.on_message_received(copy.copy(msg) if isinstance(msg, FrozenMessage) else msg)
        self._counts[msg.arbitration_id] += 1

    @property
    def frame_counts(self) -> dict[str, int]:
        """Frames seen per DBC message name (unknown IDs as hex)."""
        return frame_counts(self._names, self._counts)

    def stop(self) -> None:
        if not self._stopped:
            self._stopped = True
            for w in self._writers:
                w.stop()
            if self._record is not None:
                self._record.stop()


class RunRecorder:
    """Lockstep: the bus recorder plus states.csv; the summary's figures are kept as the rows
    go by (``figures``), the rows themselves only on disk, so memory stays flat however long
    the run."""

    def __init__(self, out_dir: Path, db, record: Path | None = None, listeners=(),
                 push_start: float | None = None, gap: tuple[float, float] | None = None):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.bus = BusRecorder(self.out_dir / BUS_LOG, db, record, listeners)
        self.on_frame = self.bus.on_message_received
        self.figures = metrics.PitchFigures(push_start, gap)
        self._states = StatesWriter(self.out_dir / STATES_CSV)
        self._states_ended = False
        self._closed = False

    @property
    def frame_counts(self) -> dict[str, int]:
        return self.bus.frame_counts

    def on_state(self, row: tuple) -> None:
        if self._states_ended:
            return
        self.figures.add(*figure_values(row))
        self._states.write(row)

    def end_states(self) -> None:
        """The ride is over: states.csv and the figures end here (bus.log goes on)."""
        self._states_ended = True

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.bus.stop()
        self._states.close()
