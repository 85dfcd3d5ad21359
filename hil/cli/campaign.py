"""Run a fault campaign: every cell x seed of a matrix as a lockstep run, on Dask.

    escooter-sil campaign my_matrix.toml
    escooter-sil campaign drop_sweep --workers 2 --out campaigns/drop
    escooter-sil campaign drop_sweep --scheduler tcp://10.0.0.5:8786

The matrix names a base scenario, axes (fault.KEY or a scenario key, each with its values)
and seeds per cell (see hil/campaign/matrix.py). Writes results.csv (one row per run),
summary.csv (per cell: runs, falls, fall rate with a Wilson 95 % interval, median and worst
max |theta|), map.png (the fall rate over two axes) and each run's own folder under runs/.

Interrupted (Ctrl-C), the same command again skips every finished run and does the rest. A run
that fails is a row with its error and never stops the others. Exit status: 0 every run
finished, 4 some runs failed (their error is in results.csv), 2 bad input, 130 / 143
interrupted. A run that fell is data, not a failure of the campaign.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.campaign.matrix import SHIPPED
from hil.errors import EscooterError, Terminated
from hil.evidence import run_folder
from hil.extras import require
from hil.scenarios.files import shipped_names

NAME = "campaign"
HELP = "run a fault campaign over a matrix of scenarios, faults and seeds (Dask)"
EXIT_RUNS_FAILED = 4


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("matrix", metavar="MATRIX", help="campaign matrix TOML, or the name of a "
                   f"shipped one ({', '.join(shipped_names(SHIPPED))})")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output folder; the same folder again resumes (default: "
                        "campaigns/<matrix name>)")
    p.add_argument("--overwrite", action="store_true",
                   help="clear what an earlier campaign wrote in --out and start afresh; a "
                        "folder holding anything else is refused, nothing deleted (default: "
                        "resume a campaign of the same matrix there, refuse anything else)")
    p.add_argument("--workers", metavar="N", type=int, default=None,
                   help="worker processes of the local Dask cluster (default: one per core)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run on an existing Dask cluster, tcp://HOST:PORT (default: a local "
                        "cluster of --workers processes)")


def main(args: argparse.Namespace) -> int:
    require("campaign", "a campaign")  # Dask is an extra: refused before any folder is made
    from hil.campaign import driver, engine, results
    from hil.campaign import matrix as matrix_mod

    if args.workers is not None and args.scheduler is not None:
        raise EscooterError("--workers sizes the local cluster; with --scheduler the cluster's "
                            "own workers run: give one of them")
    if args.workers is not None and not 1 <= args.workers <= 512:
        raise EscooterError(f"--workers {args.workers}: give 1 .. 512")
    matrix = matrix_mod.load(args.matrix)
    out = Path(run_folder.claim(args.out if args.out is not None else Path("campaigns") / matrix.name,
                                run_folder.CAMPAIGN, args.overwrite, resume=True,
                                command=args.command_line))
    driver.open_folder(matrix, out)  # refused now, before a cluster starts
    n_runs = len(matrix.runs)
    where = args.scheduler or f"a local Dask cluster of {args.workers or engine.default_workers()} workers"
    print(f"{matrix.name}: {n_runs} runs ({n_runs // len(matrix.seeds)} cells x "
          f"{len(matrix.seeds)} seeds) on {where}, output in {out}", file=sys.stderr)
    progress = driver.CampaignProgress(matrix.name)
    try:
        with engine.cluster(args.workers, args.scheduler) as client:
            outcome = driver.run(matrix, out, client, progress)
    except KeyboardInterrupt as exc:
        kept = len(results.ResultsFile(out / results.RESULTS_CSV, matrix).read())
        print(f"escooter-sil campaign: {'terminated' if isinstance(exc, Terminated) else 'interrupted'}: "
              f"{kept} of {n_runs} runs finished, kept in {out / results.RESULTS_CSV}; the same "
              "command finishes the campaign", file=sys.stderr, flush=True)
        return 143 if isinstance(exc, Terminated) else 130

    _report(matrix, out, outcome)
    return EXIT_RUNS_FAILED if outcome.errors else 0


def _report(matrix, out: Path, outcome) -> None:
    """summary.csv, the table, the onsets, map.png and the last line."""
    from hil.campaign import heatmap, results, table

    results.write_summary(out / results.SUMMARY_CSV, matrix, outcome.cells)
    print(table.format_table(matrix, outcome.cells))
    quiet = table.format_quiet_bus(outcome.cells)
    if quiet:
        print(quiet)
    for line in results.onsets(matrix, outcome.cells):
        print(line)
    longest = table.format_longest(matrix, outcome.cells)
    if longest:
        print(longest)
    map_note = ""
    try:
        heatmap.draw(out / heatmap.MAP_PNG, matrix, outcome.cells)
    except EscooterError as exc:
        map_note = f"; {exc}"
    falls = sum(c.falls for c in outcome.cells)
    stopped = sum(c.stopped for c in outcome.cells)
    errors = outcome.errors
    text = (f"campaign: {len(outcome.rows)} runs ({outcome.ran} now, {outcome.kept} kept), "
            f"{falls} fell, " + (f"{stopped} stopped before their end, " if stopped else "")
            + f"{len(errors)} failed; results in {out}{map_note}")
    if errors:
        text += f"; first failure: run {errors[0]['run']} ({errors[0]['cell']}, seed " \
                f"{errors[0]['seed']}): {errors[0]['error']}"
    print(text, flush=True)
