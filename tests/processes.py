"""Finding and reaping the processes a test started (by a marker in their command line)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from pathlib import Path


def pids_with(marker: str) -> list[int]:
    """PIDs of live processes whose command line contains marker (e.g. a test's tmp folder)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().split(") ")[-1][:1]
        except OSError:
            continue
        if marker in cmd and state != "Z":
            out.append(int(entry.name))
    return out


def wait_gone(marker: str, timeout: float) -> list[int]:
    deadline = time.monotonic() + timeout
    while (left := pids_with(marker)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def kill_all(marker: str) -> None:
    for pid in pids_with(marker):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def without_network(cmd: list) -> list:
    """``cmd`` inside a fresh network namespace (``unshare -n``: loopback only, and down). A
    test that checks a multicast group which can leave the host is refused runs the command
    this way: should the refusal regress, the traffic still cannot leave the machine."""
    import pytest

    probe = subprocess.run(["unshare", "-n", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("unshare -n is not permitted here: refusing to risk opening a group that "
                    "can leave the host")
    return ["unshare", "-n", *map(str, cmd)]


@contextlib.contextmanager
def reap(proc: subprocess.Popen, timeout: float = 20.0):
    """Ends ``proc`` and its process group (start it with ``start_new_session=True``) when the
    block leaves, however it leaves: SIGTERM, then SIGKILL after ``timeout``."""
    try:
        yield proc
    finally:
        for sig, wait in ((signal.SIGTERM, timeout), (signal.SIGKILL, 5.0)):
            try:
                os.killpg(proc.pid, sig)
            except (ProcessLookupError, PermissionError):
                break
            try:
                proc.wait(wait)
            except subprocess.TimeoutExpired:
                continue
            # the leader is gone; its group may linger a moment (workers shutting down)
            deadline = time.monotonic() + wait
            while _group_alive(proc.pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            if not _group_alive(proc.pid):
                break


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except (ProcessLookupError, PermissionError):
        return False
