"""What the pytest plugin costs a test suite that does not use it: a trivial test with the
plugin loaded (pytest loads it in every run of the environment) against ``-p no:escooter_sil``.

    python -m hil.bench.plugin_startup [--rounds 15]

Each round runs both, one after the other (which first alternates), in a fresh folder outside
any project; the wall time and the CPU time of the whole ``python -m pytest -q`` are taken,
and their medians printed.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed(args: list[str], cwd: Path) -> tuple[float, float]:
    """(wall, CPU) seconds of one pytest run; its CPU time (user + system) is what the plugin
    adds, far less disturbed than the wall time by what else the machine runs."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
                   cwd=cwd, capture_output=True, check=True, timeout=120)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15, help="runs of each (default 15)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="escooter-plugin-") as tmp:
        folder = Path(tmp)
        (folder / "test_trivial.py").write_text("def test_trivial():\n    assert True\n")
        with_plugin, without = [], []
        for k in range(args.rounds):  # which goes first alternates: no order effect
            for plugin in ((True, False) if k % 2 == 0 else (False, True)):
                if plugin:
                    with_plugin.append(timed([], folder))
                else:
                    without.append(timed(["-p", "no:escooter_sil"], folder))
    print(f"a trivial test, {args.rounds} rounds, medians:")
    for i, what in enumerate(("wall time", "CPU time")):
        a = statistics.median(t[i] for t in with_plugin)
        b = statistics.median(t[i] for t in without)
        print(f"  {what:<9}  {a * 1e3:5.0f} ms with the plugin, {b * 1e3:5.0f} ms without: "
              f"{(a - b) * 1e3:+.0f} ms")


if __name__ == "__main__":
    main()
