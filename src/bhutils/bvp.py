"""Two-point boundary-value solver for the optimal-control necessary conditions.

The Boltzmann–Hamel optimal-control equations (Theorems 1 and 2) and the
classical multiplier forms are first-order systems ẋ = f(x) in which some
states are prescribed at t = 0 and t = T (the coordinates, and for dynamic
problems the free quasi-velocities); the others (quasi-velocities,
multipliers μ, costates) are unknown at both ends.  :func:`solve` finds such
extremals.

Indirect method (default, ``method="indirect"``)
    Multiple shooting: [0, T] is cut into ``segments`` pieces (16 by default);
    on each the right-hand side (translated once from sympy to CasADi) is
    integrated by ``steps`` fixed steps of the explicit Runge–Kutta method of
    order 8 with the Dormand–Prince 8(5,3) tableau.  One step of all segments,
    with its transition matrix propagated exactly through the stages, is a
    CasADi function compiled to machine code once per machine
    (:mod:`bhutils.shooting`, :mod:`bhutils.native`).  The unknowns are the
    states at the segment nodes; the equations are the boundary conditions
    and the continuity of the segments.  Newton's method solves them: each
    linear system is condensed onto the free initial values (a square system
    of the size of the end conditions, solved by truncated SVD: the Heisenberg extremals come in a
    one-parameter family, so the Jacobian is singular at the solution), with
    a backtracking line search, a Levenberg–Marquardt fallback and the full
    block system when condensing is unstable.  A first phase uses half the
    steps; after it, and after every mesh refinement, the last factorisation
    is reused (chord steps) while it still contracts.  After convergence the
    steps are halved once to estimate the integration error; the mesh is
    refined until that estimate is below ``tol / 10``.  The cost ∫ C dt is
    integrated with the states by the same order-8 method.

Starting guesses (``guess=None``)
    The default (``seeding="direct"``) solves the original problem by a coarse
    Legendre–Gauss collocation (:func:`bhutils.direct.solve_direct`, written
    independently of the necessary conditions; 3 intervals, IPOPT tolerance
    10⁻²) from ``starts`` guesses (1 by default: the straight line between the
    endpoints with a small smooth bump; more give larger random bumps).  Each
    distinct local minimum of the NLP seeds Newton: a direct method descends
    the cost, so it lands near a minimum rather than near any extremal.  If
    Newton converges from none of them, a finer, tighter collocation (4× the
    intervals, tolerance 10⁻⁸) seeds it again, and only then random guesses:
    the coordinates blend smoothly from ``start`` to ``end`` plus a random
    smooth perturbation (deterministic given ``seed``).  In every case the
    states the guess lacks are recovered layer by layer by pointwise least
    squares on the equations themselves: a state whose equation involves
    unknown states fixes them from its finite-difference derivative (q̇ = Φu
    gives u; u̇ = a gives a; eq. 9 or 13 gives the multipliers μ).  The
    cheapest converged extremal is returned; the distinct ones are listed in
    ``Solution.extremals``.

Singular starts
    At the straight-line Heisenberg guess (u ≡ 0, μ = 0) z(T) is insensitive
    to every unknown, so the Newton equation J δ = −r has no solution.  This is
    what :func:`solve` detects as "the necessary conditions are singular at the
    start": the least-squares Newton step leaves more than 10⁻⁶ of the residual
    unexplained at the first iteration.  Such a start is re-drawn with a
    larger perturbation (``on_singular="perturb"``, the default) or reported
    with :class:`~bhutils.errors.SingularError` (``on_singular="raise"``).

Verification
    :func:`verify` re-integrates the solution from its initial state with
    ``solve_ivp`` (LSODA, rtol 1e-11, atol 1e-12) and compares the end state
    with ``end`` and the whole trajectory with the solver's one.

``method="solve_bvp"`` is a reference path through :func:`scipy.integrate.solve_bvp`
with the analytic Jacobian; ``method="direct"`` delegates to
:func:`bhutils.direct.solve_direct`.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable, Mapping, Sequence

import numpy as np
import sympy as sp

from .errors import BHError, ConvergenceError, ShapeError, SingularError, SymbolError, check_horizon
from .solution import Solution
from .shooting import PointKernels, SegmentKernels
from .system import FirstOrderSystem, symbol_name

__all__ = ["solve", "compile", "verify", "build_solution", "CompiledProblem", "Solution",
           "VERIFY_TOL", "DEFAULT_STARTS"]

#: Terminal mismatch of the re-integration below which a solution counts as verified.
VERIFY_TOL = 1e-6
#: Number of diverse starts used when ``starts`` is not given.
DEFAULT_STARTS = 1

_DEBUG = False
_METHOD_VERIFY = "LSODA"
_RTOL_VERIFY = 1e-11
_ATOL_VERIFY = 1e-12


# ----------------------------------------------------------------------------- compilation
class CompiledProblem:
    """A system translated to CasADi once, with its parameter values bound.

    Built by :func:`compile`; pass it to :func:`solve` instead of the system to
    reuse the compiled functions (the translation is also cached per system).
    """

    def __init__(self, system: FirstOrderSystem, parameters: Mapping | None = None, _core=None):
        self.system = system
        self.core = _core if _core is not None else _core_for(system)
        self.parameters = _parameter_values(system, parameters)
        self.p = np.array([self.parameters[s] for s in system.parameters], dtype=float)

    @property
    def states(self):
        return self.system.states

    @property
    def n(self):
        return len(self.system.states)

    def __repr__(self):
        return f"CompiledProblem({self.system!r}, parameters={ {str(k): v for k, v in self.parameters.items()} })"


class _Core:
    """Parameter-independent CasADi functions of one system (cached per system)."""

    def __init__(self, system: FirstOrderSystem):
        import casadi as ca

        from .casadi_bridge import to_casadi

        if system.inputs:
            raise SymbolError(
                f"the system has exogenous inputs {sorted(map(str, system.inputs))}; "
                "substitute them (or make them states) before solving a two-point problem"
            )
        self.ca = ca
        self.system = system
        states, params = list(system.states), list(system.parameters)
        n, npar = len(states), len(params)
        self.n = n
        args = [states, params]
        if system.mass is None:
            self.sym = ca.SX
            x = ca.SX.sym("x", n)
            p = ca.SX.sym("p", npar)
            f = to_casadi(list(system.rhs), args, "rhs")(x, p)
            z = ca.SX(0, 1)
            alg = []
        else:
            # The mass matrix is factorised numerically at every evaluation (a QR linear-solver node):
            # a symbolic solve of a (2n+m)-square matrix makes expressions too large to compile.
            self.sym = ca.MX
            x = ca.MX.sym("x", n)
            p = ca.MX.sym("p", npar)
            k = system.mass.shape[0]
            Mf = to_casadi(list(system.mass), args, "mass")(x, p)
            rf = to_casadi(list(system.rhs), args, "r")(x, p)
            Mm = ca.reshape(Mf, k, k).T  # sympy lists row by row
            y = ca.solve(Mm, rf, "qr")
            f, z = y[:n], y[n:]
            alg = list(system.algebraic)
        cost = system.cost
        zero = self.sym.zeros(1, 1)
        c = to_casadi([sp.sympify(cost)], [states + alg, params], "cost")(ca.vertcat(x, z), p) if cost is not None else zero
        names = list(system.controls)
        if names:
            u = to_casadi([sp.sympify(e) for e in system.controls.values()], [states + alg, params], "controls")(ca.vertcat(x, z), p)
        else:
            u = self.sym(0, 1)
        self.control_names = tuple(names)
        self.p = p
        self.Faug = ca.Function("Faug", [x, p], [ca.vertcat(f, c)])
        Jf = ca.jacobian(f, x)
        self.FJ = ca.Function("FJ", [x, p], [f, Jf])
        self.FdF = ca.Function("FdF", [x, p], [f, ca.mtimes(Jf, f)])
        self.out = ca.Function("out", [x, p], [u, c])
        if system.start_conditions:
            xs, ps = ca.SX.sym("x", n), ca.SX.sym("p", npar)
            g = to_casadi(list(system.start_conditions), args, "start")(xs, ps)
            # Evaluated once per Newton iteration only: CasADi's virtual machine is fast enough.
            self.start_conditions = ca.Function("start", [xs, ps], [g, ca.densify(ca.jacobian(g, xs))])
        else:
            self.start_conditions = None
        self._maps: dict = {}
        self.deps = self._dependencies()

    def _dependencies(self) -> list[set]:
        s = self.system
        index = {x: i for i, x in enumerate(s.states)}
        if s.mass is not None:
            # ẋ comes from a linear solve: every state may enter every equation.
            return [set(range(self.n)) for _ in range(self.n)]
        return [{index[v] for v in e.free_symbols if v in index} for e in s.rhs]

    def layers(self, known: frozenset) -> list[tuple[list[int], list[int]]]:
        """The order in which a guess recovers states from ``known`` ones (see ``_layered_guess``).

        Each layer is (E, U): the known states E whose equations involve the
        still-unknown states U, which the layer fixes.  Cached per starting set.
        """
        key = ("layers", known)
        if key not in self._maps:
            plan, have = [], set(known)
            for _ in range(self.n):
                E = sorted(i for i in have if self.deps[i] - have)
                U = sorted(set().union(*(self.deps[i] - have for i in E))) if E else []
                if not U:
                    break
                plan.append((E, U))
                have |= set(U)
            self._maps[key] = plan
        return self._maps[key]

    def kernels(self, M: int) -> SegmentKernels:
        """The compiled shooting kernels for M segments (built once per M)."""
        key = ("segments", int(M))
        if key not in self._maps:
            self._maps[key] = SegmentKernels(self, M)
        return self._maps[key]

    @property
    def points(self) -> PointKernels:
        """The compiled point-wise kernels (built once)."""
        if "points" not in self._maps:
            self._maps["points"] = PointKernels(self)
        return self._maps["points"]


_CORES: dict[int, tuple] = {}


def _core_for(system: FirstOrderSystem) -> _Core:
    hit = _CORES.get(id(system))
    if hit is not None and hit[0]() is system:
        return hit[1]
    core = _Core(system)
    key = id(system)
    _CORES[key] = (weakref.ref(system), core)
    weakref.finalize(system, _CORES.pop, key, None)
    return core


def _system_of(problem) -> FirstOrderSystem:
    if isinstance(problem, CompiledProblem):
        return problem.system
    if isinstance(problem, FirstOrderSystem):
        return problem
    sys_ = getattr(problem, "system", None)
    if isinstance(sys_, FirstOrderSystem):
        return sys_
    raise TypeError(f"expected a FirstOrderSystem (or an object with .system); got {type(problem).__name__}")


def _parameter_values(system: FirstOrderSystem, parameters: Mapping | None) -> dict:
    given = dict(parameters or {})
    byname = {symbol_name(s): s for s in system.parameters}
    values = {}
    unknown = []
    for k, v in given.items():
        sym = k if k in system.parameters else byname.get(symbol_name(k))
        if sym is None:
            unknown.append(str(k))
            continue
        fv = float(v)
        if not np.isfinite(fv):
            raise BHError(f"the value of the parameter {sym} is not finite: {v}")
        values[sym] = fv
    if unknown:
        raise SymbolError(f"values given for symbols that are not parameters of the system: {sorted(unknown)}")
    missing = [s for s in system.parameters if s not in values]
    if missing:
        raise SymbolError(
            f"the system has parameters without values: {sorted(map(str, missing))}; "
            "pass parameters={symbol: number, ...}"
        )
    return values


def compile(problem, parameters: Mapping | None = None) -> CompiledProblem:  # noqa: A001 - the natural name
    """Translate ``problem`` to CasADi (once per system) and bind parameter values.

    The result can be passed to :func:`solve` in place of the system.
    """
    if isinstance(problem, CompiledProblem):
        if parameters is None:
            return problem
        return CompiledProblem(problem.system, parameters, _core=problem.core)
    return CompiledProblem(_system_of(problem), parameters)


# ----------------------------------------------------------------------------- validation
def _check_boundary(system: FirstOrderSystem, values: Mapping, fixed: Sequence, which: str) -> dict:
    if not isinstance(values, Mapping):
        raise BHError(f"{which} must be a dict {{state symbol: number}}; got {type(values).__name__}")
    byname = {symbol_name(s): s for s in system.states}
    states, fixed_set = set(system.states), set(fixed)
    out, unknown, extra = {}, [], []
    for k, v in values.items():
        sym = k if k in states else byname.get(symbol_name(k))
        if sym is None:
            unknown.append(str(k))
            continue
        if sym not in fixed_set:
            extra.append(str(sym))
            continue
        try:
            fv = float(v)
        except (TypeError, ValueError):
            raise BHError(f"{which} value for {sym} is not a number: {v!r}") from None
        if not np.isfinite(fv):
            raise BHError(f"{which} value for {sym} is not finite: {v}")
        out[sym] = fv
    if unknown:
        raise SymbolError(f"{which} names symbols that are not states of the system: {sorted(unknown)}")
    if extra:
        raise SymbolError(
            f"{which} prescribes states that are free at that end: {sorted(extra)} "
            f"(the fixed ones are {', '.join(map(str, fixed))})"
        )
    missing = [s for s in fixed if s not in out]
    if missing:
        raise SymbolError(f"{which} is missing values for the fixed states {[str(s) for s in missing]}")
    return out


# ----------------------------------------------------------------------------- guesses
def _guess_from_user(guess, system, T: float, nodes: np.ndarray) -> np.ndarray:
    n = len(system.states)
    if isinstance(guess, Solution):
        if tuple(guess.states) != tuple(system.states):
            raise ShapeError("the guess Solution has different states from the problem")
        tg = np.asarray(guess.t, float)
        return _resample(tg * (T / tg[-1]), np.asarray(guess.x, float), nodes)
    if callable(guess):
        X = np.asarray(guess(nodes), dtype=float)
        if X.shape != (n, len(nodes)):
            raise ShapeError(f"guess(t) must return shape ({n}, len(t)) = ({n}, {len(nodes)}); got {X.shape}")
        return X
    if isinstance(guess, tuple) and len(guess) == 2:
        tg, X = (np.asarray(g, dtype=float) for g in guess)
        if tg.ndim != 1 or X.shape != (n, len(tg)) or len(tg) < 2:
            raise ShapeError(f"guess (t, x) needs x of shape ({n}, len(t)); got t {tg.shape}, x {X.shape}")
        return _resample(tg, X, nodes)
    X = np.asarray(guess, dtype=float)
    if X.ndim != 2 or X.shape[0] != n or X.shape[1] < 2:
        raise ShapeError(
            f"a guess array must have shape (n_states, k) = ({n}, k ≥ 2) on an even grid of [0, T]; got {X.shape}"
        )
    if not np.all(np.isfinite(X)):
        raise BHError("the guess contains non-finite values")
    return _resample(np.linspace(0.0, T, X.shape[1]), X, nodes)


def _resample(tg, X, t):
    return np.array([np.interp(t, tg, row) for row in X])


def _layered_guess(cp: CompiledProblem, tg: np.ndarray, coords: dict[int, np.ndarray],
                   fill: np.ndarray, iterations: int = 2, reg: float = 1e-2) -> np.ndarray:
    """States on the grid tg: coordinates given, the rest by pointwise least squares, layer by layer.

    Each layer takes ``iterations`` regularised Gauss–Newton steps, damped
    towards the previous values with weight ``reg`` (relative to the mean
    squared sensitivity): strong damping for random guesses, whose finite
    differences are rough; one lightly damped step for collocation seeds.
    """
    core = cp.core
    n = core.n
    X = np.array(fill, dtype=float)
    known = set(coords)
    for i, row in coords.items():
        X[i] = row
    k = len(tg)
    for E, U in core.layers(frozenset(known)):
        Xdot = _derivative(X[E], tg)
        X0U = X[U].copy()
        for _gn in range(iterations):
            Fv, Jv = core.points.pointwise("fj", X, cp.p)
            Jv = Jv.reshape(n, n, k, order="F").transpose(2, 0, 1)  # (k, n, n)
            res = Fv[E] - Xdot  # (|E|, k)
            Amat = Jv[:, E][:, :, U]  # (k, |E|, |U|)
            AtA = np.einsum("kei,kej->kij", Amat, Amat)
            scale = np.trace(AtA, axis1=1, axis2=2).mean() / len(U) + 1e-300
            lam = reg * scale + 1e-12
            Atb = np.einsum("kei,ek->ki", Amat, -res) - lam * (X[U] - X0U).T
            delta = np.linalg.solve(AtA + lam * np.eye(len(U)), Atb[..., None])[..., 0]
            if not np.all(np.isfinite(delta)):
                break
            X[U] += delta.T
    return X


def _derivative(Y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """dY/dt along axis 1, second order (central inside, one-sided at the ends), as ``np.gradient``."""
    h = np.diff(t)
    if Y.shape[1] < 3 or float(h.max() - h.min()) > 1e-9 * abs(float(h[0])):
        return np.gradient(Y, t, axis=1, edge_order=2)
    h0 = h[0]
    D = np.empty_like(Y)
    D[:, 1:-1] = (Y[:, 2:] - Y[:, :-2]) / (2 * h0)
    D[:, 0] = (-3 * Y[:, 0] + 4 * Y[:, 1] - Y[:, 2]) / (2 * h0)
    D[:, -1] = (3 * Y[:, -1] - 4 * Y[:, -2] + Y[:, -3]) / (2 * h0)
    return D


def _default_guess(cp, T, start, end, rng, amplitude, nodes_fine):
    """Blend start → end for the coordinates plus a random smooth perturbation; the rest by least squares."""
    system = cp.system
    idx = {s: i for i, s in enumerate(system.states)}
    coords = [c for c in (system.coordinates or system.fixed_start) if c in idx]
    tau = nodes_fine / T
    blend = 3 * tau**2 - 2 * tau**3
    q0 = np.array([start.get(c, end.get(c, 0.0)) for c in coords])
    q1 = np.array([end.get(c, start.get(c, 0.0)) for c in coords])
    span = np.abs(q1 - q0)
    L = max(float(span.max()) if span.size else 0.0, 0.1)
    rows = {}
    for j, c in enumerate(coords):
        rows[idx[c]] = q0[j] + (q1[j] - q0[j]) * blend + amplitude * L * _bump(rng, tau)
    fill = np.zeros((cp.n, len(nodes_fine)))
    free = [i for i in range(cp.n) if i not in rows]
    fill[free] = 0.1 * amplitude * rng.standard_normal((len(free), 1))
    return _layered_guess(cp, nodes_fine, rows, fill)


# ----------------------------------------------------------------------------- Newton
class _StartResult:
    __slots__ = ("V", "K", "M", "cost", "ok", "reason", "iterations", "nfev", "residual", "defect", "singular",
                 "strategy")

    def __init__(self, **kw):
        for s in self.__slots__:
            setattr(self, s, kw.get(s))


def _residual(V, xe, S, s_val, E, e_val, g0=None):
    """[fixed start states − values; start conditions g(x(0)); continuity; fixed end states − values]."""
    r_start = V[S, 0] - s_val
    r_cont = (xe[:, :-1] - V[:, 1:]).ravel(order="F")
    r_end = xe[E, -1] - e_val
    if g0 is None:
        return np.concatenate([r_start, r_cont, r_end])
    return np.concatenate([r_start, np.ravel(g0), r_cont, r_end])


def _start_rows(n, S, D0=None):
    """The Jacobian rows of the start conditions: unit rows for the fixed states, then ∂g/∂x(0)."""
    R = np.zeros((len(S), n))
    R[np.arange(len(S)), S] = 1.0
    return R if D0 is None else np.vstack([R, D0])


def _assemble_jacobian(Jseg, n, M, S, E, D0=None):
    R0 = _start_rows(n, S, D0)
    nS, nE = R0.shape[0], len(E)
    rows = nS + n * (M - 1) + nE
    J = np.zeros((rows, n * M))
    J[:nS, :n] = R0
    for j in range(M - 1):
        r0 = nS + j * n
        J[r0 : r0 + n, j * n : (j + 1) * n] = Jseg[:, j * n : (j + 1) * n]
        J[r0 : r0 + n, (j + 1) * n : (j + 2) * n] -= np.eye(n)
    J[rows - nE :, (M - 1) * n :] = Jseg[E, (M - 1) * n :]
    return J


def _lstsq(J, r):
    from scipy.linalg import lstsq

    delta, _, rank, _ = lstsq(J, -r, cond=1e-13, lapack_driver="gelsy", check_finite=False)
    return delta, rank


def _newton_step(J, r, V):
    """The Newton step: LU if J is safely invertible, else a rank-revealing least-squares step.

    Returns (δ, rank, unexplained) with unexplained = ‖J δ + r‖ / ‖r‖.
    """
    rn = float(np.linalg.norm(r))
    try:
        with np.errstate(all="ignore"):
            delta = np.linalg.solve(J, -r)
        if np.all(np.isfinite(delta)):
            lin = float(np.linalg.norm(J @ delta + r))
            if lin <= 1e-10 * rn and np.max(np.abs(delta)) <= 1e6 * (1.0 + np.max(np.abs(V))):
                return delta, J.shape[1], lin / rn
    except np.linalg.LinAlgError:
        pass
    delta, rank = _lstsq(J, r)
    return delta, rank, float(np.linalg.norm(J @ delta + r)) / rn


class _Condensed:
    """The Newton system of multiple shooting, condensed onto the free initial values.

    The continuity equations are linear in the next node, δV_{j+1} = G_j δV_j + c_j,
    so every δV_j = A_j z + b_j is affine in z, the free components of δV_0, and
    the end conditions leave a square |E| × |E| system H z = −g.  This is the
    exact Newton step of the full block system (when H is invertible) at a cost
    linear in M.  ``ok`` is False when the products A_j grow so much that
    condensing loses accuracy (strongly unstable flows); the caller then solves
    the full system.  A factorisation can be reused for several residuals
    (chord steps), see :func:`_newton_core`.
    """

    def __init__(self, Jseg, n, M, S, E, D0=None):
        self.n, self.M, self.S, self.E = n, M, S, E
        G = Jseg.reshape(n, M, n).transpose(1, 0, 2)
        if D0 is None:
            mask = np.ones(n, dtype=bool)
            mask[S] = False
            free = np.flatnonzero(mask)
            self.nF, self.n0, self._P0 = len(free), len(S), None
            A = np.zeros((M, n, len(free)))
            A[0][free, np.arange(len(free))] = 1.0
        else:
            # General start conditions: δV_0 = N z + b_0 with N spanning the null space of their rows.
            R0 = _start_rows(n, S, D0)
            U0, s0, W0 = np.linalg.svd(R0)
            r0 = int(np.count_nonzero(s0 > 1e-12 * s0[0])) if s0.size else 0
            N = W0[r0:].T
            self.nF, self.n0 = N.shape[1], R0.shape[0]
            self._P0 = np.linalg.pinv(R0, rcond=1e-12)
            A = np.zeros((M, n, self.nF))
            A[0] = N
        for j in range(M - 1):
            A[j + 1] = G[j] @ A[j]
        self.G, self.A = G, A
        growth = float(np.max(np.abs(A[-1]))) if A.size else 0.0
        self.ok = bool(np.isfinite(growth) and growth <= 1e8)
        if not self.ok:
            return
        self.GE = G[M - 1][E]
        H = self.GE @ A[M - 1]
        # A truncated-SVD solve: along a family of extremals (the rotations of the Heisenberg circles)
        # H is singular, and an LU step would run along the family by an arbitrary amount.
        try:
            U, sv, Wt = np.linalg.svd(H)
        except np.linalg.LinAlgError:
            self.ok = False
            return
        keep = sv > 1e-12 * sv[0] if sv.size and sv[0] > 0 else np.zeros(sv.shape, bool)
        self.H, self.rank = H, int(np.count_nonzero(keep))
        self._U, self._sv, self._Wt = U[:, keep], sv[keep], Wt[keep]

    def step(self, r, V):
        """(δ, rank of the full Jacobian, unexplained fraction ‖J δ + r‖ / ‖r‖) for the residual r."""
        n, M, S, E = self.n, self.M, self.S, self.E
        nS = self.n0
        rc = r[nS : nS + n * (M - 1)].reshape(M - 1, n)
        b = np.zeros((M, n))
        if self._P0 is None:
            b[0][S] = -r[:nS]
        else:
            b[0] = -self._P0 @ r[:nS]
        G = self.G
        for j in range(M - 1):
            b[j + 1] = G[j] @ b[j] + rc[j]
        g = r[len(r) - len(E):] + self.GE @ b[M - 1]
        z = -self._Wt.T @ ((self._U.T @ g) / self._sv)
        D = np.einsum("jnf,f->jn", self.A, z) + b  # (M, n)
        rn = float(np.linalg.norm(r))
        unexplained = float(np.linalg.norm(self.H @ z + g)) / rn if rn > 0 else 0.0
        return D.ravel(), n * M - (self.nF - self.rank), unexplained


def _newton(cp, T, M, K, V, S, s_val, E, e_val, tol, max_iter, check_singular, polish=True, memo=None):
    kern = cp.core.kernels(M)
    n = cp.n
    h = T / (M * K)
    gfun = cp.core.start_conditions

    def evaluate(Vt):
        xe, _, _ = kern.propagate(Vt, cp.p, h, K)
        g0 = None if gfun is None else np.asarray(gfun(Vt[:, 0], cp.p)[0]).ravel()
        return _residual(Vt, xe, S, s_val, E, e_val, g0)

    def linearise(Vt):
        xe, _, Jseg = kern.propagate(Vt, cp.p, h, K, jac=True)
        if gfun is None:
            return xe, Jseg, None, None
        g0, D0 = gfun(Vt[:, 0], cp.p)
        return xe, Jseg, np.asarray(g0).ravel(), np.asarray(D0)

    with np.errstate(over="ignore", invalid="ignore"):
        return _newton_core(cp, M, V, S, s_val, E, e_val, tol, max_iter, check_singular, polish, n,
                            linearise, evaluate, memo)


def _step(Jseg, r, V, n, M, S, E, D0=None):
    """Newton step (δ, rank, unexplained, full Jacobian or None, condensed factorisation or None).

    Condensed if that is stable, else the full block system.
    """
    factor = _Condensed(Jseg, n, M, S, E, D0)
    if factor.ok:
        return (*factor.step(r, V), None, factor)
    J = _assemble_jacobian(Jseg, n, M, S, E, D0)
    return (*_newton_step(J, r, V), J, None)


def _chord(V, factor, evaluate, tol, polish, r=None):
    """Steps with a Jacobian factorised earlier (another step size), as long as each cuts the residual 4-fold.

    After a mesh refinement the solution moves by the change of the
    discretisation error only, so the old linearisation is accurate enough and
    a fresh Jacobian (the expensive part) is not needed.  Returns (V, residual
    max-norm or None if it has not converged, evaluations).  ``r`` is the residual at V if known.
    """
    nfev = 0
    if r is None:
        r = evaluate(V)
        nfev = 1
    polished = False
    for _ in range(6):
        if not np.all(np.isfinite(r)):
            return V, None, nfev
        rn = float(np.max(np.abs(r)))
        if rn <= tol and (polished or not polish or rn <= 1e-3 * tol):
            return V, rn, nfev
        Vt = V + factor.step(r, V)[0].reshape(factor.n, factor.M, order="F")
        rt = evaluate(Vt)
        nfev += 1
        ok = np.all(np.isfinite(rt)) and float(np.max(np.abs(rt))) <= 0.25 * rn
        if rn <= tol:
            return (Vt, float(np.max(np.abs(rt))), nfev) if ok else (V, rn, nfev)
        if not ok:
            return V, None, nfev
        V, r = Vt, rt
    return V, None, nfev


def _newton_core(cp, M, V, S, s_val, E, e_val, tol, max_iter, check_singular, polish, n, linearise, evaluate,
                 memo=None):
    nfev = 0
    r = None
    history: list = []
    if memo is not None and memo.get("factor") is not None:
        V, rn, nfev = _chord(V, memo["factor"], evaluate, tol, polish)
        if rn is not None:
            return V, 0, nfev, rn, "", False
    for it in range(max_iter + 1):
        xe, Jseg, g0, D0 = linearise(V)
        nfev += 1
        r = _residual(V, xe, S, s_val, E, e_val, g0)
        if not np.all(np.isfinite(r)) or not np.all(np.isfinite(Jseg)):
            return V, it, nfev, np.inf, "the integration overflowed (non-finite states)", False
        rn = float(np.max(np.abs(r)))
        if _DEBUG:
            print(f"    it {it}: residual {rn:.3e}")
        if rn <= tol:
            if polish and rn > 1e-3 * tol and it < max_iter:
                # One more Newton step: quadratic convergence takes the residual to round-off.
                delta, _, _, _, factor = _step(Jseg, r, V, n, M, S, E, D0)
                if memo is not None:
                    memo["factor"] = factor
                Vt = V + delta.reshape(n, M, order="F")
                rt = evaluate(Vt)
                nfev += 1
                if np.all(np.isfinite(rt)) and np.max(np.abs(rt)) < rn:
                    return Vt, it + 1, nfev, float(np.max(np.abs(rt))), "", False
            return V, it, nfev, rn, "", False
        if it == max_iter:
            return V, it, nfev, rn, f"no convergence in {max_iter} Newton iterations (residual {rn:.3g})", False
        history.append(rn)
        if len(history) > 6 and rn > 0.5 * history[-5]:
            return V, it, nfev, rn, f"Newton stalled at residual {rn:.3g} (a local minimum of the mismatch)", False
        delta, rank, unexplained, J, factor = _step(Jseg, r, V, n, M, S, E, D0)
        if memo is not None:
            memo["factor"] = factor
        r2 = float(r @ r)
        if it == 0 and check_singular:
            if unexplained > 1e-6:
                return V, it, nfev, rn, (
                    f"the necessary conditions are singular at the start: the Newton equation is rank-deficient "
                    f"(rank {rank} of {n * M}) and {unexplained:.2g} of the residual lies outside the range "
                    "of the Jacobian, so no step can meet the boundary conditions"), True
        accepted = False
        step = delta.reshape(n, M, order="F")
        alpha = 1.0
        for _ in range(8):
            Vt = V + alpha * step
            rt = evaluate(Vt)
            nfev += 1
            if np.all(np.isfinite(rt)) and float(rt @ rt) <= (1 - 1e-4 * alpha) * r2:
                V, accepted = Vt, True
                if _DEBUG:
                    print(f"      alpha {alpha}")
                break
            alpha *= 0.5
        if accepted and factor is not None and alpha == 1.0 and float(np.max(np.abs(rt))) <= tol:
            # Converged after a full step: polish with the linearisation just used instead of
            # paying for a fresh Jacobian only to confirm what the residual already shows.
            V, rn_c, nf = _chord(V, factor, evaluate, tol, polish, r=rt)
            nfev += nf
            if rn_c is not None:
                return V, it + 1, nfev, rn_c, "", False
        if not accepted:
            # Levenberg–Marquardt fallback on the same linearisation.
            if J is None:
                J = _assemble_jacobian(Jseg, n, M, S, E, D0)
            JtJ = J.T @ J
            g = J.T @ r
            d = np.maximum(np.diag(JtJ), 1e-12)
            lam = 1e-3
            for _ in range(6):
                try:
                    dl = np.linalg.solve(JtJ + lam * np.diag(d), -g)
                except np.linalg.LinAlgError:
                    lam *= 10
                    continue
                Vt = V + dl.reshape(n, M, order="F")
                rt = evaluate(Vt)
                nfev += 1
                if np.all(np.isfinite(rt)) and float(rt @ rt) < r2:
                    V, accepted = Vt, True
                    break
                lam *= 10
        if not accepted:
            return V, it, nfev, rn, f"Newton stagnated at residual {rn:.3g} (no descent step)", False
    return V, max_iter, nfev, float("inf"), "iteration limit", False  # pragma: no cover


def _defect(cp, T, M, K, V):
    """Integration-error estimate: each segment with K and with 2K steps from the same nodes.

    Returns (estimate, ∫ C dt with K steps).
    """
    kern = cp.core.kernels(M)
    h = T / (M * K)
    xa, ca_, _ = kern.propagate(V, cp.p, h, K)
    xb, cb_, _ = kern.propagate(V, cp.p, h / 2, 2 * K)
    d = float(np.max(np.abs(xa - xb) / (1.0 + np.abs(xb))))
    cost_a, cost_b = float(np.sum(ca_)), float(np.sum(cb_))
    dc = abs(cost_a - cost_b) / (1.0 + abs(cost_b))
    return max(d, dc), cost_a


def _shoot(cp, T, M, K, x0):
    """Integrate from x0 across the M segments; returns the nodes (n × M) and the end state."""
    kern = cp.core.kernels(M)
    h = T / (M * K)
    V = np.empty((cp.n, M))
    x = np.asarray(x0, dtype=float)
    for j in range(M):
        V[:, j] = x
        with np.errstate(all="ignore"):
            # The kernels advance all M segments at once; here only one trajectory is wanted.
            x = kern.propagate(np.repeat(x[:, None], M, axis=1), cp.p, h, K)[0][:, 0]
        if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > 1e8:
            return V, None
    return V, x


def _continuation(cp, T, M, K, V0, S, s_val, E, e_val, tol, max_iter, rng, amplitude, L):
    """Endpoint continuation from an exact extremal through the guess's initial state.

    The unknown initial values of the guess are perturbed randomly; integrating
    from there gives an extremal that solves the problem with the end values it
    reaches, ê.  The end values are then moved from ê to ``end`` in adaptive
    steps, each solved by Newton from the previous solution.
    """
    n = cp.n
    x0 = V0[:, 0].copy()
    x0[S] = s_val
    free = np.setdiff1d(np.arange(n), S)
    iters = nfev = 0
    for attempt in range(3):
        xs = x0.copy()
        xs[free] += amplitude * (L / T) * (0.5 ** attempt) * rng.standard_normal(len(free))
        V, xe = _shoot(cp, T, M, K, xs)
        if xe is not None:
            break
    else:
        return V0, iters, nfev, np.inf, "continuation: every perturbed initial state blew up"
    e0 = xe[E].copy()
    lam, dlam = 0.0, 0.25
    V_prev, lam_prev = None, None
    while lam < 1.0:
        lam_try = min(1.0, lam + dlam)
        e_try = (1 - lam_try) * e0 + lam_try * e_val
        Vp = V if V_prev is None else V + (V - V_prev) * ((lam_try - lam) / (lam - lam_prev))
        final = lam_try == 1.0
        Vt, it, nf, rn, reason, _ = _newton(cp, T, M, K, Vp, S, s_val, E, e_try, tol if final else 1e-6,
                                            max_iter if final else 12, False)
        iters += it
        nfev += nf
        if reason and Vp is not V:
            Vt, it, nf, rn, reason, _ = _newton(cp, T, M, K, V, S, s_val, E, e_try, tol if final else 1e-6,
                                                max_iter if final else 12, False)
            iters += it
            nfev += nf
        if not reason:
            V_prev, lam_prev, V, lam = V, lam, Vt, lam_try
            dlam = min(2 * dlam, 0.5)
        else:
            dlam /= 4
            if dlam < 1.0 / 64 or iters > 3 * max_iter:
                return V, iters, nfev, rn, f"continuation stalled at λ = {lam:.3g} ({reason})"
    return V, iters, nfev, rn, ""


def _solve_one(cp, T, Vinit, S, s_val, E, e_val, tol, M, K, max_iter, max_nodes, check_singular, rng,
               amplitude, L, on_singular, continuation=True):
    V = Vinit.copy()
    V[S, 0] = s_val
    # Global phase on a coarse integration mesh (cheap), then the accurate mesh.
    Kc, K = max(1, K // 2), K
    tol_c = max(tol, 1e-8)
    memo: dict = {}
    V, it, nfev, rn, reason, singular = _newton(cp, T, M, Kc, V, S, s_val, E, e_val, tol_c, max_iter,
                                                check_singular, polish=False, memo=memo)
    total_iter, total_nfev = it, nfev
    strategy = "Newton from the guess"
    if singular and on_singular == "raise":
        return _StartResult(V=V, K=K, M=M, cost=np.nan, ok=False, reason=reason, iterations=total_iter,
                            nfev=total_nfev, residual=rn, defect=np.nan, singular=True, strategy=strategy)
    if reason and continuation:
        memo.clear()
        first_reason = reason
        V, it, nfev, rn, reason = _continuation(cp, T, M, Kc, Vinit, S, s_val, E, e_val, tol_c, max_iter, rng,
                                                amplitude, L)
        total_iter += it
        total_nfev += nfev
        strategy = f"endpoint continuation (Newton from the guess: {first_reason})"
    # Then the accurate phase: from the global phase's mesh, refined until the integration-error
    # estimate meets the tolerance (the global phase's factorisation serves as a chord Jacobian).
    K = Kc
    if not reason:
        V, it, nfev, rn, reason, _ = _newton(cp, T, M, K, V, S, s_val, E, e_val, tol, max_iter, False, memo=memo)
        total_iter += it
        total_nfev += nfev
    while not reason:
        defect, cost = _defect(cp, T, M, K, V)
        if defect <= max(0.1 * tol, 1e-13):
            break
        if M * 2 * K + 1 > max_nodes:
            reason = (f"integration error estimate {defect:.2g} > {0.1 * tol:.2g} and refining would "
                      f"exceed max_nodes={max_nodes}")
            break
        K *= 2
        V, it, nfev, rn, reason, _ = _newton(cp, T, M, K, V, S, s_val, E, e_val, tol, max_iter, False, memo=memo)
        total_iter += it
        total_nfev += nfev
    if reason:
        return _StartResult(V=V, K=K, M=M, cost=np.nan, ok=False, reason=reason, iterations=total_iter,
                            nfev=total_nfev, residual=rn, defect=np.nan, singular=singular, strategy=strategy)
    return _StartResult(V=V, K=K, M=M, cost=cost, ok=True, reason="", iterations=total_iter, nfev=total_nfev,
                        residual=rn, defect=defect, singular=singular, strategy=strategy)


# ----------------------------------------------------------------------------- Solution assembly
def _dense(cp, t, x):
    """Quintic Hermite interpolant from x, ẋ = f and ẍ = (∂f/∂x) f at the mesh points (error O(h⁶))."""
    k = len(t)
    f, df = cp.core.points.pointwise("fdf", x, cp.p)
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


def _costate_symbols(system):
    """The multiplier and costate states, as the system declares them."""
    chosen = set(system.multipliers) | set(system.costates)
    return [s for s in system.states if s in chosen]


def build_solution(problem, T, start, end, t, x, *, parameters=None, solver_success=True, message="",
                   info=None, tol=1e-9, cost=None, verify_solution=True) -> Solution:
    """Assemble a :class:`Solution` from a mesh and states (used by the indirect and direct solvers).

    Computes the controls and the cost integrand on the mesh, the dense
    interpolant (quintic Hermite from x, ẋ, ẍ), the boundary residuals and the
    verification, and sets ``converged``.  ``cost`` is the solver's own value
    of ∫ C dt if it has an accurate one; otherwise it is integrated here by the
    verification re-integration.
    """
    cp = problem if isinstance(problem, CompiledProblem) else compile(problem, parameters)
    system = cp.system
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if x.shape != (cp.n, len(t)):
        raise ShapeError(f"x must have shape ({cp.n}, {len(t)}); got {x.shape}")
    u, _c = cp.core.points.pointwise("out", x, cp.p)
    controls = {name: u[i] for i, name in enumerate(cp.core.control_names)}
    idx = {s: i for i, s in enumerate(system.states)}
    costates = {s: x[idx[s]] for s in _costate_symbols(system)}
    sol = Solution(
        t=t, x=x, states=tuple(system.states), sol=_dense(cp, t, x), controls=controls,
        cost=float(cost) if cost is not None else float("nan"), costates=costates, message=message,
        info=dict(info or {}), system=system, T=float(T), start=dict(start), end=dict(end),
        parameters=dict(cp.parameters), tol=tol, solver_success=bool(solver_success),
    )
    sol._compiled = cp  # type: ignore[attr-defined]
    if verify_solution:
        verify(sol)
        if cost is None:
            sol.cost = sol.verification["cost"]
    else:
        _boundary(sol)
    return sol


def _boundary(sol: Solution) -> float:
    idx = {s: i for i, s in enumerate(sol.states)}
    res = {}
    worst = 0.0
    for s in set(sol.start) | set(sol.end):
        entry = {}
        if s in sol.start:
            entry["start"] = float(sol.x[idx[s], 0] - sol.start[s])
        if s in sol.end:
            entry["end"] = float(sol.x[idx[s], -1] - sol.end[s])
        res[s] = entry
        worst = max([worst] + [abs(v) for v in entry.values()])
    sol.boundary_residuals = {s: res[s] for s in sol.states if s in res}
    return worst


def verify(solution: Solution, *, tol: float | None = None, mismatch_tol: float = VERIFY_TOL) -> dict:
    """Re-integrate a solution from its initial state and re-judge ``converged``.

    ``solve_ivp`` (LSODA, rtol 1e-11, atol 1e-12: a multistep method, so the
    check does not share the order-8 Runge–Kutta formula of the shooting
    solver) integrates the states and the cost from ``solution.x[:, 0]`` over
    [0, T].  The result (stored in ``solution.verification`` and returned) has
    ``terminal_mismatch`` (fixed end state → difference from ``end``),
    ``max_terminal_mismatch``, ``max_deviation`` (largest difference, relative
    to 1 + abs(x), between the re-integration at each of its own steps and the
    solution's dense interpolant ``solution.sol`` there, so the interpolant
    the user gets is checked too, and between the mesh states
    ``solution.x`` and the re-integration carried to the mesh by a quintic
    Hermite interpolant through its steps), ``cost`` (∫ C dt of the re-integration),
    ``nfev`` and ``ok``.  ``solution.converged`` becomes True only if the
    solver succeeded, every boundary residual (recomputed from ``solution.x``)
    is ≤ ``tol`` (with the system's ``start_conditions`` at x(0), reported in
    ``verification["start_conditions"]``) and the terminal mismatch and the
    deviation are ≤ ``mismatch_tol``; ``solution.reason`` says what failed.
    """
    from scipy.integrate import solve_ivp

    cp = getattr(solution, "_compiled", None)
    if cp is None:
        cp = compile(solution.system, solution.parameters)
        solution._compiled = cp  # type: ignore[attr-defined]
    tol = solution.tol if tol is None else tol
    rhs = cp.core.points.ode_rhs(cp.p)
    n = cp.n

    t = solution.t
    y0 = np.concatenate([solution.x[:, 0], [0.0]])
    t0 = time.perf_counter()
    with np.errstate(all="ignore"):
        if solution.sol is not None:
            ivp = solve_ivp(rhs, (0.0, solution.T), y0, method=_METHOD_VERIFY, rtol=_RTOL_VERIFY,
                            atol=_ATOL_VERIFY)
        else:
            ivp = solve_ivp(rhs, (0.0, solution.T), y0, method=_METHOD_VERIFY, rtol=_RTOL_VERIFY,
                            atol=_ATOL_VERIFY, t_eval=t)
    elapsed = time.perf_counter() - t0
    idx = {s: i for i, s in enumerate(solution.states)}
    ok_ivp = bool(ivp.success) and ivp.t.size > 0 and abs(ivp.t[-1] - solution.T) <= 1e-12 * solution.T
    if ok_ivp:
        yT = ivp.y[:n, -1]
        mism = {s: float(yT[idx[s]] - v) for s, v in solution.end.items()}
        with np.errstate(all="ignore"):
            if solution.sol is not None:
                # Both ways round: the re-integration at its own steps against the solution's
                # interpolant, and the solution's mesh states against the re-integration, which a
                # quintic Hermite interpolant through its steps (with f and (∂f/∂x) f) carries to
                # the mesh at no further cost of the integrator.
                ref = np.asarray(solution.sol(np.clip(ivp.t, 0.0, solution.T)))
                dev_a = float(np.max(np.abs(ivp.y[:n] - ref) / (1.0 + np.abs(ref))))
                keep = np.concatenate([[True], np.diff(ivp.t) > 0])
                back = _dense(cp, ivp.t[keep], ivp.y[:n, keep])(np.clip(t, 0.0, solution.T))
                dev_b = float(np.max(np.abs(solution.x - back) / (1.0 + np.abs(back))))
                dev = max(dev_a, dev_b)
            else:
                dev = float(np.max(np.abs(ivp.y[:n] - solution.x) / (1.0 + np.abs(solution.x))))
        if not np.isfinite(dev):
            dev = float("inf")
        vcost = float(ivp.y[n, -1])
    else:
        mism = {s: float("inf") for s in solution.end}
        dev, vcost = float("inf"), float("nan")
    worst_mism = max([abs(v) for v in mism.values()] + [0.0])
    if not np.isfinite(worst_mism):
        worst_mism = float("inf")
    ver = {
        "method": f"solve_ivp {_METHOD_VERIFY}", "rtol": _RTOL_VERIFY, "atol": _ATOL_VERIFY, "tolerance": mismatch_tol,
        "terminal_mismatch": mism, "max_terminal_mismatch": worst_mism, "max_deviation": dev, "cost": vcost,
        "nfev": int(ivp.nfev), "time": elapsed, "message": ivp.message,
    }
    ver["ok"] = bool(ok_ivp and worst_mism <= mismatch_tol and dev <= mismatch_tol)
    solution.verification = ver
    worst_bc = _boundary(solution)
    if cp.core.start_conditions is not None:
        g0 = np.asarray(cp.core.start_conditions(solution.x[:, 0], cp.p)[0]).ravel()
        ver["start_conditions"] = {str(c): float(v) for c, v in zip(solution.system.start_conditions, g0)}
        worst_bc = max(worst_bc, float(np.max(np.abs(g0))))
    reasons = []
    if not solution.solver_success:
        reasons.append(solution.message or "the solver did not report success")
    if not (worst_bc <= tol):
        reasons.append(f"boundary residual {worst_bc:.3g} > tol {tol:.3g}")
    if not ok_ivp:
        reasons.append(f"the verification integration failed ({ivp.message})")
    else:
        if not (worst_mism <= mismatch_tol):
            reasons.append(f"re-integration misses the end state by {worst_mism:.3g} > {mismatch_tol:.3g}")
        if not (dev <= mismatch_tol):
            reasons.append(f"re-integration deviates from the solution by {dev:.3g} > {mismatch_tol:.3g}")
    if not np.all(np.isfinite(solution.x)):
        reasons.append("the solution contains non-finite states")
    solution.converged = not reasons
    solution.reason = "; ".join(reasons)
    return ver


def _trajectory(cp, T, res: _StartResult, refine: int = 4):
    """The mesh and states of a converged start, with ``refine`` output steps per solver step.

    The quintic Hermite interpolant ``Solution.sol`` has error O(h⁶) in the
    output step h; on the solver's own mesh that can reach 10⁻⁶ on the rigid
    body, so the output mesh subdivides each step (by integrating from the
    converged nodes with the smaller step, which is also more accurate).
    """
    core = cp.core
    M, K = res.M, res.K * refine
    h = T / (M * K)
    X, _ = core.kernels(M).trajectory(res.V, cp.p, h, K)  # (n, M, K + 1)
    x = np.concatenate([X[:, :, :K].reshape(cp.n, M * K), X[:, -1, K:]], axis=1)
    t = h * np.arange(M * K + 1)
    t[-1] = T
    return t, x


def _distance(a: _StartResult, b: _StartResult) -> float:
    if a.V.shape != b.V.shape:  # different shooting meshes: tell them apart by cost only
        return 0.0
    return float(np.max(np.abs(a.V - b.V) / (1.0 + np.abs(a.V) + np.abs(b.V))))


# ----------------------------------------------------------------------------- public API
def solve(problem, T, start, end, guess=None, *, method: str = "indirect", starts: int | None = None,
          parameters: Mapping | None = None, tol: float = 1e-9, max_nodes: int = 20000,
          verbose: bool = False, progress: bool | Callable | None = None, seed: int = 0,
          raise_on_failure: bool = True, **options) -> Solution:
    """Solve the two-point boundary-value problem of an optimal-control system.

    Parameters
    ----------
    problem : FirstOrderSystem, CompiledProblem, or object with ``.system``
    T : float
        Horizon (> 0, finite).
    start, end : dict
        {state symbol (or name): number} covering exactly ``fixed_start`` / ``fixed_end``.
    guess : None, Solution, callable t → x, array (n_states, k) on an even grid, or (t, x)
        ``None`` builds diverse guesses (see the module docstring).
    method : "indirect" | "solve_bvp" | "direct"
    starts : int
        Number of diverse starts (default :data:`DEFAULT_STARTS`; 1 with a guess).
    parameters : dict
        Numbers for ``problem.parameters`` (required if it has any).
    tol : float
        Boundary/continuity residual tolerance (max norm); the mesh is refined
        until the integration-error estimate is below tol/10.
    max_nodes : int
        Largest mesh (number of RK steps + 1) the refinement may use.
    progress : bool or callable
        True prints "start i/k: cost …"; a callable gets ``(i, k, cost or None, message)``.
    seed : int
        Seed of the random perturbations (the result is deterministic given it).
    raise_on_failure : bool
        If the result is not converged raise :class:`ConvergenceError` (default);
        otherwise return it with ``converged=False`` and ``reason``.
    **options
        ``segments`` (shooting segments, default 16), ``steps`` (RK8 steps per
        segment, default 2; the global phase uses half), ``max_iter`` (Newton iterations per start, default 30),
        ``seeding`` ("direct" or "random", see the module docstring), ``direct_intervals``
        and ``direct_tol`` (the seeding collocation's grid and IPOPT tolerance, default 3 and 1e-2),
        ``on_singular`` ("perturb" or "raise"), ``amplitude`` (perturbation size of
        the default guesses relative to the largest coordinate change, default 0.3),
        ``verify_tol`` (terminal-mismatch tolerance, default :data:`VERIFY_TOL`).

    Returns
    -------
    Solution
    """
    t_begin = time.perf_counter()
    T = check_horizon(T)
    if method not in ("indirect", "solve_bvp", "direct"):
        raise BHError(f"unknown method {method!r}; use 'indirect', 'solve_bvp' or 'direct'")
    if isinstance(problem, CompiledProblem):
        cp = compile(problem, parameters) if parameters is not None else problem
    else:
        system = _system_of(problem)
        _parameter_values(system, parameters)  # errors before compiling
        cp = CompiledProblem(system, parameters)
    system = cp.system
    start = _check_boundary(system, start, system.fixed_start, "start")
    end = _check_boundary(system, end, system.fixed_end, "end")
    if starts is not None and (int(starts) != starts or starts < 1):
        raise BHError(f"starts must be a positive integer; got {starts!r}")
    if not (np.isfinite(tol) and tol > 0):
        raise BHError(f"tol must be positive and finite; got {tol}")

    if method == "direct":
        try:
            from . import direct  # noqa: F401
        except ImportError as exc:
            raise BHError("method='direct' needs bhutils.direct (CasADi direct collocation)") from exc
        return direct.solve_direct(cp.system, T, start, end, guess=guess, parameters=cp.parameters, tol=tol,
                                   **options)
    if method == "solve_bvp":
        return _solve_scipy(cp, T, start, end, guess, tol=tol, max_nodes=max_nodes,
                            raise_on_failure=raise_on_failure, verbose=verbose, **options)

    M = int(options.pop("segments", 16))
    K = int(options.pop("steps", 2))
    max_iter = int(options.pop("max_iter", 30))
    on_singular = options.pop("on_singular", "perturb")
    amplitude = float(options.pop("amplitude", 0.3))
    verify_tol = float(options.pop("verify_tol", VERIFY_TOL))
    seeding = options.pop("seeding", "direct")
    if seeding not in ("direct", "random"):
        raise BHError("seeding must be 'direct' or 'random'")
    direct_intervals = int(options.pop("direct_intervals", 3))
    direct_tol = float(options.pop("direct_tol", 1e-2))
    if options:
        raise TypeError(f"unknown options: {sorted(options)}")
    if on_singular not in ("perturb", "raise"):
        raise BHError("on_singular must be 'perturb' or 'raise'")
    if M < 1 or K < 1:
        raise BHError("segments and steps must be ≥ 1")
    if M * K + 1 > max_nodes:
        K = max(1, (max_nodes - 1) // M)
        if M * K + 1 > max_nodes:
            M = max(1, max_nodes - 1)
            K = 1
    nstarts = int(starts) if starts is not None else (1 if guess is not None else DEFAULT_STARTS)

    n = cp.n
    idx = {s: i for i, s in enumerate(system.states)}
    S = np.array([idx[s] for s in system.fixed_start], dtype=int)
    E = np.array([idx[s] for s in system.fixed_end], dtype=int)
    s_val = np.array([start[s] for s in system.fixed_start])
    e_val = np.array([end[s] for s in system.fixed_end])
    nC = len(system.start_conditions)
    if len(S) + nC + len(E) != n:
        extra = f" + {nC} start conditions" if nC else ""
        raise BHError(
            f"the two-point problem is not square: {len(S)} start{extra} + {len(E)} end conditions for {n} states"
        )
    nodes = np.linspace(0.0, T, M + 1)[:-1]
    nodes_ext = np.append(nodes, T)
    span = [abs(end.get(c, 0.0) - start.get(c, 0.0)) for c in (system.coordinates or system.fixed_start)
            if c in start or c in end]
    Lscale = max(max(span, default=0.0), 0.1)
    # Random and user guesses start far from an extremal: they get twice the segments (shorter
    # segments keep the shooting map closer to linear) and a finer grid for the guess itself.
    Mf = 2 * M if 2 * M * K + 1 <= max_nodes else M
    nodes_f = np.linspace(0.0, T, Mf + 1)[:-1]
    nodes_ext_f = np.append(nodes_f, T)
    fine = np.linspace(0.0, T, 8 * Mf + 1)

    def report(i, cost, msg):
        if progress is True or verbose:
            print(f"start {i + 1}/{nstarts}: " + (f"cost {cost:.12g}" if cost is not None else msg), flush=True)
        elif callable(progress):
            progress(i, nstarts, cost, msg)

    user = None
    if guess is not None:
        user = _guess_from_user(guess, system, T, nodes_f)
    seeds, seed_note, start_map = [], "random smooth guesses", []
    if user is None and seeding == "direct":
        seeds, seed_note, start_map = _direct_seeds(cp, T, start, end, nstarts, seed, nodes_ext, nodes,
                                                    direct_intervals, direct_tol)
    results: list[_StartResult] = []
    singular_starts = 0
    attempts_log = []
    # Direct seeds first (one per distinct local minimum of the collocation NLP); if Newton converges
    # from none of them, seeds from a finer, tighter collocation; random starts only after that.
    plan = [("seed", (j, V)) for j, V in enumerate(seeds)]
    if user is None and seeding == "direct":
        plan.append(("finer seeds", None))
    plan += [("random", i) for i in range(nstarts)]
    pos = 0
    while pos < len(plan):
        kind, item = plan[pos]
        i = pos
        pos += 1
        if kind != "seed" and any(r.ok for r in results):
            break
        if kind == "finer seeds":
            more, note, _ = _direct_seeds(cp, T, start, end, nstarts, seed, nodes_ext, nodes,
                                          4 * direct_intervals, min(direct_tol, 1e-8))
            if more:
                seed_note += f"; after those failed, {note}"
            plan[pos:pos] = [("seed", (j, V)) for j, V in enumerate(more)]
            continue
        if kind == "seed":
            rank, item = item
            rng = np.random.default_rng([seed, 1000 + i])
            # A collocation seed is already close to an extremal: if Newton fails from it, the
            # seed is not worth the (expensive) endpoint continuation.
            # From the best seed Newton gets the full budget; the others, ranked by their collocation
            # cost, are extremals worth listing only if Newton converges from them quickly.
            res = _solve_one(cp, T, item, S, s_val, E, e_val, tol, M, K,
                             max_iter if rank == 0 else min(max_iter, 8),
                             max_nodes, True, rng, amplitude, Lscale, on_singular, continuation=False)
            res.strategy = "direct-collocation seed; " + (res.strategy or "")
            results.append(res)
            attempts_log.append({"start": i, "ok": res.ok, "cost": res.cost if res.ok else None,
                                 "strategy": res.strategy, "iterations": res.iterations, "reason": res.reason,
                                 "K": res.K})
            if i == len(seeds) - 1:
                # Progress per collocation start: the refined cost of the minimum it reached.
                for j, k in enumerate(start_map):
                    r = results[k] if k is not None else None
                    report(j, r.cost if r is not None and r.ok else None,
                           "collocation start failed" if r is None else (r.reason or "converged"))
            continue
        i = item
        rng = np.random.default_rng([seed, i])
        if user is not None and i == 0:
            V0 = user.copy()
            amp = 0.0
        elif user is not None:
            amp = 0.1 * amplitude
            V0 = user + amp * _smooth_noise(rng, n, nodes_f, T) * (1.0 + np.max(np.abs(user), axis=1, keepdims=True))
        else:
            amp = amplitude * (0.2 if i == 0 else 1.0)
            V0 = _resample(fine, _default_guess(cp, T, start, end, rng, amp, fine), nodes_f)
        res = _solve_one(cp, T, V0, S, s_val, E, e_val, tol, Mf, K, max_iter, max_nodes, True, rng, amplitude,
                         Lscale, on_singular)
        if res.singular:
            singular_starts += 1
            if on_singular == "raise":
                raise SingularError(res.reason)
            # Perturb the guess's coordinates smoothly and recover the other states again.
            coords = {idx[c]: np.interp(fine, nodes_ext_f, np.append(V0[idx[c]], end.get(c, V0[idx[c], -1])))
                      for c in (system.coordinates or system.fixed_start) if c in idx}
            for retry in range(3):
                rng2 = np.random.default_rng([seed, i, retry + 1])
                pert = {k: row + amplitude * Lscale * _bump(rng2, fine / T) for k, row in coords.items()}
                V1 = _resample(fine, _layered_guess(cp, fine, pert, np.zeros((n, len(fine)))), nodes_f)
                res2 = _solve_one(cp, T, V1, S, s_val, E, e_val, tol, Mf, K, max_iter, max_nodes, True, rng2,
                                  amplitude, Lscale, on_singular)
                if res2.ok:
                    res2.strategy = "perturbed guess after a singular start; " + (res2.strategy or "")
                    res2.singular = True
                    res = res2
                    break
        results.append(res)
        attempts_log.append({"start": i, "ok": res.ok, "cost": res.cost if res.ok else None,
                             "strategy": res.strategy,
                             "iterations": res.iterations, "reason": res.reason, "K": res.K})
        report(i, res.cost if res.ok else None, res.reason)

    good = sorted([r for r in results if r.ok], key=lambda r: r.cost)
    distinct: list[_StartResult] = []
    for r in good:
        if not any(abs(r.cost - d.cost) <= 1e-7 * (1 + abs(d.cost)) and _distance(r, d) < 1e-4 for d in distinct):
            distinct.append(r)
    info_base = {
        "method": "indirect multiple shooting (RK8, Newton)", "starts": len(results), "seeding": seed_note,
        "converged_starts": len(good), "singular_starts": singular_starts,
        "iterations": sum(r.iterations or 0 for r in results), "nfev": sum(r.nfev or 0 for r in results),
        "attempts": attempts_log,
    }
    chosen, sol = None, None
    for r in (distinct or [min(results, key=lambda r: (r.residual if np.isfinite(r.residual) else np.inf))]):
        t, x = _trajectory(cp, T, r)
        info = dict(info_base, segments=r.M, steps_per_segment=r.K, mesh_nodes=len(t),
                    integration_error_estimate=r.defect, residual=r.residual)
        sol = build_solution(cp, T, start, end, t, x, solver_success=r.ok,
                             message=("converged" if r.ok else r.reason), info=info, tol=tol,
                             cost=r.cost if r.ok else None)
        _reverify(sol, verify_tol, tol)
        chosen = r
        if sol.converged:
            break
    extremals = []
    for r in distinct:
        if r is chosen:
            extremals.append({"cost": r.cost, "start": results.index(r), "solution": sol})
        else:
            extremals.append({"cost": r.cost, "start": results.index(r), "solution": None, "_r": r})
    for e in extremals:
        r = e.pop("_r", None)
        if r is not None:
            t, x = _trajectory(cp, T, r)
            e["solution"] = build_solution(cp, T, start, end, t, x, solver_success=True, message="converged",
                                           info=dict(info_base, segments=r.M, steps_per_segment=r.K),
                                           tol=tol, cost=r.cost, verify_solution=False)
    sol.extremals = extremals
    sol.info["time"] = time.perf_counter() - t_begin
    sol.info["distinct_extremals"] = len(extremals)
    if not sol.converged and raise_on_failure:
        raise ConvergenceError(f"the boundary-value problem did not converge: {sol.reason}", solution=sol)
    return sol


def _direct_seeds(cp, T, start, end, nstarts, seed, fine, nodes, intervals, tol):
    """Initial guesses from a coarse direct collocation of the same problem, one per distinct minimum.

    The collocation NLP (bhutils.direct, written independently of the necessary
    conditions) is cheap and globalises well; its state path fixes the
    coordinates (and velocities) of the guess, and the remaining states
    (quasi-velocities, accelerations, multipliers) are recovered from the
    necessary conditions by least squares.  Returns ([], reason) where the
    problem cannot be transcribed (classical forms, no CasADi).
    """
    try:
        from . import direct

        dsol = direct.solve_direct(cp.system, T, start, end, parameters=cp.parameters, intervals=intervals,
                                   tol=tol, starts=nstarts, seed=seed, raise_on_failure=False, details=False)
    except Exception as exc:  # noqa: BLE001 - any failure just means: no seeds, use random starts
        return [], f"random smooth guesses (direct seeding unavailable: {type(exc).__name__}: {exc})", []
    extremals = [e for e in (dsol.extremals or []) if e.get("solution") is not None]
    candidates = [e["solution"] for e in extremals] or [dsol]
    # Which distinct minimum each collocation start reached (None: that start failed).
    costs = dsol.info.get("start_costs") or [dsol.cost]
    start_map = []
    for c in costs:
        match = [k for k, e in enumerate(extremals)
                 if c is not None and abs(c - e["cost"]) <= 1e-7 * max(1.0, abs(e["cost"]))]
        start_map.append(match[0] if match else (0 if not extremals and c is not None else None))
    idx = {s: i for i, s in enumerate(cp.system.states)}
    seeds = []
    for c in candidates:
        if c.cost is None or not np.all(np.isfinite(c.x)):
            seeds.append(None)
            continue
        Xd = np.asarray(c.sol(fine)) if c.sol is not None else _resample(c.t, c.x, fine)
        rows = {idx[sym]: Xd[k] for k, sym in enumerate(c.states) if sym in idx}
        V = _resample(fine, _layered_guess(cp, fine, rows, np.zeros((cp.n, len(fine))), iterations=1, reg=1e-4),
                      nodes) if rows else None
        seeds.append(V if V is not None and np.all(np.isfinite(V)) else None)
    # Keep the start → seed map aligned with the seeds that survive.
    keep = [k for k, V in enumerate(seeds) if V is not None]
    renum = {k: j for j, k in enumerate(keep)}
    start_map = [renum.get(k) if k is not None else None for k in start_map]
    seeds = [seeds[k] for k in keep]
    note = f"direct collocation seeds (LG3, {intervals} intervals, {nstarts} NLP starts, {len(seeds)} distinct minima)"
    return seeds, note, start_map


def _reverify(sol, verify_tol, tol):
    if verify_tol != VERIFY_TOL:
        verify(sol, tol=tol, mismatch_tol=verify_tol)


def _bump(rng, tau):
    out = np.zeros_like(tau)
    for kk in range(1, 4):
        out += rng.standard_normal() * np.sin(np.pi * tau) * np.sin(kk * np.pi * tau) / kk
    return out


def _smooth_noise(rng, n, nodes, T):
    tau = nodes / T
    out = np.zeros((n, len(nodes)))
    for kk in range(1, 4):
        out += rng.standard_normal((n, 1)) * np.sin(kk * np.pi * tau)[None, :] / kk
    return out


# ----------------------------------------------------------------------------- scipy reference path
def _solve_scipy(cp, T, start, end, guess, *, tol, max_nodes, raise_on_failure, verbose, **options):
    from scipy.integrate import solve_bvp

    t_begin = time.perf_counter()
    system = cp.system
    num = system.numeric(parameters=cp.parameters)
    n = cp.n
    idx = {s: i for i, s in enumerate(system.states)}
    S = [idx[s] for s in system.fixed_start]
    E = [idx[s] for s in system.fixed_end]
    gfun = cp.core.start_conditions
    nC = len(system.start_conditions)
    if len(S) + nC + len(E) != n:
        raise BHError(f"the two-point problem is not square: {len(S)} + {nC} + {len(E)} conditions for {n} states")
    s_val = np.array([start[s] for s in system.fixed_start])
    e_val = np.array([end[s] for s in system.fixed_end])
    nodes0 = int(options.pop("nodes", 41))
    seed = int(options.pop("seed", 0))
    if options:
        raise TypeError(f"unknown options for solve_bvp: {sorted(options)}")
    tg = np.linspace(0, T, nodes0)
    if guess is None:
        X0 = _default_guess(cp, T, start, end, np.random.default_rng([seed, 0]), 0.1, tg)
    else:
        X0 = _guess_from_user(guess, system, T, tg)

    def bc(ya, yb):
        parts = [ya[S] - s_val]
        if gfun is not None:
            parts.append(np.asarray(gfun(ya, cp.p)[0]).ravel())
        return np.concatenate(parts + [yb[E] - e_val])

    nS = len(S)

    def bc_jac(ya, yb):
        A = np.zeros((n, n))
        B = np.zeros((n, n))
        A[: nS + nC] = _start_rows(n, np.asarray(S, dtype=int),
                                    None if gfun is None else np.asarray(gfun(ya, cp.p)[1]))
        for b, i in enumerate(E):
            B[nS + nC + b, i] = 1.0
        return A, B

    res = solve_bvp(num.f, bc, tg, X0, fun_jac=num.jac, bc_jac=bc_jac, tol=tol, max_nodes=max_nodes,
                    verbose=2 if verbose else 0)
    info = {"method": "scipy solve_bvp (analytic Jacobian)", "mesh_nodes": len(res.x), "nfev": None,
            "iterations": res.niter, "starts": 1, "status": res.status}
    sol = build_solution(cp, T, start, end, res.x, res.y, solver_success=res.success, message=res.message,
                         info=info, tol=max(tol, 1e-8))
    sol.info["time"] = time.perf_counter() - t_begin
    if not sol.converged and raise_on_failure:
        raise ConvergenceError(f"solve_bvp did not converge: {sol.reason}", solution=sol)
    return sol
