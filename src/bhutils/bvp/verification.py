"""Stage 5 — verification: an independent integrator, segment by segment, judged by the problem's own sensitivity.

Re-integrating a whole extremal from its initial state is no test for an
unstable Hamiltonian flow: a 10⁻¹¹ error at t = 0 can grow past 10⁻⁶ within one
horizon although the extremal is exact.  So the check works per shooting
segment:

1. From every node x_j = x(t_j) the segment [t_j, t_{j+1}] is integrated again
   by CVODES (SUNDIALS, through CasADi: variable-order Adams–Moulton with error
   control, rtol 10⁻¹¹ — it shares nothing with the solver's fixed-step RK8),
   with the running cost appended.
2. **Deviation.** Along each segment the re-integration is compared with the
   solution's dense interpolant ``sol`` between and at the output mesh points.
   The allowed deviation is scaled by that segment's sensitivity: an
   integrator with relative accuracy ε is expected to differ by about
   ε‖Φ_j‖ where Φ_j is the segment's transition matrix (from the solver's own
   linearisation), so the limit is max(``verify_tol``, 10³ ε ‖Φ_j‖).
3. **Forward error.** The continuity and end-condition residuals computed with
   CVODES instead of RK8 are one Newton correction away from zero: solving the
   solver's linearisation for them gives the change δV the independent
   integrator asks for.  Its size on the path, and its effect on the cost,
   must be below ``verify_tol``.  This is where ill-conditioning shows: a
   small residual can demand a large correction.
4. **Cost.** ∫ C dt from CVODES against the solver's value.
5. **Boundary values and start conditions** from the solution itself, ≤ ``tol``.
6. **Structure of the linearisation** (flags, not failures): a kernel of the
   condensed Newton matrix that moves the path means a continuous family of
   extremals (``"non-isolated"``, the Heisenberg circles); one that leaves the
   path unchanged means the multipliers are not determined
   (``"possibly-abnormal"``, Martinet's straight line).

:func:`check_nodes` returns the :class:`~bhutils.solution.Check` list and the
details; :func:`verify` re-judges any indirect Solution.
"""

from __future__ import annotations

import time

import numpy as np

from ..solution import Check, Solution, finalize
from ..casadi_bridge import integrate_each
from .newton import Condensed, assemble_jacobian, residual

__all__ = ["check_nodes", "verify", "VERIFY_TOL", "RTOL", "ATOL"]

#: Default limit of the verification's relative deviations and corrections.
VERIFY_TOL = 1e-6
#: CVODES tolerances of the re-integration.
RTOL, ATOL = 1e-11, 1e-12
#: Output points per segment at which the re-integration is compared (fractions of the segment).
_FRACTIONS = (0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0)


def _verifier(model):
    """CVODES over one segment (the step dt is a parameter), cached per model."""

    def build():
        import casadi as ca

        n = model.n
        x = model.sym.sym("x", n + 1)
        p = model.sym.sym("p", model.p.shape[0])
        dt = model.sym.sym("dt")
        ode = dt * model.Faug(x[:n], p)
        opts = {"abstol": ATOL, "reltol": RTOL, "linear_multistep_method": "adams",
                "nonlinear_solver_iteration": "functional", "max_num_steps": 200000,
                "print_stats": False, "disable_internal_warnings": True, "show_eval_warnings": False}
        return ca.integrator("bh_verify", "cvodes", {"x": x, "p": ca.vertcat(p, dt), "ode": ode}, 0.0,
                             list(_FRACTIONS), opts)

    return model._cached(("verify",), build)


def _linearisation(tp, V, M, K):
    """(condensed factorisation or None, full Jacobian or None, segment transition matrices (M, n, n))."""
    cp = tp.cp
    kern = cp.model.kernels(M)
    h = tp.T / (M * K)
    _, _, Jseg = kern.propagate(V, cp.p, h, K, jac=True)
    n = cp.n
    D0 = None
    gfun = cp.model.start_conditions
    if gfun is not None:
        D0 = np.asarray(gfun(V[:, 0], cp.p)[1])
    factor = Condensed(Jseg, n, M, tp.S, tp.E, D0)
    G = Jseg.reshape(n, M, n).transpose(1, 0, 2)
    if factor.ok:
        return factor, None, G
    return None, assemble_jacobian(Jseg, n, M, tp.S, tp.E, D0), G


