"""escooter-sil as a user installs it: a wheel that carries its data, cheap imports, extras.

The wheel tests build it from a copy of the source tree (setuptools writes build/ into the tree
it builds, and stale files there end up in later wheels), install it in a fresh venv without
extras and run each command from a folder outside the repo: the scenarios, matrices and DBC must
come from the package. pip's cache is used: after the README's install nothing is downloaded
again. The other tests are quick: what the pytest plugin and the CLI import, and how a bare name
finds a shipped file.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import cantools
import pytest

import hil
from hil import scenarios as scenario_mod
from hil.campaign import matrix as matrix_mod
from hil.errors import ScenarioError
from tests.cli import ROOT
from tests.processes import kill_all, wait_gone

TOP_LEVEL = {"firmware", "plant", "hil", "can_dbc"}
# What the pytest plugin must not import at start-up: it loads into every pytest run.
EMULATOR_MODULES = ("hil.api", "hil.running.lockstep", "firmware", "plant", "can_dbc", "numpy", "can",
                    "cantools", "filterpy")
BUILD_TIMEOUT_S = 300
INSTALL_TIMEOUT_S = 600
RUN_TIMEOUT_S = 180


def test_importing_the_pytest_plugin_loads_nothing_of_the_emulator(tmp_path):
    code = "import json, sys, hil.pytest_plugin; print(json.dumps(sorted(sys.modules)))"
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    loaded = [m for m in json.loads(res.stdout)
              if any(m == name or m.startswith(name + ".") for name in EMULATOR_MODULES)]
    assert loaded == []


@pytest.mark.slow
def test_the_cli_runners_and_api_load_without_importing_dask(tmp_path):
    """Dask is the campaign extra: the CLI, the runners and the API load without it."""
    code = ("import json, sys, hil.cli.main, hil.running.lockstep, hil.running.realtime.orchestrator, "
            "hil.api; "
            "print(json.dumps(sorted(sys.modules)))")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert [m for m in json.loads(res.stdout) if m.split(".")[0] in ("dask", "distributed")] == []


def test_a_bare_name_is_the_shipped_file_whatever_the_working_folder_holds(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "push_recovery").mkdir()  # a folder of that name (a run's --out, say)
    assert scenario_mod.scenario_path("push_recovery") == scenario_mod.SHIPPED / "push_recovery.toml"
    assert scenario_mod.default().path == scenario_mod.SHIPPED / "default.toml"
    assert matrix_mod.load("drop_sweep").path == matrix_mod.SHIPPED / "drop_sweep.toml"
    with pytest.raises(ScenarioError) as info:
        scenario_mod.load("push_recovry")
    assert "cannot read scenario" in str(info.value) and "push_recovery" in str(info.value)
    (tmp_path / "mine.toml").write_text('name = "mine"\nduration_s = 1.0\n', encoding="utf-8")
    assert scenario_mod.load("mine.toml").name == "mine"  # the user's own file, by its path


def test_a_matrix_names_its_base_scenario_by_name_or_by_a_path_relative_to_itself(tmp_path,
                                                                                   monkeypatch):
    (tmp_path / "matrices").mkdir()
    (tmp_path / "mine.toml").write_text('name = "mine"\nduration_s = 1.0\n', encoding="utf-8")
    by_path = tmp_path / "matrices" / "by_path.toml"
    by_path.write_text('scenario = "../mine.toml"\n', encoding="utf-8")
    by_name = tmp_path / "matrices" / "by_name.toml"
    by_name.write_text('scenario = "rest_10s"\n', encoding="utf-8")
    monkeypatch.chdir(tmp_path / "matrices")  # not where the base scenario is: the matrix is
    assert matrix_mod.load(by_path).base.name == "mine"
    assert matrix_mod.load(by_name).base.path == scenario_mod.SHIPPED / "rest_10s.toml"
    # a shipped matrix's base scenario is found the same way, from any folder
    named = tomllib.loads((matrix_mod.SHIPPED / "sensor_loss.toml").read_text(encoding="utf-8"))
    assert matrix_mod.load("sensor_loss").base.path == scenario_mod.SHIPPED / f"{named['scenario']}.toml"


def _source_tree(folder: str, names: list[str]) -> set[str]:
    """What a clean checkout would not hold: byte code, build output, the venv, runs."""
    skip = {n for n in names if n == "__pycache__" or n.endswith(".egg-info")}
    if Path(folder) == ROOT:
        skip |= {n for n in names if n.startswith(".")} | {"build", "dist", "runs", "campaigns"}
    return skip


def _clean_env() -> dict[str, str]:
    """The environment without anything that would let the venv import the repo's copy."""
    return {k: v for k, v in os.environ.items()
            if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTHONSTARTUP")}


class Installed:
    """The built wheel and a fresh venv it is installed in, without extras."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.dist = tmp / "dist"
        self.venv = tmp / "venv"
        self.work = tmp / "work"  # the user's folder: outside the repo
        self.work.mkdir()
        self.env = _clean_env()
        self.build_log = ""

    def build(self) -> None:
        src = self.tmp / "src"
        shutil.copytree(ROOT, src, ignore=_source_tree)
        res = subprocess.run([sys.executable, "-m", "pip", "wheel", "-v", "--no-deps",
                              "--disable-pip-version-check", "-w", str(self.dist), str(src)],
                             cwd=self.tmp, capture_output=True, text=True, env=self.env,
                             timeout=BUILD_TIMEOUT_S)
        self.build_log = res.stdout + res.stderr
        assert res.returncode == 0, self.build_log[-3000:]

    @property
    def wheel(self) -> Path:
        (wheel,) = self.dist.glob("escooter_sil-*.whl")
        return wheel

    def pip_install(self, requirement: str) -> None:
        res = subprocess.run([str(self.venv / "bin" / "python"), "-m", "pip", "install", "-q",
                              "--disable-pip-version-check", requirement], cwd=self.work,
                             capture_output=True, text=True, env=self.env,
                             timeout=INSTALL_TIMEOUT_S)
        assert res.returncode == 0, res.stderr[-3000:]

    def escooter(self, *args, cwd: Path | None = None) -> subprocess.CompletedProcess:
        return subprocess.run([str(self.venv / "bin" / "escooter-sil"), *map(str, args)],
                              cwd=cwd or self.work, capture_output=True, text=True, env=self.env,
                              timeout=RUN_TIMEOUT_S)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    inst = Installed(tmp_path_factory.mktemp("packaging"))
    inst.build()
    subprocess.run([sys.executable, "-m", "venv", str(inst.venv)], check=True, env=inst.env,
                   timeout=INSTALL_TIMEOUT_S)
    inst.pip_install(str(inst.wheel))
    yield inst
    kill_all(str(inst.venv))  # whatever a failed test left running: by its PID


@pytest.mark.slow
def test_the_wheel_builds_without_deprecation_warnings(installed):
    assert "running bdist_wheel" in installed.build_log  # the backend's own output is in the log
    warned = [line for line in installed.build_log.splitlines() if "deprecat" in line.lower()]
    assert warned == []


@pytest.mark.slow
def test_the_wheel_carries_the_scenarios_matrices_dbc_and_license_and_only_our_packages(installed):
    names = zipfile.ZipFile(installed.wheel).namelist()
    dist_info = f"escooter_sil-{hil.__version__}.dist-info"
    assert {n.split("/")[0] for n in names} == TOP_LEVEL | {dist_info}
    shipped = ROOT / "hil" / "scenarios"
    for toml in [*shipped.glob("*.toml"), *shipped.glob("campaigns/*.toml")]:
        assert toml.relative_to(ROOT).as_posix() in names
    assert "can_dbc/escooter.dbc" in names
    assert f"{dist_info}/licenses/LICENSE" in names
    metadata = zipfile.ZipFile(installed.wheel).read(f"{dist_info}/METADATA").decode()
    assert "License-Expression: MIT" in metadata.splitlines()
    assert {"Provides-Extra: campaign", "Provides-Extra: plot", "Provides-Extra: mf4"} <= set(
        metadata.splitlines())
    # Dask is the campaign extra's, not a dependency of every install
    assert not [line for line in metadata.splitlines()
                if line.startswith("Requires-Dist: distributed") and "extra ==" not in line]


@pytest.mark.slow
def test_the_installed_tool_runs_from_anywhere_without_extras(installed):
    res = installed.escooter("--version")
    assert res.returncode == 0 and res.stdout.strip() == f"escooter-sil {hil.__version__}"
    where = subprocess.run([str(installed.venv / "bin" / "python"), "-c",
                            "import hil; print(hil.__file__)"], cwd=installed.work,
                           capture_output=True, text=True, env=installed.env, timeout=60)
    assert Path(where.stdout.strip()).is_relative_to(installed.venv), where  # not the repo's

    # without --scenario: the shipped default ride, not built-in defaults (seed 0, 5 s)
    default = tomllib.loads((ROOT / "hil/scenarios/default.toml").read_text(encoding="utf-8"))
    res = installed.escooter("run", "--lockstep", "--out", "A")
    assert res.returncode in (0, 1), res.stderr[-3000:]  # a verdict, not an error
    summary = json.loads((installed.work / "A" / "summary.json").read_text())
    assert summary["scenario"] == default.get("name", "default")
    assert summary["sim_time_s"] == pytest.approx(default["duration_s"])
    assert summary["seed"] == default["seed"]

    push = tomllib.loads((ROOT / "hil/scenarios/push_recovery.toml").read_text(encoding="utf-8"))
    res = installed.escooter("run", "--lockstep", "--scenario", "push_recovery", "--duration", 1,
                             "--out", "B")
    assert res.returncode in (0, 1), res.stderr[-3000:]
    summary = json.loads((installed.work / "B" / "summary.json").read_text())
    assert summary["scenario"] == push.get("name", "push_recovery")
    assert summary["sim_time_s"] == pytest.approx(1.0)

    res = installed.escooter("dbc")
    assert res.returncode == 0, res.stderr
    db = cantools.database.load_file(str(ROOT / "can_dbc" / "escooter.dbc"))
    assert all(msg.name in res.stdout for msg in db.messages)


@pytest.mark.campaign
def test_campaign_names_its_extra_until_it_is_installed_then_runs(installed):
    before = sorted(installed.work.iterdir())
    res = installed.escooter("campaign", "drop_sweep")
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and "pip install 'escooter-sil[campaign]'" in res.stderr
    assert sorted(installed.work.iterdir()) == before  # refused before any folder is made

    installed.pip_install(f"{installed.wheel}[campaign]")
    matrix = installed.work / "two_runs.toml"
    matrix.write_text('scenario = "rest_10s"\nseeds = 1\n'
                      '[fault]\nkind = "drop"\nmessage = "PLANT_SENSORS"\n'
                      '[axes]\n"fault.p" = [0.0, 0.1]\nduration_s = [0.5]\n', encoding="utf-8")
    res = installed.escooter("campaign", matrix, "--workers", 1, "--out", "C")
    assert res.returncode == 0, res.stderr[-3000:]
    with open(installed.work / "C" / "results.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["cell"] for r in rows) == sorted(run.cell for run in matrix_mod.load(matrix).runs)
    assert all(r["error"] == "" and float(r["sim_time_s"]) == pytest.approx(0.5) for r in rows)

    assert wait_gone(str(installed.venv), 10) == []  # the cluster's workers end with the command
