"""Families of solutions: follow a one-parameter family of two-point problems by continuation.

Users sweep end points, horizons and parameters (an inertia, a disc's radius).
:func:`sweep` solves the first member by the default :func:`bhutils.solve`,
then follows every *branch* it knows — the extremal found, and for a basis
that declares its chart every representative of the end configuration (see
:mod:`bhutils.bvp.representatives`) — by continuation: each member is solved
from the previous member's Solution on the same branch (``guess=``, one seed),
which costs a few Newton steps instead of a fresh search.

Along the way it reports

* **folds**: a branch that cannot be continued even with the step halved
  ``max_halvings`` times ends there (a fold of the family, or a singularity of
  the chart);

* **branch switches**: values where the cheapest branch changes — for the
  sphere's reorientation by an angle α about a fixed axis, at α = π the short
  and the long way round exchange roles;
* **new branches**: every ``refresh`` members a fresh default solve is made; an
  extremal cheaper than every tracked branch starts a new branch.

Every representative of the first member whose coarse cost is within
``branch_margin`` of the cheapest starts a branch, and so does every extremal
found by a refresh.

The result is a :class:`Family`: per branch the parameter values, costs and
(optionally) Solutions, the cheapest cost along the family and the events.

Examples
--------
The Heisenberg optimum π|a|/T along a family of heights a:

>>> import numpy as np
>>> from bhutils import examples, kinematic_optimal_control
>>> E = examples.heisenberg()
>>> S = kinematic_optimal_control(E.basis, E.cost)
>>> z = E.basis.q[2]
>>> fam = sweep(S, lambda a: {"T": 1.0, "start": E.start, "end": {**E.end, z: a}}, np.linspace(0.5, 1.5, 5))
>>> bool(np.allclose(fam.best_cost, np.pi * np.linspace(0.5, 1.5, 5), rtol=1e-8))
True
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .bvp import compile as compile_problem
from .bvp import solve
from .bvp.model import TwoPoint
from .bvp.options import SolveOptions
from .bvp.representatives import candidates
from .errors import BHError
from .validation import check_positive_int

__all__ = ["sweep", "Family", "Branch"]


@dataclass
class Branch:
    """One branch of a family: the members solved by continuation along it."""

    label: str
    values: list = field(default_factory=list)
    costs: list = field(default_factory=list)
    ends: list = field(default_factory=list)
    solutions: list = field(default_factory=list)
    ended: str = ""

    def cost_at(self, value) -> float:
        for v, c in zip(self.values, self.costs):
            if v == value:
                return c
        return math.nan


@dataclass
class Family:
    """The result of :func:`sweep`."""

    values: np.ndarray
    branches: list
    best_cost: np.ndarray
    best_branch: list
    folds: list
    switches: list
    new_branches: list
    time: float
    solves: int

    def __repr__(self):
        return (f"Family({len(self.values)} members, {len(self.branches)} branches, folds at "
                f"{[round(f[0], 6) for f in self.folds]}, switches at {[round(s[0], 6) for s in self.switches]})")


def _member(family: Callable, value) -> dict:
    m = family(value)
    if not isinstance(m, dict) or not {"T", "start", "end"} <= set(m):
        raise BHError("family(value) must return a dict with 'T', 'start', 'end' (and optionally 'parameters')")
    return m


def _nearest(cands: list, previous: dict) -> dict:
    keys = list(previous)
    return min(cands, key=lambda e: sum((e[k] - previous[k]) ** 2 for k in keys if k in e))


def sweep(problem, family: Callable, values: Sequence, *, keep_solutions: bool = False, refresh: int = 0,
          max_halvings: int = 4, branch_margin: float = 2.0, options: SolveOptions | None = None,
          **solve_options) -> Family:
    """Follow the family ``value ↦ family(value)`` (a dict with T, start, end and optionally parameters).

    Parameters
    ----------
    problem : FirstOrderSystem or CompiledProblem
    family : callable
        value ↦ {"T": …, "start": {…}, "end": {…}, "parameters": {…}}.
    values : sequence of float
        The family's parameter values, in the order to follow.
    keep_solutions : bool
        Keep every member's Solution on its branch (memory grows with the family).
    refresh : int
        Every ``refresh`` members (0: only at the first) make a fresh default
        solve, to find branches that continuation cannot reach.
    max_halvings : int
        How often a failed continuation step is halved before the branch is declared ended (a fold).
    branch_margin : float
        Representatives of the first member whose coarse cost is within this factor of the cheapest are
        followed as branches of their own (a family can make a costlier one the cheapest).
    **solve_options
        Passed to every :func:`bhutils.solve` call (``tol``, ``segments``, …).
    """
    t0 = time.perf_counter()
    values = np.asarray(list(values), dtype=float)
    if values.ndim != 1 or len(values) < 1 or not np.all(np.isfinite(values)):
        raise BHError("values must be a non-empty sequence of finite numbers")
    check_positive_int(max_halvings + 1, "max_halvings + 1")
    if refresh:
        check_positive_int(refresh, "refresh")
    opts = SolveOptions.from_call(options, **solve_options)
    quiet = {**solve_options, "raise_on_failure": False}
    solves = 0
    m0 = _member(family, values[0])
    cp = compile_problem(problem, m0.get("parameters"))
    first = solve(cp, m0["T"], m0["start"], m0["end"], options=opts, raise_on_failure=False)
    solves += 1
    if not first.converged:
        raise BHError(f"the family's first member (value {values[0]:g}) was not solved: {first.reason}; "
                      "start the sweep where a solution exists, or pass options that solve it")
    branches: list[Branch] = []
    # Branch seeds: the solution found, and (declared charts) every other representative solved in full.
    seeds = [(first.representative["end"] if first.representative else dict(m0["end"]), first)]
    rep = first.representative or {}
    coarse = [c["coarse_cost"] for c in rep.get("candidates", []) if c.get("coarse_cost") is not None]
    for c in rep.get("candidates", []):
        chosen = {k: v for k, v in c["end"].items()} == {str(k): v for k, v in rep["end"].items()}
        if not chosen and c.get("coarse_cost") is not None and c["coarse_cost"] <= branch_margin * min(coarse):
            tp0 = TwoPoint.build(cp, m0["T"], m0["start"], m0["end"])
            end = {k: v for k, v in c["end"].items()}
            sol = solve(cp, m0["T"], m0["start"], end, representatives=False, **quiet)
            solves += 1
            if sol.converged:
                seeds.append(({s: end[str(s)] for s in tp0.end}, sol))
    for end, sol in seeds:
        b = Branch(label=f"branch {len(branches)}")
        b.values.append(float(values[0]))
        b.costs.append(sol.cost)
        b.ends.append({k: float(v) for k, v in (end.items())})
        b.solutions.append(sol)
        branches.append(b)
    folds, new_branches = [], []
    last = {id(b): b.solutions[-1] for b in branches}
    for k in range(1, len(values)):
        v_prev, v = float(values[k - 1]), float(values[k])
        member = _member(family, v)
        for b in branches:
            if b.ended:
                continue
            ok, lam, prev_sol, prev_end, why = False, v_prev, last[id(b)], b.ends[-1], ""
            target, halvings, step = v, 0, v - v_prev
            while True:
                mem = _member(family, target)
                tp = TwoPoint.build(cp, mem["T"], mem["start"], mem["end"])
                end = _nearest(candidates(tp, opts), {s: prev_end[s] for s in prev_end if s in tp.end})
                try:
                    sol = solve(cp, mem["T"], mem["start"], end, guess=prev_sol, starts=1, representatives=False,
                                **quiet)
                except (BHError, ArithmeticError) as exc:  # e.g. Ψ singular at this member's end point
                    sol, why = None, f"{type(exc).__name__}: {exc}"
                solves += 1
                if sol is not None and sol.converged:
                    prev_sol, prev_end, lam = sol, end, target
                    if target == v:
                        ok = True
                        break
                    target = min(v, target + step) if step > 0 else max(v, target + step)
                    continue
                halvings += 1
                if halvings > max_halvings:
                    break
                step /= 2
                target = lam + step
            if ok:
                b.values.append(v)
                b.costs.append(prev_sol.cost)
                b.ends.append({s: float(x) for s, x in prev_end.items()})
                if keep_solutions:
                    b.solutions.append(prev_sol)
                last[id(b)] = prev_sol
            else:
                b.ended = (f"could not be continued past {lam:.6g} (towards {v:.6g}): a fold or a singularity"
                           + (f" ({why})" if sol is None else f" ({sol.reason[:200]})"))
                folds.append((lam, b.label))
        if refresh and k % refresh == 0:
            fresh = solve(cp, member["T"], member["start"], member["end"], options=opts, raise_on_failure=False)
            solves += 1
            live = [b.cost_at(v) for b in branches if not b.ended]
            if fresh.converged and (not live or fresh.cost < min(c for c in live if c == c) * (1 - 1e-7)):
                b = Branch(label=f"branch {len(branches)}", values=[v], costs=[fresh.cost],
                           ends=[{s: float(x) for s, x in (fresh.representative["end"] if fresh.representative
                                                           else member["end"]).items()}],
                           solutions=[fresh])
                branches.append(b)
                last[id(b)] = fresh
                new_branches.append((v, b.label))
    best_cost, best_branch = [], []
    for v in values:
        costs = [(b.cost_at(float(v)), i) for i, b in enumerate(branches)]
        costs = [(c, i) for c, i in costs if c == c]
        c, i = min(costs) if costs else (math.nan, None)
        best_cost.append(c)
        best_branch.append(i)
    switches = [(float(values[k]), best_branch[k - 1], best_branch[k]) for k in range(1, len(values))
                if best_branch[k] != best_branch[k - 1] and best_branch[k] is not None
                and best_branch[k - 1] is not None]
    if not keep_solutions:
        for b in branches:
            b.solutions = b.solutions[:1]
    return Family(values=values, branches=branches, best_cost=np.array(best_cost), best_branch=best_branch,
                  folds=folds, switches=switches, new_branches=new_branches, time=time.perf_counter() - t0,
                  solves=solves)
