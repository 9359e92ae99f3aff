"""Run the book's chapters (MyST Markdown notebooks) under nbval.

nbval only reads .ipynb files, and no .ipynb is kept in the repository, so this
plugin hands nbval the notebook that jupytext reads from each chapter.  It is a
conftest (harmless for the unit tests, which it never touches) and is loaded
as a plugin for the chapters, which live outside tests/:

    python -m pytest -p tests.conftest --nbval-lax chapters/

Every code cell is a test item; with --nbval-lax outputs are not compared, but
any exception, e.g. a failing ``assert``, fails the item.
"""

from __future__ import annotations

import unittest.mock

import jupytext
import nbformat
import nbval.plugin
import pytest


def _is_text_notebook(path) -> bool:
    if path.suffix != ".md":
        return False
    head = path.read_text(encoding="utf-8")[:2000]
    return head.startswith("---") and "jupytext:" in head and "kernelspec:" in head


class MystNotebook(nbval.plugin.IPyNbFile):
    """An nbval notebook whose source is a jupytext text notebook."""

    def collect(self):
        original = nbformat.read

        def read(fp, as_version, **kwargs):
            if str(fp) == str(self.path):
                return jupytext.read(self.path, as_version=as_version)
            return original(fp, as_version, **kwargs)

        # nbval 0.11 reads the file with nbformat.read inside collect(); that
        # call is the only thing swapped, so all of nbval's cell handling stays.
        with unittest.mock.patch.object(nbval.plugin.nbformat, "read", read):
            yield from super().collect()


def pytest_collect_file(file_path, parent):
    opt = parent.config.option
    if (opt.nbval or opt.nbval_lax) and _is_text_notebook(file_path):
        return MystNotebook.from_parent(parent, path=file_path)
    return None
