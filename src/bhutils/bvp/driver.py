"""The driver: :func:`solve`, a short loop over the stages.

After the search of the end point (or of its chart representatives), the default (no guess,
``starts`` not given) may search again, each time keeping the cheaper verified extremal:

1. **reseed**: a 4× finer seeding grid, when the coarse seeds misjudged the extremals' costs
   by more than :data:`~.search.RESEED_ERROR` (its seeds refined only below the extremal's cost on
   that grid; clearly cheaper ones that fail flag ``cheaper-seed-unresolved``);
2. **widen**: twice the starts, when no second seed confirms the extremal (on the reseeded grid,
   under its rules, if step 1 ran);
3. **rescue**: Newton from a direct multistart's minima, refined on finer and finer grids, when
   every seed failed or a cheaper seed could not be refined (``cheaper-seed-unresolved``);
4. **cross-check**: a suspect extremal (huge, ill-determined multipliers) against a fine
   direct collocation, restarted from it or refused.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import replace

import numpy as np

from ..errors import BHError, ConvergenceError
from ..solution import FLAGS, Check, Solution, finalize
from . import representatives, verification
from .diagnosis import explain, nonholonomic_rank, precheck
from .model import TwoPoint, compile
from .options import DEFAULT_STARTS, SolveOptions
from .scipy_path import solve_scipy
from .search import RESEED_ERROR, UNRESOLVED_MARGIN, Search, flag_cheaper_edge, plan
from .seeding import RESEED_GRID, SEED_MAX_ITER, collocate, on_boundary

__all__ = ["solve", "SolutionWarning"]

#: Options that only the indirect method uses (refused with method="direct").
_INDIRECT_ONLY = ("segments", "steps", "max_segments", "max_nodes", "max_iter", "seeding", "collocation_intervals",
                  "collocation_tol", "on_singular", "amplitude", "nodes")


class SolutionWarning(UserWarning):
    """A converged solution whose flags limit what it proves (see ``Solution.flags``)."""


def solve(problem, T, start, end, guess=None, *, method: str = "indirect", starts: int | None = None,
          parameters=None, options: SolveOptions | None = None, **kwargs) -> Solution:
    """Solve the two-point boundary-value problem of an optimal-control system.

    Parameters
    ----------
    problem : FirstOrderSystem, CompiledProblem, or object with ``.system``
        Necessary conditions from Theorem 1 (:func:`~bhutils.kinematic_optimal_control`),
        Theorem 2 (:func:`~bhutils.dynamic_optimal_control`) or a classical form.
    T : float
        Horizon (a positive real number).
    start, end : dict
        {state symbol or name: number} covering exactly ``fixed_start`` / ``fixed_end``.
    guess : None, Solution (of any method), callable t ↦ states, array (rows, k) on an even
        grid, (t, x), or dict {state: values}
        Rows may be every state, or only the coordinates (the rest are recovered).
    method : "indirect" | "direct" | "solve_bvp"
    starts : int
        Number of seeds (default :data:`~bhutils.bvp.options.DEFAULT_STARTS`; 1 with a guess).
    parameters : dict
        Numbers for ``problem.parameters``.
    options : SolveOptions, optional
        All options at once; keyword arguments override its fields.
    **kwargs
        Any field of :class:`~bhutils.bvp.options.SolveOptions` (``tol``, ``segments``,
        ``seed``, ``raise_on_failure``, ``progress``, ...).

    Returns
    -------
    Solution
        ``converged`` is True only for a verified extremal: the cheapest one found.

    Raises
    ------
    ConvergenceError
        No extremal was verified (unless ``raise_on_failure=False``); the message names
        the likely cause and the next step, ``exc.solution`` holds the best attempt.
    SingularError
        Ψ is singular at an end point, or the multipliers cannot be determined.

    Examples
    --------
    >>> import sympy as sp
    >>> from bhutils import QuasiBasis, kinematic_optimal_control, solve
    >>> x, y, z = sp.symbols("x y z")
    >>> B = QuasiBasis([x, y, z], [[y, -x, -1], [1, 0, 0], [0, 1, 0]], 1)
    >>> S = kinematic_optimal_control(B, (B.u[1]**2 + B.u[2]**2) / 2)
    >>> sol = solve(S, 1.0, {x: 0, y: 0, z: 0}, {x: 0, y: 0, z: 1})
    >>> sol.converged, round(sol.cost, 9)   # π|a|/T
    (True, 3.141592654)
    """
    try:
        return _solve(problem, T, start, end, guess, options, method, starts, parameters, kwargs)
    except SystemError as exc:
        # Ctrl-C that lands inside a C extension (CasADi's DM.__array__) surfaces as
        # "returned a result with an exception set", caused by the KeyboardInterrupt.
        if isinstance(exc.__cause__, KeyboardInterrupt) or isinstance(exc.__context__, KeyboardInterrupt):
            raise KeyboardInterrupt from None
        raise


def _solve(problem, T, start, end, guess, options, method, starts, parameters, kwargs):
    """The body of :func:`solve`."""
    t_begin = time.perf_counter()
    opts = SolveOptions.from_call(options, method=method, starts=starts, **kwargs)
    cp = compile(problem, parameters)
    tp = TwoPoint.build(cp, T, start, end)
    if opts.method == "indirect":
        cp.model.start_library()  # the compiler runs while the seeding collocations, which need no kernels, are solved
    memo: dict = {}
    sol = first = _solve_configuration(tp, guess, opts, memo)
    grid, bar = opts, None
    reseeded = _should_reseed(sol, guess, opts)
    if reseeded:
        # The coarse collocation misjudged the extremals' costs by more than RESEED_ERROR: its basins are
        # then no guide either (a 3-link arm's seeds cost 214 for motions of 354–359).  The seeding is
        # repeated on a 4× finer collocation, its seeds refined only below the extremal's cost there.
        grid = replace(opts, collocation_intervals=RESEED_GRID * opts.collocation_intervals)
        bar = _bar_on_grid(tp, sol, grid)
        sol = _search_again(tp, guess, sol, grid, memo, "reseeded",
                            {"collocation_intervals": grid.collocation_intervals,
                             "seed_error": sol.info["seed_error"], "bar": None if bar is None else bar[1]}, bar)
    if _should_widen(sol, guess, grid):
        # Only one seed reached the extremal: before returning it, ask twice as many seeds (the first
        # ones are the same seeds, so the result cannot get costlier).  This catches most misses.
        # Only a cheaper extremal replaces it: the same one reached again by more seeds is still
        # not shown to be the minimum, and keeps its flag.  After a reseeding the new seeds come from
        # its finer grid, under its rules (the bar, no random continuation): a 3-link arm's default
        # reached 507.77 there, the widened search the minimum 418.94.
        wider = replace(grid, starts=2 * DEFAULT_STARTS)
        if bar is not None and sol is not first:
            bar = _bar_on_grid(tp, sol, wider)  # the reseeding found a cheaper extremal: its bar
        sol = _search_again(tp, guess, sol, wider, memo, "widened",
                            {"starts": wider.starts, "collocation_intervals": wider.collocation_intervals}, bar,
                            stage="reseeded" if reseeded else "widened")
    if _should_rescue(sol, guess, opts):
        sol = _rescue_with_direct(tp, sol, opts)
    if opts.method == "indirect" and verification.suspect(sol):
        sol = _cross_check_with_direct(tp, sol, opts)
    sol.info["time"] = time.perf_counter() - t_begin
    sol.info["options"] = opts.given()
    if not sol.converged and opts.raise_on_failure:
        raise ConvergenceError(f"the two-point problem was not solved: {sol.reason}", solution=sol)
    serious = [f for f in sol.flags if f in ("costlier-than-seed", "possibly-abnormal", "cheaper-seed-unresolved",
                                             "cheaper-at-singularity")]
    if sol.converged and serious:
        warnings.warn("; ".join(f"{f}: {FLAGS[f]}" for f in serious), SolutionWarning, stacklevel=2)
    return sol


def _solve_configuration(tp, guess, opts, memo=None, bar=None, stage: str = "first") -> Solution:
    """The literal end point, or every chart representative of it that can matter (``bar``: see
    :func:`_bar_on_grid`; ``stage``: see :func:`_solve_point`)."""
    ends = representatives.candidates(tp, opts)
    if len(ends) == 1:
        return _solve_point(tp, guess, opts, memo, bar, stage)
    return representatives.search(tp, ends, lambda tp_: _solve_point(tp_, guess, opts, memo, bar, stage), opts,
                                  memo)


def _search_again(tp, guess, sol, opts, memo, name: str, record: dict, bar=None, stage: str | None = None) -> Solution:
    """A second search with other options; its extremal replaces ``sol`` only if it is cheaper.

    ``info[name]`` records the two costs.  The replaced Solution's edge evidence carries over
    (:func:`flag_cheaper_edge`).  ``stage`` (default ``name``) says which rules its seeds follow
    (:func:`_solve_point`).
    """
    second = _solve_configuration(tp, guess, opts, memo, bar, stage=stage or name)
    record = {**record, "cost_before": sol.cost, "cost_after": second.cost, "converged": second.converged}
    if second.converged and second.cost < sol.cost * (1 - 1e-9):
        sol, first = second, sol
        flag_cheaper_edge(sol, first)
        _carry_records(sol, first)
    elif second.info.get("unresolved_below_bar"):
        # The finer seeding saw clearly cheaper collocation minima that led to no extremal.
        record["unresolved_below_bar"] = second.info["unresolved_below_bar"]
        sol.flags = sorted(set(sol.flags) | {"cheaper-seed-unresolved"})
    sol.info[name] = record
    return sol


#: The records of the second searches (``info`` keys), which a Solution that replaces another keeps.
_STAGES = ("widened", "reseeded", "rescue", "direct_check")


def _carry_records(new, old) -> None:
    """``new`` replaces ``old``: it keeps the records of the stages that ran before it (and made ``old``)."""
    for key in _STAGES:
        if key in old.info and key not in new.info:
            new.info[key] = old.info[key]


def _returned_end(tp, sol):
    """The two-point problem of the end point that ``sol`` reaches: its chart representative, if any."""
    return TwoPoint.build(tp.cp, tp.T, tp.start, sol.representative["end"]) if sol.representative else tp


def _bar_on_grid(tp, sol, opts):
    """(end point, cost) of the collocation on ``opts``' seeding grid started from the extremal ``sol``.

    A seed of that grid that is not cheaper than this can only lead back to the extremal already
    found or to a costlier one, so the reseeded search refines only the seeds below it (None: no bar).
    """
    tp_end = _returned_end(tp, sol)
    try:
        dsol = collocate(tp_end, intervals=opts.collocation_intervals, tol=opts.collocation_tol, guess=sol,
                         max_iter=SEED_MAX_ITER)[0]
    except Exception:  # noqa: BLE001 - the bar only saves time; without it every seed is refined
        return None
    return None if dsol is None else (dict(tp_end.end), float(dsol.attempt_cost))


def _should_widen(sol, guess, opts) -> bool:
    """The default search (no guess, ``starts`` not given) found an extremal that no second seed confirms,
    or that a cheaper interior seed leaves in doubt, or its seeds reached several distinct extremals.

    Several extremals show that the seeds' basins split the problem: on 30 random end points of the 3-link
    arm, the four draws that three seeds missed each reached two or three with six seeds, and six seeds
    still missed one of them (358.887 for 358.631, confirmed by two seeds).  On the paper's systems the
    seeds reach one (5 random end points each of Heisenberg, the vertical disc, the sphere and the sleigh).
    """
    return (sol.converged and guess is None and opts.starts is None and opts.method == "indirect"
            and (bool({"not-confirmed-minimum", "cheaper-seed-unresolved"} & set(sol.flags))
                 or sol.info.get("distinct_extremals", 1) > 1))


def _reseedable(guess, opts) -> bool:
    """A default search (no guess, ``starts`` not given, collocation seeds): one that the driver repeats on a
    finer seeding grid when its seeds misjudge the costs."""
    return guess is None and opts.starts is None and opts.method == "indirect" and opts.seeding == "collocation"


def _should_reseed(sol, guess, opts) -> bool:
    """The default search returned an extremal whose coarse seeds misjudged the costs by more than
    :data:`~.search.RESEED_ERROR`."""
    return sol.converged and _reseedable(guess, opts) and sol.info.get("seed_error", 0.0) > RESEED_ERROR


#: The rescue's coarse multistart: its grid (LG3 intervals) and its starts (and start 0's mirror).
RESCUE_MULTISTART = (16, 12)
#: The rescue's ladder of direct grids.  Where the necessary conditions are badly scaled, Newton's basin is
#: narrower than a coarse collocation's error: the chained form with 7 coordinates converges from its
#: 64-interval minima and from none of the same minima on 32 intervals.
RESCUE_INTERVALS = (32, 64, 128)
#: How many distinct direct minima, cheapest first, Newton runs from on each grid of the ladder.
RESCUE_CANDIDATES = 4


def _should_rescue(sol, guess, opts) -> bool:
    """The default search found no extremal, or one that a cheaper seed it could not refine leaves in doubt."""
    return (guess is None and opts.method == "indirect" and opts.seeding == "collocation"
            and sol.info.get("seeding", "").startswith("collocation seeds") and not sol.info.get("unreachable")
            and (not sol.converged or "cheaper-seed-unresolved" in sol.flags))


def _rescue_with_direct(tp, sol, opts) -> Solution:
    """The last escalation: Newton from direct minima on finer and finer grids.

    The coarse seeds are 3-interval collocations; where the necessary conditions are badly
    scaled (the chained form's multipliers span many orders of magnitude) Newton needs a seed
    that is already close in the coordinates and the multipliers.  A coarse direct multistart
    (:data:`RESCUE_MULTISTART`) gives distinct minima inside the chart (below the extremal
    ``sol``, if it converged, by :data:`~.search.UNRESOLVED_MARGIN`).  On each grid of
    :data:`RESCUE_INTERVALS` the candidates are the previous grid's refined there, and the
    minima of a multistart of the default's starts on that grid (a finer grid has basins of its
    own); Newton runs from the :data:`RESCUE_CANDIDATES` cheapest distinct ones.  Only the
    candidates that failed and are clearly cheaper than every extremal verified so far go on to
    the next grid.  The cheapest verified extremal is returned, flagged
    ``cheaper-seed-unresolved`` if a candidate clearly cheaper led to none.
    A minimum that presses against the chart's edge is dropped (a finer grid only comes closer
    to the edge); if every one does, Newton runs once from the 32-interval collocation of the
    default start, as the rescue did before it had the ladder.  Without a verified extremal
    ``sol`` is returned, its reason saying what was tried.
    """
    t0 = time.perf_counter()
    near = replace(opts, max_segments=_near_segments(opts), starts=None)
    coarse, starts = RESCUE_MULTISTART
    below = sol.cost * (1 - UNRESOLVED_MARGIN) if sol.converged else np.inf
    # A flagged extremal is doubted at the end point it reaches (its chart representative, if any).
    tp = _returned_end(tp, sol) if sol.converged else tp
    grids, found, failed = [], [], []
    try:
        candidates = _rescue_candidates(tp, [], coarse, starts, opts, below)
        for N in RESCUE_INTERVALS:
            refined = [verification.direct_refined(tp, c, intervals=N) for c in candidates]
            candidates = _rescue_candidates(tp, [r for r in refined if r is not None], N,
                                            opts.starts or DEFAULT_STARTS, opts, below)
            grid = {"intervals": N, "direct_costs": [c.attempt_cost for c in candidates], "converged": []}
            grids.append(grid)
            failed_here = []
            for c in candidates:
                # A fresh memo: attempts are keyed by the seed's label, and each grid's guess is a new seed.
                attempt = _solve_point(tp, c, near, {})
                grid["converged"].append(attempt.cost if attempt.converged else None)
                if attempt.converged:
                    found.append((c.attempt_cost, attempt))
                else:
                    failed.append((c.attempt_cost, attempt))
                    failed_here.append(c)
            if found:
                # Only candidates clearly cheaper than the extremal found go on to the finer grid.
                below = min(below, min(a.cost for _, a in found) * (1 - UNRESOLVED_MARGIN))
            candidates = [c for c in failed_here if c.attempt_cost < below]
            if not candidates:
                break
        if not sol.converged and not any(g.get("direct_costs") for g in grids):
            # No direct minimum inside the chart: one Newton run from the 32-interval collocation of the default
            # start, wherever it lies (falling-disc draw 7 of the sweep: an interior extremal at twice the edge's
            # infimum, returned flagged "cheaper-at-singularity", rather than a failure).
            ref = verification.direct_cross_check(tp)
            if ref is not None:
                attempt = _solve_point(tp, ref, near, {})
                grids.append({"intervals": 32, "direct_costs": [ref.attempt_cost], "at_edge": on_boundary(ref),
                              "converged": [attempt.cost if attempt.converged else None]})
                (found if attempt.converged else failed).append((ref.attempt_cost, attempt))
    except Exception as exc:  # noqa: BLE001 - the escalation is extra; its failure is recorded, not fatal
        grids.append({"error": f"{type(exc).__name__}: {exc}"})
    record = {"multistart": {"intervals": coarse, "starts": starts}, "grids": grids,
              "converged": bool(found), "time": time.perf_counter() - t0}
    second = min((a for _, a in found), key=lambda a: a.cost, default=None)
    if second is None or (sol.converged and second.cost >= sol.cost * (1 - 1e-9)):
        tried = [g for g in grids if g.get("direct_costs")]
        verdict = ("Newton from the fine direct solutions failed" if tried and not found else
                   "no cheaper extremal" if found else
                   "no direct minimum inside the chart" + (" below the extremal" if sol.converged else ""))
        sol.info["rescue"] = {**record, "verdict": verdict}
        if not sol.converged and tried:
            # The reason's own next steps include a guess from the direct method: say that it was tried.
            cheapest = min(min(g["direct_costs"]) for g in tried)
            sol.reason = (f"{sol.reason} Tried already: Newton from fine direct collocation minima (the cheapest "
                          f"{cheapest:.10g}, on {', '.join(str(g['intervals']) for g in tried)} intervals) failed "
                          f"too, so a direct guess will not help: solve it with method='direct', "
                          f"intervals={2 * RESCUE_INTERVALS[-1]} (verified by re-integration, not by the necessary "
                          "conditions; refine the grid further if that check fails).")
        return sol
    # Direct minima clearly cheaper than the extremal that led to none: it may not be the minimum.
    unresolved = sorted(c for c, _ in failed if c < second.cost * (1 - UNRESOLVED_MARGIN))
    flags = {"not-confirmed-minimum"} | ({"cheaper-seed-unresolved"} if unresolved else set())
    second.flags = sorted(set(second.flags) | flags)
    flag_cheaper_edge(second, sol)
    _carry_records(second, sol)
    if sol.converged:
        second.representative = sol.representative
    second.info["rescue"] = {**record, "verdict": ("seeded from a fine direct collocation after every seed failed"
                                                   if not sol.converged else
                                                   f"a cheaper extremal than {sol.cost:.10g}, seeded from a fine "
                                                   "direct collocation"),
                             "unresolved_direct_costs": unresolved, "failed_seeds": sol.info.get("attempts")}
    return second


def _rescue_candidates(tp, refined, intervals, starts, opts, below) -> list:
    """The rescue's candidates on one grid: the ``refined`` minima of the grid before and the minima of a
    multistart on this grid, distinct, inside the chart and below ``below``, the cheapest
    :data:`RESCUE_CANDIDATES` of them (cheapest first)."""
    fresh = verification.direct_minima(tp, intervals=intervals, starts=starts, seed=opts.seed)
    inside = sorted((d for d in refined + fresh if d.attempt_cost < below and not on_boundary(d)),
                    key=lambda d: d.attempt_cost)
    return verification.distinct_by_cost(inside, lambda d: d.attempt_cost)[:RESCUE_CANDIDATES]


def _near_segments(opts) -> int:
    """The mesh cap for Newton from a fine direct solution: close in the coordinates, such a seed needs
    no more than 4× the default segments."""
    return min(opts.max_segments, 4 * opts.segments)


def _cross_check_with_direct(tp, sol, opts) -> Solution:
    """A suspect extremal (huge, ill-determined multipliers) against a fine direct solution.

    If the direct method finds a cheaper motion, Newton is restarted from it; the cheaper
    verified extremal is returned, and if there is none the suspect one is refused.
    """
    tp_end = _returned_end(tp, sol)
    try:
        ref = verification.direct_cross_check(tp_end)
    except Exception as exc:  # noqa: BLE001 - the check is extra; its failure is recorded, not fatal
        sol.info["direct_check"] = {"error": f"{type(exc).__name__}: {exc}"}
        return sol
    record = {"direct_cost": None if ref is None else ref.attempt_cost, "cost_before": sol.cost}
    if ref is None or not np.isfinite(ref.attempt_cost) or ref.attempt_cost >= sol.cost * (1 - 1e-6):
        sol.info["direct_check"] = {**record, "verdict": "agrees" if ref is not None else "direct failed"}
        return sol
    second = _solve_point(tp_end, ref, opts)
    if _near_segments(opts) < opts.max_segments:
        # The mesh doubling can carry Newton from the direct solution to another extremal, or leave it
        # 1e-10 above the minimum (the chained form with 10 coordinates: 0.6452612 or 0.64525000006
        # for 0.64525, depending on round-off); with the rescue's mesh cap it stays near.  The cheaper
        # verified extremal of the two is kept.
        capped = _solve_point(tp_end, ref, replace(opts, max_segments=_near_segments(opts)))
        if capped.converged and (not second.converged or capped.cost < second.cost):
            second = capped
    if second.converged and second.cost <= ref.attempt_cost * (1 + 1e-8) + 1e-12:
        second.representative = sol.representative
        second.info["direct_check"] = {**record, "verdict": "restarted from the direct solution",
                                       "cost_after": second.cost}
        flag_cheaper_edge(second, sol)
        _carry_records(second, sol)
        return second
    rel = (sol.cost - ref.attempt_cost) / (1.0 + abs(ref.attempt_cost))
    after = f"; Newton restarted from it reached {second.attempt_cost:.10g}" if np.isfinite(second.attempt_cost) else ""
    check = Check("cost against a fine direct solution", rel, 1e-6, 4,
                  f"the extremal's multipliers are huge and ill-determined, and the direct method finds "
                  f"{ref.attempt_cost:.10g}{after}; the indirect method cannot certify this problem: use "
                  "method='direct'")
    sol.info["direct_check"] = {**record, "verdict": "refused"}
    return finalize(sol, sol.checks + [check], solver_message=sol.reason)


def _solve_point(tp, guess, opts, memo=None, bar=None, stage: str = "first") -> Solution:
    """One two-point problem (one end point), by the chosen method; never raises for a failed solve.

    ``memo`` carries the attempts of earlier searches of the same call, which repeat seeds; ``bar``
    (end point, cost) lets the search skip the collocation seeds of that end point that are not
    cheaper than the cost (:func:`_bar_on_grid`).  ``stage`` is the driver's search: "first", or
    that of :func:`_search_again` ("widened", "reseeded").
    """
    precheck(tp)
    if opts.method == "direct":
        return _solve_direct(tp, guess, opts)
    if opts.method == "solve_bvp":
        return solve_scipy(tp, guess, opts)
    seeds, note = plan(tp, guess, opts, reseeded=stage == "reseeded", memo=memo)
    search = Search(tp, opts, memo, bar=bar[1] if bar is not None and bar[0] == dict(tp.end) else None,
                    reseeds=stage == "first" and _reseedable(guess, opts))
    r = nonholonomic_rank(tp)
    # A leaf the collocation could not reach from any start: the end point is off the start's leaf.
    off_leaf = r is not None and r < tp.system.basis.n and guess is None and opts.seeding == "collocation" and \
        not any(s.kind == "collocation" for s, _ in seeds)
    if off_leaf:
        search.give_up(seeds[0][0], "no collocation start reached the end point, which lies off the start's leaf")
    else:
        search.refine_all(seeds)
    sol = search.result()
    sol.info["seeding"] = note
    if off_leaf:
        sol.info["unreachable"] = True  # no rescue either: a direct multistart cannot reach the end point
    if not sol.converged:
        sol.reason = explain(tp, search)
    else:
        r = nonholonomic_rank(tp)
        if r is not None and r < tp.system.basis.n:
            sol.flags = sorted(set(sol.flags) | {"holonomic-constraint"})
    return sol


def _solve_direct(tp, guess, opts) -> Solution:
    """``method="direct"``: every option is forwarded to :func:`bhutils.direct.solve_direct` or refused."""
    from .. import direct

    given = opts.given()
    refused = sorted(k for k in given if k in _INDIRECT_ONLY)
    if refused:
        raise BHError(f"the options {refused} apply to method='indirect' only; "
                      "method='direct' takes starts, seed, tol, intervals, raise_on_failure and progress")
    kw = dict(parameters=tp.cp.parameters, starts=opts.starts or 1, seed=opts.seed, raise_on_failure=False,
              progress=opts.report)
    if "tol" in given:
        kw["tol"] = opts.tol
    if opts.intervals is not None:
        kw["intervals"] = opts.intervals
    if "verify_tol" in given:
        kw["verify_tol"] = opts.verify_tol
    return direct.solve_direct(tp.system, tp.T, tp.start, tp.end, guess=guess, **kw)
