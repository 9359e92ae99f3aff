"""Wall time of executing each chapter (chapters/*.md, jupytext MyST → nbclient, kernel "python3").

Usage: python benchmarks/chapter_times.py [--timeout 1800] [--markdown FILE]
"""

from __future__ import annotations

import argparse
import glob
import os
import time

from _common import machine, write_markdown

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_chapter(path: str, timeout: int):
    import jupytext
    from nbclient import NotebookClient

    nb = jupytext.read(path)
    client = NotebookClient(nb, timeout=timeout, kernel_name="python3",
                            resources={"metadata": {"path": os.path.dirname(path)}})
    t0 = time.perf_counter()
    try:
        client.execute()
        status = "ok"
    except Exception as exc:  # a failing chapter is reported, not fatal to the table
        status = f"failed: {type(exc).__name__}"
    return time.perf_counter() - t0, status, sum(c.cell_type == "code" for c in nb.cells)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timeout", type=int, default=1800, help="per-cell timeout (s)")
    ap.add_argument("--markdown", metavar="FILE")
    args = ap.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    venv_jupyter = os.path.join(ROOT, ".venv", "share", "jupyter")
    if os.path.isdir(venv_jupyter):  # the Makefile's kernel, as `make book` uses it
        os.environ.setdefault("JUPYTER_PATH", venv_jupyter)
        os.environ.setdefault("JUPYTER_PREFER_ENV_PATH", "1")
    chapters = sorted(glob.glob(os.path.join(ROOT, "chapters", "*.md")))
    lines = ["### Chapter execution times (jupytext → nbclient, kernel python3)", "",
             "| chapter | code cells | wall time (s) | status |", "|---|---:|---:|---|"]
    total = 0.0
    for path in chapters:
        t, status, cells = run_chapter(path, args.timeout)
        total += t
        lines.append(f"| {os.path.basename(path)} | {cells} | {t:.2f} | {status} |")
    lines.append(f"| **total** | | {total:.2f} | |")
    lines += ["", machine()]
    text = "\n".join(lines)
    print(text)
    write_markdown(args.markdown, text)


if __name__ == "__main__":
    main()
