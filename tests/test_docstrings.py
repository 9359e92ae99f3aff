"""The examples in bhutils' docstrings run and print what they say."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import bhutils

MODULES = sorted(m.name for m in pkgutil.iter_modules(bhutils.__path__) if not m.name.startswith("_"))


@pytest.fixture(scope="module")
def example_cache(tmp_path_factory):
    """A kernel cache of this module's own: native code compiled by an example stays there, and the
    modules whose examples solve the same system compile it once."""
    return tmp_path_factory.mktemp("bhutils-cache")


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name, example_cache, monkeypatch):
    monkeypatch.setenv("BHUTILS_CACHE", str(example_cache))
    module = importlib.import_module(f"bhutils.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, report=True)
    assert result.failed == 0, f"{result.failed} of {result.attempted} docstring examples of bhutils.{name} failed"
