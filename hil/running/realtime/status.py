"""The status line of a real-time run on its terminal: what the HMI shows, the bus, and the
boards' deadlines (the browser's dashboard is ``hil.watch``).

``BusMonitor`` is a python-can Listener on the orchestrator's own bus handle: it counts frames per
message over a sliding second, turns them into bus load at worst-case stuffing, and reads the
MASTER_HMI frames (speed, pitch, state) the HMI slave also shows and the plant's heartbeat,
each judged as a receiving board judges it (``FrameCheck``); a frame that fails is not shown.
"""

from __future__ import annotations

import collections
import sys
import threading
import time
from typing import TextIO

import can

import can_dbc
from firmware.hal.can_port import FrameCheck
from hil.canbus.busload import frame_bits

WINDOW_S = 1.0


class BusMonitor(can.Listener):
    def __init__(self, db, bitrate: int | None = None, clock=time.monotonic):
        self._names = can_dbc.frame_names(db)
        # No counter check: the view shows the newest value, whatever came before.
        self._hmi = FrameCheck(db.get_message_by_name("MASTER_HMI"), sequence=False)
        plant_hb = db.get_message_by_name("PLANT_HEARTBEAT")
        self._checks = {self._hmi.frame_id: self._hmi,
                        plant_hb.frame_id: FrameCheck(plant_hb, sequence=False)}
        self.bitrate = bitrate or can_dbc.bitrate(db)
        self.clock = clock
        self._recent: collections.deque = collections.deque()  # (time, id, bits)
        self._lock = threading.Lock()
        self.hmi: dict = {}
        self.plant_state = "HELD"

    def on_message_received(self, msg: can.Message) -> None:
        now = self.clock()
        with self._lock:
            self._recent.append((now, msg.arbitration_id, frame_bits(len(msg.data))))
            while self._recent and self._recent[0][0] < now - WINDOW_S:
                self._recent.popleft()
        check = self._checks.get(msg.arbitration_id)
        if check is None or msg.is_remote_frame or msg.is_extended_id:
            return
        values = check.check(msg.data)
        if isinstance(values, str):  # a frame a board would reject: the view keeps the last one
            return
        named = can_dbc.named(check.msg, values)
        if check is self._hmi:
            self.hmi = named
        else:
            self.plant_state = str(named["NodeState"])

    def rates(self) -> tuple[float, float, dict[str, float]]:
        """(frames/s, load fraction, frames/s per message) over the last second."""
        now = self.clock()
        with self._lock:
            recent = [r for r in self._recent if r[0] >= now - WINDOW_S]
        per = collections.Counter(can_dbc.frame_label(self._names, i) for _, i, _ in recent)
        bits = sum(b for _, _, b in recent)
        return len(recent) / WINDOW_S, bits / WINDOW_S / self.bitrate, {
            k: v / WINDOW_S for k, v in sorted(per.items())}


class StatusLine:
    """Redraws in place on a terminal; one line per second otherwise."""

    def __init__(self, monitor: BusMonitor, stream: TextIO | None = None):
        self.monitor = monitor
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self._height = 0
        self._next_line = 0.0

    def lines(self, elapsed: float, misses: dict[str, int], overruns: dict[str, int] | None = None,
              faults: int | None = None) -> list[str]:
        m = self.monitor
        fps, load, per = m.rates()
        hmi = m.hmi
        speed = float(hmi.get("Speed", 0.0)) * 3.6
        pitch = float(hmi.get("Pitch", 0.0))
        state = str(hmi.get("State", "-"))
        miss = " ".join(f"{k}={v}" for k, v in misses.items()) or "-"  # before the first status
        head = (f"t {elapsed:6.1f} s  plant {m.plant_state:<8} speed {speed:5.1f} km/h  "
                f"pitch {pitch:+6.2f} deg  state {state:<9}  bus {fps:5.0f} frames/s "
                f"{100 * load:4.1f} % of {m.bitrate / 1e6:g} Mbit/s")
        line = f"deadline misses: {miss}"
        if overruns and any(overruns.values()):
            line += "   HOST OVERRUNS: " + " ".join(f"{k}={v}" for k, v in overruns.items() if v)
        if faults is not None:
            line += f"   faults injected: {faults}"
        out = [head, line]
        if self.tty:
            items = [f"{k} {v:.0f}/s" for k, v in per.items()]
            out += ["  " + "  ".join(items[i:i + 4]) for i in range(0, len(items), 4)]
        return out

    def show(self, elapsed: float, misses: dict[str, int], final: bool = False,
             overruns: dict[str, int] | None = None, faults: int | None = None) -> None:
        lines = self.lines(elapsed, misses, overruns, faults)
        if self.tty:
            if self._height:
                self.stream.write(f"\x1b[{self._height}F")
            for line in lines:
                self.stream.write("\x1b[2K" + line + "\n")
            self._height = len(lines)
        elif final or time.monotonic() >= self._next_line:
            self.stream.write(" | ".join(lines) + "\n")
            self._next_line = time.monotonic() + 1.0
        self.stream.flush()
