"""Second-order check of an extremal: conjugate points of the Jacobi (variational) equations.

Theorems 1 and 2 (and every classical form) are *necessary* conditions: an
extremal found by :func:`bhutils.solve` need not be a minimum.  The classical
test of the second order is Jacobi's: a normal extremal with an invertible
Hessian of the cost in the controls (Legendre's condition, the Hessian the
theorems invert) stops being a minimum once it passes a point conjugate to its
start.  For a two-point problem ẋ = f(x) with some states fixed at t = 0 and
some at t = T, a time t_c is conjugate to 0 when a nonzero variation of the
*unknown* initial values leaves the fixed end states unchanged to first order:

    δẋ = ∂f/∂x(x(t)) δx,   δx(0) = V c,   and   δx_E(t_c) = Y_E(t_c) c = 0,

with V the directions of the initial values that the start conditions leave
free (the states not in ``fixed_start``; for the multiplier forms only the
directions that also keep the ``start_conditions``, their null space) and E the
states in ``fixed_end``.  So t_c is a zero of det Y_E(t), the Jacobian of the
end states with respect to the unknown initial values: exactly the matrix a
shooting method must invert, which is why a solver's Newton iteration degrades
near conjugate points.  For a normal extremal with the strengthened Legendre
condition (the Hessian positive definite) and no conjugate time in (0, T], the
extremal is a strict local minimum among nearby curves with the same end
points; a conjugate time inside (0, T) means that it is not a minimum (for a
strictly normal extremal; abnormal ones, such as Martinet's, are not treated).

:func:`conjugate_times` integrates the state and the variational equation
together with scipy's DOP853 integrator (tight tolerances; the products
∂f/∂x·δx by CasADi's automatic differentiation of the system's sympy
right-hand side; nothing of the boundary-value solver is reused), samples a
scale-free determinant of Y_E on a fine grid, and locates its sign changes by
Brent's method.  Zeros of even multiplicity (no sign change) are found as
interior minima of the block's smallest singular value that fall to its error
bound.  Directions that never move the end states (an exact symmetry, or a
multiplier that does not act on the motion, e.g. for a constraint that is
holonomic) make Y_E singular for *all* t; they are detected as a common kernel
of Y_E over the grid, together with the end-state combinations that no
variation reaches (a common cokernel), and quotiented out; the result says so.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import sympy as sp
from scipy.integrate import DOP853, OdeSolution
from scipy.linalg import null_space
from scipy.optimize import brentq, minimize_scalar

from .errors import BHError, ConvergenceError

__all__ = ["ConjugateResult", "conjugate_times"]


@dataclass(frozen=True)
class ConjugateResult:
    """Conjugate points of one extremal (see :func:`conjugate_times`).

    Attributes
    ----------
    first : float or None
        The first conjugate time in (0, T], or None if there is none.
    times : tuple of float
        Every conjugate time found in (0, T] (a time within ``end_tol``·T of T is reported as T).
    kinds : tuple of str
        For each of ``times``: ``"sign change"`` of the determinant (odd
        multiplicity) or ``"touch"`` (the smallest singular value falls to its
        error bound between two samples without a sign change: a zero of even
        multiplicity, or two zeros closer than the grid spacing).
    later : tuple of float
        Conjugate times found beyond T, in the extension (T, (1 + extend) T].
    T : float
        The horizon of the extremal.
    t, det, sigma : ndarray
        The sampling grid on (0, (1 + extend) T]; the determinant of the
        (reduced) Jacobi block balanced at each t to unit rows and columns
        (in [−1, 1], with the sign of det Y_E; it changes sign at conjugate
        times of odd multiplicity); and the smallest singular value of the block
        under one fixed scaling (it vanishes at every conjugate time).  For plotting.
    unknowns : tuple of Symbol
        The states whose initial values are unknown (the directions' support).
    end_states : tuple of Symbol
        The states fixed at T (the rows of Y_E).
    directions : ndarray, shape (n_states, d)
        The initial variations V (orthonormal; the null space of the start
        conditions for multiplier forms).
    kernel : ndarray, shape (d, k)
        Combinations of the directions that leave the end states fixed for all
        t (quotiented out; k = 0 if none).
    cokernel : ndarray, shape (d, k')
        Combinations of the end states that no variation changes, for all t.
    quotient : str
        What was quotiented out, in words ("" if nothing).
    searched_from : float
        The first sampled time at which the block is resolved (σ_min above its
        error bound): no conjugate time before it can be detected.
    notes : tuple of str
        Anything else worth knowing (e.g. the extension beyond T stopped early).
    legendre : float or None
        The smallest eigenvalue of the system's Hessian (∂²C/∂u², ∂²C/∂a²) along
        the extremal, where it is an expression in the states; positive is the
        strengthened Legendre condition.
    """

    first: float | None
    times: tuple
    kinds: tuple
    later: tuple
    T: float
    t: np.ndarray = field(repr=False)
    det: np.ndarray = field(repr=False)
    sigma: np.ndarray = field(repr=False)
    unknowns: tuple = ()
    end_states: tuple = ()
    directions: np.ndarray = field(default=None, repr=False)
    kernel: np.ndarray = field(default=None, repr=False)
    cokernel: np.ndarray = field(default=None, repr=False)
    quotient: str = ""
    legendre: float | None = None
    searched_from: float = float("nan")
    notes: tuple = ()
    end_tol: float = 1e-6

    @property
    def interior(self) -> tuple:
        """Conjugate times strictly inside (0, T): the extremal is not a minimum if there is one."""
        return tuple(t for t in self.times if t < self.T * (1 - self.end_tol))


def _check(solution):
    system = getattr(solution, "system", None)
    if system is None:
        raise BHError("conjugate_times needs a Solution from bhutils.solve (it has no system attached)")
    if not getattr(solution, "converged", False):
        raise ConvergenceError(
            "conjugate_times needs a converged extremal; this Solution is not converged "
            f"({getattr(solution, 'reason', '') or 'no reason given'}). Solve the boundary-value problem "
            "again (another guess or more starts) before testing the second-order conditions",
            solution,
        )
    if not system.fixed_end:
        raise BHError(
            f"the system {system.name!r} has no fixed_end states: conjugate points are defined for "
            "two-point problems whose end states are prescribed"
        )
    if system.inputs:
        raise BHError(f"the system {system.name!r} has exogenous inputs {list(map(str, system.inputs))}; "
                      "conjugate_times needs the closed system of necessary conditions")
    return system


def _parameters(system, values: Mapping) -> dict:
    byname = {str(k): v for k, v in dict(values or {}).items()}
    missing = [p for p in system.parameters if str(p) not in byname]
    if missing:
        raise BHError(f"the Solution lacks numbers for the parameters {sorted(map(str, missing))}")
    return {p: float(byname[str(p)]) for p in system.parameters}


def _initial_directions(system, x0, params) -> tuple[np.ndarray, tuple]:
    """Orthonormal variations of x(0) that keep fixed_start and the start conditions."""
    N = system.size
    fixed = set(system.fixed_start)
    free = [i for i, s in enumerate(system.states) if s not in fixed]
    U = np.zeros((N, len(free)))
    U[free, range(len(free))] = 1.0
    if system.start_conditions:
        G = sp.Matrix(system.start_conditions).jacobian(system.states).subs(params)
        Gx = np.array(sp.lambdify(system.states, G, modules="numpy")(*x0), dtype=float)
        K = null_space(Gx @ U)
        U = U @ K
    return U, tuple(system.states[i] for i in free)


def _variational_function(system, params, d: int):
    """CasADi function (x, Y) → [f(x); ∂f/∂x(x) Y] stacked column-wise (Y is n_states × d).

    For a mass-matrix system M(x)(ẋ, z) = r(x), f is the ẋ block of M⁻¹r.
    """
    import casadi as ca

    from .casadi_bridge import to_casadi

    N = system.size
    x = ca.SX.sym("x", N)
    rhs = to_casadi(list(system.rhs.subs(params)), [system.states], "rhs")(x)
    if system.mass is not None:
        M = to_casadi(list(system.mass.subs(params)), [system.states], "mass")(x)
        k = system.mass.shape[0]
        rhs = ca.solve(ca.reshape(M, k, k).T, rhs)[:N]
    Y = ca.SX.sym("Y", N, d)
    JY = ca.jtimes(rhs, x, Y)
    return ca.Function("variational", [x, Y], [ca.vertcat(rhs, ca.reshape(JY, N * d, 1))])


def _integrate(rhs, y0, T, T_ext, rtol, atol, end_tol, budget: float = 3.0):
    """Dense DOP853 solution on [0, T_ext]; the part beyond T gets a step budget.

    The extension past T only brackets a conjugate point at T; the extremal may
    run into a singularity of the equations soon after T (the falling disc lies
    flat), where the step size collapses.  Beyond T at most ``budget`` times the
    steps used on [0, T] are taken.  Returns (OdeSolution, horizon reached, notes).
    """
    solver = DOP853(rhs, 0.0, y0, T_ext, rtol=rtol, atol=atol)
    ts, pieces, steps_to_T, notes = [0.0], [], None, []
    with np.errstate(all="ignore"):
        while solver.status == "running":
            message = solver.step()
            if solver.status == "failed":
                break
            ts.append(solver.t)
            pieces.append(solver.dense_output())
            if steps_to_T is None and solver.t >= T:
                steps_to_T = len(pieces)
            if steps_to_T is not None and solver.status == "running" and len(pieces) > (1 + budget) * steps_to_T:
                message = f"step budget of {budget:g}× the steps on [0, T] spent"
                break
    reached = ts[-1]
    if reached < T * (1 + 2 * end_tol):
        raise BHError(f"the variational equation could not be integrated to T = {T:g} (stopped at t = {reached:g}: "
                      f"{message}); is the extremal near a singularity of the equations?")
    if reached < T_ext:
        notes.append(f"the extension beyond T stopped at t = {reached:.6g} ({message})")
    return OdeSolution(ts, pieces), reached, notes


def _balancing(M: np.ndarray, sweeps: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Positive (D_r, D_c) that make the rows and columns of D_r M D_c of unit norm (alternating sweeps)."""
    Dr, Dc = np.ones(M.shape[0]), np.ones(M.shape[1])
    with np.errstate(all="ignore"):
        for _ in range(sweeps):
            r = np.linalg.norm(Dr[:, None] * M * Dc[None, :], axis=1)
            Dr = np.where(r > 0, Dr / r, Dr)
            c = np.linalg.norm(Dr[:, None] * M * Dc[None, :], axis=0)
            Dc = np.where(c > 0, Dc / c, Dc)
    return Dr, Dc


def _common_null(blocks: list[np.ndarray], tol: float) -> np.ndarray:
    """Orthonormal vectors v with B v ≈ 0 for every block B (each scaled to unit norm)."""
    stack = np.vstack([B / max(np.linalg.norm(B), 1e-300) for B in blocks])
    _, s, Vt = np.linalg.svd(stack, full_matrices=False)
    s = np.concatenate([s, np.zeros(Vt.shape[0] - len(s))])
    small = s <= tol * s[0]
    return Vt[small].T


def _scaled(Y: np.ndarray, err: np.ndarray, sweeps: int = 12):
    """(det Z, σ_min(Z), a bound on ‖ΔZ‖) for Z = D_r Y D_c balanced to unit rows and columns.

    ``Y`` has shape (..., d, d'), a batch of blocks, and ``err`` bounds the
    error of each entry of Y.  The positive diagonal scalings (alternating row
    and column normalisation) remove the units of the states and the powers of
    t by which the Jacobi block of a nonholonomic system is graded; det Z has
    the sign of det Y, |det Z| ≤ 1, and both vanish exactly where Y is
    singular.  The same scalings applied to ``err`` bound the error ΔZ; where
    σ_min(Z) exceeds ‖ΔZ‖ the sign of det Z is certain (Weyl's inequality).
    A non-square block gets σ_min in place of the determinant.
    """
    Z = np.array(Y, dtype=float)
    Ez = np.array(err, dtype=float)
    batch = Z.shape[:-2]
    if Z.shape[-1] == 0:
        return np.ones(batch), np.ones(batch), np.zeros(batch)
    with np.errstate(all="ignore"):
        for k in range(2 * sweeps + 1):
            axis = -1 if k % 2 == 0 else -2
            norm = np.linalg.norm(Z, axis=axis, keepdims=True)
            Z, Ez = Z / norm, Ez / norm
    bad = ~np.all(np.isfinite(Z), axis=(-2, -1))
    Z[bad], Ez[bad] = 0.0, np.inf  # a zero row or column: singular, and unresolved
    sigma = np.linalg.svd(Z, compute_uv=False)[..., -1]
    det = np.linalg.det(Z) if Z.shape[-1] == Z.shape[-2] else sigma
    return det, sigma, np.sqrt(np.sum(Ez**2, axis=(-2, -1)))


def conjugate_times(solution, *, extend: float = 0.05, samples: int = 2001, t_min: float = 1e-3,
                    rtol: float = 1e-11, atol: float = 1e-12, atol_variations: float = 1e-15,
                    kernel_tol: float = 1e-8, safety: float = 1e3,
                    end_tol: float = 1e-6) -> ConjugateResult:
    """The times conjugate to t = 0 along a converged extremal (Jacobi's second-order condition).

    Parameters
    ----------
    solution : Solution
        A converged solution of a two-point problem of necessary conditions
        (Theorem 1 or 2, a Pontryagin or multiplier form) from :func:`bhutils.solve`.
    extend : float
        The variational equation is integrated to (1 + extend)·T, so that a
        conjugate point at T itself is bracketed; those found beyond T are ``later``.
    samples : int
        Grid points on [t_min·T, (1 + extend)·T] at which the determinant is sampled.
    t_min : float
        Start of the sampling grid, as a fraction of T (the block vanishes at t = 0).
    rtol, atol, atol_variations : float
        Tolerances of scipy's DOP853: relative, absolute for the state,
        absolute for the variations (which start as orthonormal vectors).
    kernel_tol : float
        A direction whose relative singular value over the whole grid is below
        this is a persistent kernel (quotiented out).
    safety : float
        Factor on the local error tolerances (atol_variations + rtol·max|Y| per
        entry, the maximum over [0, t]) that bounds the global error of the
        Jacobi block.  A sample is resolved where the balanced block's smallest
        singular value exceeds the bound: only there is the sign of the
        determinant certain, so sign changes are looked for between resolved
        samples (near t = 0 the block of a nonholonomic system vanishes like a
        high power of t and is not resolved).  An interior minimum of σ_min
        (under the fixed scaling of ``sigma``) that falls below the bound
        without a sign change is a conjugate point of even multiplicity.
    end_tol : float
        A conjugate time within end_tol·T of T is reported as T.

    Returns
    -------
    ConjugateResult

    Raises
    ------
    ConvergenceError
        The solution is not converged.
    BHError
        The solution has no system, the system fixes no end states, or the
        integration of the variational equation fails.

    Examples
    --------
    >>> from bhutils import examples, solve
    >>> from bhutils.optimal import kinematic_optimal_control
    >>> E = examples.heisenberg()
    >>> sol = solve(kinematic_optimal_control(E.basis, E.cost), E.T, E.start, E.end)
    >>> res = conjugate_times(sol)          # the circle closes at T: conjugate there
    >>> abs(res.first - E.T) < 1e-6, res.interior
    (True, ())
    """
    system = _check(solution)
    params = _parameters(system, solution.parameters)
    T = float(solution.T)
    x0 = np.asarray(solution.x[:, 0], dtype=float)
    N = system.size
    V, unknowns = _initial_directions(system, x0, params)
    d = V.shape[1]
    E = [system.states.index(s) for s in system.fixed_end]
    if d != len(E):
        raise BHError(f"the two-point problem is not square: {d} unknown initial directions for "
                      f"{len(E)} fixed end states")
    F = _variational_function(system, params, d)

    def rhs(t, y):
        return F(y[:N], y[N:].reshape(d, N).T).full().ravel()

    tols = np.concatenate([np.full(N, atol), np.full(N * d, atol_variations)])
    flow, T_ext, notes = _integrate(rhs, np.concatenate([x0, V.T.ravel()]), T, (1.0 + extend) * T, rtol, tols,
                                    end_tol)

    def block(t):
        """Y_E at a time t (shape (d, d)) or at an array of times (shape (len(t), d, d))."""
        Y = flow(t)[N:]  # columns of Y stacked: Y[k·N + i] = δx_i of direction k
        Y = Y.reshape((d, N) + Y.shape[1:])
        return np.moveaxis(Y, 0, -1)[..., E, :] if Y.ndim == 2 else np.moveaxis(Y, (2, 1, 0), (0, 1, 2))[:, E, :]

    grid = np.linspace(t_min * T, T_ext, samples)
    blocks = block(grid)
    # A persistent kernel / cokernel: common to every sampled block.
    sub = blocks[:: max(1, samples // 200)]
    K = _common_null(sub, kernel_tol)
    W = _common_null([B.T for B in sub], kernel_tol)
    Kp = null_space(K.T) if K.shape[1] else np.eye(d)
    Wp = null_space(W.T) if W.shape[1] else np.eye(d)
    note = []
    if K.shape[1]:
        names = ", ".join(_combination(K[:, j], V, system.states) for j in range(K.shape[1]))
        note.append(f"{K.shape[1]} direction(s) of the initial values never move the end states "
                    f"({names}); quotiented out")
    if W.shape[1]:
        names = ", ".join(_combination(W[:, j], np.eye(len(E)), system.fixed_end) for j in range(W.shape[1]))
        note.append(f"{W.shape[1]} combination(s) of the end states are never changed ({names}); "
                    "quotiented out")

    absW, absK = np.abs(Wp), np.abs(Kp)

    # The global error of Y(t) scales with the largest |Y| met on [0, t], not with |Y(t)|, which
    # vanishes where a Jacobi field crosses zero.
    running = np.maximum.accumulate(np.abs(blocks), axis=0)

    def reduced(Y, t=None):
        """The reduced block(s) Wᵀ Y K at the grid (t None) or at time t, and bounds on their errors."""
        size = running if t is None else running[min(np.searchsorted(grid, t), samples - 1)]
        err = safety * (atol_variations + rtol * size)
        return (np.einsum("ia,...ij,jb->...ab", Wp, Y, Kp),
                np.einsum("ia,...ij,jb->...ab", absW, err, absK))

    red, red_err = reduced(blocks)
    det, sigma_bal, noise = _scaled(red, red_err)
    trusted_mask = sigma_bal > noise
    trusted = np.nonzero(trusted_mask)[0]
    square = Wp.shape[1] == Kp.shape[1]

    def det_at(t):
        return float(_scaled(*reduced(block(t), t))[0])

    found = []
    if square:
        for i, j in zip(trusted[:-1], trusted[1:]):
            if np.sign(det[i]) * np.sign(det[j]) < 0:
                found.append((brentq(det_at, grid[i], grid[j], xtol=1e-14 * T, rtol=1e-14), "sign change"))
    # Zeros without a sign change (even multiplicity, or a non-square reduced block).  Balancing at
    # each t would hide them (c·I balances to I for every c ≠ 0), so σ_min is taken with one fixed
    # scaling: the balancing of the largest magnitudes each entry reaches on the resolved samples.
    if len(trusted):
        Dr, Dc = _balancing(np.max(np.abs(red[trusted]), axis=0))
    else:
        Dr, Dc = np.ones(red.shape[-2]), np.ones(red.shape[-1])

    def fixed(Y_red, Y_err):
        Z = Dr[:, None] * Y_red * Dc[None, :]
        Ez = Dr[:, None] * Y_err * Dc[None, :]
        smin = np.linalg.svd(Z, compute_uv=False)[..., -1] if Z.shape[-1] else np.ones(Z.shape[:-2])
        return smin, np.sqrt(np.sum(Ez**2, axis=(-2, -1)))

    sigma, _ = fixed(red, red_err)
    first = trusted[0] if len(trusted) else samples
    for k in range(max(first, 1), samples - 1):
        if not (sigma[k] <= sigma[k - 1] and sigma[k] < sigma[k + 1]):
            continue
        resolved = trusted_mask[k - 1] and trusted_mask[k + 1]
        if square and resolved and np.sign(det[k - 1]) * np.sign(det[k + 1]) < 0:
            continue  # a sign change, found above
        # σ² is smooth at an isolated zero, which Brent's parabolic steps locate precisely.
        opt = minimize_scalar(lambda t: float(fixed(*reduced(block(t), t))[0]) ** 2,
                              bounds=(grid[k - 1], grid[k + 1]), method="bounded", options={"xatol": 1e-13 * T})
        smin, bound = fixed(*reduced(block(opt.x), opt.x))
        if smin <= bound and not any(abs(opt.x - t) <= 1e-9 * T for t, _ in found):
            found.append((float(opt.x), "touch"))
    searched = float(grid[trusted[0]]) if len(trusted) else float("nan")
    found.sort()
    times, kinds, later = [], [], []
    for t, kind in found:
        if t <= T * (1 + end_tol):
            times.append(T if abs(t - T) <= end_tol * T else float(t))
            kinds.append(kind)
        else:
            later.append(float(t))
    return ConjugateResult(
        first=times[0] if times else None, times=tuple(times), kinds=tuple(kinds), later=tuple(later), T=T,
        t=grid, det=det, sigma=sigma, unknowns=unknowns, end_states=tuple(system.fixed_end), directions=V,
        kernel=K, cokernel=W, quotient="; ".join(note), legendre=_legendre(system, params, solution),
        searched_from=searched, notes=tuple(notes), end_tol=end_tol,
    )


def _combination(c: np.ndarray, basis: np.ndarray, names) -> str:
    """A readable combination Σ c_k name_k of states, scaled so that its largest coefficient is 1."""
    v = basis @ c
    v = v / v[np.argmax(np.abs(v))]
    out = ""
    for coef, name in zip(v, names):
        if abs(coef) <= 1e-6:
            continue
        sign = "−" if coef < 0 else "+"
        mag = "" if abs(abs(coef) - 1) <= 1e-9 else f"{abs(coef):.3g}·"
        out += (f" {sign} " if out else ("−" if coef < 0 else "")) + mag + str(name)
    return out


def _legendre(system, params, solution) -> float | None:
    H = system.hessian
    if H is None:
        return None
    H = sp.Matrix(H).subs(params)
    if not H.free_symbols <= set(system.states):
        return None  # written in controls that are not states (Pontryagin forms)
    f = sp.lambdify(system.states, H, modules="numpy")
    X = np.asarray(solution.x, dtype=float)
    return float(min(np.linalg.eigvalsh(np.array(f(*X[:, k]), dtype=float)).min() for k in range(X.shape[1])))
