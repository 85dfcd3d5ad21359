"""bus.log of a real-time run: every frame the boards sent, whatever the load, merged from journals.

A listener on a busy host loses frames (a recorder starved of CPU, a socket buffer that
overflows), so bus.log is not what the supervisor heard. Each board journals what it puts on
the wire, in its own process, to its own file (``TxJournal``, ``logs/tx-<board>.log``, flushed
after every tick so that even a board killed on purpose leaves what it sent); the supervisor's
own handle on the bus taps everything (``logs/tap.log``), which is what the live view shows.
``merge`` writes bus.log from both: every journalled frame, plus the tapped frames that no
journal holds (another sender on the bus, a replay). A tapped frame is the same as a journalled
one when both carry the same ID and payload within ``MATCH_WINDOW_S`` of each other (the tap's
timestamp is the kernel's receive time, the journal's the send time, on one clock).

Both files are candump ``-L`` lines as python-can writes them (``(time) iface ID#DATA R``), so
merging copies lines; only a ``--record`` file in another format is converted afterwards.
"""

from __future__ import annotations

import heapq
import itertools
from collections import Counter, deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can

from hil.evidence.recorder import frame_counts

MATCH_WINDOW_S = 1.0  # a tapped copy arrives within this of its send (kernel timestamps)
JOURNAL_PREFIX = "tx-"
TAP_LOG = "tap.log"
JOURNAL, TAP = 0, 1


def journal_path(logs: Path, board: str) -> Path:
    return Path(logs) / f"{JOURNAL_PREFIX}{board}.log"


class TxJournal:
    """What one board put on the wire, one candump -L line per frame, stamped with the time
    it was sent. Appends: a board restarted by a kill fault carries on its predecessor's file.
    A write that fails (a full disk) is counted, never raised into the board's loop."""

    def __init__(self, path: Path, iface: str):
        self._file = open(path, "a", encoding="ascii", buffering=1 << 16)
        self._writer = can.io.CanutilsLogWriter(self._file, channel=iface, append=True)
        self.errors = 0

    def write(self, msg: can.Message) -> None:
        try:
            self._writer.on_message_received(msg)
        except (OSError, ValueError):
            self.errors += 1

    def flush(self) -> None:
        """After every tick: what was sent is in the file even if the process is killed next."""
        try:
            self._file.flush()
        except OSError:
            self.errors += 1

    def close(self) -> None:
        self.flush()
        try:
            self._file.close()
        except OSError:
            self.errors += 1


@dataclass
class MergeCounts:
    """What went into bus.log, by frame ID."""

    journalled: dict[str, Counter] = field(default_factory=dict)  # per board
    tapped: Counter = field(default_factory=Counter)
    only_tapped: Counter = field(default_factory=Counter)  # no journal has them: elsewhere
    tap_missed: Counter = field(default_factory=Counter)  # journalled, never heard by the tap
    in_bus_log: Counter = field(default_factory=Counter)

    def account(self, sent: dict[str, dict[str, int]], names: dict[int, str]
                ) -> tuple[dict[str, int], dict[str, int]]:
        """Per message name: the frames the boards report they sent that bus.log lacks, and
        the frames in bus.log that no board of this run sent (another sender, a replay).

        ``sent`` is each reporting board's count per message (a board killed on purpose
        reports nothing and is not judged). A tapped frame no journal holds first makes up for
        a journal short of what its board sent (a write that failed); the rest came from
        elsewhere."""
        short: Counter = Counter()
        for board, counts in sent.items():
            journalled = frame_counts(names, self.journalled.get(board, Counter()))
            for message, n in counts.items():
                short[message] += max(0, n - journalled.get(message, 0))
        tapped_only = Counter(frame_counts(names, self.only_tapped))
        made_up = {m: min(n, tapped_only[m]) for m, n in short.items()}
        missing = {m: n - made_up[m] for m, n in short.items() if n > made_up[m]}
        elsewhere = {m: n - made_up.get(m, 0) for m, n in tapped_only.items() if n > made_up.get(m, 0)}
        return missing, elsewhere


