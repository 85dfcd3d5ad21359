"""Real-time runner: one board, one process, a monotonic-clock periodic loop on a real bus.

The board code is the same as in lockstep; only the driver differs. Period k is released at
``epoch + (k + phase) * period`` on CLOCK_MONOTONIC, which every process on the machine shares,
so boards started with one epoch keep the lockstep's time-triggered order (plant, master, motors).
Between releases the runner sleeps; at the release it drains what the transport received
meanwhile, hands it to ``board.tick`` and sends the returned frames, stamped with wall-clock time
as a CAN controller would. It counts the lateness of every release and the deadline misses (a tick
that ends after the next release, or releases skipped because the process was not scheduled).
"""

from __future__ import annotations

import array
import errno
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from firmware.boards.base import Board
from hil.transport.edge import EdgeBus
from hil.transport.filters import acceptance_filters

SLEEP_SLICE_S = 0.05  # longest sleep, so a stop request is seen within this


@dataclass
class DeadlineStats:
    period_s: float
    periods: int = 0
    misses: int = 0
    skipped: int = 0
    tx_errors: int = 0
    longest_stall_s: float = 0.0  # largest lateness seen, skipped periods included
    longest_stall_at_s: float = 0.0  # when (release time since the epoch)
    frames_received: int = 0

    def __post_init__(self) -> None:
        self.lateness = array.array("d")

    def counters(self) -> dict:
        """Cheap enough to report from inside the loop (no percentiles: their first numpy call
        alone stalled the loop by ~30 ms)."""
        return {"periods": self.periods, "deadline_misses": self.misses,
                "skipped_periods": self.skipped,
                "longest_stall_ms": round(self.longest_stall_s * 1e3, 3)}

    def as_dict(self) -> dict:
        late = np.frombuffer(self.lateness, dtype=float) if len(self.lateness) else np.zeros(1)
        return {
            "periods": self.periods,
            "deadline_misses": self.misses,
            "skipped_periods": self.skipped,
            "misses_per_10k": round(1e4 * self.misses / self.periods, 2) if self.periods else None,
            "lateness_p50_ms": round(float(np.percentile(late, 50)) * 1e3, 4),
            "lateness_p99_ms": round(float(np.percentile(late, 99)) * 1e3, 4),
            "lateness_max_ms": round(float(late.max()) * 1e3, 4),
            "longest_stall_ms": round(self.longest_stall_s * 1e3, 3),
            "longest_stall_at_s": round(self.longest_stall_at_s, 3),
            "frames_received": self.frames_received,
            "tx_errors": self.tx_errors,
        }


class NodeRunner:
    """Drives one board in real time until ``stop`` is set (or ``should_stop()`` says so)."""

    def __init__(self, board: Board, bus: can.BusABC, epoch: float,
                 clock: Callable[[], float] = time.monotonic, wall: Callable[[], float] = time.time):
        self.board = board
        self.bus = EdgeBus(bus, drop_ids=board.port.tx_ids,
                           can_filters=acceptance_filters(board.rx_ids))
        self.epoch = epoch
        self.clock = clock
        self.wall = wall
        self.stop = threading.Event()
        self.stats = DeadlineStats(board.period_s)

    def _send(self, frames) -> None:
        for msg in frames:
            msg.timestamp = self.wall()
            try:
                self.bus.send(msg)
            except can.CanOperationError as exc:
                # ENOBUFS on a full SocketCAN queue (txqueuelen): the frame is lost, as on a
                # real controller whose mailbox is full; count it and go on.
                if getattr(exc, "error_code", None) not in (errno.ENOBUFS, None):
                    raise
                self.stats.tx_errors += 1

    def run(self, on_period: Callable[[], None] | None = None, parent_pid: int | None = None) -> None:
        board, bus, clock, stats = self.board, self.bus, self.clock, self.stats
        period, phase, epoch = board.period_s, board.phase, self.epoch
        inbox: list[can.Message] = []
        k = 0
        now = 0.0
        while not self.stop.is_set():
            release = epoch + (k + phase) * period
            # Sleep to the release, then take what the transport queued meanwhile: frames are
            # only used at ticks (time-triggered), and waking per frame would cost every
            # process a context switch per frame on the bus (~3700/s at 500 Hz).
            while (left := release - clock()) > 0 and not self.stop.is_set():
                time.sleep(min(left, SLEEP_SLICE_S))
            if self.stop.is_set():
                break
            start = clock()
            late = start - release
            if late > stats.longest_stall_s:
                stats.longest_stall_s, stats.longest_stall_at_s = late, release - epoch
            if late >= period:  # not scheduled for whole periods: skip them, count them
                skipped = int(late // period)
                stats.skipped += skipped
                stats.misses += skipped
                k += skipped
                release += skipped * period
                late = start - release
            stats.lateness.append(late)
            while (msg := bus.recv(0)) is not None:
                inbox.append(msg)
            now = release - epoch
            stats.frames_received += len(inbox)
            self._send(board.tick(now, inbox))
            inbox = []
            if clock() > release + period:
                stats.misses += 1
            stats.periods += 1
            k += 1
            if parent_pid is not None and os.getppid() != parent_pid:
                break  # the orchestrator is gone: nobody will ever stop us
            if on_period is not None:
                on_period()
        # Leave the bus as a real board would on power-down (motors: zero torque first).
        self._send(board.shutdown(now))

    def close(self) -> None:
        self.bus.shutdown()
