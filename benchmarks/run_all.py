"""Run every benchmark script in benchmarks/ and print all their tables (`make bench`).

Each script runs in its own process (so timings do not share caches); the
known ones first, in this order, then any other ``benchmarks/*.py`` (files
starting with ``_`` are helpers).  ``casadi_reference.py`` is skipped by
default because ``solve_times.py`` recomputes its grids; ``--all`` runs it too.

Usage: python benchmarks/run_all.py [--all] [--skip NAME ...] [--markdown FILE]
"""

from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ORDER = ["solve_times.py", "formulations.py", "chapter_times.py", "book_build_time.py"]
DEFAULT_SKIP = {"casadi_reference.py"}


def scripts(run_everything: bool, skip: set[str]) -> list[str]:
    present = {os.path.basename(p) for p in glob.glob(os.path.join(HERE, "*.py"))}
    present -= {"run_all.py"}
    present = {p for p in present if not p.startswith("_")}
    if not run_everything:
        present -= DEFAULT_SKIP
    present -= skip
    return [s for s in ORDER if s in present] + sorted(present - set(ORDER))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--all", action="store_true", help="also run casadi_reference.py")
    ap.add_argument("--skip", nargs="*", default=[], help="script names to leave out")
    ap.add_argument("--markdown", metavar="FILE", help="write all tables to FILE")
    args = ap.parse_args(argv)
    outputs, failed = [], []
    for name in scripts(args.all, set(args.skip)):
        print(f"== {name}", flush=True)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, os.path.join(HERE, name)], cwd=os.path.dirname(HERE),
                              capture_output=True, text=True)
        took = time.perf_counter() - t0
        if proc.returncode:
            failed.append(name)
            sys.stderr.write(proc.stderr)
        print(f"   ({took:.1f} s, exit {proc.returncode})", flush=True)
        outputs.append(proc.stdout.strip())
    text = "\n\n".join(o for o in outputs if o)
    print("\n" + text)
    if args.markdown:
        with open(args.markdown, "w") as fh:
            fh.write(text + "\n")
    if failed:
        print(f"\nfailed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
