#!/usr/bin/env python3
"""Print the book's notebooks, one path a line (for the Makefile's test targets).

These are the MyST Markdown notebooks of myst.yml's toc, in toc order, plus any
other notebook in chapters/; see ``bhbook.notebooks``.  A chapter added to the
toc is therefore tested without touching the Makefile.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "book" / "_ext"))

import bhbook  # noqa: E402  (book/_ext/bhbook.py, needs the path above)

if __name__ == "__main__":
    found = bhbook.notebooks()
    if not found:
        sys.exit("scripts/notebooks.py: myst.yml's toc lists no notebook")
    print("\n".join(found))
