"""End conditions that mean a configuration, not a chart point.

When a basis declares angle coordinates (``QuasiBasis(periodic=...)``) or
equivalences of its chart (``equivalences=``, e.g. type-I Euler angles
(ψ, θ, φ) ~ (ψ + π, π − θ, φ + π)), the end point a user gives stands for every
point of the chart that represents the same configuration.  :func:`candidates`
lists those that can matter:

* the images of the end point under the group the equivalences generate;
* for each image and each angle coordinate, the value nearest to its start
  value, and also the nearest on the other side when the nearest is at least
  a quarter period away (e.g. ψ(1) = π and ψ(1) = −π); values a further full
  period away are not considered.

:func:`search` bounds them by cost: each candidate gets one coarse collocation
(the same cheap NLP the seeding uses); only candidates within 30 % of the
cheapest coarse cost are solved in full, and the cheapest verified extremal is
returned.  ``Solution.representative`` records which end point it reached,
the literal one, and what every candidate cost.

The other fixed states (velocities) are kept as given: declare equivalences
only for charts whose free quasi-velocities are intrinsic (a body's angular
velocity) or for problems that start and end at rest.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import replace

import numpy as np
import sympy as sp

from .model import TwoPoint
from .search import flag_cheaper_edge

__all__ = ["candidates", "search", "COARSE_MARGIN"]

#: Candidates whose coarse collocation cost exceeds the cheapest by more than this are not solved in full.
COARSE_MARGIN = 0.30


def _declared(tp) -> bool:
    basis = tp.system.basis
    return basis is not None and bool(getattr(basis, "periodic", None) or getattr(basis, "equivalences", ()))


def candidates(tp, opts) -> list[dict]:
    """The end points to try: the literal one first, then the other representatives (see the module docstring)."""
    if opts.representatives is False or not _declared(tp):
        return [dict(tp.end)]
    basis = tp.system.basis
    coords = [c for c in basis.q if c in tp.end]
    point = {c: tp.end[c] for c in coords}
    periods = {c: float(v) for c, v in basis.periodic.items() if c in point}
    images, frontier = [point], [point]
    maps = [{c: sp.lambdify(list(basis.q), e, "math") for c, e in eq.items()} for eq in basis.equivalences]
    while frontier and len(images) < 8:
        nxt = []
        for img in frontier:
            full = [img.get(c, tp.start.get(c, 0.0)) for c in basis.q]
            for m in maps:
                new = dict(img)
                for c, f in m.items():
                    if c in new:
                        new[c] = float(f(*full))
                if not any(_same(new, old, periods) for old in images):
                    images.append(new)
                    nxt.append(new)
        frontier = nxt
    out = [dict(tp.end)]
    for img in images:
        choices = []
        for c in coords:
            v = img[c]
            if c in periods:
                P, s0 = periods[c], tp.start.get(c, 0.0)
                v0 = v - P * round((v - s0) / P)
                v1 = v0 - P if v0 >= s0 else v0 + P
                # The other side only when the nearest is at least a quarter period away: otherwise it is
                # more than three quarters of a turn further in that angle alone.
                choices.append((v0, v1) if abs(v0 - s0) >= P / 4 else (v0,))
            else:
                choices.append((v,))
        for combo in itertools.product(*choices):
            end = dict(tp.end)
            end.update(dict(zip(coords, combo)))
            if not any(all(abs(end[k] - e[k]) <= 1e-9 * (1 + abs(e[k])) for k in end) for e in out):
                out.append(end)
    return out


def _same(a: dict, b: dict, periods: dict) -> bool:
    for c in a:
        d = a[c] - b[c]
        if c in periods:
            d = math.remainder(d, periods[c])
        if abs(d) > 1e-9 * (1 + abs(a[c])):
            return False
    return True


def _coarse_cost(tp, end, opts, memo=None):
    """One coarse collocation start to ``end``: the NLP's cost, or None.

    It is start 0 of the candidate's seeding multistart, solved as the seeding solves it
    (``details``), so that with the call's ``memo`` the seeding does not solve it again.
    """
    from .seeding import SEED_MAX_ITER, collocate

    try:
        sols = collocate(replace(tp, end=end), intervals=opts.collocation_intervals, tol=opts.collocation_tol,
                         seed=opts.seed, max_iter=SEED_MAX_ITER, details=True, memo=memo)
    except Exception:  # noqa: BLE001 - a candidate that cannot be transcribed is simply solved in full
        return None
    return sols[0].attempt_cost if sols and sols[0] is not None else None


def _det_sign(tp, point: dict):
    """The sign of det Ψ at a point (0 when singular or not computable)."""
    basis = tp.system.basis
    try:
        values = {**{k: v for k, v in tp.cp.parameters.items()}, **{c: point.get(c, tp.start.get(c, 0.0))
                                                                    for c in basis.q}}
        d = float(sp.sympify(basis.det_Psi).subs(values))
    except (TypeError, ValueError, AttributeError):
        return 0
    return 0 if not math.isfinite(d) or abs(d) < 1e-12 else (1 if d > 0 else -1)


def search(tp, ends: list, solve_one, opts, memo=None):
    """Solve for every candidate end point worth it; the cheapest verified Solution, with the record.

    ``memo`` is the call's (see :func:`.seeding.collocate`): the candidates' coarse costs are
    the first starts of their seeding multistarts.

    A candidate where det Ψ has the other sign than at the start is not tried: every path
    to it crosses det Ψ = 0, a singularity of the chart, where the equations do not hold
    (e.g. the type-I Euler angles' θ = ±π/2 between θ = 0 and θ = −3π/4).
    """
    t0 = time.perf_counter()
    s0 = _det_sign(tp, tp.start)
    crossing = [i != 0 and s0 != 0 and _det_sign(tp, e) == -s0 for i, e in enumerate(ends)]
    coarse = [None if crossing[i] else _coarse_cost(tp, e, opts, memo) for i, e in enumerate(ends)]
    finite = [c for c in coarse if c is not None]
    bound = min(finite) * (1 + COARSE_MARGIN) + 1e-9 if finite else math.inf
    order = sorted(range(len(ends)), key=lambda i: (coarse[i] is None, coarse[i] if coarse[i] is not None else 0))
    record, solved, best = [], {}, None
    for i in order:
        entry = {"end": {str(k): v for k, v in ends[i].items()}, "coarse_cost": coarse[i], "literal": i == 0}
        record.append(entry)
        if crossing[i]:
            entry.update(cost=None, converged=False,
                         note="not solved: det Ψ changes sign on the way, every path crosses a chart singularity")
            continue
        if coarse[i] is not None and coarse[i] > bound and i != 0:
            entry.update(cost=None, converged=False, note=f"not solved: coarse cost above the bound {bound:.6g}")
            continue
        try:
            sol = solve_one(TwoPoint.build(tp.cp, tp.T, tp.start, ends[i]))
        except (ValueError, ArithmeticError) as exc:  # e.g. Ψ singular at this representative
            entry.update(cost=None, converged=False, note=f"{type(exc).__name__}: {exc}")
            continue
        solved[i] = sol
        entry.update(cost=sol.cost if sol.converged else None, converged=sol.converged,
                     note="" if sol.converged else sol.reason)
        if sol.converged and (best is None or sol.cost < solved[best].cost):
            best = i
    if best is None:  # nothing verified: report the literal end point's attempt
        best = 0
        if 0 not in solved:
            solved[0] = solve_one(TwoPoint.build(tp.cp, tp.T, tp.start, ends[0]))
    sol = solved[best]
    # Every representative is the same configuration: an edge motion to any of them is cheaper for it.
    flag_cheaper_edge(sol, *(solved[i] for i in solved if i != best))
    literal = next((e["cost"] for e in record if e["literal"]), None)
    sol.representative = {"end": dict(ends[best]), "literal_end": dict(ends[0]), "is_literal": best == 0,
                          "literal_cost": literal, "candidates": record, "time": time.perf_counter() - t0,
                          "bound": bound}
    return sol


def costs(solution) -> np.ndarray:
    """The costs of every representative solved in full (NaN where not solved or not converged)."""
    rep = solution.representative or {}
    return np.array([c["cost"] if c.get("cost") is not None else np.nan for c in rep.get("candidates", [])])
