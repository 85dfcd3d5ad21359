"""Every injected fault on record: ``faults.log`` and the per-rule counts of the summary.

One line per injected event::

    1.004500 rule 1 master rx drop (0000000001.004000) sil0 080#4A0C27F5E88B0A3C
    1.500000 rule 2 master task stall 40.000 ms

board time of the event, the rule, the board and direction (``task`` for a stall, which holds
the board's task up and has no frame), the action, and the frame as it was before the fault in
candump -L form. Counts per rule: ``matched`` (frames inside the window
that the rule looked at), ``injected`` (frames it acted on) and ``first_at_s`` (board time of
its first injected event, as in faults.log).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any, TextIO

import can

from hil.transport.candump import format_log_frame

FAULTS_LOG = "faults.log"
# Per rule index: {"matched": int, "injected": int, "first_at_s": float | None}.
Counts = dict[int, dict[str, Any]]


class FaultRecord:
    def __init__(self, stream: TextIO | None, iface: str = "sil0"):
        self.stream = stream
        self.iface = iface
        self.matched: Counter[int] = Counter()
        self.injected: Counter[int] = Counter()
        self.first_at: dict[int, float] = {}

    def match(self, rule_index: int) -> None:
        self.matched[rule_index] += 1

    def inject(self, now: float, rule, board: str, direction: str, action: str,
               msg: can.Message | None) -> None:
        """One event: ``direction`` rx or tx for a frame's fault, ``task`` for a stall (no frame)."""
        self.injected[rule.index] += 1
        self.first_at.setdefault(rule.index, now)
        if self.stream is not None:
            frame = "" if msg is None else " " + format_log_frame(msg, self.iface)
            self.stream.write(f"{now:.6f} rule {rule.index} {board} {direction} {action}{frame}\n")

    def counts(self) -> Counts:
        return {i: {"matched": self.matched[i], "injected": self.injected[i],
                    "first_at_s": self.first_at.get(i)}
                for i in sorted(set(self.matched) | set(self.injected))}


def summary_of(rules, counts: Counts, kills=()) -> list[dict]:
    """summary.json's ``faults``: each rule as written, with what it did. ``kills``: what the
    kill faults did (``hil.faults.kills.record``); a kill rule acts once."""
    counts = dict(counts)
    for k in kills:
        counts[k["rule"]] = {"matched": 1, "injected": 1, "first_at_s": k["at_s"]}
    return [{"rule": r.index, "fault": r.text, "matched": counts.get(r.index, {}).get("matched", 0),
             "injected": counts.get(r.index, {}).get("injected", 0),
             "first_at_s": counts.get(r.index, {}).get("first_at_s")} for r in rules]


def add_counts(total: Counts, more: dict) -> None:
    for key, c in (more or {}).items():
        t = total.setdefault(int(key), {"matched": 0, "injected": 0, "first_at_s": None})
        t["matched"] += c["matched"]
        t["injected"] += c["injected"]
        firsts = [f for f in (t["first_at_s"], c.get("first_at_s")) if f is not None]
        t["first_at_s"] = min(firsts) if firsts else None


def merge_logs(parts, out: Path) -> None:
    """The nodes' own fault logs into one faults.log, in time order (stable per node)."""
    lines = []
    for order, path in enumerate(parts):
        if Path(path).exists():
            for line in Path(path).read_text(encoding="utf-8").splitlines():
                lines.append((float(line.split(" ", 1)[0]), order, line))
    lines.sort(key=lambda x: (x[0], x[1]))
    Path(out).write_text("".join(line + "\n" for _, _, line in lines), encoding="utf-8")
