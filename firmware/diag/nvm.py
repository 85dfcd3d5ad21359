"""The board's emulated non-volatile memory (an EEPROM page): what survives its power cycles.

The bench gives each board one, as it gives it its CAN controller. In memory it survives a kill
with ``restart_at_s`` and an ECUReset inside a lockstep run; backed by a file
(``<folder>/<board>.nvm``) it survives a board process's restart in real time, and with
``--nvm DIR`` the next run. A file holds one JSON document behind a header line with its
CRC-32; a file that fails the check is refused (``NvmCorrupt``), never silently reset: the
memory may hold the only record of a fault.
"""

from __future__ import annotations

import json
import os
import zlib
from pathlib import Path

MAGIC = "escooter-sil nvm 1"


class NvmCorrupt(ValueError):
    """An NVM file that is not one this firmware wrote, or whose CRC fails."""


class Nvm:
    """One board's NVM. ``read`` gives what was stored (None: blank); ``write`` stores it."""

    def __init__(self, path: Path | None = None):
        self.path = path
        self._data: dict | None = None
        if path is not None and path.exists():
            self._data = parse(path)

    def read(self) -> dict | None:
        return None if self._data is None else json.loads(json.dumps(self._data))

    def write(self, data: dict) -> None:
        self._data = json.loads(json.dumps(data))  # a copy: the caller's later changes stay in RAM
        if self.path is not None:
            body = json.dumps(self._data, sort_keys=True, separators=(",", ":"))
            tmp = self.path.with_name(self.path.name + ".tmp")
            tmp.write_text(f"{MAGIC} crc32={zlib.crc32(body.encode()):08x}\n{body}\n", encoding="utf-8")
            os.replace(tmp, self.path)  # a power cut mid-write leaves the old page, not half of it


def parse(path: Path) -> dict:
    """The document of an NVM file; NvmCorrupt (naming the file) when it is not intact."""
    try:
        header, body = path.read_text(encoding="utf-8").split("\n", 1)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise NvmCorrupt(f"{path}: not an NVM file of escooter-sil ({exc})") from None
    body = body.rstrip("\n")
    prefix = f"{MAGIC} crc32="
    if not header.startswith(prefix):
        raise NvmCorrupt(f"{path}: not an NVM file of escooter-sil (no '{MAGIC}' header)")
    if header[len(prefix):] != f"{zlib.crc32(body.encode()):08x}":
        raise NvmCorrupt(f"{path}: its CRC-32 fails: the file is corrupted (delete it to start "
                         "with a blank memory)")
    try:
        data = json.loads(body)
    except json.JSONDecodeError as exc:
        raise NvmCorrupt(f"{path}: corrupted ({exc})") from None
    if not isinstance(data, dict):
        raise NvmCorrupt(f"{path}: corrupted (not a JSON object)")
    return data
