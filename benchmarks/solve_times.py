"""Solve times of bhutils' default indirect solver against the CasADi LG3 reference, side by side.

For each paper example: the Boltzmann–Hamel optimal-control system
(``kinematic_optimal_control`` / ``dynamic_optimal_control``) is solved with the
default ``bhutils.solve(system, T, start, end, parameters=...)``; the original
problem is solved by LG degree-3 direct collocation + IPOPT on the grid N that
``casadi_reference.py`` finds (relative cost error ≤ 1e-6).  Each side gets
one warm-up call, then the median of ``--runs`` (≥ 5 by default) timed calls,
in one process.

The warm-up ("first call") is timed too: for bhutils it includes compiling the
system's native kernels (``bhutils.native``), which is done once per machine,
so the script points ``BHUTILS_CACHE`` at an empty temporary directory unless
it is set; for CasADi it includes building the NLP.  The accuracy column
compares bhutils' cost with the converged reference of ``casadi_reference.py``
(π|a|/T for Heisenberg, LG3 on N = 256 otherwise).

Usage: python benchmarks/solve_times.py [--runs 5] [--markdown FILE]
"""

from __future__ import annotations

import argparse
import importlib
import os
import tempfile
import time
import traceback

from _common import machine, median_time, paper_examples, write_markdown


def indirect_solver():
    """bhutils.solve (or bhutils.bvp.solve), or None if the indirect side is not available."""
    import bhutils

    fn = getattr(bhutils, "solve", None)
    if fn is None:
        try:
            fn = importlib.import_module("bhutils.bvp").solve
        except (ImportError, AttributeError):
            return None
    return fn


def optimal_system(E, kind):
    import bhutils.optimal as opt

    if kind == "kinematic":
        return opt.kinematic_optimal_control(E.basis, E.cost)
    dyn = getattr(opt, "dynamic_optimal_control", None)
    if dyn is None:
        raise RuntimeError("bhutils.optimal.dynamic_optimal_control is not available")
    return dyn(E.basis, E.lagrangian, E.cost)


def table(runs: int = 5):
    from casadi_reference import reference_cost, smallest_grid

    from bhutils.direct import _NLP_CACHE, direct_problem, solve_direct

    solve = indirect_solver()
    rows, notes = [], []
    if solve is None:
        notes.append("The indirect side (bhutils.solve / bhutils.bvp.solve) is unavailable: only CasADi is timed.")
    for name, (E, kind) in paper_examples().items():
        ref, _how = reference_cost(name, E)
        N, _ = smallest_grid(E, ref)
        _NLP_CACHE.pop(direct_problem(E), None)  # so that the first call builds the NLP, as a user's would
        t0 = time.perf_counter()
        solve_direct(E, intervals=N)
        f_c = time.perf_counter() - t0
        t_c, s_c = median_time(lambda: solve_direct(E, intervals=N), runs=runs, warmup=0)
        t_i = c_i = f_i = None
        if solve is not None:
            try:
                system = optimal_system(E, kind)
                call = lambda: solve(system, E.T, E.start, E.end, parameters=dict(E.values) or None)  # noqa: E731
                t0 = time.perf_counter()
                call()
                f_i = time.perf_counter() - t0
                t_i, s_i = median_time(call, runs=runs, warmup=0)
                c_i = s_i.cost
            except Exception as exc:  # report, keep timing the rest
                notes.append(f"{name}: indirect solve failed: {type(exc).__name__}: {exc}")
                traceback.print_exc()
        rows.append((name, t_i, c_i, f_i, N, t_c, s_c.cost, f_c, ref))
    return rows, notes


def markdown(rows, notes, runs) -> str:
    def f(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    lines = [f"### Solve times: bhutils indirect vs CasADi LG3 direct collocation (median of {runs} runs)", "",
             "| example | bhutils time (s) | bhutils cost | its error vs reference | CasADi LG3 N | CasADi time (s) | "
             "CasADi cost | its error vs reference | ratio (bhutils/CasADi) | first call: bhutils / CasADi (s) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, t_i, c_i, f_i, N, t_c, c_c, f_c, ref in rows:
        ratio = None if t_i is None else t_i / t_c
        err_i = None if c_i is None else abs(c_i - ref) / abs(ref)
        err_c = abs(c_c - ref) / abs(ref)
        lines.append(f"| {name} | {f(t_i, '.4f')} | {f(c_i, '.10f')} | {f(err_i, '.1e')} | {N} | {t_c:.4f} | "
                     f"{c_c:.10f} | {err_c:.1e} | {f(ratio, '.2f')} | {f(f_i, '.2f')} / {f_c:.2f} |")
    lines += [""] + [f"- {n}" for n in notes] + ([""] if notes else []) + [machine()]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--markdown", metavar="FILE")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error("--runs must be ≥ 1")
    # An empty kernel cache, so that the first-call column shows the one-time compilation.
    os.environ.setdefault("BHUTILS_CACHE", tempfile.mkdtemp(prefix="bhutils-bench-"))
    rows, notes = table(args.runs)
    text = markdown(rows, notes, args.runs)
    print(text)
    write_markdown(args.markdown, text)


if __name__ == "__main__":
    main()
