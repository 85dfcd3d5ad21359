"""Recorded logs played back: read one strictly, or feed one into a single board.

``read_log`` wraps python-can's ``LogReader`` (any format it reads, chosen by the suffix: a
lockstep ``bus.log``, a real ``candump -l`` file, .asc, .blf, .csv...) so that a missing,
unreadable or garbled file is one ``LogReadError`` naming the file and the problem.

``replay_into_board`` runs one board against a recording on the lockstep schedule, without the
other boards: the recording stands in for them. Replaying a lockstep ``bus.log`` into a fresh
master reproduces the torque commands of the run, frame for frame.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator
from pathlib import Path

import can
import can.io

from firmware.boards.base import Board
from hil.errors import LogReadError
from hil.extras import require


def log_suffix(path: Path) -> str:
    """The suffix that picks python-can's reader (``.log`` for ``bus.log.gz``)."""
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes[-1:] == [".gz"] and len(suffixes) >= 2:
        return suffixes[-2]
    return suffixes[-1] if suffixes else ""


def check_log_path(path: str | Path) -> Path:
    """Refuse what cannot be a readable log before anything is opened."""
    path = Path(path)
    if not path.exists():
        raise LogReadError(f"{path}: no such file")
    if path.is_dir():
        raise LogReadError(f"{path}: is a directory, not a log file")
    suffix = log_suffix(path)
    if suffix not in can.io.MESSAGE_READERS:
        known = ", ".join(sorted(can.io.MESSAGE_READERS))
        raise LogReadError(f"{path}: unknown log format {suffix or '(no suffix)'!r}; "
                           f"python-can reads {known} (also gzipped, e.g. .log.gz)")
    if suffix == ".mf4":
        require("mf4", f"{path}: an ASAM MDF4 log")
    return path


def read_log(path: str | Path) -> Iterator[can.Message]:
    """The frames of a recorded log, in file order; any failure is a ``LogReadError``.

    The path is checked and the reader opened at once; garbled content shows while iterating
    (the readers are lazy), as does a file without a single frame.
    """
    path = check_log_path(path)
    try:
        reader = can.LogReader(path)
    except OSError as exc:
        raise LogReadError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except Exception as exc:  # a reader that checks a header: BLFParseError, struct.error...
        raise LogReadError(f"{path}: not a valid {log_suffix(path)} file ({_detail(exc)})") from None
    return _frames(path, reader)


def _frames(path: Path, reader) -> Iterator[can.Message]:
    count = 0
    with reader:
        try:
            for msg in reader:
                count += 1
                yield msg
        except OSError as exc:
            raise LogReadError(f"{path}: read failed after {count} frames "
                               f"({exc.strerror or exc})") from None
        except Exception as exc:  # a garbled line or block: ValueError, struct.error, BLFParseError...
            raise LogReadError(f"{path}: not a valid {log_suffix(path)} file, at frame {count + 1} "
                               f"({_detail(exc)})") from None
    if count == 0:
        raise LogReadError(f"{path}: no CAN frames in this {log_suffix(path)} file")


def _detail(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def replay_into_board(frames: Iterable[can.Message], board: Board,
                      until_s: float | None = None) -> list[can.Message]:
    """Tick ``board`` on its lockstep schedule against recorded ``frames``; return what it sent.

    The board ticks at t_k = (k + phase) * period, k = 0, 1, ..., computed, never accumulated,
    exactly as the lockstep runner does. Each tick gets the recorded frames with a timestamp
    <= t_k not delivered yet, that the board's acceptance filter lets in and that it did not send
    itself (those are what it is being replayed to produce). Frames must come in time order, with
    the simulated timestamps of a lockstep ``bus.log``. Ticks stop once t_k is past the last
    recorded frame (in lockstep the run ends on the plant's tick that carries the last frames)
    or past ``until_s``.
    """
    listens = board.rx_ids - board.port.tx_ids
    recorded = iter(frames)
    pending = next(recorded, None)
    last_ts: float | None = None
    sent: list[can.Message] = []
    for k in itertools.count():
        now = (k + board.phase) * board.period_s
        if until_s is not None and now > until_s:
            break
        inbox = []
        while pending is not None and pending.timestamp <= now:
            last_ts = pending.timestamp
            if pending.arbitration_id in listens and not pending.is_error_frame:
                inbox.append(pending)
            pending = next(recorded, None)
        if pending is None and (last_ts is None or now > last_ts):
            break
        sent.extend(board.tick(now, inbox))
    return sent
