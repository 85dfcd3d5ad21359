"""The CAN matrix of the scooter (``escooter.dbc``), the single source of truth for the bus."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

DBC_PATH = Path(__file__).with_name("escooter.dbc")
BITRATE = 1_000_000


def load(path: str | Path | None = None, strict: bool = True):
    """Load the DBC with cantools (strict: overlapping or out-of-frame signals are errors)."""
    import cantools

    return cantools.database.load_file(str(path or DBC_PATH), strict=strict)


@lru_cache(maxsize=1)
def default_database():
    """The shipped DBC, loaded once per process."""
    return load()
