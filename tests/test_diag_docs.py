"""docs/diagnostics.md's tables are the firmware's (escooter-sil diag --tables)."""

from pathlib import Path

from hil.diag.tables import tables

DOC = Path(__file__).resolve().parents[1] / "docs" / "diagnostics.md"


def test_the_pages_tables_are_what_the_firmware_says():
    text = DOC.read_text(encoding="utf-8")
    start, end = text.index("<!-- diag-tables -->\n"), text.index("<!-- /diag-tables -->")
    assert text[start + len("<!-- diag-tables -->\n"):end] == tables()
