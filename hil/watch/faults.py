"""A run's fault rules and what each has done, for the dashboard's table.

Faults leave no mark on the bus a receiver could tell from a bad wire, so these counts come from
the run's own records, not from the frames:

- ``LiveFaults`` (``run --watch``): while the run goes, from the fault logs its nodes append to
  (``logs/faults-<board>.log``, one line per injected fault, flushed every tick; read from where
  the last look stopped) and the kills its supervisor has recorded;
- ``RecordedFaults`` (``watch --log RUN/bus.log``): the whole run's counts, from the
  ``summary.json`` beside the log.

Both give ``rows()``: one ``FaultRow`` per rule, in the rules' order.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

FAULT_LOG_GLOB = "faults-*.log"


class FaultRow(NamedTuple):
    rule: int
    fault: str  # the rule as the user wrote it
    injected: int
    seen_at_s: float | None  # t on the page's axis when the first one was seen (live only)


class LiveFaults:
    """Each rule's injections so far. ``follow`` points it at a run (a sweep's variants one
    after the other); ``rows(now_s)`` reads what the logs gained since the last call, ``now_s``
    being the page's t (the first sighting of a rule is stamped with it). Only the page's
    thread calls ``rows``."""

    heading = "Fault rules (so far)"

    def __init__(self):
        self._rules_now: Callable[[], Sequence] = tuple
        self._logs: Path | None = None
        self._kills: Callable[[], list[dict]] = list
        self._offsets: dict[Path, int] = {}
        self._injected: Counter[int] = Counter()
        self._seen_at: dict[int, float | None] = {}

    def follow(self, rules: Callable[[], Sequence], logs: Path,
               kills: Callable[[], list[dict]] = list) -> None:
        """``rules``: the run's FaultRule list as it is now (the live page adds to it);
        ``logs``: its logs folder; ``kills``: the supervisor's records of the kills so far
        (``Orchestrator.injected``)."""
        self._rules_now = rules
        self._logs, self._kills = Path(logs), kills
        self._offsets, self._injected, self._seen_at = {}, Counter(), {}

    def rows(self, now_s: float | None = None) -> list[FaultRow]:
        rules = tuple((r.index, r.text) for r in self._rules_now())
        if self._logs is not None and rules:
            for path in sorted(self._logs.glob(FAULT_LOG_GLOB)):
                self._read_new(path)
            kills = Counter(int(k["rule"]) for k in list(self._kills()))
            for rule, n in kills.items():
                self._injected[rule] = max(self._injected[rule], n)
        for rule, n in self._injected.items():
            if n:
                self._seen_at.setdefault(rule, now_s)
        return [FaultRow(i, text, self._injected[i], self._seen_at.get(i))
                for i, text in rules]

    def _read_new(self, path: Path) -> None:
        start = self._offsets.get(path, 0)
        try:
            with open(path, "rb") as f:
                f.seek(start)
                chunk = f.read()
        except OSError:  # merged into faults.log and removed as the run ends: nothing more
            return
        end = chunk.rfind(b"\n") + 1  # a line still being written waits for the next look
        self._offsets[path] = start + end
        for line in chunk[:end].decode("utf-8", "replace").splitlines():
            # "1.004500 rule 1 master rx drop (...) ..." (hil.faults.record)
            words = line.split(" ", 3)
            if len(words) >= 3 and words[1] == "rule" and words[2].isdigit():
                self._injected[int(words[2])] += 1


class RecordedFaults:
    """The rules of a recorded run and what each did over the whole run: ``summary.json``'s
    ``faults`` (none when the folder has no summary, or it has no rules)."""

    heading = "Fault rules (the whole run, from its summary.json)"

    def __init__(self, summary_json: Path):
        try:
            faults = json.loads(Path(summary_json).read_text(encoding="utf-8")).get("faults", [])
        except (OSError, ValueError, AttributeError):  # no summary beside the log: no table
            faults = []
        self._rows = [FaultRow(int(f["rule"]), str(f["fault"]), int(f["injected"]), None)
                      for f in faults if isinstance(f, dict) and {"rule", "fault", "injected"} <= set(f)]

    def rows(self, now_s: float | None = None) -> list[FaultRow]:
        return self._rows
