"""Equation counts and solver behaviour of the minimal (Boltzmann–Hamel) forms vs the classical ones.

The larger-scale version of chapters/05-minimal-forms.md.  For every example of the
paper it builds the Boltzmann–Hamel system and the classical multiplier form (and,
for kinematic problems, Pontryagin's principle in ordinary coordinates), asserts the
equation counts (2n + m / 2n / 2n kinematic, 4n + m / 4n − 2m dynamic) and times the
symbolic derivations.  For the kinematic examples it then solves every form with
scipy's solve_bvp (same tolerance, initial mesh and node limit, analytic Jacobians)
from the same seeded random guesses, mapped consistently between the forms
(same q path; u^I = Ψ^I q̇ ↔ q̇ = Φ_I u^I; same μ; p = Ψᵀ(μ, ∂C/∂u)), and
reports the fraction of starts converging to a verified extremal, median CPU time,
final mesh and Newton iterations.  Times are reported, never asserted.

Usage: python benchmarks/formulations.py [--starts N] [--markdown FILE] [--no-rigid-classical]
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import machine, write_markdown  # noqa: E402

import numpy as np  # noqa: E402

from bhutils import examples  # noqa: E402
from bhutils.compare import MAX_NODES, NODES, TOL, FormulationComparison as Comparison, timed  # noqa: E402
from bhutils.classical import dynamic_classical, kinematic_lagrange_multipliers, kinematic_pmp  # noqa: E402
from bhutils.optimal import dynamic_optimal_control, kinematic_optimal_control  # noqa: E402


FORMS = ("BH", "LM", "PMP")
FORM_NAMES = {"BH": "Boltzmann–Hamel", "LM": "Lagrange multipliers", "PMP": "Pontryagin"}


def table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=20, help="random starts per kinematic example (default 20)")
    ap.add_argument("--markdown", metavar="FILE", help="also write the tables to FILE")
    ap.add_argument("--no-rigid-classical", action="store_true",
                    help="skip building the rigid body's Euler–Poisson form (its derivation takes a few seconds)")
    args = ap.parse_args(argv)

    kinematic = {"Heisenberg": examples.heisenberg(), "vertical disc": examples.vertical_disc(),
                 "falling disc": examples.falling_disc()}
    dynamic = {"vertical disc (torques)": examples.vertical_disc(dynamic=True),
               "rigid sphere": examples.rigid_body(),
               "asymmetric body (1, 2, 3)": examples.rigid_body(inertia=(1, 2, 3))}

    count_rows, built = [], {}
    for name, ex in kinematic.items():
        B, n, m = ex.basis, ex.basis.n, ex.basis.m
        S, t = {}, {}
        for key, fn in (("BH", kinematic_optimal_control), ("LM", kinematic_lagrange_multipliers),
                        ("PMP", kinematic_pmp)):
            S[key], t[key] = timed(fn, B, ex.cost)
        assert S["LM"].count == S["LM"].size == 2 * n + m
        assert S["PMP"].count == S["PMP"].size == 2 * n
        assert S["BH"].count == S["BH"].size == 2 * n
        built[name] = S
        count_rows.append((name, "kinematic", n, m, S["LM"].count, S["PMP"].count, S["BH"].count,
                           S["LM"].count - S["BH"].count, f"{t['LM']:.2f} / {t['PMP']:.2f} / {t['BH']:.2f}"))
    for name, ex in dynamic.items():
        B, n, m = ex.basis, ex.basis.n, ex.basis.m
        bh, tb = timed(dynamic_optimal_control, B, ex.lagrangian, ex.cost)
        assert bh.count == bh.size == 4 * n - 2 * m
        if args.no_rigid_classical and m == 0:
            cl, tc, lm = None, float("nan"), f"{4 * n + m} (derived)"
        else:
            cl, tc = timed(dynamic_classical, B, ex.lagrangian, ex.cost)
            assert cl.count == cl.size == 4 * n + m
            lm = cl.count
        count_rows.append((name, "dynamic", n, m, lm, f"{4 * n - 2 * m} on (q, u), derived", bh.count,
                           (4 * n + m) - bh.count, f"{tc:.2f} / – / {tb:.2f}"))
        print(f"built {name}", file=sys.stderr, flush=True)

    header = ("example", "problem", "n", "m", "multipliers (2n+m / 4n+m)", "Pontryagin", "Boltzmann–Hamel",
              "saving", "derivation CPU s (mult. / PMP / BH)")
    parts = ["## Minimal vs classical formulations", machine(), "### Equation counts (asserted)",
             table(header, count_rows)]

    rows = []
    for name, ex in kinematic.items():
        c = Comparison(ex, built[name])
        res = {k: [] for k in FORMS}
        for seed in range(args.starts):
            g = c.guess(1000 + seed)
            for key in FORMS:
                res[key].append(c.solve(key, g[key]))
        # correctness: every converged LM / PMP extremal is a Boltzmann–Hamel extremal with the same cost
        for key in ("LM", "PMP"):
            for y in res[key]:
                if y.converged:
                    back = c.solve("BH", c.to_bh(key, y), t0=y.t)
                    assert back.converged and abs(back.cost - y.cost) <= 1e-6 * (1 + abs(y.cost)), (name, key)
        for key in FORMS:
            sols = res[key]
            ok = [s for s in sols if s.converged]
            med = lambda v: float(np.median(v)) if len(v) else float("nan")  # noqa: E731
            rows.append((name, FORM_NAMES[key], c.systems[key].size, f"{len(ok)}/{len(sols)}",
                         f"{med([s.info['cpu'] for s in sols]):.3f}",
                         f"{med([s.info['cpu'] for s in ok]):.3f}",
                         f"{med([s.info['mesh_nodes'] for s in ok]):.0f}",
                         f"{med([s.info['iterations'] for s in ok]):.1f}",
                         ", ".join(f"{v:.6f}" for v in sorted({round(s.cost, 6) for s in ok}))))
        print(f"solved {name}", file=sys.stderr, flush=True)
    header = ("example", "form", "states", "verified / starts", "median CPU per start [s]",
              "median CPU, converged [s]", "median final mesh", "median iterations", "costs found")
    parts += [f"### Kinematic problems, solve_bvp (tol {TOL:g}, {NODES} initial nodes, ≤ {MAX_NODES} nodes), "
              f"{args.starts} seeded random starts each", table(header, rows)]
    text = "\n\n".join(parts)
    print(text)
    write_markdown(args.markdown, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
