"""Where the runs execute: Dask distributed, on a LocalCluster here or on a cluster elsewhere.

Locally: ``--workers`` worker processes of one thread each (a lockstep run is one busy
thread), scheduler and workers bound to 127.0.0.1, no dashboard. Remotely: ``--scheduler
tcp://HOST:PORT`` of a cluster started with ``dask scheduler`` and ``dask worker`` (each
worker needs escooter-sil installed, the same version, and the campaign's --out folder at the
same path, e.g. on a shared file system: the workers write the run folders).
"""

from __future__ import annotations

import logging
import os
import re
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from hil.errors import ClusterError

SCHEDULER_ADDRESS = re.compile(r"^(tcp|tls|inproc|ucx)://\S+$|^[\w.-]+:\d+$|^\[[0-9a-fA-F:]+\]:\d+$")
CONNECT_TIMEOUT_S = 15


def default_workers() -> int:
    """One worker per core this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@contextmanager
def cluster(workers: int | None = None, scheduler: str | None = None, processes: bool = True):
    """A Dask ``Client``: on a fresh LocalCluster of ``workers`` processes, or connected to
    ``scheduler``. ``processes=False`` runs the workers as threads of this process (tests)."""
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        if not SCHEDULER_ADDRESS.match(scheduler):
            raise ClusterError(f"--scheduler {scheduler!r}: expected tcp://HOST:PORT")
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ClusterError(f"cannot reach the Dask scheduler at {scheduler} within "
                               f"{CONNECT_TIMEOUT_S} s ({type(exc).__name__}: {exc}); start one "
                               "with `dask scheduler` and workers with `dask worker ADDRESS`") from None
        try:
            if not client.scheduler_info().get("workers"):
                client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            client.close()
            raise ClusterError(f"the Dask scheduler at {scheduler} has no workers "
                               f"({type(exc).__name__}); start some with `dask worker {scheduler}`") from None
        try:
            yield client
        finally:
            client.close()
        return
    # Processes talk tcp on loopback only; threads (processes=False) use Dask's inproc comm.
    # Without a dashboard the scheduler still serves its health and metrics routes: on a
    # free loopback port, never a fixed or public one.
    network = ({"host": "127.0.0.1", "scheduler_kwargs": {"dashboard_address": "127.0.0.1:0"}}
               if processes else {})
    with _sigint_ignored():  # inherited by the worker processes: Ctrl-C is the driver's
        local = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                             processes=processes, dashboard_address=None,
                             silence_logs=logging.ERROR, **network)
    with local, Client(local) as client:
        yield client


@contextmanager
def _sigint_ignored():
    """SIGINT ignored while the cluster's processes start. A Ctrl-C reaches every process of
    the terminal's group; workers that ignore it (Python installs no KeyboardInterrupt handler
    where SIGINT is ignored at start) leave the stop to the driver, which closes the cluster
    in order, instead of each dying with its own traceback."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


Item = TypeVar("Item")
Result = TypeVar("Result")


def completed(client, fn: Callable[[Item], Result],
              items: Iterable[Item]) -> Iterator[tuple[Item, Result | None, BaseException | None]]:
    """Submit ``fn(item)`` for every item; yield ``(item, result, error)`` as each finishes.

    ``error`` is what ended a task that raised, or whose worker died (Dask retries a task whose
    worker died a few times, then gives up with ``KilledWorker``)."""
    from dask.distributed import as_completed

    futures = {}
    for item in items:
        futures[client.submit(fn, item, pure=False)] = item
    try:
        for future in as_completed(futures):
            try:
                yield futures[future], future.result(), None
            except Exception as exc:  # the task's own exception, or KilledWorker
                yield futures[future], None, exc
    finally:
        client.cancel(list(futures))  # interrupted: nothing left running for us
