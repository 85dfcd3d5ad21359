"""What every run leaves in its output folder: bus.log, states.csv, summary.json.

- ``bus.log``: every frame in candump ``-L`` format, written by python-can's ``Logger`` (the
  ``--record FILE`` option adds a second log whose suffix picks python-can's writer: .asc, .blf,
  .csv, .trc...).
- ``states.csv``: plant truth and applied torques per control period, beside the master's
  estimates from MASTER_TELEMETRY (held between telemetry frames, which come every 10 ms).
- ``summary.json``: the figures of merit (see ``summarise``) and the verdict (``hil.verdict``);
  also printed as a short table.
- ``logs/<board>.log``: each board's debug port: its state transitions with cause and evidence
  (and the HMI's screen); in real time also what the node process says about itself.

Files are flushed and closed on every exit path, so an interrupted run keeps what it recorded.
"""

from __future__ import annotations

import copy
import datetime as _dt
import json
import operator
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import can
from can.io import MESSAGE_WRITERS

import can_dbc
from hil import metrics
from hil.errors import OutputError
from hil.extras import require
from hil.replay import log_suffix
from hil.run_folder import check_new_file
from hil.transport.inproc import FrozenMessage
from plant.board import STATE_COLUMNS

BUS_LOG = "bus.log"
STATES_CSV = "states.csv"
SUMMARY_JSON = "summary.json"
LOGS_DIR = "logs"
SENSOR_MESSAGE = "PLANT_SENSORS"


def logs_dir(out_dir: Path) -> Path:
    path = Path(out_dir) / LOGS_DIR
    path.mkdir(parents=True, exist_ok=True)
    return path


def receive_errors(stats, transport: dict | None = None) -> dict[str, int]:
    """What a board received but could not use, by kind: datagrams that were no CAN frame and
    IDs not in the DBC (seen by the transport edge), frames of a DBC message with the wrong
    length or that cantools cannot decode, and decoded values the firmware rejects (counted by
    the CAN port and the board)."""
    transport = transport or {}
    return {"undecodable": transport.get("undecodable", 0) + stats.undecodable,
            "unknown_id": transport.get("unknown_id", 0),
            "wrong_dlc": stats.wrong_dlc, "bad_value": stats.bad_values}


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


def new_run_dir(base: str | Path = "runs", name: str = "run") -> Path:
    """A fresh folder runs/<UTC time>-<name>[-n]."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
    base = Path(base)
    for n in range(1000):
        p = base / (f"{stamp}-{name}" + (f"-{n}" if n else ""))
        if not p.exists():
            return p
    raise FileExistsError(f"no free run folder under {base}")


class StatesWriter:
    """states.csv: one row per control period, floats in repr() form (exact, deterministic)."""

    def __init__(self, path: Path):
        self._file = open(path, "w", encoding="ascii", newline="")
        self._file.write(",".join(STATE_COLUMNS) + "\n")

    def write(self, row: tuple) -> None:
        self._file.write(",".join(map(repr, row)) + "\n")

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def iter_states(path: Path) -> Iterator[tuple]:
    """Rows of a states.csv (as floats), one at a time."""
    with open(path, encoding="ascii") as f:
        next(f, None)
        for line in f:
            if line.strip():
                yield tuple(float(v) for v in line.split(","))


def read_states(path: Path) -> list[tuple]:
    """Rows of a states.csv (as floats), e.g. the one a real-time plant process wrote."""
    return list(iter_states(path))


# What PitchFigures.add takes of a states row.
_figure_values = operator.itemgetter(*(STATE_COLUMNS.index(c)
                                      for c in ("t", "theta", "C_L", "C_R", "theta_hat")))


def frame_counts(names: dict[int, str], counts: Counter[int]) -> dict[str, int]:
    """Counts by frame ID as counts by DBC message name (unknown IDs as hex), in ID order."""
    return {can_dbc.frame_label(names, i): n for i, n in sorted(counts.items())}


class BusRecorder(can.Listener):
    """Every frame into a candump log (and the --record file), counted per message: bus.log in
    lockstep, the tap of a real-time run (``hil.journal``). ``channel`` names the interface on
    every line (a udp_multicast frame carries none).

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
        self._closed = False

    @property
    def frame_counts(self) -> dict[str, int]:
        return self.bus.frame_counts

    def on_state(self, row: tuple) -> None:
        self.figures.add(*_figure_values(row))
        self._states.write(row)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.bus.stop()
        self._states.close()

def figures_of_states(path: Path, push_start: float | None = None,
                      gap: tuple[float, float] | None = None) -> metrics.PitchFigures:
    """The summary's figures of a states.csv written by another process, read line by line."""
    figures = metrics.PitchFigures(push_start, gap)
    if Path(path).exists():
        for row in iter_states(path):
            figures.add(*_figure_values(row))
    return figures


def first_push(pushes) -> float | None:
    """When the first push starts: where push recovery counts from."""
    return min((p.t_start for p in pushes), default=None)


def sensor_gap(faults) -> tuple[float, float] | None:
    """The window of the first total PLANT_SENSORS gap among the fault rules (a drop of every
    frame, start and end given): what the summary's ``sensor_gap`` figures are about."""
    for rule in faults:
        if (rule.kind == "drop" and rule.message == SENSOR_MESSAGE and rule.p == 1.0
                and rule.burst is None and not rule.gilbert_elliott
                and rule.start_s is not None and rule.end_s is not None):
            return (rule.start_s, rule.end_s)
    return None


def write_summary(out_dir: Path, summary: dict) -> Path:
    path = Path(out_dir) / SUMMARY_JSON
    path.write_text(json.dumps(summary, indent=2, sort_keys=False) + "\n", encoding="utf-8")
    return path


def format_table(summary: dict) -> str:
    """The summary as a short two-column table for the terminal."""
    def show(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        if v is None:
            return "-"
        if isinstance(v, dict):  # per-kind counts of one board: only what happened
            nonzero = {k: n for k, n in v.items() if n}
            return "0" if not nonzero else "(" + " ".join(f"{k}={show(n)}" for k, n in nonzero.items()) + ")"
        return str(v)

    rows = []
    for key, value in summary.items():
        if isinstance(value, dict):
            if key == "frames_by_message":
                total = sum(value.values())
                rows.append((key, f"{total} frames in {len(value)} messages"))
            elif key in ("frames_sent_by_message", "frames_not_recorded", "frames_from_elsewhere",
                         "frames_missed_by_tap"):
                rows.append((key, f"{sum(value.values())} frames"))
            else:
                rows.append((key, ", ".join(f"{k}={show(v)}" for k, v in value.items())))
        elif isinstance(value, list) and key == "host_overruns":
            rows.append((key, f"{len(value)}" + (f" (longest: {value[0]['board']} "
                                                f"{value[0]['gap_ms']:.1f} ms)" if value else "")))
        else:
            rows.append((key, show(value)))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)
