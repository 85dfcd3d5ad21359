"""The folders escooter-sil writes: claimed before anything runs, marked as ours, and cleared
only of what a run of ours wrote.

The first thing a run, a sweep or a campaign writes into its folder is the marker
``.escooter-sil-run`` (JSON: the tool, its version, what kind of folder, the command, when).
``--overwrite`` clears a folder only if it holds that marker, and then only the entries a run of
that kind writes (``LAYOUTS``); a folder holding any other entry is refused, naming the first
one, before anything is deleted. Symbolic links are never followed: one as the folder, or as an
entry in it, is refused (no run makes one). Never a run's folder, with or without
``--overwrite``: an empty name (an unset shell variable), the root, the home folder and the
folders above it, the current folder and every folder above it, and a folder holding ``.git``.

Each problem is one ``OutputError`` line (exit status 2 at the CLI).
"""

from __future__ import annotations

import datetime as _dt
import fnmatch
import json
import os
import shlex
import sys
import time
from pathlib import Path
from typing import TypeAlias, Union

from hil.errors import OutputError

# What a run writes into its folder.
BUS_LOG = "bus.log"
STATES_CSV = "states.csv"
SUMMARY_JSON = "summary.json"
STATES_PNG = "states.png"  # hil.evidence.plot
LOGS_DIR = "logs"


def logs_dir(out_dir: Path) -> Path:
    path = Path(out_dir) / LOGS_DIR
    path.mkdir(parents=True, exist_ok=True)
    return path


MARKER = ".escooter-sil-run"
RUN, SWEEP, CAMPAIGN = "run", "sweep", "campaign"
_KIND_WORDS = {RUN: "a run", SWEEP: "a sweep's runs", CAMPAIGN: "a campaign"}

# What a run of each kind writes: name pattern -> FILE, a folder's own layout, or MARKED_RUN
# (a folder that is itself a run's, with its own marker).
FILE = "file"
MARKED_RUN = "marked run"
Layout: TypeAlias = dict[str, Union[str, "Layout"]]
RUN_LAYOUT: Layout = {
    "bus.log": FILE, "states.csv": FILE, "summary.json": FILE, "faults.log": FILE,
    "states.png": FILE, "node-*.json": FILE,
    "ride.toml": FILE,  # the ride driven from the live page, as a scenario (hil.drive)
    "logs": {"*.log": FILE},  # the boards' debug ports, the tx journals, the fault logs
    "nvm": {"*.nvm": FILE, "*.nvm.tmp": FILE},  # a real-time run's ECU memories (hil.diag.nvm)
}
LAYOUTS: dict[str, Layout] = {
    RUN: RUN_LAYOUT,
    SWEEP: {"summary.json": FILE, "states.png": FILE, "*": MARKED_RUN},
    CAMPAIGN: {"campaign.json": FILE, "matrix.toml": FILE, "results.csv": FILE,
               "results.csv.tmp": FILE,  # results.csv being replaced when it was interrupted
               "summary.csv": FILE, "map.png": FILE, "runs": {"*": {"*": MARKED_RUN}}},
}


def claim(path: str | Path, kind: str = RUN, overwrite: bool = False, *, resume: bool = False,
          also: tuple[str, ...] = (), option: str = "--out", command: str | None = None) -> Path:
    """The folder a run of ``kind`` writes, checked before anything runs, then made and marked.

    New or empty: made. Holding our marker of this kind: refused unless ``overwrite`` (cleared
    of what such a run writes) or ``resume`` (a campaign carries on; kept as it is). ``also``
    names further files of this run inside the folder (a ``--record`` file), which the marker
    lists so that a later ``--overwrite`` may clear them too; ``command`` is what the marker
    says made the folder (default: this process's command line)."""
    folder = _checked_path(path, option)
    if folder.is_dir() and any(folder.iterdir()):
        marker = read_marker(folder)
        if marker is None:
            raise OutputError(f"{option} {folder}: holds files that are not escooter-sil's "
                              f"(first: {_first_entry(folder)}); give a new or empty folder")
        if marker.get("kind") != kind:
            what = _KIND_WORDS.get(str(marker.get("kind")), "another kind of output")
            raise OutputError(f"{option} {folder}: holds {what}"
                              f", not {_KIND_WORDS[kind]}; give a new folder")
        if overwrite:
            clear(folder, kind, option)
        elif not resume:
            raise OutputError(f"{option} {folder}: holds {_KIND_WORDS[kind]} already; give a "
                              "new folder, or --overwrite to replace it")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not (resume and (folder / MARKER).exists()):
            write_marker(folder, kind, also, command)
    except OSError as exc:
        raise OutputError(f"{option} {folder}: cannot write there ({exc.strerror or exc})") from None
    return folder


