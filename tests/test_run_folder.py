"""--out and --overwrite never destroy what escooter-sil did not write.

Every destructive case runs inside the test's own tmp_path, with the user's files checked intact
afterwards: the home folder, the current folder and the folders above it are stand-ins made there
(HOME and the working directory of the subprocess point into tmp_path). The root folder is only
ever judged by the pure function that refuses it, never passed to a command.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil import __version__
from hil.campaign import job
from hil.campaign import matrix as matrix_mod
from hil.errors import OutputError
from hil.evidence import run_folder
from tests.cli import escooter, read_summary, refused, short_run


def users_files(folder: Path) -> dict[Path, str]:
    """A user's folder with a file and a sub-folder, returned as what must stay."""
    (folder / "notes").mkdir(parents=True, exist_ok=True)
    files = {folder / "mine.txt": "my notes\n", folder / "notes" / "todo.txt": "keep me\n"}
    for path, text in files.items():
        path.write_text(text)
    return files


def intact(files: dict[Path, str]) -> None:
    for path, text in files.items():
        assert path.read_text() == text, path


@pytest.mark.slow
def test_overwrite_never_clears_a_folder_of_the_users_own(tmp_path):
    folder = tmp_path / "d"
    files = users_files(folder)
    for extra in ((), ("--overwrite",)):
        res = short_run(folder, *extra)
        # its own wording: the folder holds no run, and which entry says so
        refused(res, f"--out {folder}: holds files that are not escooter-sil's (first: mine.txt)")
        assert "holds a run already" not in res.stderr
    intact(files)
    assert sorted(p.name for p in folder.iterdir()) == ["mine.txt", "notes"]  # no marker left


@pytest.mark.slow
def test_overwrite_of_a_run_with_a_users_file_beside_deletes_nothing(tmp_path):
    out = tmp_path / "run"
    assert short_run(out).returncode == 0
    summary = (out / "summary.json").read_text()
    theirs = {out / "logs" / "my-notes.txt": "about the master\n", out / "README": "my run\n"}
    for path, text in theirs.items():
        path.write_text(text)
    refused(short_run(out, "--overwrite"), "holds README, which no escooter-sil run writes; "
                                          "nothing was deleted")
    (out / "README").unlink()
    refused(short_run(out, "--overwrite"), "holds logs/my-notes.txt, which no escooter-sil run writes")
    assert (out / "summary.json").read_text() == summary  # the run itself untouched too
    intact({out / "logs" / "my-notes.txt": "about the master\n"})


@pytest.mark.slow
def test_overwrite_replaces_a_run_and_the_marker_says_which(tmp_path):
    out = tmp_path / "run"
    assert short_run(out).returncode == 0
    marker = json.loads((out / run_folder.MARKER).read_text())
    assert marker["tool"] == "escooter-sil" and marker["version"] == __version__
    assert marker["kind"] == "run" and "--duration 0.2" in marker["command"]
    (out / "node-master.json").write_text("{}")  # as if a real-time run had been here
    refused(short_run(out), "holds a run already; give a new folder, or --overwrite")
    res = short_run(out, "--overwrite", "--seed", "7")
    assert res.returncode == 0, res.stderr
    assert not (out / "node-master.json").exists()  # no file of the older run left beside
    assert read_summary(out)["seed"] == 7
    assert "--seed 7" in json.loads((out / run_folder.MARKER).read_text())["command"]