def _entries(path: Path, source: int, counts: Counter) -> Iterator[tuple[float, int, str, str]]:
    """(time, source, 'ID#DATA', line) of each frame line of a candump -L file, counting IDs."""
    if not Path(path).exists():
        return
    with open(path, encoding="ascii", errors="replace") as f:
        for line in f:
            parts = line.split()
            if not line.endswith("\n") or len(parts) < 3 or "#" not in parts[2]:
                continue  # the last line of a board killed while writing it: no frame
            try:
                t = float(parts[0][1:-1])
            except ValueError:
                continue
            frame = parts[2]
            counts[frame_id(frame)] += 1
            yield t, source, frame, line


def frame_id(frame: str) -> int:
    """The arbitration ID of a candump 'ID#DATA' token (error frames keep their flag)."""
    return int(frame.partition("#")[0], 16)


def merge(journals: dict[str, Path], tap: Path, out: Path,
          window_s: float = MATCH_WINDOW_S) -> MergeCounts:
    """Write ``out`` (bus.log) from the boards' journals and the tap, in time order.

    Memory stays flat whatever the run's length: a line waits at most a few ``window_s`` for
    its match and its place in the order."""
    counts = MergeCounts()
    sources = [_entries(path, JOURNAL, counts.journalled.setdefault(board, Counter()))
               for board, path in journals.items()]
    sources.append(_entries(tap, TAP, counts.tapped))
    unmatched: tuple[dict[str, deque], dict[str, deque]] = ({}, {})  # per source: frame -> entries
    waiting: deque[list] = deque()  # unmatched entries in arrival order: [t, source, frame, line]
    ready: list[tuple[float, int, str]] = []  # heap of lines for bus.log
    order = itertools.count()

    def expire(before: float) -> None:
        while waiting and waiting[0][0] < before:
            entry = waiting.popleft()
            if entry[3] is None:
                continue  # matched meanwhile
            t, source, frame, line = entry
            _pop(unmatched[source], frame)
            if source == TAP:
                counts.only_tapped[frame_id(frame)] += 1
                heapq.heappush(ready, (t, next(order), line))
            else:
                counts.tap_missed[frame_id(frame)] += 1

    with open(out, "w", encoding="ascii") as f:
        def emit(before: float) -> None:
            while ready and ready[0][0] < before:
                line = heapq.heappop(ready)[2]
                f.write(line)
                counts.in_bus_log[frame_id(line.split()[2])] += 1

        for t, source, frame, line in heapq.merge(*sources, key=lambda e: e[0]):
            expire(t - window_s)
            if source == JOURNAL:  # journalled frames all go into bus.log
                heapq.heappush(ready, (t, next(order), line))
            if frame in unmatched[1 - source]:
                _pop(unmatched[1 - source], frame)[3] = None  # the earliest copy in the window
            else:
                entry = [t, source, frame, line]
                unmatched[source].setdefault(frame, deque()).append(entry)
                waiting.append(entry)
            emit(t - 2 * window_s)  # a tapped line joins `ready` at most one window late
        expire(float("inf"))
        emit(float("inf"))
    return counts


def _pop(entries: dict[str, deque], frame: str) -> list:
    """The earliest unmatched entry of a frame; a frame with none left is forgotten, so that
    memory holds only the window's frames."""
    queue = entries[frame]
    entry = queue.popleft()
    if not queue:
        del entries[frame]
    return entry


def convert(bus_log: Path, record: Path) -> int:
    """bus.log into another format python-can writes (the --record file); frames written."""
    n = 0
    with can.LogReader(bus_log) as reader, can.Logger(record) as writer:
        for msg in reader:
            writer.on_message_received(msg)
            n += 1
    return n