JOIN_ATTEMPTS = 10  # x 20 ms: far longer than writing a marker takes


def join(path: str | Path, option: str = "--out", command: str | None = None) -> Path:
    """A run's folder that several processes write (a node's ``--out``: the supervisor claimed
    it, or the nodes were started by hand): a run's already, or new or empty (made and marked)."""
    folder = _checked_path(path, option)
    # Nodes started together race to make the folder: the one that lost finds the winner's
    # marker (resume keeps it), or for a moment the marker half written: it looks again.
    for _ in range(JOIN_ATTEMPTS - 1):
        try:
            return _join_once(folder, option, command)
        except OutputError:
            time.sleep(0.02)
    return _join_once(folder, option, command)


def _join_once(folder: Path, option: str, command: str | None) -> Path:
    if folder.is_dir() and any(folder.iterdir()):
        marker = read_marker(folder)
        if marker is None or marker.get("kind") != RUN:
            raise OutputError(f"{option} {folder}: holds files that are not an escooter-sil "
                              f"run's (first: {_first_entry(folder)}); give a new or empty folder")
        return folder
    return claim(folder, RUN, resume=True, option=option, command=command)


def _checked_path(path: str | Path, option: str) -> Path:
    """The folder as given, refused where no run may ever write (see the module docstring)."""
    if str(path).strip() == "":
        raise OutputError(f"{option} '': an empty folder name (an unset variable?); give a folder")
    folder = Path(path)
    if folder.is_symlink():
        raise OutputError(f"{option} {folder}: is a symbolic link; give the folder itself")
    why = protected_reason(folder)
    if why:
        raise OutputError(f"{option} {folder}: {why}; give a folder of its own, e.g. runs/NAME")
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{option} {folder}: is a file, not a folder")
    return folder


def protected_reason(folder: Path, cwd: Path | None = None, home: Path | None = None) -> str | None:
    """Why no run may ever write into (and so never clear) ``folder``, or None."""
    real = folder.resolve()
    cwd = (cwd or Path.cwd()).resolve()
    home = (home or Path.home()).resolve()
    if real == Path(real.anchor):
        return "is the file system's root"
    if real == home:
        return "is your home folder"
    if real in home.parents:
        return "holds your home folder"
    if real == cwd:
        return "is the current folder"
    if real in cwd.parents:
        return "is a folder above the current one"
    if (real / ".git").exists() or (real / ".git").is_symlink():
        return "holds .git (a repository's work tree)"
    return None


def read_marker(folder: Path) -> dict | None:
    """Our marker's content, or None where there is none (or it is not ours)."""
    path = Path(folder) / MARKER
    if path.is_symlink() or not path.is_file():
        return None
    try:
        marker = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return marker if isinstance(marker, dict) and marker.get("tool") == "escooter-sil" else None


def write_marker(folder: Path, kind: str, also: tuple[str, ...] = (), command: str | None = None) -> None:
    from hil import __version__

    marker = {"tool": "escooter-sil", "version": __version__, "kind": kind,
              "command": command or shlex.join(["escooter-sil", *sys.argv[1:]]),
              "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
              "also": list(also)}
    (Path(folder) / MARKER).write_text(json.dumps(marker, indent=2) + "\n", encoding="utf-8")


