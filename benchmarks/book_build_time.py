"""Wall time of a clean HTML build of the book, as `make book` does it (Sphinx + myst-nb).

The build goes to a temporary directory (fresh doctrees, every chapter
executed) so the book in book/_build is left alone.

Usage: python benchmarks/book_build_time.py [--markdown FILE]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time

from _common import machine, write_markdown

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def sphinx_command(out: str, doctrees: str) -> list[str]:
    venv = os.path.join(ROOT, ".venv", "bin", "sphinx-build")
    exe = [venv] if os.path.exists(venv) else [sys.executable, "-m", "sphinx"]
    # The same options as the Makefile's `book` target.
    return exe + ["-W", "--keep-going", "-q", "-b", "html", "-c", "book", "-d", doctrees, ".", out]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--markdown", metavar="FILE")
    args = ap.parse_args(argv)
    if not os.path.exists(os.path.join(ROOT, "book", "conf.py")):
        print("book/conf.py does not exist: no book to build")
        return 0
    env = dict(os.environ, MPLBACKEND="Agg", JUPYTER_PREFER_ENV_PATH="1", PYDEVD_DISABLE_FILE_VALIDATION="1")
    venv_jupyter = os.path.join(ROOT, ".venv", "share", "jupyter")
    if os.path.isdir(venv_jupyter):
        env["JUPYTER_PATH"] = venv_jupyter
    tmp = tempfile.mkdtemp(prefix="bh-book-")
    try:
        cmd = sphinx_command(os.path.join(tmp, "html"), os.path.join(tmp, "doctrees"))
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        elapsed = time.perf_counter() - t0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    status = "ok" if proc.returncode == 0 else f"failed (exit {proc.returncode})"
    text = "\n".join([
        "### Book build time (clean `make book`-equivalent Sphinx build)", "",
        "| build | wall time (s) | status |", "|---|---:|---|",
        f"| sphinx-build -b html (every chapter executed) | {elapsed:.1f} | {status} |", "", machine()])
    print(text)
    if proc.returncode:
        print(proc.stdout[-3000:], proc.stderr[-3000:], sep="\n", file=sys.stderr)
    write_markdown(args.markdown, text)
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
