"""escooter-sil as a user runs it, in a subprocess, and the one-line refusal of a user mistake."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def escooter(*args, cwd: Path = ROOT, home: Path | None = None, hide: str | None = None,
             timeout: float = 180) -> subprocess.CompletedProcess:
    """``escooter-sil ARGS`` from ``cwd``; ``home`` stands in for the user's home folder,
    ``hide`` a package, as on a machine without it (None in sys.modules: not importable)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if home is not None:
        env["HOME"] = str(home)
    code = ((f"import sys; sys.modules[{hide!r}] = None; " if hide else "import sys; ")
            + f"from hil.cli.main import main; sys.exit(main({[str(a) for a in args]!r}))")
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=env)


def refused(res: subprocess.CompletedProcess, expect: str) -> None:
    """Refused as a user mistake is: exit status 2, one line on stderr naming it, no traceback."""
    assert res.returncode == 2, (res.returncode, res.stderr[-2000:])
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert expect in res.stderr, res.stderr
