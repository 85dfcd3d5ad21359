"""The processes a test starts: how long to wait for them on this machine, watching what they
print, and finding and reaping them (by a marker in their command line, or their group)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from hil.transport.spec import socketcan_state
from tests.cli import ROOT

IN_VM = os.environ.get("ESCOOTER_SLOW_MACHINE") == "1"  # set inside ../shared/bin/vcan-vm
READY_WAIT_S = 600 if IN_VM else 120  # for a real-time run's boards to import and start
vcan_up = pytest.mark.skipif(socketcan_state("vcan0") != "up",
                             reason="SocketCAN vcan0 is not present and up on this machine "
                                    "(run inside ../shared/bin/vcan-vm to exercise it)")


class Proc:
    """A subprocess whose stderr is collected line by line, to wait on what it prints."""

    def __init__(self, args, stdout=subprocess.PIPE):
        self.proc = subprocess.Popen(args, cwd=ROOT, stdout=stdout, stderr=subprocess.PIPE,
                                     text=True, bufsize=1)
        self.err: list[str] = []
        self._done = False
        self._cv = threading.Condition()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self):
        for line in self.proc.stderr:
            with self._cv:
                self.err.append(line)
                self._cv.notify_all()
        with self._cv:
            self._done = True
            self._cv.notify_all()

    def wait_for(self, text: str, timeout: float) -> bool:
        """True once stderr has a line containing text; False on timeout or process end."""
        deadline = time.monotonic() + timeout
        with self._cv:
            while not any(text in line for line in self.err):
                left = deadline - time.monotonic()
                if left <= 0 or self._done:
                    return False
                self._cv.wait(min(left, 0.2))
        return True

    @property
    def stderr(self) -> str:
        return "".join(self.err)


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
