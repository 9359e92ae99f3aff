"""A family of solutions: ``bhutils.sweep`` against CasADi re-solving each member from scratch.

The family is the paper's sphere reorientation turned by an angle α about the
fixed axis n of the paper's end attitude R₁ (α = 2.9045 there), rest to rest in
T = 1: R(1) = exp(α n^).  The exact minimum over paths to the attitude is
6 min(α, 2π − α)², so the short and the long way round exchange roles at α = π,
where the family has a branch switch.

* **bhutils**: one :func:`bhutils.sweep` over all members (each member is solved
  from the previous member's Solution on every tracked branch; the chart's
  representatives are followed as branches), after one untimed warm-up sweep.
* **CasADi**: the strongest direct baseline of ``opti_baseline.py`` (LG3 on its
  smallest 1e-6 grid, fatrop, built once with the end points as parameters),
  re-solving every member from its default guess at the principal Euler angles of
  R(1), the end point a user would type (θ ∈ [−π/2, π/2]).  Also warmed up.

Both sides are timed as CPU time (process_time) in one process.  The table
reports each member's exact cost, the sweep's cheapest branch and the baseline's
cost; the baseline solves the chart point it is given and so can miss the
attitude's minimum, which the "baseline / exact" column shows.

Usage: python benchmarks/family.py [--members 12] [--markdown FILE]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from _common import machine, write_markdown


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=12)
    ap.add_argument("--markdown", metavar="FILE")
    args = ap.parse_args(argv)

    from opti_baseline import build

    from bhutils import dynamic_optimal_control, examples, sweep
    from bhutils.attitude import axis_angle, axis_angle_matrix, euler_angles, euler_matrix

    E = examples.rigid_body(inertia=(1, 1, 1))
    S = dynamic_optimal_control(E.basis, E.lagrangian, E.cost)
    _, axis = axis_angle(euler_matrix(math.pi, -math.pi / 4, math.pi / 5))
    ps, th, ph = E.basis.q
    alphas = np.linspace(2.8, 3.5, args.members)

    def member(alpha):
        e = euler_angles(axis_angle_matrix(alpha, axis))
        return {"T": 1.0, "start": E.start, "end": {**E.end, ps: e[0], th: e[1], ph: e[2]}}

    exact = np.minimum(6 * alphas**2, 6 * (2 * math.pi - alphas) ** 2)

    sweep(S, member, alphas[:2])  # warm-up: compilation and caches
    c0 = time.process_time()
    fam = sweep(S, member, alphas)
    t_sweep = time.process_time() - c0

    base = build("sphere")
    ends = [tuple(euler_angles(axis_angle_matrix(a, axis))) + (0.0, 0.0, 0.0) for a in alphas]
    start = (0.0,) * 6
    base.solve(start, ends[0])  # warm-up
    c0 = time.process_time()
    results = [base.solve(start, e) for e in ends]
    t_casadi = time.process_time() - c0

    rows = []
    for a, ex, best, (cost, _, ok) in zip(alphas, exact, fam.best_cost, results):
        rows.append((a, ex, best, abs(best - ex) / ex, cost if ok else float("nan"), cost / ex if ok else float("nan")))
    lines = [machine(), "",
             f"Sphere family, {len(alphas)} members α ∈ [{alphas[0]:.2f}, {alphas[-1]:.2f}]: "
             f"bhutils.sweep {t_sweep:.3f} s CPU ({fam.solves} solves), CasADi from scratch {t_casadi:.3f} s CPU; "
             f"ratio {t_sweep / t_casadi:.2f}. Branch switches at α = "
             + (", ".join(f"{s[0]:.3f}" for s in fam.switches) or "none") + "; folds: "
             + (", ".join(f"{f[0]:.3f}" for f in fam.folds) or "none") + ".", "",
             "| α | exact 6·min(α, 2π−α)² | sweep (cheapest branch) | sweep rel. error | CasADi from scratch | CasADi / exact |",
             "|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {a:.3f} | {ex:.8f} | {b:.8f} | {r:.1e} | {c:.8f} | {q:.4f} |" for a, ex, b, r, c, q in rows]
    text = "\n".join(lines)
    print(text)
    if args.markdown:
        write_markdown(args.markdown, text)
    worst = max(r[3] for r in rows)
    assert worst < 1e-7, f"the sweep misses the exact family by {worst:.1e}"


if __name__ == "__main__":
    main()
