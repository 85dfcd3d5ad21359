"""The campaign's driver: which runs are left, hand them to the engine, keep every row.

The output folder holds ``campaign.json`` (which matrix, its fingerprint), ``matrix.toml`` (a
copy), ``results.csv``, ``summary.csv``, ``map.png`` and ``runs/<cell>/seed<N>/`` (each run's
own folder, written by the worker). Run again into the same folder, a campaign skips every run
that finished (it is in results.csv without an error) and does the rest; a folder made by
another matrix, or by this one with its base scenario since changed, is refused.
"""

from __future__ import annotations

import functools
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from hil.campaign import job
from hil.campaign.engine import completed
from hil.campaign.matrix import Matrix, Run
from hil.campaign.results import RESULTS_CSV, Cell, ResultsFile, as_text, cells
from hil.errors import CampaignError

if TYPE_CHECKING:
    from tqdm import tqdm

CAMPAIGN_JSON = "campaign.json"
MATRIX_COPY = "matrix.toml"


@dataclass
class Outcome:
    rows: list[dict[str, str]]  # every finished run, in run order
    cells: list[Cell]
    ran: int  # runs done by this invocation
    kept: int  # runs finished earlier, skipped

    @property
    def errors(self) -> list[dict[str, str]]:
        return [r for r in self.rows if r["error"]]


def open_folder(matrix: Matrix, out: Path) -> ResultsFile:
    """The campaign's folder (claimed by ``hil.evidence.run_folder``: new, or a campaign's), new to
    campaigns or one this matrix started; refuses one another matrix started."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CampaignError(f"--out {out}: is a file, not a folder")
    marker = out / CAMPAIGN_JSON
    if marker.exists():
        try:
            mine = json.loads(marker.read_text(encoding="utf-8")).get("fingerprint") == matrix.fingerprint
        except (OSError, ValueError):
            mine = False
        if not mine:
            raise CampaignError(f"--out {out}: holds a campaign of another matrix (or its base "
                                "scenario changed since); give a new folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        marker.write_text(json.dumps({"name": matrix.name, "matrix": str(matrix.path),
                                      "fingerprint": matrix.fingerprint,
                                      "runs": len(matrix.runs)}, indent=2) + "\n", encoding="utf-8")
        (out / MATRIX_COPY).write_bytes(matrix.path.read_bytes())
    except OSError as exc:
        raise CampaignError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None
    results = ResultsFile(out / RESULTS_CSV, matrix)
    if not results.readable():  # its rows would be dropped and redone: refused instead
        raise CampaignError(f"--out {out}: its {RESULTS_CSV} has other columns (written by another "
                            "version of escooter-sil); give a new folder, or --overwrite to "
                            "start it again")
    return results


def run(matrix: Matrix, out: Path, client, progress=None) -> Outcome:
    """Every run of the matrix not finished yet, on the Dask ``client``; rows kept as they come."""
    results = open_folder(matrix, out)
    done = {r["run"]: r for r in results.read() if not r["error"]}  # errored runs: tried again
    results.rewrite(done.values())
    runs = matrix.runs
    todo = [r for r in runs if str(r.index) not in done]
    rows = list(done.values())
    if progress is not None:
        progress.start(len(runs), rows)
    execute = functools.partial(job.execute, root=str(Path(out).resolve()))
    try:
        for item, row, error in completed(client, execute, todo):
            if error is not None:
                row = _error_row(item, error)
            assert row is not None  # completed: a row where there is no error
            text = as_text(row, matrix)
            results.append(text)
            rows.append(text)
            if progress is not None:
                progress.update(text)
    finally:  # interrupted too: every finished row stays, in run order
        results.rewrite(rows)
        if progress is not None:
            progress.close()
    rows.sort(key=lambda r: int(r["run"]))
    return Outcome(rows, cells(matrix, rows), len(rows) - len(done), len(done))


def _error_row(run: Run, error: BaseException) -> dict:
    """A run whose task never returned (its worker died, say): a row with the error."""
    return job.base_row(run, job.error_text(error))


class CampaignProgress:
    """Runs done, falls so far and the time left: a tqdm bar on a terminal, else a line at
    every tenth of the campaign."""

    def __init__(self, label: str, stream=None):
        self.label = label
        self.stream = stream or sys.stderr
        self._bar: tqdm | None = None

    def start(self, total: int, rows: list[dict[str, str]]) -> None:
        self.total, self.done = total, len(rows)
        self.falls = sum(r["fell"] == "true" for r in rows)
        self.errors = sum(bool(r["error"]) for r in rows)
        self._first, self._t0 = self.done, time.perf_counter()
        self._decile = self.done * 10 // max(total, 1)
        if self.stream.isatty():
            from tqdm import tqdm

            # shutil falls back to 100 columns where the terminal reports none (tqdm draws nothing)
            self._bar = tqdm(total=total, initial=self.done, desc=self.label, unit="run",
                             file=self.stream, ncols=shutil.get_terminal_size((100, 24)).columns)
            self._bar.set_postfix_str(self._postfix())
        if self.done:
            self._line(f"resuming: {self.done} of {total} runs finished before, kept")

    def update(self, row: dict[str, str]) -> None:
        self.done += 1
        self.falls += row["fell"] == "true"
        self.errors += bool(row["error"])
        if self._bar is not None:
            self._bar.set_postfix_str(self._postfix(), refresh=False)
            self._bar.update(1)
            return
        decile = self.done * 10 // max(self.total, 1)
        if decile > self._decile:
            self._decile = decile
            rate = (self.done - self._first) / max(time.perf_counter() - self._t0, 1e-9)
            left = (self.total - self.done) / rate if rate > 0 else float("nan")
            self._line(f"{self.label}: {self.done}/{self.total} runs, {self._postfix()}, "
                       f"{left:.0f} s left")

    def _postfix(self) -> str:
        return f"{self.falls} fell" + (f", {self.errors} errors" if self.errors else "")

    def _line(self, text: str) -> None:
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
