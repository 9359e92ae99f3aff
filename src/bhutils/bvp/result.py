"""The one factory of indirect Solutions: mesh and states in, a judged :class:`~bhutils.solution.Solution` out.

:func:`build_solution` computes the controls and costates on the mesh, the
dense interpolant (a quintic Hermite through x, ẋ = f and ẍ = (∂f/∂x) f),
then the checks (boundary values, and the independent segment-wise
verification of :mod:`.verification`) and finally calls
:func:`bhutils.solution.finalize`, the single place where ``converged`` is
decided for every method.
"""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError
from ..solution import Check, Solution, finalize
from .model import CompiledProblem, TwoPoint, compile
from .verification import VERIFY_TOL, boundary_checks, check_nodes

__all__ = ["build_solution", "dense", "trajectory"]


def dense(cp, t, x):
    """Quintic Hermite interpolant from x, ẋ = f and ẍ = (∂f/∂x) f at the mesh points (error O(h⁶))."""
    k = len(t)
    f, df = cp.model.points.pointwise("fdf", x, cp.p)
    T = float(t[-1])

    def sol(tq):
        tq = np.asarray(tq, dtype=float)
        scalar = tq.ndim == 0
        tq = np.atleast_1d(tq)
        if np.any(tq < -1e-12 * T) or np.any(tq > T * (1 + 1e-12)):
            raise ValueError(f"sol(t) is defined on [0, {T}]")
        i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, k - 2)
        h = t[i + 1] - t[i]
        s = (tq - t[i]) / h
        s2, s3 = s * s, s * s * s
        # Quintic Hermite basis on [0, 1] (values, first and second derivatives at both ends).
        h00 = 1 - 10 * s3 + 15 * s2 * s2 - 6 * s3 * s2
        h01 = 1 - h00
        h10 = s - 6 * s3 + 8 * s2 * s2 - 3 * s3 * s2
        h11 = -4 * s3 + 7 * s2 * s2 - 3 * s3 * s2
        h20 = 0.5 * (s2 - 3 * s3 + 3 * s2 * s2 - s3 * s2)
        h21 = 0.5 * (s3 - 2 * s2 * s2 + s3 * s2)
        out = (h00 * x[:, i] + h01 * x[:, i + 1] + h * (h10 * f[:, i] + h11 * f[:, i + 1])
               + h * h * (h20 * df[:, i] + h21 * df[:, i + 1]))
        return out[:, 0] if scalar else out

    return sol


def trajectory(tp, V: np.ndarray, M: int, K: int, refine: int = 4):
    """The mesh and states of converged nodes, with ``refine`` output steps per solver step.

    The quintic Hermite interpolant has error O(h⁶) in the output step h; on the
    solver's own mesh that can reach 10⁻⁶ on the rigid body, so the output mesh
    subdivides each step (integrating from the converged nodes with the smaller
    step, which is also more accurate).
    """
    cp = tp.cp
    Kr = K * refine
    h = tp.T / (M * Kr)
    X, _ = cp.model.kernels(M).trajectory(V, cp.p, h, Kr)  # (n, M, Kr + 1)
    x = np.concatenate([X[:, :, :Kr].reshape(cp.n, M * Kr), X[:, -1, Kr:]], axis=1)
    t = h * np.arange(M * Kr + 1)
    t[-1] = tp.T
    return t, x


def _costate_symbols(system):
    chosen = set(system.multipliers) | set(system.costates)
    return [s for s in system.states if s in chosen]


def _assemble(cp, T, start, end, t, x, *, solver_success, message, info, tol) -> Solution:
    system = cp.system
    if x.shape != (cp.n, len(t)):
        raise ShapeError(f"x must have shape ({cp.n}, {len(t)}); got {x.shape}")
    u, _c = cp.model.points.pointwise("out", x, cp.p)
    controls = {name: u[i] for i, name in enumerate(cp.model.control_names)}
    idx = {s: i for i, s in enumerate(system.states)}
    costates = {s: x[idx[s]] for s in _costate_symbols(system)}
    sol = Solution(
        t=t, x=x, states=tuple(system.states), sol=dense(cp, t, x), controls=controls, costates=costates,
        info=dict(info or {}), system=system, T=float(T), start=dict(start), end=dict(end),
        parameters=dict(cp.parameters), tol=tol, solver_success=bool(solver_success), reason=message,
    )
    sol._compiled = cp  # type: ignore[attr-defined]
    return sol


def build_solution(problem, T, start, end, t, x, *, parameters=None, solver_success=True, message="",
                   info=None, tol=1e-9, cost=None, verify_solution=True, attempt=None,
                   verify_tol: float = VERIFY_TOL) -> Solution:
    """Assemble and judge a :class:`~bhutils.solution.Solution` from a mesh and the states on it.

    Parameters
    ----------
    problem : FirstOrderSystem or CompiledProblem
    T, start, end : the two-point problem
    t, x : mesh (k,) and states (n, k)
    solver_success : bool
        The solver's own verdict; ``message`` says why if False.
    cost : float or None
        The solver's ∫ C dt if it has an accurate value; otherwise the
        verification's re-integration provides it.
    verify_solution : bool
        Run the independent verification (otherwise only the boundary values
        are checked, and the result says so in ``verification["method"]``).
    attempt : globalise.Attempt or None
        The solver's nodes and factorisation, so the verification need not
        re-derive them from the interpolant.
    """
    cp = problem if isinstance(problem, CompiledProblem) else compile(problem, parameters)
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    sol = _assemble(cp, T, start, end, t, x, solver_success=solver_success, message=message, info=info, tol=tol)
    tp = TwoPoint.build(cp, T, start, end)
    checks = boundary_checks(sol, tol, cp.model)
    if attempt is not None:
        M, K, V, factor = attempt.M, attempt.K, attempt.V, attempt.factor
    else:
        M = int(sol.info.get("segments", 16))
        K = int(sol.info.get("steps_per_segment", max(1, (len(t) - 1) // (4 * M))))
        V, factor = np.asarray(sol.sol(tp.T / M * np.arange(M))), None
    if verify_solution and np.all(np.isfinite(x)):
        c_solver = float(cost) if cost is not None else float("nan")
        vchecks, details, flags = check_nodes(tp, V, M, K, sol.sol,
                                              c_solver if np.isfinite(c_solver) else 0.0, tol=tol,
                                              verify_tol=verify_tol, factor=factor)
        if not np.isfinite(c_solver):
            # No solver value: the independent integral is the cost, and the cost checks compare nothing.
            c_solver = details.get("cost", float("nan"))
            vchecks = [c for c in vchecks if "cost" not in c.name]
        sol.attempt_cost = c_solver
        sol.verification.update(details)
        sol.flags = sorted(set(sol.flags) | set(flags))
        checks += vchecks
    else:
        sol.attempt_cost = float(cost) if cost is not None else float("nan")
        sol.verification["method"] = "not verified by re-integration (boundary values only)"
        checks.append(Check("independent verification", float("inf"), 0.0, 3,
                            "not run" if not verify_solution else "the states are not finite"))
    return finalize(sol, checks, solver_message=message)
