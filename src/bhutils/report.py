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

__all__ = ["Table", "markdown_table", "representatives_table", "representatives_verdict"]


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


def representatives_table(solution, coordinates: Sequence, *, digits: int = 10) -> Table:
    """The chart representatives a :func:`bhutils.solve` call considered, as a table.

    One row per candidate end point (the values of ``coordinates``): whether it is the
    literal end point, its coarse collocation cost, the verified Theorem 1/2 cost (or
    why it was not solved) and whether ``solution`` is that representative.  A
    solution without a representative search (no declared angles) gives one row.
    """
    rep = solution.representative
    if not rep:
        return markdown_table(["end point", "literal", "coarse cost", "cost", "returned"],
                              [[", ".join(f"{float(solution.end[c]):.4f}" for c in coordinates), True, None,
                                solution.cost, True]], digits=digits)
    chosen = {str(k): float(v) for k, v in rep["end"].items()}
    rows = []
    for c in rep["candidates"]:
        end = c["end"]
        returned = all(abs(float(end[k]) - chosen[k]) <= 1e-12 * (1 + abs(chosen[k])) for k in chosen)
        rows.append([", ".join(f"{float(end[str(q)]):.4f}" for q in coordinates), bool(c["literal"]),
                     c["coarse_cost"], c["cost"] if c["cost"] is not None else (c.get("note") or "not solved"),
                     returned])
    return markdown_table(["end point", "literal", "coarse cost", "cost", "returned"], rows, digits=digits)


def representatives_verdict(solution, coordinates: Sequence, digits: int = 6) -> str:
    """One sentence, computed: is the end configuration reached more cheaply through another representative?"""
    rep = solution.representative
    if not rep:
        basis = getattr(getattr(solution, "system", None), "basis", None)
        if basis is not None and (getattr(basis, "periodic", None) or getattr(basis, "equivalences", ())):
            return ("No other representative was tried: every declared angle of the end point lies within a "
                    "quarter turn of its start value, and its other values are a further full turn away.")
        return "The end point has no other chart representative (no declared angles)."
    solved = [c for c in rep["candidates"] if c["cost"] is not None]
    literal = next((c for c in rep["candidates"] if c["literal"]), None)
    n = len(rep["candidates"])
    if rep["is_literal"]:
        bounded = sum(1 for c in rep["candidates"] if c["cost"] is None and
                      str(c.get("note", "")).startswith("not solved: coarse"))
        crossing = sum(1 for c in rep["candidates"] if c["cost"] is None and "chart singularity" in str(c.get("note")))
        failed = n - len(solved) - bounded - crossing
        parts = [f"{len(solved)} solved in full", f"{bounded} excluded by their coarse collocation cost"]
        if crossing:
            parts.append(f"{crossing} behind a singularity of the chart")
        if failed:
            parts.append(f"{failed} not verified")
        return (f"None of the {n} representatives considered is cheaper than the literal end point "
                f"({', '.join(parts)}).")
    end = ", ".join(f"{float(rep['end'][q]):.4f}" for q in coordinates)
    lit = "it was not verified" if literal is None or literal["cost"] is None else \
        f"{literal['cost']:.{digits}g}"
    return (f"The representative ({end}) is cheaper: {solution.cost:.{digits}g} against the literal end "
            f"point's {lit} ({n} representatives considered).")
