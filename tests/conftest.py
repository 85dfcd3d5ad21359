"""Shared fixtures: lockstep runs of the shipped scenarios, made once per test session, and the
reaper of a test's processes."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

import can_dbc
from hil import scenarios as scenario_mod
from hil.running.lockstep import run_lockstep
from hil.running.plan import RunPlan
from tests.processes import kill_all


class RunResult:
    def __init__(self, out: Path, summary: dict):
        self.out = out
        self.summary = summary
        with open(out / "states.csv", newline="") as f:
            rows = list(csv.reader(f))
        self.columns = {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}

    def __getitem__(self, name):
        return self.columns[name]


@pytest.fixture(scope="session")
def lockstep_run(tmp_path_factory):
    """lockstep_run(name, **overrides) -> RunResult (or a list for sweeps); cached per session."""
    cache: dict = {}
    db = can_dbc.default_database()

    def run(name: str, **overrides):
        key = (name, tuple(sorted(overrides.items())))
        if key not in cache:
            sc = scenario_mod.load(name).with_overrides(**overrides)
            base = tmp_path_factory.mktemp(name)
            results = []
            for v in sc.variants():
                out = base / (v.label or "run")
                results.append(RunResult(out, run_lockstep(RunPlan.build(v, db), out)))
            cache[key] = results if sc.sweep else results[0]
        return cache[key]

    return run


def pytest_collection_modifyitems(items):
    """A real-time or campaign test takes seconds by its nature (runs on the wall clock, or
    many runs): it is slow too, outside the development tier (pytest -m "not slow")."""
    for item in items:
        if item.get_closest_marker("realtime") or item.get_closest_marker("campaign"):
            item.add_marker(pytest.mark.slow)


@pytest.fixture
def reaper(tmp_path):
    """Kills whatever still runs with this test's tmp folder in its command line."""
    marker = str(tmp_path)
    try:
        yield marker
    finally:
        kill_all(marker)