@pytest.mark.slow
def test_symbolic_links_are_never_followed(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    files = users_files(elsewhere)
    link = tmp_path / "link"
    link.symlink_to(elsewhere, target_is_directory=True)
    refused(short_run(link, "--overwrite"), "is a symbolic link")
    out = tmp_path / "run"
    assert short_run(out).returncode == 0
    # a run's own entry names, but links into the user's files
    for name, target in (("logs", elsewhere / "notes"), ("bus.log", elsewhere / "mine.txt")):
        entry = out / name
        if entry.is_dir():
            for child in entry.iterdir():
                child.unlink()
            entry.rmdir()
        else:
            entry.unlink()
        entry.symlink_to(target)
        refused(short_run(out, "--overwrite"), f"holds {name}, which no escooter-sil run writes")
        entry.unlink()
    intact(files)


@pytest.mark.slow
def test_an_empty_out_is_refused_and_the_current_folder_kept(tmp_path):
    work = tmp_path / "work"
    files = users_files(work)
    for extra in ((), ("--overwrite",)):
        refused(short_run("", *extra, cwd=work), "--out '': an empty folder name (an unset variable?)")
        refused(escooter("campaign", "drop_sweep", "--out", "", *extra, cwd=work), "an empty folder name")
    intact(files)
    assert sorted(p.name for p in work.iterdir()) == ["mine.txt", "notes"]


@pytest.mark.parametrize("where,why", [
    ("home", "is your home folder"),
    ("above-home", "holds your home folder"),
    ("cwd", "is the current folder"),
    ("above-cwd", "is a folder above the current one"),
    ("repo", "holds .git"),
])
@pytest.mark.slow
def test_folders_no_run_may_ever_take_are_refused_with_or_without_overwrite(tmp_path, where, why):
    home = tmp_path / "users" / "me"
    cwd = tmp_path / "work" / "project" / "sub"
    repo = tmp_path / "repo"
    (repo / ".git").mkdir(parents=True)
    folder = {"home": home, "above-home": home.parent, "cwd": cwd, "above-cwd": cwd.parent.parent,
              "repo": repo}[where]
    files = users_files(folder)
    cwd.mkdir(parents=True, exist_ok=True)
    for extra in ((), ("--overwrite",)):
        refused(short_run(folder, *extra, cwd=cwd, home=home), why)
        refused(escooter("campaign", "drop_sweep", "--out", folder, *extra, cwd=cwd, home=home), why)
    intact(files)
    assert not (folder / run_folder.MARKER).exists()


def test_the_root_folder_is_refused():
    # Judged by the pure function only: no command is ever pointed at the real root.
    assert run_folder.protected_reason(Path("/")) == "is the file system's root"
    assert run_folder.protected_reason(Path("/"), cwd=Path("/tmp"), home=Path("/tmp")) == \
        "is the file system's root"


@pytest.mark.slow
def test_a_record_file_outside_the_run_is_never_overwritten(tmp_path):
    mine = tmp_path / "capture.asc"
    mine.write_text("my capture\n")
    out = tmp_path / "run"
    refused(short_run(out, "--record", mine), f"--record {mine}: exists already")
    assert not out.exists()
    refused(escooter("dump", "--bus", "virtual:x", "--record", mine, "-n", "1"), "exists already")
    intact({mine: "my capture\n"})
    # inside the run's folder it is the run's own file: --overwrite replaces it
    assert short_run(out, "--record", out / "bus.asc").returncode == 0
    assert json.loads((out / run_folder.MARKER).read_text())["also"] == ["bus.asc"]
    first = (out / "bus.asc").stat().st_mtime_ns
    assert short_run(out, "--overwrite", "--record", out / "bus.asc").returncode == 0
    assert (out / "bus.asc").stat().st_mtime_ns != first


SWEEP = """name = "tiny_sweep"
duration_s = 0.2
[sweep]
"controller.yaw_zeta" = [0.5, 1.0]
"""


@pytest.mark.slow
def test_a_sweep_folder_is_replaced_only_when_every_variant_is_ours(tmp_path):
    scenario = tmp_path / "tiny_sweep.toml"
    scenario.write_text(SWEEP)
    out = tmp_path / "sweep"
    run = ("run", "--lockstep", "--scenario", scenario, "--out", out)
    assert escooter(*run).returncode == 0, "first"
    variants = sorted(p.name for p in out.iterdir() if p.is_dir())
    assert variants == ["yaw_zeta=0.5", "yaw_zeta=1"]
    (out / variants[0] / "mine.txt").write_text("keep\n")
    refused(escooter(*run, "--overwrite"), f"holds {variants[0]}/mine.txt")
    (out / variants[0] / "mine.txt").unlink()
    assert escooter(*run, "--overwrite").returncode == 0
    refused(short_run(out, "--overwrite"), "holds a sweep's runs, not a run")


TINY = """scenario = "rest_10s"
seeds = 1
[fault]
kind = "drop"
message = "PLANT_SENSORS"
[axes]
"fault.p" = [0.0]
"duration_s" = [0.2]
"""


@pytest.mark.slow
def test_campaign_overwrite_clears_only_a_campaigns_own_folder(tmp_path):
    matrix = tmp_path / "tiny.toml"
    matrix.write_text(TINY)
    theirs = tmp_path / "theirs"
    files = users_files(theirs)
    refused(escooter("campaign", matrix, "--out", theirs, "--overwrite"),
            "not escooter-sil's (first: mine.txt)")
    intact(files)
    run = tmp_path / "a-run"
    assert short_run(run).returncode == 0
    refused(escooter("campaign", matrix, "--out", run, "--overwrite"), "holds a run, not a campaign")
    assert (run / "bus.log").exists()


def test_a_campaign_run_folder_holding_a_users_file_is_an_error_row_not_a_deletion(tmp_path):
    matrix = tmp_path / "tiny.toml"
    matrix.write_text(TINY)
    (one,) = matrix_mod.load(matrix).runs
    folder = tmp_path / one.folder
    folder.mkdir(parents=True)
    run_folder.write_marker(folder, run_folder.RUN)  # a run cut short, then a user's file
    (folder / "bus.log").write_text("half a log\n")
    (folder / "mine.txt").write_text("keep\n")
    row = job.execute(one, str(tmp_path))
    assert row["error"].startswith("OutputError") and "mine.txt" in row["error"]
    intact({folder / "mine.txt": "keep\n", folder / "bus.log": "half a log\n"})
    (folder / "mine.txt").unlink()
    row = job.execute(one, str(tmp_path))  # only the run's own entries: cleared, run afresh
    assert row["error"] == "" and row["verdict"] == "stayed up"


@pytest.mark.slow
def test_a_node_joins_a_runs_folder_but_not_a_users(tmp_path):
    files = users_files(tmp_path / "d")
    refused(escooter("node", "hmi", "--bus", "udp_multicast:[ff01::e5c0:1:2]:45017", "--out", tmp_path / "d"),
            "holds files that are not an escooter-sil run's (first: mine.txt)")
    intact(files)
    with pytest.raises(OutputError, match="holds a campaign, not a run"):
        campaign = run_folder.claim(tmp_path / "c", run_folder.CAMPAIGN)
        (campaign / "campaign.json").write_text("{}")
        run_folder.claim(campaign, run_folder.RUN)


def test_nodes_started_together_all_join_the_new_folder(tmp_path, monkeypatch):
    # Five hand-started nodes given one new --out race to make it: each must join, none be
    # told the folder "holds a run already" (the loser of the race used to be).
    import threading

    real_claim = run_folder.claim
    barrier, one_at_a_time = threading.Barrier(5), threading.Lock()

    def claim_after_all_looked(*args, **kwargs):  # every node found it empty; then one by one
        barrier.wait(5)
        with one_at_a_time:
            return real_claim(*args, **kwargs)

    monkeypatch.setattr(run_folder, "claim", claim_after_all_looked)
    errors, folder = [], tmp_path / "hand"

    def node():
        try:
            run_folder.join(folder, command="escooter-sil node ...")
        except OutputError as exc:
            errors.append(str(exc))

    threads = [threading.Thread(target=node) for _ in range(5)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert errors == [] and run_folder.read_marker(folder)["kind"] == run_folder.RUN
