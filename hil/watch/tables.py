"""The page's HTML tables: plain rows in a monospace table, every cell escaped."""

from __future__ import annotations

import html


def table(head: tuple[str, ...], rows: list[tuple]) -> str:
    cells = "".join(f"<th style='text-align:left;padding:0 1em 0 0'>{html.escape(h)}</th>"
                    for h in head)
    body = "".join("<tr>" + "".join(f"<td style='padding:0 1em 0 0'>{html.escape(str(c))}</td>"
                                    for c in row) + "</tr>" for row in rows)
    return f"<table style='font-family:monospace'><tr>{cells}</tr>{body}</table>"
