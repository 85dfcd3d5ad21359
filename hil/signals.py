"""SIGINT and SIGTERM as requests that a loop takes where it can stop cleanly, never an
exception raised at whatever instruction the main thread is at: a real-time run's
supervision, every node, ``dump`` and ``watch`` stop through ``StopSignals``."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

from hil.errors import Terminated

SignalHandler = Callable[[int, FrameType | None], Any] | int | None  # what signal.signal returns


class StopSignals:
    """SIGINT and SIGTERM set a flag instead of raising, so that no write is cut in half and
    no lock is left held: Python raises KeyboardInterrupt between any two instructions, also
    inside ``queue.Queue.get`` just after its mutex was taken, which then stays taken.

    The handler only assigns an attribute: a handler that takes a lock (``Event.set``) can
    deadlock when a second signal arrives while the first is still being handled. Installed,
    it also replaces an inherited SIG_IGN (a script's background job ignores SIGINT), so that
    ``kill -INT`` stops a run there too."""

    def __init__(self):
        self.stopped = False
        self.signal_name: str | None = None  # which one stopped us: SIGINT or SIGTERM
        self._previous: dict[int, SignalHandler] = {}

    def _handler(self, signum, frame) -> None:
        self.stopped = True
        self.signal_name = signal.Signals(signum).name

    def __enter__(self) -> StopSignals:
        return self.install()

    def install(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def raise_if_stopped(self) -> None:
        """At a point where the loop may stop: the exception Ctrl-C or SIGTERM stands for."""
        if self.stopped:
            raise Terminated() if self.signal_name == "SIGTERM" else KeyboardInterrupt()
