"""``pip install .`` on its own gives a library that solves.

The wheel is built from the repository's sources (with build isolation, as
``pip install .`` does), installed into a new, empty virtual environment from
the package index the Makefile installs from (pip's own configuration), and
the code of README.md's section "The library in five lines" is run there with
an assertion appended: the Heisenberg example's optimal cost is π (T = 1,
a = 1).  The code is read from the README at test time, so the test follows
whatever those lines become.

environment.txt is passed as constraints: the resolver still has to find
every dependency from the wheel's own metadata (nothing is installed that the
wheel does not ask for), but at the pinned versions, which pip finds without
downloading anything new.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest
from markdown_it import MarkdownIt

ROOT = Path(__file__).resolve().parents[1]
SECTION = "The library in five lines"

# Run after the README's code, in the scratch environment.  ``sol`` is the
# README's name for the solution.
CHECK = """
import math as _math
import pathlib as _pathlib
import sys as _sys
import bhutils as _bhutils

assert _pathlib.Path(_bhutils.__file__).resolve().is_relative_to(_pathlib.Path(_sys.prefix).resolve()), (
    "bhutils was not imported from the scratch environment", _bhutils.__file__)
assert sol.converged, sol
assert _math.isclose(sol.cost, _math.pi, rel_tol=1e-8), (sol.cost, _math.pi)
"""


def readme_example(readme: Path = ROOT / "README.md") -> str:
    """The first Python code block of the README section titled ``SECTION``."""
    tokens = MarkdownIt("commonmark").parse(readme.read_text(encoding="utf-8"))
    level = None  # heading level of SECTION once found
    for i, token in enumerate(tokens):
        if token.type == "heading_open":
            if level is not None and int(token.tag[1:]) <= level:
                break
            if tokens[i + 1].content.strip() == SECTION:
                level = int(token.tag[1:])
        elif level is not None and token.type == "fence" and token.info.split()[:1] == ["python"]:
            return token.content
    raise AssertionError(f"README.md has no ```python block in a section titled {SECTION!r}")


def _run(what: str, cmd, **kwargs):
    proc = subprocess.run(cmd, capture_output=True, text=True, **kwargs)
    if proc.returncode:
        pytest.fail(f"{what} failed (exit {proc.returncode}):\n"
                    f"{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}", pytrace=False)


def test_readme_example_runs_from_the_installed_wheel(tmp_path):
    # Build from a copy of what the wheel is made of, so the build leaves no
    # build/ or *.egg-info in the working tree while other tests run.
    tree = tmp_path / "tree"
    tree.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, tree / name)
    shutil.copytree(ROOT / "src", tree / "src",
                    ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check"]
    dist = tmp_path / "dist"
    _run("building the wheel", [*pip, "wheel", "--no-deps", "-q", "-w", dist, tree])
    (wheel,) = dist.glob("bhutils-*.whl")

    # A fresh environment from the base interpreter, with nothing in it; the
    # outer pip installs into it (--python), which saves bootstrapping one.
    env_dir = tmp_path / "env"
    venv.EnvBuilder(with_pip=False, clear=True).create(env_dir)
    python = env_dir / "bin" / "python"
    _run("pip install of the wheel", [*pip, "--python", python, "install", "-q", "--no-compile",
          "-c", ROOT / "environment.txt", wheel])

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["MPLBACKEND"] = "Agg"
    code = readme_example() + CHECK
    _run(f"README section {SECTION!r} in the scratch environment",
         [python, "-c", code], cwd=tmp_path, env=env)


@pytest.mark.parametrize("body, ok", [
    ("## The library in five lines\n\n```python\nx = 1\n```\n", True),
    ("## The library in five lines\n\ntext\n\n## Next\n\n```python\nx = 1\n```\n", False),
    ("## Other\n\n```python\nx = 1\n```\n", False),
])
def test_readme_example_comes_from_its_own_section(tmp_path, body, ok):
    readme = tmp_path / "README.md"
    readme.write_text(body, encoding="utf-8")
    if ok:
        assert readme_example(readme) == "x = 1\n"
    else:
        with pytest.raises(AssertionError, match="no ```python block"):
            readme_example(readme)