def check_nodes(tp, V: np.ndarray, M: int, K: int, sol, cost: float, *, tol: float,
                verify_tol: float = VERIFY_TOL, factor=None) -> tuple[list, dict, list]:
    """Verify the nodes V (n × M, RK8 with K steps per segment) and the interpolant ``sol``.

    ``factor`` is accepted for the interface's sake and not used: the shooting
    map is always linearised afresh at V.  Returns (checks, details, flags).
    """
    import casadi as ca

    cp = tp.cp
    n, T = cp.n, tp.T
    t0 = time.perf_counter()
    dt = T / M
    tn = dt * np.arange(M)
    details: dict = {"method": f"CVODES (Adams, rtol {RTOL:g}) from each of the {M} shooting nodes",
                     "segments": M, "tolerance": verify_tol}
    checks: list = []
    flags: list = []
    F = _verifier(cp.model)
    P = np.vstack([np.repeat(cp.p[:, None], M, axis=1), np.full((1, M), dt)])
    X0 = np.vstack([V, np.zeros((1, M))])
    try:
        with cp.model._lock:
            Y = integrate_each(F, X0, P)  # (n+1, segment, output)
        failed = "" if np.all(np.isfinite(Y)) else "non-finite states"
    except RuntimeError as exc:  # CVODES gave up (too many steps, blow-up)
        Y, failed = None, f"CVODES failed: {str(exc).splitlines()[-1][:200]}"
    # A fresh linearisation at these very nodes: a factorisation kept from an earlier iterate (chord
    # steps) can miss a near-kernel that has only formed at the solution.
    factor, J, G = _linearisation(tp, V, M, K)
    phi = np.array([np.max(np.sum(np.abs(G[j]), axis=1)) for j in range(M)])  # ‖Φ_j‖_∞
    limits = np.maximum(verify_tol, 1e3 * RTOL * np.maximum(phi, 1.0))
    details["sensitivity"] = phi
    if Y is None or failed:
        checks.append(Check("independent re-integration", float("inf"), 0.0, 3, failed))
        details["time"] = time.perf_counter() - t0
        return checks, details, flags
    # 2. deviation along each segment, against the dense interpolant
    tq = (tn[:, None] + dt * np.asarray(_FRACTIONS)[None, :]).ravel()  # segment-major
    tq = np.minimum(tq, T)
    ref = np.asarray(sol(tq)).reshape(n, M, len(_FRACTIONS))
    Yx = Y[:n]
    dev = np.max(np.abs(Yx - ref) / (1.0 + np.abs(ref)), axis=(0, 2))  # per segment
    worst = int(np.argmax(dev / limits))
    details["deviation"] = dev
    details["deviation_limit"] = limits
    checks.append(Check("re-integration deviation / its sensitivity-scaled limit", float(dev[worst] / limits[worst]),
                        1.0, 3, f"worst segment {worst}: {dev[worst]:.2g} against its limit {limits[worst]:.2g}"))
    if np.max(limits) > 1e-3:
        checks.append(Check("segment sensitivity", float(np.max(phi)), 1e-3 / (1e3 * RTOL), 4,
                            "a segment's transition matrix is too large to verify by re-integration; "
                            "pass segments= a larger number"))
    # 3. forward error: the Newton correction the independent residual asks for
    xe = Yx[:, :, -1]
    g0 = None
    gfun = cp.model.start_conditions
    if gfun is not None:
        g0 = np.asarray(gfun(V[:, 0], cp.p)[0]).ravel()
    r_ind = residual(V, xe, tp.S, tp.s_val, tp.E, tp.e_val, g0)
    if factor is not None:
        delta = factor.correction(r_ind, 1e-8)
    else:
        delta = np.linalg.lstsq(J, -r_ind, rcond=1e-8)[0]
    dV = delta.reshape(n, M, order="F")
    path_rows = _path_rows(tp)
    corr = float(np.max(np.abs(dV[path_rows]) / (1.0 + np.abs(V[path_rows]))))
    details["correction"] = corr
    details["residual"] = float(np.max(np.abs(r_ind)))
    checks.append(Check("independent Newton correction of the path", corr, verify_tol, 4,
                        "the independent integrator's residual, solved with the solver's linearisation"))
    kern = cp.model.kernels(M)
    with np.errstate(all="ignore"):
        c_corr = float(np.sum(kern.propagate(V + dV, cp.p, dt / K, K)[1]))
    dcost = abs(c_corr - cost) / (1.0 + abs(cost))
    details["cost_correction"] = dcost
    checks.append(Check("independent Newton correction of the cost", dcost, verify_tol * 1e-2, 4))
    # 4. the cost from CVODES
    c_ind = float(np.sum(Y[n, :, -1]))
    details["cost"] = c_ind
    checks.append(Check("re-integrated cost", abs(c_ind - cost) / (1.0 + abs(cost)), verify_tol * 1e-2, 3))
    # 6. structure of the linearisation
    if factor is not None:
        details["condition"] = factor.condition
        details["rank"] = (factor.rank, factor.nF)
        Z = factor.kernel(1e-8)
        if Z.shape[1]:
            Zr = Z.reshape(M, n, -1)
            moves = np.max(np.abs(Zr[:, path_rows, :]), axis=(0, 1)) / np.max(np.abs(Zr), axis=(0, 1))
            details["kernel"] = moves
            if np.any(moves > 1e-6):
                flags.append("non-isolated")
            if np.any(moves <= 1e-6):
                flags.append("possibly-abnormal")
        elif factor.condition > 1e10:
            flags.append("ill-conditioned-multipliers")
    details["time"] = time.perf_counter() - t0
    return checks, details, flags


