"""Where the default ``solve``'s time goes, stage by stage, on the rows of ``solve_times.py``.

Issue 16 asks the README's solve-time table to say where the time goes.  For each
problem of ``opti_baseline.PROBLEMS`` this script makes one warm-up call, then times
the default ``solve`` on ``--runs`` moved end points (``opti_baseline.moved_endpoints``,
the solve-time table's), and attributes the wall time of each call to the stages it
spends it in, by timing the functions that carry them:

* seeding collocations: ``bhutils.direct.collocation_starts`` (the coarse multistart,
  the representatives' coarse costs, the finer collocations of the seeds, the bars
  of a reseeded search and the rescue's direct multistarts);
* edge probes: ``bhutils.direct.collocation_edge_probes``;
* Newton: ``bhutils.bvp.search.refine`` (Newton with continuation and mesh
  refinement, for every seed);
* solutions and verification: ``bhutils.bvp.search.build_solution`` (the
  Solution of an attempt, with the re-integration check of the one returned);
* the rest: everything else (the driver, the search's bookkeeping, the checks of the
  inputs).

Nested calls are not counted twice: a stage's time excludes the time of any other
stage it calls.  Times are medians over the runs, in milliseconds.

Usage::

    python benchmarks/solve_profile.py [--runs 3] [--only KEY ...] [--markdown FILE]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import defaultdict

import _common  # noqa: F401 - makes src/ importable
import opti_baseline as ob
import solve_times

STAGES = ("seeding collocations", "edge probes", "Newton", "solutions and verification")


def _instrument():
    """Wrap the stage functions; returns the accumulator {stage: seconds} the wrappers add to."""
    from bhutils import direct
    from bhutils.bvp import search

    acc = defaultdict(float)
    stack: list = []

    def wrap(module, name, stage):
        fn = getattr(module, name)

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            stack.append(0.0)
            try:
                return fn(*args, **kwargs)
            finally:
                inner = stack.pop()
                spent = time.perf_counter() - t0
                acc[stage] += spent - inner
                if stack:
                    stack[-1] += spent

        setattr(module, name, timed)

    wrap(direct, "collocation_starts", STAGES[0])
    wrap(direct, "collocation_edge_probes", STAGES[1])
    wrap(search, "refine", STAGES[2])
    wrap(search, "build_solution", STAGES[3])
    return acc


def profile(key: str, runs: int, acc) -> dict:
    """Median stage times (ms) of the default solve on ``runs`` moved end points of one problem."""
    import bhutils

    p = ob.PROBLEMS[key]
    st = solve_times.setup(key)
    s, e = st.ends(p.start, p.end)
    bhutils.solve(st.system, p.T, s, e, parameters=st.parameters or None)  # compile, warm the caches
    per = defaultdict(list)
    for a, b in ob.moved_endpoints(key, runs, seed=0, moves="problem"):
        s, e = st.ends(a, b)
        acc.clear()
        t0 = time.perf_counter()
        bhutils.solve(st.system, p.T, s, e, parameters=st.parameters or None)
        total = time.perf_counter() - t0
        for stage in STAGES:
            per[stage].append(1e3 * acc[stage])
        per["rest"].append(1e3 * (total - sum(acc[stage] for stage in STAGES)))
        per["total"].append(1e3 * total)
    return {"title": p.title, **{k: statistics.median(v) for k, v in per.items()}}


def markdown(rows, runs: int) -> str:
    cols = list(STAGES) + ["rest"]
    lines = [f"### Where the default `solve`'s time goes (median of {runs} moved end points, wall ms)", "",
             "| problem | total (ms) | " + " | ".join(f"{c} (ms, share)" for c in cols) + " |",
             "|---|---:|" + "---:|" * len(cols)]
    for r in rows:
        cells = [f"{r[c]:.1f} ({100 * r[c] / r['total']:.0f} %)" for c in cols]
        lines.append(f"| {r['title']} | {r['total']:.1f} | " + " | ".join(cells) + " |")
    lines += ["", "Stages: see `benchmarks/solve_profile.py` (a stage's time excludes the stages it calls).", "",
              _common.machine_description(), ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--only", nargs="*", default=None, help="problem keys (default: all of opti_baseline.PROBLEMS)")
    ap.add_argument("--markdown", metavar="FILE")
    args = ap.parse_args(argv)
    acc = _instrument()
    keys = args.only or list(ob.PROBLEMS)
    rows = []
    for key in keys:
        print(f"-- {key}", file=sys.stderr, flush=True)
        rows.append(profile(key, args.runs, acc))
    text = markdown(rows, args.runs)
    print(text)
    if args.markdown:
        with open(args.markdown, "w", encoding="utf-8") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
