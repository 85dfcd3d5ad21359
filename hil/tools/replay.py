"""Recorded logs played back: read one strictly, or feed one into a single board.

``read_log`` wraps python-can's ``LogReader`` (any format it reads, chosen by the suffix: a
lockstep ``bus.log``, a real ``candump -l`` file, .asc, .blf, .csv...) so that a missing,
unreadable or garbled file is one ``LogReadError`` naming the file and the problem. It reads
strictly: a frame is what its line says or the file is refused. python-can's candump reader
takes ``080#F8979`` (an odd number of data digits) as the three bytes F8 97 09 with a DLC of 2,
so every line of a candump file is checked against candump's own syntax first, and it is
refused naming its line; a frame of any format whose DLC, data length or ID is no CAN frame's
is refused naming its place in the file. A frame that is a CAN frame is read as written, though
the DBC call it malformed (a wrong length for its message, a bad CRC, an ID it does not know).

``replay_into_board`` runs one board against a recording on the lockstep schedule, without the
other boards: the recording stands in for them. Replaying a lockstep ``bus.log`` into a fresh
master reproduces the torque commands of the run, frame for frame.
"""

from __future__ import annotations

import gzip
import itertools
import re
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TextIO, cast

import can
import can.io
from can.io.canutils import CanutilsLogReader
from can.io.generic import MessageReader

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
        reader: MessageReader
        if log_suffix(path) == ".log":  # a file-like object python-can reads by iterating its lines
            reader = CanutilsLogReader(cast(TextIO, CandumpLines(path)))
        else:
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
                problem = frame_problem(msg)
                if problem is not None:
                    raise LogReadError(f"{path}: frame {count} is no CAN frame as read ({problem})")
                yield msg
        except LogReadError:
            raise
        except OSError as exc:
            raise LogReadError(f"{path}: read failed after {count} frames "
                               f"({exc.strerror or exc})") from None
        except Exception as exc:  # a garbled line or block: ValueError, struct.error, BLFParseError...
            raise LogReadError(f"{path}: not a valid {log_suffix(path)} file, at frame {count + 1} "
                               f"({_detail(exc)})") from None
    if count == 0:
        raise LogReadError(f"{path}: no CAN frames in this {log_suffix(path)} file")


# candump -L / -l's frame, as candump writes it (lib.c, sprint_canframe): ID#DATA, ID#R[LEN],
# or ID##FLAGS DATA for CAN FD; a 3-digit ID is standard, 8 digits extended (or an error frame).
CANDUMP_FRAME = re.compile(r"(?P<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
                           r"(?:(?P<remote>[Rr])(?P<rlen>[0-9A-Fa-f]?)|#(?P<flags>[0-9A-Fa-f])(?P<fd>\S*)"
                           r"|(?P<data>\S*))")
CANDUMP_LINE = re.compile(r"\(-?\d+(?:\.\d*)?\)\s+\S+\s+(?P<frame>\S+)(?:\s+[RTrt])?")
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
CAN_ERR_FLAG, CAN_SFF_MAX, CAN_EFF_MAX = 0x20000000, 0x7FF, 0x1FFFFFFF


def candump_problem(line: str) -> str | None:
    """Why one line of a candump log is no frame as written, or None (a blank line is none)."""
    text = line.strip()
    if not text:
        return None
    whole = CANDUMP_LINE.fullmatch(text)
    if whole is None:
        return "not '(TIME) IFACE ID#DATA', as candump -L writes a frame"
    frame = CANDUMP_FRAME.fullmatch(whole["frame"])
    if frame is None:
        return f"{whole['frame']!r} is not ID#DATA with a 3- or 8-digit hexadecimal ID"
    ident = int(frame["id"], 16)
    if len(frame["id"]) == 3 and ident > CAN_SFF_MAX:
        return f"ID {frame['id']} is above 7FF, the largest 11-bit ID"
    if len(frame["id"]) == 8 and ident > CAN_EFF_MAX and not ident & CAN_ERR_FLAG:
        return f"ID {frame['id']} is above 1FFFFFFF, the largest 29-bit ID"
    if frame["remote"] is not None:
        return None if int(frame["rlen"] or "0", 16) <= 8 else f"remote frame length {frame['rlen']} above 8"
    digits, limit = (frame["fd"], 64) if frame["flags"] is not None else (frame["data"], 8)
    if not re.fullmatch(r"[0-9A-Fa-f]*", digits):
        return f"data {digits!r} is not hexadecimal"
    if len(digits) % 2:
        return f"data {digits!r} has an odd number of hexadecimal digits ({len(digits)}): not whole bytes"
    if len(digits) // 2 > limit or (limit == 64 and len(digits) // 2 not in FD_LENGTHS):
        kind = "a CAN FD frame" if limit == 64 else "a classic CAN frame (8 at most)"
        return f"{len(digits) // 2} data bytes cannot be {kind}"
    return None


class CandumpLines:
    """A candump log's lines for python-can's reader, each checked first: a line that is no
    frame as written is refused with its number, never read as another frame."""

    def __init__(self, path: Path):
        self.path = path
        self.file = gzip.open(path, "rt") if path.suffix.lower() == ".gz" else open(path)

    def __iter__(self) -> Iterator[str]:
        for number, line in enumerate(self.file, 1):
            problem = candump_problem(line)
            if problem is not None:
                raise LogReadError(f"{self.path}, line {number}: no CAN frame as written: "
                                   f"{line.strip()!r}: {problem}")
            yield line

    def close(self) -> None:
        self.file.close()


def frame_problem(msg: can.Message) -> str | None:
    """Why a frame as a reader made it is no CAN frame (its DLC not its data length, too much
    data, an ID out of range), or None."""
    if msg.is_error_frame:
        return None
    if msg.arbitration_id > (CAN_EFF_MAX if msg.is_extended_id else CAN_SFF_MAX):
        return f"ID {msg.arbitration_id:X} out of range for a {29 if msg.is_extended_id else 11}-bit ID"
    if msg.is_remote_frame:
        return None
    n = len(msg.data)
    if msg.is_fd:
        return None if n in FD_LENGTHS else f"{n} data bytes is no CAN FD length"
    if n > 8:
        return f"{n} data bytes in a classic CAN frame (8 at most)"
    if msg.dlc != n:
        return f"DLC {msg.dlc} with {n} data bytes"
    return None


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
