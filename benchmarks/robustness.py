"""Does the default ``solve`` find the minimum on end points it has never seen?

For each system, ``--draws`` end points are drawn at random (seeded, from the
ranges in :data:`SYSTEMS`).  For each, the default ``bhutils.solve(S, T,
start, end)`` is compared with the best of a 12-start direct multistart
(LG3 collocation, ``bhutils.direct.solve_direct`` with ``starts=12``) and of
the collocations started from the paths of the edge probes
(``bhutils.direct.collocation_edge_probes``: through points on the chart's
margin, which random starts do not reach), each refined by doubling the grid
until its cost settles to 1e-10 (``direct_converged_cost``, at most 256
intervals).  A refined solution whose polynomial still crosses the chart's edge
between its collocation points is discarded.  Every direct solve keeps the motion
inside the chart (``chart=True``: det Ψ and the denominators of Ψ and Φ keep their
start's signs, with a margin of 1 % of their end values): a collocation may otherwise cross det Ψ = 0 between
its points (the falling disc "through flat"), which the dynamics q̇ = Φ u do
not allow.  A reference pressed against that margin is counted in the column
"reference at the chart's edge": the infimum inside the chart is then not attained,
and the default must say so (flag ``cheaper-at-singularity``).  For a system that declares its angles the
default solves the configuration (it searches the end point's representatives);
the reference is then the better of the direct multistarts to the literal end
point and to the representative the default returned.  A draw is a *hit* when the default cost
equals that reference to 1e-6 (relative), a *miss* when it is higher (the
Solution must then carry a flag, which is reported), *better* when it is
lower (the direct multistart missed the minimum), and a *failure* when the
default raised or returned an unverified result.

Usage: python benchmarks/robustness.py [--draws 20] [--systems "a; b"] [--markdown FILE] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
from _common import machine, write_markdown

PI = math.pi


def _ranges_paper():
    return {
        "Heisenberg": (lambda X: X.heisenberg(), {"x": (-1, 1), "y": (-1, 1), "z": (-1.5, 1.5)}),
        "vertical disc": (lambda X: X.vertical_disc(),
                          {"x": (-1.5, 1.5), "y": (-1.5, 1.5), "theta": (-PI, PI), "phi": (-PI / 2, PI / 2)}),
        "falling disc": (lambda X: X.falling_disc(),
                         {"phi": (-PI / 2, PI / 2), "theta": (PI / 2 - 0.4, PI / 2 + 0.4), "psi": (-PI, PI),
                          "x": (-1.5, 1.5), "y": (-1.5, 1.5)}),
        "vertical disc, dynamic": (lambda X: X.vertical_disc(dynamic=True),
                                   {"x": (-1, 1), "y": (-1, 1), "theta": (-PI / 2, PI / 2), "phi": (-PI / 2, PI / 2)}),
        "rigid sphere": (lambda X: X.rigid_body(inertia=(1, 1, 1)),
                         {"psi": (-PI / 2, PI / 2), "theta": (-1.0, 1.0), "phi": (-PI / 2, PI / 2)}),
        "rigid body (1, 2, 3)": (lambda X: X.rigid_body(inertia=(1, 2, 3)),
                                 {"psi": (-PI / 2, PI / 2), "theta": (-1.0, 1.0), "phi": (-PI / 2, PI / 2)}),
    }


def _ranges_beyond():
    return {
        "car": (lambda X: X.car(), {"x": (-1, 1), "y": (-1, 1), "theta": (-PI / 2, PI / 2), "phi": (-0.5, 0.5)}),
        "plate–ball": (lambda X: X.plate_ball(),
                       {"x": (-1, 1), "y": (-1, 1), "psi": (-1, 1), "theta": (-0.5, 0.5), "phi": (-0.5, 0.5)}),
        "Chaplygin sleigh": (lambda X: X.chaplygin_sleigh(), {"x": (-1, 1), "y": (-1, 1), "theta": (-PI / 2, PI / 2)}),
        "Martinet (α = 0.5)": (lambda X: X.martinet(alpha=0.5), {"x": (-1, 1), "y": (-1, 1), "z": (-0.3, 0.3)}),
    }


#: name → (Example builder, {coordinate name: (low, high)} of the end point; the start is the Example's).
SYSTEMS = {**_ranges_paper(), **_ranges_beyond()}


def system_of(E):
    from bhutils import dynamic_optimal_control, kinematic_optimal_control

    if E.lagrangian is not None and E.cost is not None and set(E.cost.free_symbols) & set(E.basis.Q):
        return dynamic_optimal_control(E.basis, E.lagrangian, E.cost, parameters=list(E.values))
    return kinematic_optimal_control(E.basis, E.cost)


def reference(S, E, end):
    """(cost, at the chart's edge): the best of a 12-start LG3 multistart on 16 intervals kept inside
    the chart, and of the collocations started from the edge probes' paths, each refined until the
    cost settles to 1e-10 (at most 256 intervals); None if nothing converged.  A refined solution
    whose polynomial crosses the chart's edge between its points (``info["chart_crossed"]``) is no
    motion of the chart and is not used."""
    from bhutils.bvp.seeding import on_boundary
    from bhutils.direct import collocation_edge_probes, direct_converged_cost, solve_direct

    values = E.values or None
    best = solve_direct(S, E.T, E.start, end, parameters=values, intervals=16, starts=12, seed=1,
                        raise_on_failure=False, chart=True)
    starts = [best] if best.solver_success else []
    # The random starts stay near the straight path; the probes' paths visit the chart's edge.
    starts += [p for _, p in collocation_edge_probes(S, E.T, E.start, end, parameters=values, intervals=16,
                                                      tol=1e-10) if p is not None]
    refined = []
    for g in starts:
        # A motion pressed against the chart's margin converges slowly in N (an active path constraint):
        # 256 intervals bound the reference's cost there.
        fine = direct_converged_cost(S, E.T, E.start, end, parameters=values, rel_tol=1e-10, intervals=32,
                                     max_intervals=256, guess=g, raise_on_failure=False, chart=True)
        if fine.solver_success and not fine.info.get("chart_crossed"):
            refined.append(fine)
    if not refined:
        return None
    sol = min(refined, key=lambda f: f.attempt_cost)
    return sol.attempt_cost, on_boundary(sol)


def run(names, draws: int, seed: int = 2026, systems=None):
    """The sweep over ``names`` of ``systems`` (default :data:`SYSTEMS`; ranges None: every coordinate
    in (−1, 1)): the table's rows and one record per draw."""
    from bhutils import examples as X
    from bhutils import solve

    systems = SYSTEMS if systems is None else systems
    rows, records = [], []
    for name in names:
        make, ranges = systems[name]
        E = make(X)
        if ranges is None:
            ranges = {str(q): (-1, 1) for q in E.basis.q}
        S = system_of(E)
        solve(S, E.T, E.start, E.end, parameters=E.values or None, raise_on_failure=False)  # compile once
        rng = np.random.default_rng([seed, sum(map(ord, name))])
        counts = {"hit": 0, "miss": 0, "better": 0, "failure": 0, "no reference": 0, "edge": 0}
        flagged_misses = 0
        times = []
        for d in range(draws):
            end = dict(E.end)
            for q in E.basis.q:
                lo, hi = ranges[str(q)]
                end[q] = float(rng.uniform(lo, hi))
            t0 = time.perf_counter()
            try:
                sol = solve(S, E.T, E.start, end, parameters=E.values or None, raise_on_failure=False)
            except Exception as exc:  # noqa: BLE001 - a benchmark records every failure
                sol, err = None, f"{type(exc).__name__}: {exc}"
            times.append(time.perf_counter() - t0)
            # For a declared chart the problem is the configuration: the reference is the best direct
            # multistart over the literal end point and the representative the default returned.
            ends = [end]
            rep = getattr(sol, "representative", None) if sol is not None else None
            if rep and not rep["is_literal"]:
                ends.append({**end, **rep["end"]})
            refs = [r for r in (reference(S, E, e) for e in ends) if r is not None]
            ref, edge = min(refs) if refs else (None, False)
            counts["edge"] += bool(edge)
            rec = {"system": name, "draw": d, "end": {str(k): v for k, v in end.items()}, "reference": ref,
                   "reference_at_edge": bool(edge), "representatives_checked": len(ends)}
            if sol is None or not sol.converged:
                verdict = "failure"
                rec["reason"] = err if sol is None else sol.reason
            elif ref is None:
                verdict = "no reference"
            else:
                rel = (sol.cost - ref) / abs(ref)
                rec["relative"] = rel
                verdict = "hit" if abs(rel) <= 1e-6 else ("miss" if rel > 0 else "better")
                if verdict == "miss" and sol.flags:
                    flagged_misses += 1
            if sol is not None:
                rec.update(cost=sol.cost if sol.converged else None, flags=list(sol.flags))
            rec["verdict"], rec["time"] = verdict, times[-1]
            counts[verdict] += 1
            print(f"{name} draw {d}: {verdict} (cost {rec.get('cost')}, reference {ref})", file=sys.stderr, flush=True)
            records.append(rec)
        ok = counts["hit"] + counts["better"]
        rows.append((name, draws, counts, flagged_misses, ok / draws, float(np.median(times))))
    return rows, records


HEADING = ("### Robustness: the default `solve` against a 12-start fine direct multistart (and the edge-probe "
           "starts), random end points")


def markdown(rows, heading: str = HEADING) -> str:
    lines = [heading, "",
             "| system | draws | hits | better than direct | misses (flagged) | failures | no reference | "
             "reference at the chart's edge | success rate | median time (s) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    tot = {"draws": 0, "ok": 0}
    for name, draws, c, flagged, rate, med in rows:
        lines.append(f"| {name} | {draws} | {c['hit']} | {c['better']} | {c['miss']} ({flagged}) | {c['failure']} | "
                     f"{c['no reference']} | {c['edge']} | {100 * rate:.0f} % | {med:.3f} |")
        tot["draws"] += draws
        tot["ok"] += c["hit"] + c["better"]
    if tot["draws"]:
        lines.append(f"| **all** | {tot['draws']} | | | | | | | {100 * tot['ok'] / tot['draws']:.1f} % | |")
    lines += ["", "A hit: equal to the reference to 1e-6 relative; better: lower than the reference by more "
              "(the direct multistart missed the minimum); a miss: higher (flagged: the Solution carried a flag); "
              "a failure: no verified extremal.  Reference at the chart's edge: the best direct motion inside the "
              "chart presses against its edge (see the module docstring).", "", machine()]
    return "\n".join(lines)


def main(argv=None, systems=None, draws: int = 20, description: str = __doc__, heading: str = HEADING):
    """The command line; ``benchmarks/unseen_systems.py`` calls it with its own systems and heading."""
    systems = SYSTEMS if systems is None else systems
    ap = argparse.ArgumentParser(description=description.splitlines()[0])
    ap.add_argument("--draws", type=int, default=draws)
    ap.add_argument("--systems", default=None, help="names separated by ';' (default: all)")
    ap.add_argument("--markdown", metavar="FILE")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    names = list(systems) if args.systems is None else [n.strip() for n in args.systems.split(";") if n.strip()]
    unknown = [n for n in names if n not in systems]
    if unknown:
        ap.error(f"unknown systems {unknown}; known: {'; '.join(systems)}")
    rows, records = run(names, args.draws, systems=systems)
    text = markdown(rows, heading)
    print(text)
    write_markdown(args.markdown, text)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(records, fh, indent=1, default=float)


if __name__ == "__main__":
    main()
