"""The reference path ``method="solve_bvp"``: scipy's collocation BVP solver on the same equations.

:func:`scipy.integrate.solve_bvp` (4th-order collocation with residual
control) solves the necessary conditions with the analytic Jacobian from
sympy (:meth:`~bhutils.system.FirstOrderSystem.numeric`).  It shares the
seeding (a random smooth seed or the user's guess) and the verification with
the default method, so the two are judged alike.
"""

from __future__ import annotations

import time

import numpy as np

from . import seeding
from .newton import start_rows
from .result import build_solution

__all__ = ["solve_scipy"]


def solve_scipy(tp, guess, opts):
    from scipy.integrate import solve_bvp

    t_begin = time.perf_counter()
    cp = tp.cp
    system = cp.system
    num = system.numeric(parameters=cp.parameters)
    n = cp.n
    S, E, s_val, e_val = tp.S, tp.E, tp.s_val, tp.e_val
    gfun = cp.model.start_conditions
    nC = tp.n_start_conditions
    tg = np.linspace(0, tp.T, opts.nodes)
    seed = (seeding.from_guess(tp, guess) if guess is not None
            else seeding.random_seed(tp, 0, seed=opts.seed, amplitude=0.5 * opts.amplitude))
    X0 = seeding.resample(seed.t, seed.X, tg)

    def bc(ya, yb):
        parts = [ya[S] - s_val]
        if gfun is not None:
            parts.append(np.asarray(gfun(ya, cp.p)[0]).ravel())
        return np.concatenate(parts + [yb[E] - e_val])

    nS = len(S)

    def bc_jac(ya, yb):
        A = np.zeros((n, n))
        B = np.zeros((n, n))
        A[: nS + nC] = start_rows(n, S, None if gfun is None else np.asarray(gfun(ya, cp.p)[1]))
        for b, i in enumerate(E):
            B[nS + nC + b, i] = 1.0
        return A, B

    res = solve_bvp(num.f, bc, tg, X0, fun_jac=num.jac, bc_jac=bc_jac, tol=opts.tol, max_nodes=opts.max_nodes,
                    verbose=2 if opts.verbose else 0)
    info = {"method": "scipy solve_bvp (analytic Jacobian)", "mesh_nodes": len(res.x), "iterations": res.niter,
            "seeds": 1, "status": res.status, "seed": seed.label}
    sol = build_solution(cp, tp.T, tp.start, tp.end, res.x, res.y, solver_success=res.success, message=res.message,
                         info=info, tol=max(opts.tol, 1e-8), verify_tol=opts.verify_tol)
    sol.info["time"] = time.perf_counter() - t_begin
    return sol
