"""The diagnostic tables as docs/diagnostics.md shows them, generated from the firmware's own
(``escooter-sil diag --tables``; ``tests/test_diag_docs.py`` keeps the page in step)."""

from __future__ import annotations

from firmware.diag import dtc as dtcs
from firmware.diag import identifiers as ids
from hil.diag import ECU_NAMES

BOARD_NAMES = {node: board for board, node in ECU_NAMES.items()}


def dtc_table() -> str:
    lines = ["| DTC | name | board | condition | reaction |", "|---|---|---|---|---|"]
    for d in dtcs.CATALOGUE:
        boards = ", ".join(BOARD_NAMES[b] for b in d.boards)
        lines.append(f"| {d.code} | {d.name} | {boards} | {d.condition} | {d.reaction} |")
    return "\n".join(lines)


def did_table() -> str:
    lines = ["| DID | name | encoding | unit | boards | writable |", "|---|---|---|---|---|---|"]
    for d in (*ids.DIDS, *ids.SNAPSHOT_DIDS):
        boards = ", ".join(BOARD_NAMES[b] for b in d.boards)
        encoding = f"ASCII, {d.size} bytes" if d.text else f"`{d.fmt}`"
        lines.append(f"| 0x{d.number:04X} | {d.name} | {encoding} | {d.unit or '-'} | {boards} | "
                     f"{'extended session, unlocked' if d.writable else '-'} |")
    return "\n".join(lines)


def tables() -> str:
    return f"{dtc_table()}\n\n{did_table()}\n"
