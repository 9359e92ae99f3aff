"""Small helpers for the book's tables: results as Markdown, built from numbers, never typed by hand.

Examples
--------
>>> t = markdown_table(["example", "cost"], [["Heisenberg", 3.14159265], ["disc", 6.5433]], digits=6)
>>> print(t)
| example | cost |
|---|---:|
| Heisenberg | 3.14159 |
| disc | 6.5433 |
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

__all__ = ["Table", "markdown_table"]


class Table(str):
    """A Markdown table (a ``str``) that notebooks display as a table."""

    def _repr_markdown_(self) -> str:
        return str(self)


def _cell(v, digits: int) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, numbers.Integral):
        return str(v)
    if isinstance(v, numbers.Real):
        x = float(v)
        if x != x:
            return "–"
        if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e7):
            return f"{x:.{max(digits - 4, 1)}e}"
        return f"{x:.{digits}g}"
    return str(v).replace("|", "\\|")


def markdown_table(header: Sequence[str], rows: Sequence[Sequence], *, digits: int = 10,
                   align: str | None = None) -> Table:
    """A Markdown table; numbers get ``digits`` significant digits, numeric columns are right-aligned.

    ``align`` is one character per column ("l", "r", "c") to override the guess.
    """
    rows = [list(r) for r in rows]
    ncol = len(header)
    if any(len(r) != ncol for r in rows):
        raise ValueError(f"every row needs {ncol} cells")
    if align is None:
        align = "".join("r" if rows and all(isinstance(r[j], numbers.Real) and not isinstance(r[j], bool)
                                             or r[j] is None for r in rows) else "l" for j in range(ncol))
    rule = {"l": "---", "r": "---:", "c": ":---:"}
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(rule[a] for a in align) + "|"]
    lines += ["| " + " | ".join(_cell(v, digits) for v in r) + " |" for r in rows]
    return Table("\n".join(lines))