def _path_rows(tp) -> np.ndarray:
    """Rows of the states a user reads as the motion: the coordinates (and the fixed states)."""
    system = tp.system
    idx = {s: i for i, s in enumerate(system.states)}
    rows = {idx[s] for s in system.coordinates if s in idx} | {idx[s] for s in system.fixed_end}
    return np.array(sorted(rows), dtype=int) if rows else np.arange(len(system.states))


def boundary_checks(solution: Solution, tol: float, model) -> list:
    """Boundary residuals recomputed from ``solution.x`` (and the start conditions), as checks."""
    idx = {s: i for i, s in enumerate(solution.states)}
    res, worst = {}, 0.0
    for s in solution.states:
        entry = {}
        if s in solution.start:
            entry["start"] = float(solution.x[idx[s], 0] - solution.start[s])
        if s in solution.end:
            entry["end"] = float(solution.x[idx[s], -1] - solution.end[s])
        if entry:
            res[s] = entry
            worst = max([worst] + [abs(v) for v in entry.values()])
    solution.boundary_residuals = res
    checks = [Check("boundary residual", worst, tol, 2)]
    if model is not None and model.start_conditions is not None:
        g0 = np.asarray(model.start_conditions(solution.x[:, 0],
                                                np.array([solution.parameters[s] for s in solution.system.parameters],
                                                         dtype=float))[0]).ravel()
        solution.verification["start_conditions"] = {str(c): float(v) for c, v in
                                                     zip(solution.system.start_conditions, g0)}
        checks.append(Check("start conditions", float(np.max(np.abs(g0))), tol, 2))
    return checks