def foreign_entry(folder: Path, kind: str) -> str | None:
    """The first entry, in name order, that a run of ``kind`` does not write (its path
    relative to ``folder``), or None when everything there is ours."""
    marker = read_marker(folder) or {}
    return _foreign(Path(folder), LAYOUTS[kind], tuple(marker.get("also") or ()), Path(), True)


def _foreign(folder: Path, layout: Layout, also: tuple[str, ...], rel: Path, marked: bool) -> str | None:
    for entry in sorted(os.scandir(folder), key=lambda e: e.name):
        name, where = entry.name, str(rel / entry.name)
        if entry.is_symlink():  # no run makes one: never followed, never ours
            return where
        if marked and name == MARKER:
            if not entry.is_file():
                return where
            continue
        role = FILE if name in also else _role(layout, name)
        if role is None or not (entry.is_file() if role == FILE else entry.is_dir()):
            return where
        if role == MARKED_RUN:
            sub = read_marker(Path(entry.path))
            if sub is None or sub.get("kind") != RUN:
                return where
            found = _foreign(Path(entry.path), RUN_LAYOUT, tuple(sub.get("also") or ()),
                             rel / name, True)
        elif isinstance(role, dict):
            found = _foreign(Path(entry.path), role, (), rel / name, False)
        else:
            found = None
        if found:
            return found
    return None


def _role(layout: Layout, name: str) -> str | Layout | None:
    for pattern, role in layout.items():
        if fnmatch.fnmatchcase(name, pattern):
            return role
    return None


def clear(folder: Path, kind: str, option: str = "--out") -> None:
    """Delete what a run of ``kind`` wrote in ``folder`` (the marker stays), once it is certain
    that nothing else is there; otherwise refuse, having deleted nothing."""
    found = foreign_entry(folder, kind)
    if found:
        raise OutputError(f"{option} {folder}: holds {found}, which no escooter-sil run writes; "
                          "nothing was deleted (move it away, or give a new folder)")
    marker = read_marker(folder) or {}
    _remove_ours(Path(folder), LAYOUTS[kind], tuple(marker.get("also") or ()))


def _remove_ours(folder: Path, layout: Layout, also: tuple[str, ...]) -> None:
    for entry in list(os.scandir(folder)):
        name = entry.name
        if name == MARKER:
            continue
        role = FILE if name in also else _role(layout, name)
        if role is None or entry.is_symlink():
            continue  # appeared since the check: not ours, left alone
        path = Path(entry.path)
        if role == FILE:
            if entry.is_file(follow_symlinks=False):
                path.unlink()
            continue
        if role == MARKED_RUN:
            sub = read_marker(path) or {}
            _remove_ours(path, RUN_LAYOUT, tuple(sub.get("also") or ()))
            (path / MARKER).unlink(missing_ok=True)
        elif isinstance(role, dict):
            _remove_ours(path, role, ())
        try:
            path.rmdir()
        except OSError:
            pass  # something not ours appeared there meanwhile: the folder stays with it


def check_new_file(path: Path, option: str) -> None:
    """An output file outside any folder of ours must not exist yet: it may be the user's."""
    path = Path(path)
    if path.is_symlink() or path.exists():
        raise OutputError(f"{option} {path}: exists already; give a new file name (escooter-sil "
                          "never overwrites a file it did not write)")


def _first_entry(folder: Path) -> str:
    return min(e.name for e in os.scandir(folder))


def new_run_dir(base: str | Path = "runs", name: str = "run") -> Path:
    """A fresh folder runs/<UTC time>-<name>[-n]."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
    base = Path(base)
    for n in range(1000):
        p = base / (f"{stamp}-{name}" + (f"-{n}" if n else ""))
        if not p.exists():
            return p
    raise FileExistsError(f"no free run folder under {base}")
