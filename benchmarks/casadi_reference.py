"""CasADi reference solutions of the paper's examples by Legendre–Gauss direct collocation.

For each example the original optimal-control problem (not the Boltzmann–Hamel
necessary conditions) is transcribed by :func:`bhutils.direct.solve_direct`:
LG collocation of degree 3 on N uniform intervals, solved by IPOPT.  The
script finds the smallest N whose cost is within ``--rel`` (default 1e-6,
relative) of a converged reference: the analytic optimum π|a|/T for the
Heisenberg system, otherwise the direct cost on a very fine grid (N = 256).

Usage: python benchmarks/casadi_reference.py [--rel 1e-6] [--markdown FILE]
"""

from __future__ import annotations

import argparse
import math

from _common import machine, median_time, paper_examples, write_markdown

FINE_N = 256
MAX_N = 128


def reference_cost(name: str, E) -> tuple[float, str]:
    """The converged reference cost of one example and how it was obtained."""
    from bhutils.direct import direct_converged_cost, solve_direct

    if name.startswith("Heisenberg"):
        a = float(E.end[E.basis.q[2]])
        return math.pi * abs(a) / E.T, r"analytic π\|a\|/T"
    coarse = direct_converged_cost(E, rel_tol=1e-10, intervals=8, max_intervals=FINE_N)
    fine = solve_direct(E, intervals=FINE_N, guess=coarse)
    return fine.cost, f"LG3, N = {FINE_N}"


def smallest_grid(E, ref: float, rel: float = 1e-6, max_n: int = MAX_N):
    """The smallest N (scanning 2, 3, …) whose converged LG3 cost is within ``rel`` of ``ref``."""
    from bhutils import ConvergenceError
    from bhutils.direct import solve_direct

    for N in range(2, max_n + 1):
        try:
            sol = solve_direct(E, intervals=N)
        except ConvergenceError:
            continue
        if abs(sol.cost - ref) <= rel * abs(ref):
            return N, sol
    raise RuntimeError(f"no N ≤ {max_n} reached relative cost error {rel:g}")


def reference_table(rel: float = 1e-6, runs: int = 5):
    """Rows (name, N, median time, cost, reference cost, reference kind, relative error)."""
    from bhutils.direct import solve_direct

    rows = []
    for name, (E, _kind) in paper_examples().items():
        ref, how = reference_cost(name, E)
        N, sol = smallest_grid(E, ref, rel)
        t, sol = median_time(lambda: solve_direct(E, intervals=N), runs=runs)
        rows.append((name, N, t, sol.cost, ref, how, abs(sol.cost - ref) / abs(ref)))
    return rows


def markdown(rows, rel) -> str:
    lines = [f"### CasADi LG3 direct collocation + IPOPT: smallest N with relative cost error ≤ {rel:g}", "",
             "| example | N | time (s, median) | cost | reference | reference from | rel. error |",
             "|---|---:|---:|---:|---:|---|---:|"]
    for name, N, t, c, ref, how, err in rows:
        lines.append(f"| {name} | {N} | {t:.4f} | {c:.10f} | {ref:.10f} | {how} | {err:.1e} |")
    lines += ["", machine()]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rel", type=float, default=1e-6)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--markdown", metavar="FILE")
    args = ap.parse_args(argv)
    text = markdown(reference_table(args.rel, args.runs), args.rel)
    print(text)
    write_markdown(args.markdown, text)


if __name__ == "__main__":
    main()