def verify(solution: Solution, *, tol: float | None = None, verify_tol: float = VERIFY_TOL) -> Solution:
    """Re-judge an indirect :class:`~bhutils.solution.Solution`: every check of :func:`check_nodes` again.

    The shooting nodes are read from the solution's interpolant at the
    segment boundaries of ``info["segments"]`` (16 if absent) and the steps
    per segment from ``info["steps_per_segment"]``.  Sets ``converged``,
    ``status``, ``checks``, ``verification`` and ``flags``; returns the solution.
    """
    from .model import TwoPoint, compile

    cp = getattr(solution, "_compiled", None)
    if cp is None:
        cp = compile(solution.system, solution.parameters)
        solution._compiled = cp  # type: ignore[attr-defined]
    tol = solution.tol if tol is None else tol
    tp = TwoPoint.build(cp, solution.T, solution.start, solution.end)
    M = int(solution.info.get("segments", 16))
    K = int(solution.info.get("steps_per_segment", 4))
    V = np.asarray(solution.sol(tp.T / M * np.arange(M)))
    cost = solution.attempt_cost
    checks, details, flags = check_nodes(tp, V, M, K, solution.sol, cost, tol=tol, verify_tol=verify_tol)
    solution.verification = details
    checks = boundary_checks(solution, tol, cp.model) + checks
    solution.flags = sorted(set(solution.flags) | set(flags))
    return finalize(solution, checks)


#: Multipliers larger than this times (1 + |cost|) make an ill-determined extremal suspect.
SUSPECT_MULTIPLIER = 1e3


def suspect(solution) -> bool:
    """An extremal the necessary conditions determine poorly: its multipliers have a kernel or an
    ill-conditioned Newton system, and they are huge.  Such an extremal can satisfy the equations
    to the tolerance and still not be the minimum (the chained form from n = 9)."""
    if not solution.converged or not ({"possibly-abnormal", "ill-conditioned-multipliers"} & set(solution.flags)):
        return False
    big = max((float(np.max(np.abs(v))) for v in solution.costates.values()), default=0.0)
    return big > SUSPECT_MULTIPLIER * (1.0 + abs(solution.cost))


def direct_cross_check(tp, intervals: int = 32, tol: float = 1e-10):
    """The original problem solved by a fine direct collocation from its default guess (a second,
    independent method): the lightweight Solution, or None if it failed."""
    from .seeding import collocate

    sols = collocate(tp, intervals=intervals, tol=tol)
    return sols[0] if sols and sols[0] is not None else None


def direct_minima(tp, intervals: int, starts: int, seed: int = 0, tol: float = 1e-10) -> list:
    """The distinct local minima of a fine direct multistart (``starts`` starts and start 0's mirror
    image), cheapest first, as Solutions with controls and costate estimates (unverified); a collocation whose polynomial crosses the
    chart's edge between its points (``info["chart_crossed"]``) is no motion of the chart and is left out."""
    from .seeding import collocate

    found = [d for d in collocate(tp, intervals=intervals, tol=tol, starts=starts, seed=seed, mirror=True,
                                  details=True)
             if d is not None and np.isfinite(d.attempt_cost) and not d.info.get("chart_crossed")]
    return distinct_by_cost(sorted(found, key=lambda d: d.attempt_cost), lambda d: d.attempt_cost)


def distinct_by_cost(items, cost) -> list:
    """The items of a list sorted by cost whose costs differ from every earlier one kept by more than
    1e-7 (relative, with 1 added): one per extremal or local minimum."""
    out = []
    for it in items:
        if not any(abs(cost(it) - cost(o)) <= 1e-7 * (1 + abs(cost(o))) for o in out):
            out.append(it)
    return out


def direct_refined(tp, guess, intervals: int, tol: float = 1e-10):
    """The collocation on ``intervals`` intervals started from ``guess`` (a lightweight Solution of a
    coarser grid); None if it failed or its polynomial crosses the chart's edge between its points."""
    from .seeding import collocate

    sols = collocate(tp, intervals=intervals, tol=tol, guess=guess, details=True)
    d = sols[0] if sols else None
    return None if d is None or not np.isfinite(d.attempt_cost) or d.info.get("chart_crossed") else d
