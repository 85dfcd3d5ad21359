"""The ECUs' NVM files of a run: ``--nvm DIR`` keeps them across runs; without it a lockstep
run's memory lives in RAM (it still survives a board's power cycles inside the run) and a
real-time run's in its folder's ``nvm/`` (a board process's restart must find it).

Each file is ``<board>.nvm`` (``firmware.diag.nvm``'s format, behind its CRC). A folder with
other files in it is fine: only these files are read and written. A file that fails its check
is refused before the run, in one line.
"""

from __future__ import annotations

from pathlib import Path

from firmware.diag.nvm import Nvm, NvmCorrupt
from hil.diag import ECU_NAMES
from hil.errors import NvmError

SUFFIX = ".nvm"
NVM_DIR = "nvm"  # a real-time run's NVM files without --nvm: in its folder


def path_for(folder: Path, board: str) -> Path:
    return Path(folder) / f"{board}{SUFFIX}"


def check_folder(folder: Path, option: str = "--nvm") -> None:
    """A folder to keep the ECUs' NVM in: made if missing; every NVM file in it intact."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise NvmError(f"{option} {folder}: is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise NvmError(f"{option} {folder}: cannot make the folder ({exc.strerror or exc})") from None
    for board in ECU_NAMES:
        open_nvm(folder, board)


def open_nvm(folder: Path | None, board: str) -> Nvm:
    """The board's NVM: backed by its file in ``folder``, or RAM only (None)."""
    if folder is None:
        return Nvm()
    try:
        return Nvm(path_for(folder, board))
    except NvmCorrupt as exc:
        raise NvmError(f"NVM of {board}: {exc}") from None
