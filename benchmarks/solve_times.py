"""Solve times of bhutils' default indirect solver against the CasADi LG3 reference, side by side.

For each paper example: the Boltzmann–Hamel optimal-control system
(``kinematic_optimal_control`` / ``dynamic_optimal_control``) is solved with the
default ``bhutils.solve(system, T, start, end, parameters=...)``; the original
problem is solved by LG degree-3 direct collocation + IPOPT on the grid N that
``casadi_reference.py`` finds (relative cost error ≤ 1e-6).  Each side gets
one warm-up call, then the median of ``--runs`` (≥ 5 by default) timed calls,
in one process.

Usage: python benchmarks/solve_times.py [--runs 5] [--markdown FILE]
"""

from __future__ import annotations

import argparse
import importlib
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

    from bhutils.direct import solve_direct

    solve = indirect_solver()
    rows, notes = [], []
    if solve is None:
        notes.append("The indirect side (bhutils.solve / bhutils.bvp.solve) is unavailable: only CasADi is timed.")
    for name, (E, kind) in paper_examples().items():
        ref, _how = reference_cost(name, E)
        N, _ = smallest_grid(E, ref)
        t_c, s_c = median_time(lambda: solve_direct(E, intervals=N), runs=runs)
        t_i = c_i = None
        if solve is not None:
            try:
                system = optimal_system(E, kind)
                t_i, s_i = median_time(
                    lambda: solve(system, E.T, E.start, E.end, parameters=dict(E.values) or None), runs=runs)
                c_i = s_i.cost
            except Exception as exc:  # report, keep timing the rest
                notes.append(f"{name}: indirect solve failed: {type(exc).__name__}: {exc}")
                traceback.print_exc()
        rows.append((name, t_i, c_i, N, t_c, s_c.cost))
    return rows, notes


def markdown(rows, notes, runs) -> str:
    def f(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    lines = [f"### Solve times: bhutils indirect vs CasADi LG3 direct collocation (median of {runs} runs)", "",
             "| example | bhutils indirect time (s) | cost | CasADi LG3 N | CasADi time (s) | cost | "
             "ratio (bhutils/CasADi) | \\|Δcost\\|/cost |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, t_i, c_i, N, t_c, c_c in rows:
        ratio = None if t_i is None else t_i / t_c
        rel = None if c_i is None else abs(c_i - c_c) / abs(c_c)
        lines.append(f"| {name} | {f(t_i, '.4f')} | {f(c_i, '.10f')} | {N} | {t_c:.4f} | {c_c:.10f} | "
                     f"{f(ratio, '.2f')} | {f(rel, '.1e')} |")
    lines += [""] + [f"- {n}" for n in notes] + ([""] if notes else []) + [machine()]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--markdown", metavar="FILE")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error("--runs must be ≥ 1")
    rows, notes = table(args.runs)
    text = markdown(rows, notes, args.runs)
    print(text)
    write_markdown(args.markdown, text)


if __name__ == "__main__":
    main()
