"""escooter-sil as a user runs it, in a subprocess: its command lines, a fresh bus for a real-time
run, and the one-line refusal of a user mistake."""

from __future__ import annotations

import ipaddress
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from hil.transport.spec import fresh_group, open_bus, parse_spec

ROOT = Path(__file__).resolve().parent.parent
# The only multicast scope this machine may use: interface-local groups never leave the host
# (never 239.x, 224.x or ff02::).
INTERFACE_LOCAL = ipaddress.ip_network("ff01::/16")


def escooter_cmd(*args) -> list[str]:
    """The command line of ``escooter-sil ARGS``, for a process a test starts and watches."""
    return [sys.executable, "-m", "hil.cli.main", *map(str, args)]


def escooter(*args, cwd: Path = ROOT, home: Path | None = None, hide: str | None = None,
             env: dict[str, str] | None = None, timeout: float = 180) -> subprocess.CompletedProcess:
    """``escooter-sil ARGS`` from ``cwd``, run to its end; ``home`` stands in for the user's home
    folder, ``hide`` a package, as on a machine without it (None in sys.modules: not
    importable); ``env`` variables are set on top of this process's."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))
    if home is not None:
        env["HOME"] = str(home)
    code = ((f"import sys; sys.modules[{hide!r}] = None; " if hide else "import sys; ")
            + f"from hil.cli.main import main; sys.exit(main({[str(a) for a in args]!r}))")
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=env)


def short_run(out, *extra, **kwargs) -> subprocess.CompletedProcess:
    """A 0.2 s lockstep run of rest_10s into ``out``: the quickest run that writes a run folder."""
    return escooter("run", "--lockstep", "--scenario", "rest_10s", "--duration", "0.2",
                    "--out", out, *extra, **kwargs)


def udp_group_and_port() -> tuple[str, int]:
    """A fresh interface-local group and a port: tests never hear each other (or anyone else)."""
    group = fresh_group()
    assert ipaddress.ip_address(group) in INTERFACE_LOCAL, group
    return group, random.randrange(43000, 59999)


def udp_bus() -> str:
    """A fresh udp_multicast bus spec (see udp_group_and_port)."""
    group, port = udp_group_and_port()
    return f"udp_multicast:[{group}]:{port}"


def send_frames(bus_spec: str, frames) -> None:
    """Frames sent on ``bus_spec`` from this process: no start-up of another to wait for."""
    with open_bus(parse_spec(bus_spec)) as bus:
        for msg in frames:
            bus.send(msg)


def run_cmd(out: Path, bus: str, *extra) -> list[str]:
    """The command line of a real-time run on ``bus`` into ``out``."""
    return escooter_cmd("run", "--bus", bus, "--out", out, *extra)


def read_summary(out: Path) -> dict:
    """A run folder's summary.json."""
    return json.loads((out / "summary.json").read_text())


def first_fast(n: int, cases: list) -> list:
    """Parametrize cases of which the first ``n`` stay in the development tier (pytest -m "not
    slow") and the rest are slow: each costs a process start (about a second of imports) or a
    run, and one case shows the path works."""
    return cases[:n] + [pytest.param(*(c if isinstance(c, tuple) else (c,)), marks=pytest.mark.slow)
                        for c in cases[n:]]


def refused(res: subprocess.CompletedProcess, expect: str) -> None:
    """Refused as a user mistake is: exit status 2, one line on stderr naming it, no traceback."""
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert expect in res.stderr, res.stderr
