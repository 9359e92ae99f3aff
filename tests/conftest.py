"""Run the book's chapters (MyST Markdown notebooks) under nbval, once.

nbval only reads .ipynb files, and no .ipynb is kept in the repository, so this
plugin hands nbval each chapter as a notebook.  It is a conftest (harmless for
the unit tests, which it never touches) and is loaded as a plugin for the
chapters, which live outside tests/:

    python -m pytest -p tests.conftest --nbval-lax chapters/01-quasi-velocities.md

Every code cell is a test item; with --nbval-lax outputs are not compared, but
any exception, e.g. a failing ``assert``, fails the item and is reported with
the cell's source and traceback.

The notebook is read with myst-nb's reader, the one the book build uses, and
once every cell of a notebook has passed, the notebook with the outputs nbval
collected is stored in the book's execution cache (see book/_ext/bhbook.py).
The book build then renders those outputs instead of executing the chapter a
second time.  A notebook with a failed, skipped or deselected cell is not
stored, so the book never shows the outputs of a run that did not pass.

Under pytest-xdist (``-n 2 --dist loadgroup``) all cells of a notebook are one
group, so they run in order on one worker, in one kernel.
"""

from __future__ import annotations

import os
import sys
import unittest.mock
from pathlib import Path

import nbformat
import nbval.plugin
import pytest
from jupyter_cache.base import CacheBundleIn

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "book" / "_ext"))

import bhbook  # noqa: E402  (book/_ext/bhbook.py, needs the path above)

# The book's build directory, whose .jupyter_cache the book reads (the
# Makefile's; tests/test_execution_cache.py points it elsewhere).
BUILD_DIR = Path(os.environ.get("BH_BOOK_BUILD_DIR") or bhbook.ROOT / "book" / "_build")


class MystNotebook(nbval.plugin.IPyNbFile):
    """An nbval notebook whose source is a MyST Markdown notebook."""

    def collect(self):
        original = nbformat.read

        def read(fp, as_version, **kwargs):
            if str(fp) == str(self.path):
                return nbformat.convert(bhbook.read_notebook(self.path), as_version)
            return original(fp, as_version, **kwargs)

        # nbval 0.11 reads the file with nbformat.read inside collect(); that
        # call is the only thing swapped, so all of nbval's cell handling stays.
        self.cells: list[nbval.plugin.IPyNbCell] = []
        self.passed_cells: set[int] = set()
        self.failed = False
        self.seconds = 0.0
        with unittest.mock.patch.object(nbval.plugin.nbformat, "read", read):
            for item in super().collect():
                item.add_marker(pytest.mark.xdist_group(self.nodeid))
                self.cells.append(item)
                yield item

    def teardown(self):
        try:
            if self.kernel is not None and self.kernel.is_alive():
                self._store_executed()
        finally:
            super().teardown()

    def _store_executed(self) -> None:
        # Stored only if every code cell ran in this session and passed.
        nb = nbformat.from_dict(self.nb)
        code = [cell for cell in nb.cells if cell.cell_type == "code"]
        if self.failed or self.passed_cells != set(range(len(code))) or len(self.cells) != len(code):
            return
        for n, (cell, item) in enumerate(zip(code, self.cells)):
            outputs = [nbformat.from_dict(o) for o in item.test_outputs or []]
            for out in outputs:
                if out.output_type == "execute_result":
                    out.execution_count = n + 1
            cell.outputs = outputs
            cell.execution_count = n + 1
        # The kernel's language_info gives myst-nb the code cells' lexer, as
        # it would have from its own execution.
        reply = self.kernel.kc.kernel_info(reply=True, timeout=30)
        nb.metadata["language_info"] = reply["content"]["language_info"]
        nbformat.validate(nb)
        with bhbook.locked_cache(bhbook.execution_cache_path(BUILD_DIR)) as cache:
            cache.cache_notebook_bundle(
                CacheBundleIn(nb, str(self.path), data={"execution_seconds": self.seconds}),
                check_validity=True,
                overwrite=True,
            )


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    report = yield
    parent = getattr(item, "parent", None)
    if isinstance(parent, MystNotebook):
        if report.failed or report.skipped:
            parent.failed = True
        elif call.when == "call" and report.passed:
            parent.passed_cells.add(item.cell_num)
            parent.seconds += report.duration
    return report


def pytest_collect_file(file_path, parent):
    opt = parent.config.option
    if (opt.nbval or opt.nbval_lax) and bhbook.is_text_notebook(file_path):
        return MystNotebook.from_parent(parent, path=file_path)
    return None
