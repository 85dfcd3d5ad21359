"""Plot a run's states.csv: pitch (truth and the master's estimate), wheel torques, adaptive
estimates, yaw and speed, laid out like the paper's Fig. 7-12. Writes states.png in the run
folder (or --output). A sweep folder gets one figure with every variant overlaid.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hil.evidence.plot import draw

NAME = "plot"
HELP = "plot a run's states.csv into states.png"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", metavar="RUN_DIR", type=Path, help="a run's output folder (or a sweep's)")
    p.add_argument("--output", metavar="FILE", type=Path, default=None,
                   help="image to write, a new file; the suffix picks the format (default: "
                        "RUN_DIR/states.png, replaced when a run wrote it)")


def main(args: argparse.Namespace) -> int:
    print(f"wrote {draw(args.run, args.output)}")
    return 0
