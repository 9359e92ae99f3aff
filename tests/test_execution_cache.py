"""The chapters' execution cache never hands the book a failed or stale run.

tests/conftest.py stores a notebook, executed, once all its cells pass under
nbval; the book (myst-nb "cache" mode) renders what it finds there
(book/_ext/bhbook.py).  These tests run the plugin on a small notebook in a
separate pytest, with the cache in a temporary build directory.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest
# Imported before any test: pytester drops the modules a test imported when
# it ends, and SQLAlchemy (under jupyter-cache) does not survive a re-import.
from jupyter_cache import get_cache

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "book" / "_ext"))

import bhbook  # noqa: E402

pytest_plugins = ["pytester"]

NOTEBOOK = """---
jupytext:
  text_representation:
    extension: .md
    format_name: myst
    format_version: 0.13
kernelspec:
  display_name: Python 3
  language: python
  name: python3
---

# A notebook

```{{code-cell}} ipython3
x = 6 * 7
print(x)
```

Some prose.

```{{code-cell}} ipython3
assert x == {expected}, x
```
"""


@pytest.fixture
def run_notebook(pytester, tmp_path, monkeypatch):
    build = tmp_path / "build"
    monkeypatch.setenv("BH_BOOK_BUILD_DIR", str(build))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))

    def run(expected: int):
        path = pytester.path / "notebook.md"
        path.write_text(NOTEBOOK.format(expected=expected), encoding="utf-8")
        result = pytester.runpytest_subprocess("-p", "tests.conftest", "--nbval-lax", "-p", "no:cacheprovider",
                                               str(path))
        cache = bhbook.execution_cache_path(build)
        return result, path, cache

    return run


def _cached(cache: Path, path: Path):
    if not cache.is_dir():
        return None
    try:
        return get_cache(str(cache)).merge_match_into_notebook(bhbook.read_notebook(path))[1]
    except KeyError:
        return None


def test_a_passing_notebook_is_stored_with_its_outputs(run_notebook):
    result, path, cache = run_notebook(expected=42)
    result.assert_outcomes(passed=2)
    nb = _cached(cache, path)
    assert nb is not None, "the passing notebook is not in the execution cache"
    first = [c for c in nb.cells if c.cell_type == "code"][0]
    assert first.execution_count == 1
    assert [(o.output_type, o.get("text")) for o in first.outputs] == [("stream", "42\n")]
    assert nb.metadata["language_info"]["name"] == "python"


def test_a_failing_cell_is_reported_and_nothing_is_stored(run_notebook):
    result, path, cache = run_notebook(expected=41)
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*Cell 1: Cell execution caused an exception*", "*AssertionError*42*"])
    assert _cached(cache, path) is None


def test_changed_code_misses_the_cache(run_notebook):
    result, path, cache = run_notebook(expected=42)
    result.assert_outcomes(passed=2)
    path.write_text(NOTEBOOK.format(expected=42).replace("6 * 7", "7 * 6"), encoding="utf-8")
    assert _cached(cache, path) is None


def test_the_key_follows_the_library_not_the_prose(tmp_path):
    for name in ("src/pkg/__init__.py", "environment.txt", "pyproject.toml", "chapters/01.md"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(f"# {name}\n")
    key = bhbook.execution_key(tmp_path)
    (tmp_path / "chapters/01.md").write_text("# prose changed\n")
    assert bhbook.execution_key(tmp_path) == key
    (tmp_path / "src/pkg/__init__.py").write_text("x = 1\n")
    changed = bhbook.execution_key(tmp_path)
    assert changed != key
    (tmp_path / "chapters/data.csv").write_text("1,2\n")
    assert bhbook.execution_key(tmp_path) not in (key, changed)


def test_caches_of_other_keys_are_removed(tmp_path):
    old = tmp_path / bhbook.CACHE_DIRNAME / "0123456789abcdef"
    old.mkdir(parents=True)
    (old.parent / f"{old.name}.lock").touch()
    current = bhbook.execution_cache_path(tmp_path)
    assert current.parent == old.parent and not list(old.parent.iterdir())
    shutil.rmtree(tmp_path / bhbook.CACHE_DIRNAME)
