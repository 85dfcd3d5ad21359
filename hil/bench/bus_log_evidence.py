"""bus.log under load: every frame the boards sent, with three python-can listeners on the bus
and a CPU hog beside the run.

    python -m hil.bench.bus_log_evidence [--runs 5] [--duration 30] [--no-listeners] [--no-hog]
                                         [--stop-supervisor S]

Each run is `escooter-sil run --scenario rest_10s --duration S` in real time on a fresh ff01::
group, with `python -m can.logger`, `python -m can.viewer` and `python -m cantools monitor` on
the same bus (the last two are terminal programs: each gets a pseudo-terminal, which is drained)
and one ``python3 -c 'while True: pass'``. Per run it prints the frames the boards say they sent,
the frames in bus.log, how many of those bus.log lacks (the goal: 0 in every run), and how many
the supervisor's own listener (the tap) missed: what bus.log lacked while it was written from
what that listener heard. --stop-supervisor S stops the supervisor for S seconds after the
release (SIGSTOP, then SIGCONT), a host too busy to run it: its tap then loses frames for sure.
"""

from __future__ import annotations

import argparse
import json
import os
import pty
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import IO

import can_dbc
from hil.bench.realtime_holds import CpuHog
from hil.transport.spec import default_udp_spec


class Listener:
    """One listener process on the bus; a terminal program gets a pseudo-terminal, drained so
    that it never blocks on a full screen buffer."""

    def __init__(self, args: list[str], terminal: bool):
        self.args = args
        env = dict(os.environ, TERM="xterm", COLUMNS="120", LINES="40")
        if terminal:
            master, slave = pty.openpty()
            self.proc = subprocess.Popen(args, stdin=slave, stdout=slave, stderr=slave, env=env,
                                         start_new_session=True)
            os.close(slave)
            threading.Thread(target=self._drain, args=(master,), daemon=True).start()
        else:
            self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                         env=env, start_new_session=True)

    @staticmethod
    def _drain(fd: int) -> None:
        try:
            while os.read(fd, 65536):
                pass
        except OSError:
            pass
        finally:
            os.close(fd)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def listeners(group: str, port: int, tmp: Path) -> list[Listener]:
    bus = ["-i", "udp_multicast", "-c", group, "--bus-kwargs", f"port={port}"]
    py = sys.executable
    return [Listener([py, "-m", "can.logger", *bus, "-f", str(tmp / "can-logger.log")], False),
            Listener([py, "-m", "can.viewer", *bus], True),
            # the DBC first: --bus-kwargs takes every word after it
            Listener([py, "-m", "cantools", "monitor", str(can_dbc.DBC_PATH), *bus], True)]


def starve(proc: subprocess.Popen, stderr: IO[str], stop_s: float) -> None:
    """Stop the supervisor (the tap's process) for ``stop_s`` once the scooter is released, as
    a host too busy to run it would: its socket buffer overflows, the tap loses frames."""
    for line in stderr:
        if "RELEASED" in line:
            break
    proc.send_signal(signal.SIGSTOP)
    time.sleep(stop_s)
    proc.send_signal(signal.SIGCONT)


def one_run(out: Path, duration_s: float, with_listeners: bool, stop_s: float = 0.0) -> dict:
    spec = default_udp_spec(fresh=True)
    group, port = spec.channel, dict(spec.kwargs)["port"]
    assert isinstance(group, str) and isinstance(port, int)  # what a fresh udp spec holds
    attached = listeners(group, port, out.parent) if with_listeners else []
    try:
        time.sleep(3.0 if attached else 0.0)  # the listeners' own start-up (imports, curses)
        dead = [" ".join(x.args[1:4]) for x in attached if x.proc.poll() is not None]
        if dead:
            raise RuntimeError(f"listener(s) ended before the run: {', '.join(dead)}")
        proc = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "run", "--bus", str(spec),
                                 "--scenario", "rest_10s", "--duration", str(duration_s),
                                 "--out", str(out)], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        stderr = proc.stderr
        assert stderr is not None  # stderr=PIPE
        if stop_s:
            starve(proc, stderr, stop_s)
        threading.Thread(target=stderr.read, daemon=True).start()  # never a full pipe
        proc.wait(duration_s + 600)
        dead = [" ".join(x.args[1:4]) for x in attached if x.proc.poll() is not None]
        if dead:
            raise RuntimeError(f"listener(s) ended during the run: {', '.join(dead)}")
    finally:
        for listener in attached:
            listener.stop()
    s = json.loads((out / "summary.json").read_text())
    with open(out / "bus.log", encoding="ascii") as f:
        in_bus_log = sum(1 for _ in f)
    return {"exit": proc.returncode, "verdict": s["verdict"],
            "sent": sum(s["frames_sent_by_message"].values()), "in_bus_log": in_bus_log,
            "missing": sum(s["frames_not_recorded"].values()),
            "tap_missed": sum(s["frames_missed_by_tap"].values()),
            "from_elsewhere": sum(s["frames_from_elsewhere"].values())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="real-time runs (default 5)")
    ap.add_argument("--duration", type=float, default=30.0, help="seconds per run (default 30)")
    ap.add_argument("--no-listeners", action="store_true", help="no listeners on the bus")
    ap.add_argument("--no-hog", action="store_true", help="no CPU hog beside the runs")
    ap.add_argument("--stop-supervisor", type=float, default=0.0, metavar="S",
                    help="also stop the supervisor for S seconds after the release, so that "
                         "its tap loses frames (default: 0, never)")
    args = ap.parse_args()
    load = [] if args.no_listeners else ["three listeners"]
    load += [] if args.no_hog else ["a CPU hog"]
    load += [f"the supervisor stopped for {args.stop_supervisor:g} s"] if args.stop_supervisor else []
    print(f"{args.runs} real-time runs of {args.duration:g} s (rest_10s, 500 Hz) with "
          f"{', '.join(load) or 'nothing'} beside them")
    print("| run | verdict | frames sent | frames in bus.log | missing | missed by the tap |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="escooter-evidence-") as tmp:
        hog = CpuHog() if not args.no_hog else None
        if hog is not None:
            hog.__enter__()
        try:
            for i in range(args.runs):
                r = one_run(Path(tmp) / f"run{i}", args.duration, not args.no_listeners,
                            args.stop_supervisor)
                tap = r["tap_missed"]
                print(f"| {i + 1} | {r['verdict']} (exit {r['exit']}) | {r['sent']} | {r['in_bus_log']} | "
                      f"{r['missing']} | {tap} ({100 * tap / max(r['sent'], 1):.1f} %) |", flush=True)
        finally:
            if hog is not None:
                hog.__exit__(None, None, None)


if __name__ == "__main__":
    main()
