"""Direct transcription: an independent cross-check of the Boltzmann–Hamel solutions.

The indirect route of the paper derives necessary conditions (Theorems 1 and 2,
with multipliers μ_σ) and solves a boundary-value problem.  This module never
touches those conditions.  It transcribes the *original* optimal-control
problem into a nonlinear program and hands it to IPOPT (through CasADi):

* kinematic (§4): minimise ∫₀ᵀ C(q, w) dt subject to q̇ = Φ_I(q) w^I (the
  control vector fields are the last n − m columns of Φ = Ψ⁻¹), q(0), q(T) given;
* dynamic (§5): minimise ∫₀ᵀ g(q, q̇, Q) dt subject to q̇ = Φ_I u^I and the
  Boltzmann–Hamel *mechanics* M(q, u) u̇ = Q − h(q, u) (eq. 5, from
  :func:`bhutils.mechanics.boltzmann_hamel_terms`) with the free quasi-forces
  Q_I as controls, q and u^I given at both ends.

Discretisation: N uniform intervals, on each a state polynomial through the
interval's left end and the ``degree`` Legendre–Gauss (LG) points, the dynamics
collocated at the LG points, the controls one value per LG point, continuity at
the interval ends, and the cost integrated by the LG quadrature.  The cost
reported is that quadrature (order 2·degree in the interval length for smooth
solutions), and :func:`direct_converged_cost` doubles N until it settles.

The decision vector is ``V = [Xb, Xc, W, Z]``, each block column-major: the
states at the N + 1 interval ends, the states at the K = N·degree LG points,
the controls there and, for a dynamic problem whose mass matrix M depends on
the state, the accelerations u̇^I there.  Those problems collocate
``M(q, u) u̇ = Q − h(q, u)`` as constraints (:class:`ImplicitDynamics`)
rather than the solve u̇ = M⁻¹(Q − h), which CasADi would expand into one large
expression per LG point; both are the same NLP.  The constraints are ordered
collocation, continuity, then those mass-matrix rows, then ``chart=True``'s
bounds.

Costate estimates
-----------------
The collocation constraints are written ``h f(X_kj, W_kj) − Σ_r C_rj X_kr = 0``
and CasADi's Lagrangian is ``J + νᵀ g``.  Stationarity in the controls,
``h B_j ∂L/∂w + h ν_kjᵀ ∂f/∂w = 0``, is the discrete form of
``∂H/∂w = 0`` for the minimum-principle Hamiltonian ``H = L + pᵀ f``; hence
the costate estimate at the LG point t_kj is ``p(t_kj) ≈ ν_kj / B_j`` with
B_j the LG weight on [0, 1] (``Solution.costates[p_<state>]``, on the mesh; the
raw LG-point values are in ``Solution.info["lg"]``).

Relation to the paper's multipliers (kinematic problem, Theorem 1): the
augmented cost ∫ C + μ_σ u^σ is a Lagrangian problem in q whose momentum is
p_Lag = ∂C/∂u^I Ψ^I + μ_σ Ψ^σ, while the minimum principle has p = −p_Lag.
Contracting with the columns of Φ,

    μ_σ = −p · Φ_σ(q)      and      ∂C/∂u^I = −p · Φ_I(q),

so ``Solution.costates[mu_σ]`` (= −p·Φ_σ for the coordinate costates) seeds μ_σ of
the indirect solver and the second identity is a check (``info["stationarity"]``
reports its largest violation).  For the dynamic problem the same contraction
of the coordinate costates estimates Theorem 2's μ_σ (on the vertical disc it
agrees with the indirect solution's constant μ₂ to about 1e-6 at N = 16).
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import sympy as sp

from .basis import QuasiBasis
from .casadi_bridge import integrate_each, to_casadi
from .errors import BHError, ConvergenceError, CostError, ShapeError, SymbolError
from .solution import Check, Solution, finalize
from .system import FirstOrderSystem
from .validation import (check_flag, check_horizon, check_number, check_positive_int, check_progress, check_seed,
                         check_tolerance, symbol_name)

__all__ = [
    "DirectProblem",
    "direct_problem",
    "solve_direct",
    "direct_converged_cost",
]


# --------------------------------------------------------------------------- problem
@dataclass(frozen=True, eq=False)
class DirectProblem:
    """The original optimal-control problem, ready for transcription.

    Attributes
    ----------
    kind : str
        ``"kinematic"``, ``"dynamic"`` or ``"system"`` (read off a FirstOrderSystem).
    states, controls : tuple of Symbol
        NLP states x (all fixed at both ends) and controls w.
    rhs : sympy.Matrix or None
        ẋ = f(x, w), when it is available in closed form (kinematic and system problems).
    cost : sympy.Expr
        The running cost in (x, w) (dynamic: in q, u^I, Q_I and possibly a^I, q̇).
    parameters : tuple of Symbol
        Symbols that need numbers.
    basis : QuasiBasis or None
        Known for problems built from a basis; used for the μ_σ estimates.
    """

    kind: str
    states: tuple
    controls: tuple
    cost: Any
    parameters: tuple = ()
    rhs: Any = None
    basis: Any = None
    lagrangian: Any = None
    defaults: Mapping = field(default_factory=dict)
    _build: Callable | None = None
    fixed_values: Mapping = field(default_factory=dict)

    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def n_controls(self) -> int:
        return len(self.controls)

    def casadi_functions(self, values: Mapping):
        """CasADi functions f(x, w) and L(x, w) with the parameters fixed to ``values``."""
        return self.transcription_functions(values)[:2]

    def transcription_functions(self, values: Mapping):
        """(f, L, implicit): f and L as in :meth:`casadi_functions`, and the
        :class:`ImplicitDynamics` the transcription uses instead where it has them (None otherwise)."""
        built = self._build(self, values)
        return (*built, None) if len(built) == 2 else tuple(built)

    def chart_function(self, values: Mapping):
        """The chart's edge functions as a CasADi function of the NLP states, or None.

        Used by ``chart=True``: the motion is kept where each of them keeps its start's sign,
        the domain of the coordinates.  They are det Ψ(q) (Φ = Ψ⁻¹ exists only where it is
        not 0) and the factors of the denominators of Ψ's and Φ's entries (their poles: the
        car's tan φ at φ = ±π/2, the Euler angles' 1/cos θ), each once.  None when there are
        none (no basis, or Ψ and Φ polynomial with constant det Ψ).
        """
        import casadi as ca

        if self.basis is None:
            return None
        q = list(self.basis.q)
        if not set(q) <= set(self.states):
            return None
        numbers = {k: float(v) for k, v in {**self.fixed_values, **values}.items()}
        edges = [f for f in chart_edges(self.basis) if f.free_symbols]
        edges = [sp.sympify(f).subs(numbers) for f in edges]
        edges = [f for f in edges if f.free_symbols and f.free_symbols <= set(q)]
        if not edges:
            return None
        fq = to_casadi(edges, [q], "chart")
        x = ca.SX.sym("x", self.n_states)
        pos = [list(self.states).index(c) for c in q]
        return ca.Function("chart", [x], [fq(ca.vertcat(*[x[i] for i in pos]))])


@dataclass(frozen=True)
class ImplicitDynamics:
    """Dynamics ẋ = xdot(x, w, z) with algebraic variables z fixed by residual(x, w, z) = 0.

    The transcription then carries z at every collocation point as NLP variables (after x and w)
    and the residual as equality constraints; ``z(x, w)`` gives their values for a guess.  The
    dynamic problems use it for a mass matrix that depends on the state (z: the accelerations).
    """

    xdot: Any
    residual: Any
    cost: Any
    z: Any
    nz: int


def _symbols_by_name(group) -> dict:
    return {str(s): s for s in group}


def _kinematic_problem(basis: QuasiBasis, cost, defaults=None) -> DirectProblem:
    if basis.n == basis.m:
        raise CostError("there are no free quasi-velocities (m = n), so no controls")
    C = sp.sympify(cost)
    if C.free_symbols & set(basis.qdot):
        C = basis.constrain(basis.to_quasi(C))
    bad = C.free_symbols & set(basis.u_constrained)
    if bad:
        raise CostError(
            f"the cost depends on the constrained quasi-velocities {sorted(map(str, bad))}; "
            "only the free quasi-velocities (the controls w^I = u^I) may appear"
        )
    unknown = C.free_symbols - set(basis.q) - set(basis.u_free) - set(basis.parameters)
    if unknown:
        raise CostError(f"the cost mentions unknown symbols {sorted(map(str, unknown))}")
    rhs = basis.Phi[:, basis.m :] * sp.Matrix(basis.u_free)

    def build(prob, values):
        import casadi as ca

        p = [values[s] for s in prob.parameters]
        fx = to_casadi(list(rhs), [basis.q, basis.u_free, prob.parameters], "f")
        fl = to_casadi([C], [basis.q, basis.u_free, prob.parameters], "L")
        x = ca.SX.sym("x", basis.n)
        w = ca.SX.sym("w", basis.n - basis.m)
        return (
            ca.Function("f", [x, w], [fx(x, w, p)]),
            ca.Function("L", [x, w], [fl(x, w, p)]),
        )

    return DirectProblem(
        kind="kinematic", states=tuple(basis.q), controls=tuple(basis.u_free), cost=C,
        parameters=tuple(basis.parameters), rhs=rhs, basis=basis, defaults=dict(defaults or {}),
        _build=build,
    )


def _dynamic_problem(basis: QuasiBasis, lagrangian, cost, defaults=None, parameters=()) -> DirectProblem:
    from .mechanics import boltzmann_hamel_terms

    if basis.n == basis.m:
        raise CostError("there are no free quasi-velocities (m = n), so no controls")
    if lagrangian is None:
        raise BHError("a dynamic problem needs the Lagrangian L(q, q̇)")
    extra = tuple(s for s in parameters if s not in basis.parameters)
    terms = boltzmann_hamel_terms(basis, lagrangian, extra)
    params = tuple(basis.parameters) + extra
    m, n, k = basis.m, basis.n, basis.n - basis.m
    uf, Qf, af = basis.u_free, basis.Q[m:], basis.a[m:]
    g = sp.sympify(cost)
    if g.free_symbols & set(basis.qdot):
        g = basis.to_quasi(g)
    g = basis.constrain(g)
    bad = g.free_symbols & (set(basis.u_constrained) | set(basis.Q[:m]))
    if bad:
        raise CostError(
            f"the cost depends on {sorted(map(str, bad))}: constrained quasi-velocities vanish and "
            "constraint quasi-forces are not controls"
        )
    unknown = g.free_symbols - set(basis.q) - set(uf) - set(Qf) - set(af) - set(params)
    if unknown:
        raise CostError(f"the cost mentions unknown symbols {sorted(map(str, unknown))}")
    kin = basis.Phi[:, m:] * sp.Matrix(uf)
    M_entries = [terms.M[i, j] for j in range(k) for i in range(k)]  # column-major for ca.reshape

    def build(prob, values):
        import casadi as ca

        p = [values[s] for s in prob.parameters]
        args = [basis.q, uf, params]
        fq = to_casadi(list(kin), args, "kin")
        fM = to_casadi(M_entries, args, "M")
        fh = to_casadi(list(terms.h), args, "h")
        fg = to_casadi([g], [basis.q, uf, Qf, af, params], "g")
        x = ca.SX.sym("x", n + k)
        w = ca.SX.sym("w", k)
        q, u = x[:n], x[n:]
        M = ca.reshape(fM(q, u, p), k, k)
        acc = ca.solve(M, w - fh(q, u, p))
        xdot = ca.vertcat(fq(q, u, p), acc)
        f, L = ca.Function("f", [x, w], [xdot]), ca.Function("L", [x, w], [fg(q, u, w, acc, p)])
        if not ca.depends_on(M, x):
            return f, L
        # A mass matrix that depends on the state: the accelerations become NLP variables z with
        # M(q, u) z = Q − h(q, u) as constraints.  The symbolic solve above, expanded, makes every
        # IPOPT iteration costly and the NLP badly conditioned: the 6-link arm on 12 intervals took
        # 1176 iterations and 18 s.
        z = ca.SX.sym("z", k)
        implicit = ImplicitDynamics(
            xdot=ca.Function("f_z", [x, w, z], [ca.vertcat(fq(q, u, p), z)]),
            residual=ca.Function("r_z", [x, w, z], [ca.mtimes(M, z) - (w - fh(q, u, p))]),
            cost=ca.Function("L_z", [x, w, z], [fg(q, u, w, z, p)]),
            z=ca.Function("z", [x, w], [acc]), nz=k)
        return f, L, implicit

    return DirectProblem(
        kind="dynamic", states=tuple(basis.q) + tuple(uf), controls=tuple(Qf), cost=g,
        parameters=params, basis=basis, lagrangian=lagrangian, defaults=dict(defaults or {}),
        _build=build,
    )


def _system_problem(system) -> DirectProblem:
    """Read the original problem off a FirstOrderSystem of the optimal-control theorems.

    The states fixed at both ends (q, and u^I for dynamic problems) are the NLP
    states; the other symbols their right-hand sides mention (u^I, resp. a^I)
    are the controls; ``system.cost`` is the running cost.  The multiplier and
    costate equations of the theorem are ignored.
    """
    problem = system.problem
    if problem is not None:
        if problem.kind == "kinematic":
            prob = _kinematic_problem(problem.basis, problem.cost)
        else:
            prob = _dynamic_problem(problem.basis, problem.lagrangian, problem.cost,
                                    parameters=problem.parameters)
        return _with_fixed_values(prob, problem.values)
    if system.cost is None:
        raise CostError("the system has no cost integrand")
    fixed = [s for s in system.states if s in set(system.fixed_start)]
    if not fixed or set(system.fixed_start) != set(system.fixed_end):
        raise BHError("a two-point problem needs the same states fixed at both ends")
    rhs = sp.Matrix([system[s] for s in fixed])
    cost = sp.sympify(system.cost)
    used = (rhs.free_symbols | cost.free_symbols) - set(fixed) - set(system.parameters)
    controls = tuple(s for s in system.states if s in used)
    stray = used - set(controls)
    if stray:
        raise SymbolError(f"the system's equations mention non-state symbols {sorted(map(str, stray))}")
    if not controls:
        raise CostError("no controls found: the fixed states' equations mention no other state")
    coupled = (rhs.free_symbols | cost.free_symbols) & (set(system.states) - set(fixed) - set(controls))
    if coupled:  # pragma: no cover - cannot happen by construction
        raise CostError(f"cost or kinematics depend on {sorted(map(str, coupled))}")
    params = tuple(system.parameters)

    def build(prob, values):
        import casadi as ca

        p = [values[s] for s in params]
        fx = to_casadi(list(rhs), [fixed, controls, params], "f")
        fl = to_casadi([cost], [fixed, controls, params], "L")
        x = ca.SX.sym("x", len(fixed))
        w = ca.SX.sym("w", len(controls))
        return ca.Function("f", [x, w], [fx(x, w, p)]), ca.Function("L", [x, w], [fl(x, w, p)])

    return DirectProblem(
        kind="system", states=tuple(fixed), controls=controls, cost=cost, parameters=params,
        rhs=rhs, _build=build,
    )


def chart_edges(basis) -> list:
    """det Ψ and the distinct non-constant factors of the denominators of Ψ and Φ (see ``chart=True``).

    Each vanishes on an edge of the chart: where Ψ is singular or where Ψ or Φ has a pole.
    Trigonometric functions are written with sines and cosines first, so that tan φ gives cos φ.
    """
    q = set(basis.q)
    out, seen = [], set()

    def add(f):
        f = sp.sympify(f)
        if not (f.free_symbols & q) or f in seen or -f in seen:
            return
        seen.add(f)
        out.append(f)

    add(basis.det_Psi)
    for matrix in (basis.Psi, basis.Phi):
        for e in matrix:
            e = sp.sympify(e)
            if not (e.free_symbols & q) or e.is_polynomial(*q):
                continue
            if e.has(sp.tan, sp.cot, sp.sec, sp.csc):
                e = e.rewrite(sp.cos)
            _, den = sp.fraction(sp.together(e))
            for factor, _ in sp.factor_list(den)[1]:
                add(factor)
    return out


def _with_fixed_values(prob: DirectProblem, fixed: Mapping) -> DirectProblem:
    """The same problem with some parameters already given values (see ``ControlProblem.values``)."""
    if not fixed:
        return prob
    fixed = {k: float(v) for k, v in fixed.items() if k in prob.parameters}
    rest = tuple(p for p in prob.parameters if p not in fixed)
    build = prob._build

    def build_fixed(self, values):
        return build(prob, {**fixed, **values})

    return replace(prob, parameters=rest, cost=sp.sympify(prob.cost).subs(fixed), _build=build_fixed,
                   fixed_values={**prob.fixed_values, **fixed})


_CACHE_LOCK = __import__("threading").Lock()
#: Built NLPs per problem (the NLP does not depend on the endpoints, which are bounds).
_NLP_CACHE: "weakref.WeakKeyDictionary[DirectProblem, dict]" = weakref.WeakKeyDictionary()
#: DirectProblem per input object (id → (weak reference, cost, lagrangian, kind, problem)).
_PROBLEM_CACHE: dict = {}


def direct_problem(problem, *, cost=None, lagrangian=None, kind: str | None = None) -> DirectProblem:
    """Build (or reuse) the :class:`DirectProblem` of an input; see :func:`_direct_problem`."""
    if isinstance(problem, DirectProblem):
        return problem
    entry = _PROBLEM_CACHE.get(id(problem))
    if entry is not None:
        ref, c, l, k, prob = entry
        if ref() is problem and c is cost and l is lagrangian and k == kind:
            return prob
    prob = _direct_problem(problem, cost=cost, lagrangian=lagrangian, kind=kind)
    try:
        ref = weakref.ref(problem, lambda _r, key=id(problem): _PROBLEM_CACHE.pop(key, None))
    except TypeError:  # tuples cannot be weakly referenced: not cached
        return prob
    _PROBLEM_CACHE[id(problem)] = (ref, cost, lagrangian, kind, prob)
    return prob


def _direct_problem(problem, *, cost=None, lagrangian=None, kind: str | None = None) -> DirectProblem:
    """Build the :class:`DirectProblem` from any of the accepted inputs.

    ``problem`` may be

    * ``(basis, cost)`` — kinematic; ``(basis, lagrangian, cost)`` — dynamic;
    * a :class:`~bhutils.basis.QuasiBasis` with ``cost=`` (and ``lagrangian=`` for dynamic);
    * an :class:`~bhutils.examples.Example` — dynamic when its cost mentions the
      quasi-forces ``basis.Q`` (or ``kind="dynamic"``), kinematic otherwise;
    * a :class:`~bhutils.system.FirstOrderSystem` from ``kinematic_optimal_control``
      or ``dynamic_optimal_control`` (see :func:`_system_problem`);
    * a :class:`DirectProblem` (returned unchanged).
    """
    if kind not in (None, "kinematic", "dynamic"):
        raise ValueError(f"kind must be 'kinematic' or 'dynamic'; got {kind!r}")
    if isinstance(problem, DirectProblem):
        return problem
    if isinstance(problem, FirstOrderSystem):
        return _system_problem(problem)
    if isinstance(problem, tuple) and problem and isinstance(problem[0], QuasiBasis):
        if len(problem) == 2:
            return _kinematic_problem(problem[0], problem[1])
        if len(problem) == 3:
            return _dynamic_problem(problem[0], problem[1], problem[2])
        raise ValueError("give (basis, cost) or (basis, lagrangian, cost)")
    if isinstance(problem, QuasiBasis):
        if cost is None:
            raise CostError("solve_direct(basis, ...) needs cost=")
        if kind == "dynamic" or (kind is None and lagrangian is not None):
            return _dynamic_problem(problem, lagrangian, cost)
        return _kinematic_problem(problem, cost)
    if all(hasattr(problem, a) for a in ("basis", "cost", "values", "lagrangian")):  # an Example
        B = problem.basis
        C = problem.cost if cost is None else cost
        dyn = kind == "dynamic" or (kind is None and bool(sp.sympify(C).free_symbols & set(B.Q)))
        defaults = {"T": problem.T, "start": problem.start, "end": problem.end, "values": problem.values}
        if dyn:
            return _dynamic_problem(B, problem.lagrangian if lagrangian is None else lagrangian, C, defaults)
        return _kinematic_problem(B, C, defaults)
    raise TypeError(
        "problem must be (basis, cost), (basis, lagrangian, cost), a QuasiBasis with cost=, "
        f"an Example, a FirstOrderSystem or a DirectProblem; got {type(problem).__name__}"
    )


# --------------------------------------------------------------------------- solution
# The result is a :class:`bhutils.solution.Solution` (the indirect solver's type):
#   t, x        every interval's left end and its LG points, then T; the NLP states there
#   sol(t)      the collocation polynomials
#   controls    name → values on ``t`` (each interval's LG interpolant of its control values)
#   costates    p_<state> (minimum-principle costates, ν/B_j) and, for problems built from a
#               basis, the estimates μ_σ = −p_q·Φ_σ, keyed by ``basis.mu`` — interpolated onto ``t``
#   info["lg"]  the raw LG-point data: t, controls, multipliers ν, costates p, mu
class _Mesh:
    """Lagrange interpolation on the LG collocation mesh."""

    def __init__(self, T, N, tau, Xall, W):
        self.T, self.N, self.tau = T, N, np.asarray(tau)
        self.h = T / N
        self.Xall = Xall  # (N, d+1, nx): left end then LG points
        self.W = W  # (N, d, nw)

    def _locate(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k = np.clip(np.floor(t / self.h).astype(int), 0, self.N - 1)
        return t, k, t / self.h - k

    @staticmethod
    def _lagrange(nodes, s):
        L = np.ones((len(nodes), len(s)))
        for r, nr in enumerate(nodes):
            for j, nj in enumerate(nodes):
                if j != r:
                    L[r] *= (s - nj) / (nr - nj)
        return L

    def eval_states(self, t):
        scalar = np.ndim(t) == 0
        t, k, s = self._locate(t)
        nodes = np.concatenate([[0.0], self.tau])
        L = self._lagrange(nodes, s)  # (d+1, len)
        out = np.einsum("rk,krx->xk", L, self.Xall[k])
        return out[:, 0] if scalar else out

    def eval_controls(self, t, W=None):
        """Interpolate values given at the LG points (the controls by default), shape (rows, len(t))."""
        W = self.W if W is None else W
        scalar = np.ndim(t) == 0
        t, k, s = self._locate(t)
        L = self._lagrange(self.tau, s)
        out = np.einsum("rk,krx->xk", L, W[k])
        return out[:, 0] if scalar else out

    def lg_values(self, A):
        """(rows, N·d) LG-point array → (N, d, rows) for :meth:`eval_controls`."""
        return A.T.reshape(self.N, len(self.tau), A.shape[0])


# --------------------------------------------------------------------------- transcription
def _collocation_matrices(d: int):
    import casadi as ca

    tau = np.array(ca.collocation_points(d, "legendre"))
    nodes = np.concatenate([[0.0], tau])
    C = np.zeros((d + 1, d))
    D = np.zeros(d + 1)
    B = np.zeros(d + 1)
    for r in range(d + 1):
        coeffs = np.array([1.0])
        for j in range(d + 1):
            if j != r:
                coeffs = np.convolve(coeffs, [1.0, -nodes[j]]) / (nodes[r] - nodes[j])
        poly = np.poly1d(coeffs)
        D[r] = poly(1.0)
        dpoly = np.polyder(poly)
        C[r] = [dpoly(tau[j]) for j in range(d)]
        B[r] = np.polyint(poly)(1.0)
    return tau, C, D, B[1:]


def _endpoint_values(prob: DirectProblem, given, which: str) -> np.ndarray:
    if given is None:
        raise SymbolError(f"no {which} values given")
    given = dict(given)
    by_name = {}
    for key, val in given.items():
        by_name[symbol_name(key)] = val
    names = [symbol_name(s) for s in prob.states]
    missing = [nm for nm in names if nm not in by_name]
    if missing:
        raise SymbolError(f"the {which} point lacks values for {missing}; the states fixed at both ends are {names}")
    extra = sorted(set(by_name) - set(names))
    if extra:
        raise SymbolError(f"the {which} point gives values for {extra}, which are not states {names} of this problem")
    out = np.array([float(by_name[nm]) for nm in names])
    if not np.all(np.isfinite(out)):
        raise ValueError(f"the {which} values must be finite numbers")
    return out


def _parameter_values(prob: DirectProblem, given) -> dict:
    given = dict(given or {})
    by_name = {symbol_name(k): v for k, v in given.items()}
    missing = [symbol_name(s) for s in prob.parameters if symbol_name(s) not in by_name]
    if missing:
        raise SymbolError(f"no numbers given for the parameters {missing} (pass parameters={{symbol: value}})")
    return {s: float(by_name[symbol_name(s)]) for s in prob.parameters}


#: IPOPT return statuses that mean the user interrupted the solve (Ctrl-C).
_INTERRUPTED = ("User_Requested_Stop", "NonIpopt_Exception_Thrown")
#: chart=True keeps abs(det Ψ) above this fraction of its larger end value, on the start's side.
CHART_MARGIN = 1e-2


class _Transcription:
    """The NLP for one problem, horizon and grid; solvable from several guesses."""

    def __init__(self, prob, values, T, x0, xT, N, degree, tol, max_iter, bounds, ipopt_options, chart=False):
        import threading

        import casadi as ca

        # Held for a whole multistart (end points, guesses, solves, packaging): the NLP object and the
        # end-point bounds are shared state.
        self.lock = threading.RLock()
        self.prob, self.T, self.N, self.d, self.tol = prob, float(T), int(N), int(degree), float(tol)
        self.x0, self.xT = x0, xT
        nx, nw, d = prob.n_states, prob.n_controls, self.d
        self.nx, self.nw = nx, nw
        self.f, self.L, self.implicit = prob.transcription_functions(values)
        nz = self.implicit.nz if self.implicit is not None else 0
        self.nz = nz
        self.values = values
        self.tau, C, D, B = _collocation_matrices(d)
        self.B = B
        h = self.T / N
        self.h = h
        K = N * d
        nXb, nXc, nW = nx * (N + 1), nx * K, nw * K
        self.sizes = (nXb, nXc, nW)
        # The decision vector: V = [Xb, Xc, W, Z], each column-major: the states at the N + 1 interval
        # bounds, the states at the K = N·d LG points, the controls there, and (implicit dynamics only)
        # the algebraic variables there.
        V = ca.MX.sym("V", nXb + nXc + nW + nz * K)
        Xb = ca.reshape(V[:nXb], nx, N + 1)
        Xc = ca.reshape(V[nXb : nXb + nXc], nx, K)
        W = ca.reshape(V[nXb + nXc : nXb + nXc + nW], nw, K)
        Z = ca.reshape(V[nXb + nXc + nW :], nz, K) if nz else None
        IN = ca.DM.eye(N)
        dX = ca.mtimes(Xb[:, :N], ca.kron(IN, ca.DM(C[0:1, :]))) + ca.mtimes(Xc, ca.kron(IN, ca.DM(C[1:, :])))
        F = self.f.map(K)(Xc, W) if Z is None else self.implicit.xdot.map(K)(Xc, W, Z)
        colloc = h * F - dX
        Xend = Xb[:, :N] * D[0] + ca.mtimes(Xc, ca.kron(IN, ca.DM(D[1:].reshape(-1, 1))))
        cont = Xb[:, 1:] - Xend
        Lv = self.L.map(K)(Xc, W) if Z is None else self.implicit.cost.map(K)(Xc, W, Z)
        J = h * ca.mtimes(Lv, ca.DM(np.tile(B, N)))
        g = ca.vertcat(ca.vec(colloc), ca.vec(cont))
        if Z is not None:
            g = ca.vertcat(g, ca.vec(self.implicit.residual.map(K)(Xc, W, Z)))
        self.ng_colloc = nx * K
        self.ng_eq = g.shape[0]
        # chart=True: det Ψ at every LG point keeps the start's sign, with a margin (bounds in set_endpoints).
        self.chart = prob.chart_function(values) if chart else None
        if self.chart is not None:
            g = ca.vertcat(g, ca.vec(self.chart.map(K)(Xc)))
        opts = {
            "print_time": False,
            "expand": True,
            "error_on_fail": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": float(tol),
            "ipopt.max_iter": int(max_iter),
        }
        for key, val in (ipopt_options or {}).items():
            opts[key if "." in key else f"ipopt.{key}"] = val
        self.solver = ca.nlpsol("direct", "ipopt", {"x": V, "f": J, "g": g}, opts)
        self.ng = g.shape[0]
        self.lbg, self.ubg = np.zeros(self.ng), np.zeros(self.ng)
        # bounds
        lo_x = np.full(nx, -np.inf)
        hi_x = np.full(nx, np.inf)
        lo_w = np.full(nw, -np.inf)
        hi_w = np.full(nw, np.inf)
        for key, (lo, hi) in dict(bounds or {}).items():
            nm = str(key)
            sn = [str(s) for s in prob.states]
            cn = [str(s) for s in prob.controls]
            if nm in sn:
                lo_x[sn.index(nm)], hi_x[sn.index(nm)] = lo, hi
            elif nm in cn:
                lo_w[cn.index(nm)], hi_w[cn.index(nm)] = lo, hi
            else:
                raise SymbolError(f"bounds given for {nm}, which is neither a state {sn} nor a control {cn}")
        lbXb = np.tile(lo_x[:, None], (1, N + 1))
        ubXb = np.tile(hi_x[:, None], (1, N + 1))
        free_z = np.full(nz * K, np.inf)
        self.lbx = np.concatenate([lbXb.ravel("F"), np.tile(lo_x, K), np.tile(lo_w, K), -free_z])
        self.ubx = np.concatenate([ubXb.ravel("F"), np.tile(hi_x, K), np.tile(hi_w, K), free_z])
        self.set_endpoints(x0, xT)
        # times
        self.t_b = np.linspace(0.0, self.T, N + 1)
        self.t_c = (self.t_b[:N, None] + h * self.tau[None, :]).ravel()
        # ẋ = f(x, 0) + ∂f/∂w(x) w for the affine systems here: fits control guesses
        xs, ws = ca.SX.sym("x", nx), ca.SX.sym("w", nw)
        fx = self.f(xs, ws)
        zero = ca.DM.zeros(nw)
        self.f_aff = ca.Function("faff", [xs], [ca.substitute(fx, ws, zero), ca.substitute(ca.jacobian(fx, ws), ws, zero)])

    def set_endpoints(self, x0, xT):
        """Fix X(0) = x0 and X(T) = xT (variable bounds: the NLP itself does not change)."""
        self.x0, self.xT = np.asarray(x0, float), np.asarray(xT, float)
        nx, N = self.nx, self.N
        self.lbx[:nx] = self.ubx[:nx] = self.x0
        self.lbx[nx * N : nx * (N + 1)] = self.ubx[nx * N : nx * (N + 1)] = self.xT
        if self.chart is not None:
            d0, d1 = (np.array(self.chart(v)).ravel() for v in (self.x0, self.xT))
            margin = CHART_MARGIN * np.maximum(np.abs(d0), np.abs(d1))
            sign = np.sign(d0)  # an edge function that vanishes at the start is not bounded
            lo = np.where(sign > 0, margin, -np.inf)
            hi = np.where(sign < 0, -margin, np.inf)
            K = (self.ng - self.ng_eq) // len(d0)
            self.lbg[self.ng_eq:], self.ubg[self.ng_eq:] = np.tile(lo, K), np.tile(hi, K)
            self.chart_bounds = (sign, margin)

    def _chart_side(self, X):
        """(sign·f, margin) at the states X (columns) for the active edge functions, or None without
        a chart constraint (no edge, or none active at these end points)."""
        if self.chart is None:
            return None
        sign, margin = self.chart_bounds
        active = (sign != 0) & (margin > 0)
        if not np.any(active):
            return None
        d = np.array(self.chart.map(X.shape[1])(X))  # (edges, points)
        return (sign[:, None] * d)[active], margin[active]

    def chart_slack(self, V) -> float | None:
        """min over the LG points and the edge functions of abs(f) / margin on the start's side
        (1 = on the bound), or None without a chart constraint."""
        nXb, nXc, _ = self.sizes
        side = self._chart_side(np.asarray(V)[nXb : nXb + nXc].reshape(-1, self.nx).T)
        return None if side is None else float(np.min(side[0] / side[1][:, None]))

    def chart_crossed(self, sol) -> bool | None:
        """Whether the collocation polynomial of ``sol`` crosses an edge of the chart *between* its points.

        ``chart=True`` bounds the edge functions at the LG points only.  A coarse grid can pass
        through the edge between two of them, which no motion of the chart does, and then cost far
        less than any motion that stays inside: the plate–ball's Euler angles through cos θ = 0 on
        12 intervals, 7.9 for a motion whose cost rises to 22.6 as N doubles to 256.  The
        interpolant is sampled on 16 points per interval; None without a chart constraint.
        """
        t = np.linspace(0.0, self.T, 16 * self.N + 1)
        side = self._chart_side(np.asarray(sol.sol(t), dtype=float)[: self.nx])
        return None if side is None else bool(np.any(side[0] <= 0))

    # guesses --------------------------------------------------------------
    def guess_from(self, guess):
        """Decision vector from a guess of the states; controls by least squares on ẋ ≈ f(x, w)."""
        nx = self.nx
        xfun = _state_function(guess, self.prob.states, self.T)
        Xb = np.asarray(xfun(self.t_b), dtype=float)[:nx]
        Xc = np.asarray(xfun(self.t_c), dtype=float)[:nx]
        eps = 1e-6 * self.T
        dXc = (np.asarray(xfun(np.minimum(self.t_c + eps, self.T)), dtype=float)[:nx]
               - np.asarray(xfun(np.maximum(self.t_c - eps, 0.0)), dtype=float)[:nx]) / (2 * eps)
        K = Xc.shape[1]
        if getattr(self, "_f_aff_k", None) != K:
            self._f_aff_map, self._f_aff_k = self.f_aff.map(K), K  # building a map costs more than calling it
        f0, Jw = self._f_aff_map(Xc)
        f0 = np.array(f0)
        Jw = np.array(Jw).reshape(self.nx, K, self.nw).transpose(1, 0, 2)  # (K, nx, nw)
        rhs = (dXc - f0).T  # (K, nx)
        if self.nx * self.nw < 400:
            # Minimum-norm least squares at every point at once (a batched pseudo-inverse).
            W = (np.linalg.pinv(Jw) @ rhs[:, :, None])[:, :, 0].T
        else:
            # The same minimum-norm solutions point by point: a batched pinv forms every full
            # pseudo-inverse (65 × 64 for the 65-coordinate Heisenberg system: 0.9 s a call).
            W = np.stack([np.linalg.lstsq(Jw[i], rhs[i], rcond=None)[0] for i in range(K)], axis=1)
        Xb[:, 0], Xb[:, -1] = self.x0, self.xT
        parts = [Xb.ravel("F"), Xc.ravel("F"), W.ravel("F")]
        if self.implicit is not None:
            parts.append(np.array(self.implicit.z.map(K)(Xc, W)).ravel("F"))
        return np.concatenate(parts)

    def default_guess(self, rng, amplitude, harmonics):
        x0, xT, T = self.x0, self.xT, self.T
        scale = max(1.0, float(np.max(np.abs(xT - x0))))
        coef = amplitude * scale * rng.standard_normal((self.nx, harmonics))

        def xfun(t):
            s = np.atleast_1d(np.asarray(t, dtype=float)) / T
            base = x0[:, None] + (xT - x0)[:, None] * s[None, :]
            bump = sum(coef[:, j : j + 1] * np.sin((j + 1) * np.pi * s)[None, :] for j in range(harmonics))
            return base + bump

        return self.guess_from(xfun)

    # solve ---------------------------------------------------------------
    def solve(self, v0, lbx=None, ubx=None):
        """One IPOPT solve from v0 (bounds default to the current end points): (result, stats, seconds).

        Calls are serialised per transcription: an IPOPT instance is not safe to
        call from two threads at once.  A Ctrl-C that IPOPT caught is raised again
        here as KeyboardInterrupt instead of being reported as a failed start.
        """
        t0 = time.perf_counter()
        with self.lock:
            res = self.solver(x0=v0, lbx=self.lbx if lbx is None else lbx, ubx=self.ubx if ubx is None else ubx,
                              lbg=self.lbg, ubg=self.ubg)
            st = dict(self.solver.stats())
        elapsed = time.perf_counter() - t0
        if st.get("return_status") in _INTERRUPTED or st.get("unified_return_status") == "SOLVER_RET_USER_INTERRUPT":
            raise KeyboardInterrupt("interrupted during IPOPT")
        return res, st, elapsed

    def package(self, res, st, elapsed, extra_info, start, end, system, details=True, verify_tol=1e-3, verify=None):
        verify = details if verify is None else verify
        nx, nw, N, d = self.nx, self.nw, self.N, self.d
        nXb, nXc, nW = self.sizes
        K = N * d
        V = np.array(res["x"]).ravel()
        Xb = V[:nXb].reshape(N + 1, nx).T
        Xc = V[nXb : nXb + nXc].reshape(K, nx).T
        W = V[nXb + nXc : nXb + nXc + nW].reshape(K, nw).T
        lam = np.array(res["lam_g"]).ravel()[: self.ng_colloc].reshape(K, nx).T
        costates = lam / np.tile(self.B, N)[None, :]
        Xall = np.concatenate([Xb[:, :N].T[:, None, :], Xc.T.reshape(N, d, nx)], axis=1)
        mesh = _Mesh(self.T, N, self.tau, Xall, W.T.reshape(N, d, nw))
        t = np.concatenate([np.concatenate([[self.t_b[k]], self.t_c[k * d : (k + 1) * d]]) for k in range(N)]
                           + [[self.T]])
        x = np.concatenate([np.concatenate([Xb[:, k : k + 1], Xc[:, k * d : (k + 1) * d]], axis=1)
                            for k in range(N)] + [Xb[:, N:]], axis=1)
        if details:
            mu, stationarity = self._mu_estimate(Xc, W, costates)
            on_mesh = lambda A: mesh.eval_controls(t, mesh.lg_values(A))  # noqa: E731
            Wm = on_mesh(W)
            controls = {str(c): Wm[i] for i, c in enumerate(self.prob.controls)}
            pm = on_mesh(costates)
            cost_dict = {sp.Symbol(f"p_{s}"): pm[i] for i, s in enumerate(self.prob.states)}
        else:
            mu, stationarity, controls, cost_dict = None, None, {}, {}
        if mu is not None and mu.size:
            mum = on_mesh(mu)
            cost_dict.update({s: mum[i] for i, s in enumerate(self.prob.basis.mu)})
        success = bool(st.get("success", False))
        info = {
            "method": "direct",
            "kind": self.prob.kind,
            "intervals": N,
            "degree": d,
            "mesh": len(t),
            "iterations": int(st.get("iter_count", -1)),
            "status": st.get("return_status", ""),
            "time": elapsed,
            "stationarity": stationarity,
            "lg": {"t": self.t_c.copy(), "controls": W, "multipliers": lam, "costates": costates, "mu": mu},
        }
        info.update(extra_info)
        sol = Solution(
            t=t, x=x, states=tuple(self.prob.states), sol=mesh.eval_states, controls=controls,
            attempt_cost=float(res["f"]), reason="" if success else f"IPOPT: {info['status']}",
            costates=cost_dict, info=info, system=system, T=self.T,
            start=dict(zip(self.prob.states, map(float, self.x0))), end=dict(zip(self.prob.states, map(float, self.xT))),
            parameters=dict(self.values), tol=self.tol, solver_success=success,
        )
        worst = 0.0
        for i, s_ in enumerate(self.prob.states):
            sol.boundary_residuals[s_] = {"start": float(x[i, 0] - self.x0[i]), "end": float(x[i, -1] - self.xT[i])}
            worst = max(worst, *map(abs, sol.boundary_residuals[s_].values()))
        checks = [Check("boundary residual", worst, max(self.tol, 1e-9), 2)]
        if verify and success:
            checks += self.verify(Xb, Xc, W, float(res["f"]), sol, verify_tol)
        elif not verify:
            sol.verification["method"] = "not verified (a seed for the indirect solver)"
        return finalize(sol, checks, solver_message=f"IPOPT: {info['status']}")

    def verify(self, Xb, Xc, W, cost, sol, verify_tol):
        """Independent check: each interval's controls (their LG interpolant) applied to the dynamics by CVODES.

        From every interval's left state the dynamics ẋ = f(x, w(t)), with w the
        collocation's control polynomial, are integrated by CVODES (Adams,
        rtol 1e-11) to the interval's LG points and its end; the relative
        deviation from the collocation states and the re-integrated cost must
        be within ``verify_tol``.  Returns the checks; details go to
        ``sol.verification``.
        """
        import casadi as ca

        nx, nw, N, d = self.nx, self.nw, self.N, self.d
        if getattr(self, "_verifier", None) is None:
            x = ca.SX.sym("x", nx + 1)
            tau = ca.SX.sym("tau")
            Wc = ca.SX.sym("W", nw, d)
            lag = [1.0] * d
            for r in range(d):
                for j in range(d):
                    if j != r:
                        lag[r] = lag[r] * (tau - self.tau[j]) / (self.tau[r] - self.tau[j])
            w = sum(Wc[:, r] * lag[r] for r in range(d))
            ode = self.h * ca.vertcat(self.f(x[:nx], w), self.L(x[:nx], w))
            grid = [float(v) for v in self.tau] + [1.0]
            F = ca.integrator("bh_dverify", "cvodes", {"x": x, "t": tau, "p": ca.vec(Wc), "ode": ode}, 0.0, grid,
                              {"abstol": 1e-12, "reltol": 1e-11, "linear_multistep_method": "adams",
                               "nonlinear_solver_iteration": "functional", "max_num_steps": 200000,
                               "disable_internal_warnings": True, "show_eval_warnings": False})
            self._verifier = F
        X0 = np.vstack([Xb[:, :N], np.zeros((1, N))])
        P = np.stack([W[:, k * d:(k + 1) * d].ravel(order="F") for k in range(N)], axis=1)
        t0 = time.perf_counter()
        try:
            Y = integrate_each(self._verifier, X0, P)  # (nx + 1, interval, point)
        except RuntimeError as exc:
            sol.verification = {"method": "CVODES per interval", "message": str(exc).splitlines()[-1]}
            return [Check("independent re-integration", float("inf"), 0.0, 3, "CVODES failed")]
        ref = np.concatenate([Xc.reshape(nx, N, d), Xb[:, 1:, None]], axis=2)
        dev = float(np.max(np.abs(Y[:nx] - ref) / (1.0 + np.abs(ref))))
        c_ind = float(np.sum(Y[nx, :, -1]))
        sol.verification = {"method": f"CVODES (Adams, rtol 1e-11) over each of the {N} intervals with the "
                                      "collocation's control polynomials", "max_deviation": dev, "cost": c_ind,
                            "tolerance": verify_tol, "time": time.perf_counter() - t0}
        return [Check("re-integration deviation", dev, verify_tol, 3, "refine the grid (intervals=)"),
                Check("re-integrated cost", abs(c_ind - cost) / (1.0 + abs(cost)), verify_tol, 3,
                      "refine the grid (intervals=)")]

    def _mu_estimate(self, Xc, W, p):
        B = self.prob.basis
        if B is None:
            return None, None
        import casadi as ca

        n, m = B.n, B.m
        if getattr(self, "_mu_functions", None) is None:
            # Built once per transcription: the seeds ask for estimates on every solve.
            params = self.prob.parameters
            vals = [self.values[s] for s in params]
            cols = [B.Phi[i, j] for j in range(n) for i in range(n)]  # column-major
            fPhi = to_casadi(cols, [B.q, params], "Phi")
            qs = ca.SX.sym("q", n)
            fPhi = ca.Function("Phi", [qs], [fPhi(qs, vals)])
            dL = None
            if self.prob.kind == "kinematic":
                xs, ws = ca.SX.sym("x", self.nx), ca.SX.sym("w", self.nw)
                dL = ca.Function("dL", [xs, ws], [ca.gradient(self.L(xs, ws), ws)])
            self._mu_functions = (fPhi, dL)
        fPhi, dL = self._mu_functions
        Phi = np.array(fPhi.map(Xc.shape[1])(Xc[:n])).reshape(n, n, -1, order="F")
        pq = p[:n]
        quasi = -np.einsum("ik,ijk->jk", pq, Phi)  # −p·Φ_j at every LG point
        mu = quasi[:m]
        stationarity = None
        if dL is not None:
            g = np.array(dL.map(Xc.shape[1])(Xc, W))
            stationarity = float(np.max(np.abs(g - quasi[m:]))) if g.size else 0.0
        return mu, stationarity


def _state_function(guess, states, T):
    """A function t ↦ array (len(states), len(t)) from a guess (see :func:`solve_direct`)."""
    names = [symbol_name(s) for s in states]
    if getattr(guess, "states", None) is not None and callable(getattr(guess, "sol", None)):
        gnames = [symbol_name(s) for s in guess.states]
        missing = [nm for nm in names if nm not in gnames]
        if missing:
            raise ShapeError(f"the guess Solution lacks the states {missing}")
        rows = [gnames.index(nm) for nm in names]
        Tg = float(getattr(guess, "T", T))
        scale = Tg / T if np.isfinite(Tg) and Tg > 0 else 1.0

        def from_solution(t):
            X = np.asarray(guess.sol(np.clip(np.atleast_1d(t) * scale, 0.0, T * scale)), dtype=float)
            return X.reshape(len(gnames), -1)[rows]

        return from_solution
    if not callable(guess):
        raise ShapeError("guess must be a callable t ↦ states or a Solution")

    def wrapped(t):
        X = np.asarray(guess(np.atleast_1d(t)), dtype=float)
        X = X.reshape(X.shape[0], -1)
        if X.shape[0] < len(names):
            raise ShapeError(f"guess(t) must return at least {len(names)} rows (states {names}); got {X.shape[0]}")
        return X[: len(names)]

    return wrapped


# --------------------------------------------------------------------------- API
def _prepare(problem, T, start, end, parameters, cost, lagrangian, kind):
    prob = direct_problem(problem, cost=cost, lagrangian=lagrangian, kind=kind)
    dflt = prob.defaults
    T = dflt.get("T") if T is None else T
    start = dflt.get("start") if start is None else start
    end = dflt.get("end") if end is None else end
    if T is None:
        raise ValueError("T is required")
    Tf = check_horizon(T)
    x0 = _endpoint_values(prob, start, "start")
    xT = _endpoint_values(prob, end, "end")
    values = _parameter_values(prob, dflt.get("values") if parameters is None else parameters)
    return prob, Tf, x0, xT, values


def solve_direct(
    problem,
    T: float | None = None,
    start: Mapping | None = None,
    end: Mapping | None = None,
    *,
    cost=None,
    lagrangian=None,
    kind: str | None = None,
    parameters: Mapping | None = None,
    degree: int = 3,
    intervals: int = 20,
    tol: float = 1e-10,
    max_iter: int = 3000,
    guess=None,
    starts: int = 1,
    seed: int = 0,
    perturbation: float = 0.1,
    bounds: Mapping | None = None,
    ipopt_options: Mapping | None = None,
    raise_on_failure: bool = True,
    details: bool = True,
    progress: Callable | None = None,
    verify_tol: float = 1e-3,
    chart: bool = False,
) -> "Solution":
    """Solve the original optimal-control problem by LG direct collocation and IPOPT.

    Parameters
    ----------
    problem
        ``(basis, cost)`` (kinematic), ``(basis, lagrangian, cost)`` (dynamic), a
        ``QuasiBasis`` with ``cost=``/``lagrangian=``, an ``Example`` (whose ``T``,
        ``start``, ``end`` and ``values`` are the defaults), a ``FirstOrderSystem``
        from ``kinematic_optimal_control``/``dynamic_optimal_control``, or a
        :class:`DirectProblem`.
    T : float
        Horizon, > 0.
    start, end : mapping
        Values of every NLP state (q; and u^I for dynamic problems), keyed by symbol or name.
    parameters : mapping
        A number for every parameter symbol (default: the Example's ``values``).
    degree : int
        Number of Legendre–Gauss points per interval (3 by default).
    intervals : int
        Number N of uniform intervals.
    tol : float
        IPOPT's tolerance.
    guess : callable, Solution, or a list of them, optional
        A list gives one guess per start (``starts`` is raised to its length).
        Each is t ↦ states (array of shape (n_states,) or (n_states, len(t)); extra rows are
        ignored, so an indirect solution's interpolant (q first, then u, …) can be
        passed).  Controls are fitted by least squares to ẋ = f(x, w).
    starts : int
        Number of initial guesses; the first is the straight line between the
        endpoints plus a small seeded random sine bump (``perturbation`` × scale),
        the others larger random two-harmonic bumps.  With two or more starts (and
        no guess) one more start follows, last: start 0's mirror image (its bump
        reversed).  The best converged local minimum is returned;
        ``info["start_costs"]`` lists all.
    seed : int
        Seed of the random guesses.
    bounds : mapping
        Optional {state or control: (lo, hi)}.
    ipopt_options : mapping
        Extra IPOPT options (``"max_cpu_time"``, …); ``"ipopt."`` is prefixed when missing.
    raise_on_failure : bool
        Raise :class:`~bhutils.errors.ConvergenceError` (carrying the best attempt)
        when no start converges; otherwise return it with ``converged=False``.
    details : bool
        False skips the controls, costates and multiplier estimates (``controls``
        and ``costates`` are then empty) and the verification: the states and
        cost are all a guess for the indirect solver needs.
    progress : callable, optional
        Called after each start as ``progress(i, starts, cost or None, message)``.
    verify_tol : float
        Limit of the independent verification: each interval's control polynomial,
        applied to the dynamics by CVODES, must reproduce the collocation states and
        the cost to this relative accuracy.  A collocation is an approximation of the
        order of its grid (LG3 on 12 intervals reproduces the paper's examples to
        10⁻⁶–3·10⁻⁴), so the default 1e-3 accepts the usual grids; pass a smaller
        value with a fine grid to certify more.
    chart : bool
        Keep the motion inside the chart: det Ψ(q) and each factor of the
        denominators of Ψ and Φ (:func:`chart_edges`) keep the sign they have at
        the start, with abs(f) at every LG point at least :data:`CHART_MARGIN` times
        its larger end value.  That is the domain of the coordinates, where Ψ
        and Φ = Ψ⁻¹ exist: the falling disc never lies flat (sin θ), the car
        never steers at a right angle (cos φ of tan φ), Euler angles stay off
        gimbal lock.  Without it a motion may cross an edge between the
        collocation points, which the dynamics q̇ = Φ u do not allow.
        ``info["chart_slack"]`` is the smallest abs(f) along the motion in units of
        its margin (1: pressed against it), ``info["chart_crossed"]`` True if the
        collocation polynomial still crosses an edge between the LG points (the
        grid is too coarse for the motion there).  Ignored when there is no edge.

    Returns
    -------
    bhutils.solution.Solution
        States (q; and u^I for dynamic problems) on the mesh (interval ends and LG
        points), ``sol(t)`` the collocation polynomials, ``controls`` by name,
        ``cost`` the LG quadrature, ``costates`` the estimates p_<state> and μ_σ
        (see the module docstring), ``extremals`` the distinct local minima of a
        multistart (best first), and ``info``: ``method="direct"``, ``kind``,
        ``intervals``, ``degree``, ``iterations``, ``status`` (IPOPT's),
        ``time`` (IPOPT, best start), ``build_time``, ``total_time``,
        ``start_costs`` (None for a failed start), ``stationarity`` (kinematic:
        the largest absolute value of ∂C/∂u^I + p·Φ_I), ``lg`` (LG-point arrays).

    Examples
    --------
    >>> from bhutils import examples
    >>> E = examples.heisenberg(a=1.0, T=1.0)
    >>> sol = solve_direct(E, intervals=8)
    >>> round(sol.cost, 4)  # π|a|/T
    3.1416
    """
    degree, intervals, starts, max_iter = (check_positive_int(v, name) for v, name in (
        (degree, "degree"), (intervals, "intervals"), (starts, "starts"), (max_iter, "max_iter")))
    tol, verify_tol = check_tolerance(tol, "tol"), check_tolerance(verify_tol, "verify_tol")
    seed = check_seed(seed)
    if check_number(perturbation, "perturbation") < 0:
        raise BHError(f"perturbation must be ≥ 0; got {perturbation}")
    for flag, name in ((raise_on_failure, "raise_on_failure"), (details, "details"), (chart, "chart")):
        check_flag(flag, name)
    check_progress(progress, allow_bool=False)
    prob, Tf, x0, xT, values = _prepare(problem, T, start, end, parameters, cost, lagrangian, kind)
    t_build = time.perf_counter()
    tr = _transcription(prob, values, Tf, x0, xT, intervals, degree, tol, max_iter, bounds, ipopt_options, chart)
    build_time = time.perf_counter() - t_build
    with tr.lock:
        tr.set_endpoints(x0, xT)
        # A multistart also tries start 0's mirror image (see _run_starts): the dynamic vertical disc near a
        # sideways shift has two mirror-image branches, and 8 random starts missed the cheaper one.
        attempts = _run_starts(tr, starts, guess, seed, perturbation, progress, mirror=starts >= 2)
        return _collect(tr, attempts, problem, start, end, details, starts, build_time, raise_on_failure,
                        intervals, degree, verify_tol)


def _collect(tr, attempts, problem, start, end, details, starts, build_time, raise_on_failure, intervals, degree,
             verify_tol):
    """Package the best start (and the other distinct minima) of a multistart."""
    costs = [float(r["f"]) if s.get("success", False) else None for r, s, _ in attempts]
    ok = [i for i, c in enumerate(costs) if c is not None]
    best = min(ok, key=lambda i: costs[i]) if ok else min(range(len(attempts)), key=lambda i: float(attempts[i][0]["f"]))
    system = problem if isinstance(problem, FirstOrderSystem) else None
    extra = {"start_costs": costs, "best_start": best, "starts": starts, "build_time": build_time,
             "total_time": build_time + sum(a[2] for a in attempts)}
    res, st, el = attempts[best]
    extra["chart_slack"] = tr.chart_slack(np.array(res["x"]).ravel())
    sol = tr.package(res, st, el, extra, start, end, system, details, verify_tol)
    sol.info["chart_crossed"] = tr.chart_crossed(sol)
    order = sorted(ok, key=lambda i: costs[i])
    extremals = []
    for i in order:
        if any(abs(costs[i] - e["cost"]) <= 1e-7 * max(1.0, abs(e["cost"])) for e in extremals):
            continue
        s_i = sol if i == best else tr.package(*attempts[i], dict(extra, best_start=i), start, end, system, details,
                                               verify_tol)
        extremals.append({"cost": costs[i], "start": i, "solution": s_i})
    sol.extremals = extremals
    if not sol.converged and raise_on_failure:
        if not sol.solver_success:
            why = (f"IPOPT did not converge from any of {starts} start(s) (status {sol.info['status']!r}, "
                   f"N = {intervals}, degree = {degree}); pass starts= a larger number or a guess")
        else:
            why = (f"the direct solution failed its verification ({sol.reason}); refine the grid "
                   f"(intervals > {intervals}) or raise verify_tol")
        raise ConvergenceError(why, solution=sol)
    return sol


def _transcription(prob, values, Tf, x0, xT, intervals, degree, tol, max_iter, bounds, ipopt_options,
                  chart=False):
    """The cached NLP of (problem, parameter values, T, grid, options), its end points set to (x0, xT)."""
    key = (tuple(sorted((symbol_name(k), v) for k, v in values.items())), Tf, int(intervals), int(degree),
           float(tol), int(max_iter), repr(sorted((str(k), tuple(v)) for k, v in dict(bounds or {}).items())),
           repr(sorted(dict(ipopt_options or {}).items())), bool(chart))
    with _CACHE_LOCK:
        cache = _NLP_CACHE.setdefault(prob, {})
        tr = cache.get(key)
        if tr is None:
            tr = _Transcription(prob, values, Tf, x0, xT, intervals, degree, tol, max_iter, bounds, ipopt_options,
                                chart)
            if len(cache) >= 8:
                cache.pop(next(iter(cache)))
            cache[key] = tr
    return tr


def _run_starts(tr, starts: int, guess, seed: int, perturbation: float, progress=None, mirror: bool = False,
                first: int = 0) -> list:
    """IPOPT from ``starts`` guesses: (result, stats, seconds) per start.

    Start i's guess depends only on ``seed`` and i (never on ``starts``), so
    the starts of k are the first k of those of k + 1.  With ``mirror`` (and no
    user guess) one more start follows: start 0's mirror image, the same small
    bump with its sign reversed.  ``first`` > 0 leaves out the starts before it
    (a caller that has their results already).
    """
    guesses = list(guess) if isinstance(guess, list) else ([] if guess is None else [guess])
    n = max(starts, len(guesses))
    # Start 0 is the straight path nudged one way; where the ends are nearly symmetric, the
    # nudge picks one of two mirror-image branches, and the other may be the cheaper one.
    with_mirror = bool(mirror and not guesses and starts >= 1)
    total = n + with_mirror
    attempts = []
    for i in range(min(first, n), total):
        # Each guess is made just before its start (500 starts must not wait for 500 guesses).
        if i == n:
            v0 = _start_guess(tr, seed, 0, perturbation, sign=-1.0)
        else:
            v0 = tr.guess_from(guesses[i]) if i < len(guesses) else _start_guess(tr, seed, i, perturbation)
        attempts.append(tr.solve(v0))
        if progress is not None:
            res, st, _ = attempts[-1]
            progress(i, total, float(res["f"]) if st.get("success", False) else None, st.get("return_status", ""))
    return attempts


def _start_guess(tr, seed: int, i: int, perturbation: float, sign: float = 1.0):
    """Start i's guess: start 0 the straight path with a small one-harmonic bump (``perturbation``), the
    others larger two-harmonic bumps; ``sign=-1`` reverses the bump (the mirror image)."""
    rng = np.random.default_rng([seed, i])
    return tr.default_guess(rng, sign * perturbation, 1) if i == 0 else tr.default_guess(rng, sign * 0.5, 2)


def collocation_starts(problem, T, start, end, *, parameters=None, intervals: int = 3, tol: float = 1e-2,
                       starts: int = 1, seed: int = 0, guess=None, degree: int = 3, max_iter: int = 3000,
                       chart: bool = False, mirror: bool = False, details: bool = False, first: int = 0) -> list:
    """One lightweight Solution per start of a collocation multistart (None where IPOPT failed).

    The seeding stage of the indirect solver uses this: it wants every start's
    local minimum, not only the distinct ones.  The Solutions carry states,
    ``sol`` and ``attempt_cost`` (the NLP's cost) only; they are not verified.  With
    ``details`` they also carry the controls and the costate estimates (still unverified):
    a Newton seed from them needs no multipliers recovered by differentiation.
    With ``chart=True`` (see :func:`solve_direct`) ``info["chart_slack"]`` is the
    smallest abs(det Ψ) along the motion in units of the margin (≈ 1: pressed against it),
    and ``info["chart_crossed"]`` says whether the polynomial crosses an edge between the
    collocation points (:meth:`_Transcription.chart_crossed`).  With ``mirror`` (and no
    ``guess``) the list has one more entry, last: the start from start 0's mirror image
    (its small bump reversed, see :func:`_run_starts`).  ``first`` leaves out the starts before
    it: the list then begins with start ``first`` (a start's result does not depend on the others).
    """
    prob, Tf, x0, xT, values = _prepare(problem, T, start, end, parameters, None, None, None)
    tr = _transcription(prob, values, Tf, x0, xT, intervals, degree, tol, max_iter, None, None, chart)
    out = []
    with tr.lock:
        tr.set_endpoints(x0, xT)
        for res, st, el in _run_starts(tr, starts, guess, seed, 0.1, mirror=mirror, first=first):
            if not st.get("success", False):
                out.append(None)
                continue
            sol = tr.package(res, st, el, {}, start, end, None, details=details, verify=False)
            sol.attempt_cost = float(res["f"])
            sol.info["chart_slack"] = tr.chart_slack(np.array(res["x"]).ravel())
            sol.info["chart_crossed"] = tr.chart_crossed(sol)
            out.append(sol)
    return out


def collocation_edge_probes(problem, T, start, end, *, parameters=None, intervals: int = 3, tol: float = 1e-2,
                            reach: float = np.pi, limit: int = 4, degree: int = 3, max_iter: int = 3000,
                            details: bool = False) -> list:
    """Collocations (``chart=True``) started from paths that visit the chart's edge: [(where, Solution or None)].

    From the midpoint of the end states, each coordinate is moved alone, both ways and by at most
    ``reach``, to where an edge function f of the chart (:func:`chart_edges`) first comes down to
    the margin that ``chart=True`` keeps (abs f = :data:`CHART_MARGIN` times its larger end value):
    the falling disc's tilt θ to 0 or π, the car's steering angle φ to ±π/2.  The ``limit``
    nearest such points are kept.  For each, the collocation starts from the piecewise-linear
    path start → point (at T/2) → end, and its minimum is returned as by
    :func:`collocation_starts`.  An edge that the midpoint is already beyond, or that no single
    coordinate reaches, gives no probe; a problem without chart edges gives none at all.
    ``details`` as for :func:`collocation_starts`.
    """
    prob, Tf, x0, xT, values = _prepare(problem, T, start, end, parameters, None, None, None)
    # The seeding's own transcription (cached): it knows the chart's edges, if there are any.
    tr = _transcription(prob, values, Tf, x0, xT, intervals, degree, tol, max_iter, None, None, True)
    if tr.chart is None:
        return []
    out = []
    with tr.lock:
        tr.set_endpoints(x0, xT)
        for where, xs in _edge_points(prob, tr, x0, xT, float(reach))[: int(limit)]:
            def path(t, xs=xs):
                tau = np.atleast_1d(np.asarray(t, dtype=float)) / Tf
                a, b = np.clip(2 * tau, 0, 1)[None], np.clip(2 * tau - 1, 0, 1)[None]
                return np.where(tau[None] <= 0.5, x0[:, None] * (1 - a) + xs[:, None] * a,
                                xs[:, None] * (1 - b) + xT[:, None] * b)

            (res, st, el), = _run_starts(tr, 1, path, 0, 0.0)
            if not st.get("success", False):
                out.append((where, None))
                continue
            sol = tr.package(res, st, el, {}, start, end, None, details=details, verify=False)
            sol.attempt_cost = float(res["f"])
            sol.info["chart_slack"] = tr.chart_slack(np.array(res["x"]).ravel())
            sol.info["chart_crossed"] = tr.chart_crossed(sol)
            out.append((where, sol))
    return out


def _edge_points(prob, tr, x0, xT, reach: float) -> list:
    """[(label, state vector)] on the chart's margin, nearest the midpoint first (see collocation_edge_probes).

    Each edge function is sampled along the move on 257 points and the crossing of the margin
    placed by linear interpolation between the two samples around it: a probe point is the
    middle of a guess, and needs no more accuracy than that.
    """
    chart = tr.chart
    sign, margin = tr.chart_bounds
    active = np.nonzero((sign != 0) & (margin > 0))[0]
    states = list(prob.states)
    xm = 0.5 * (x0 + xT)
    steps = np.linspace(0.0, reach, 257)
    along = chart.map(len(steps))
    found = []
    for c in prob.basis.q:
        j = states.index(c)
        for way in (1.0, -1.0):
            X = np.repeat(xm[:, None], len(steps), axis=1)
            X[j] += way * steps
            side = sign[:, None] * np.array(along(X)) - margin[:, None]  # > 0 inside the margin
            for e in active:
                out = np.nonzero(side[e] <= 0)[0]
                if len(out) == 0 or out[0] == 0:
                    continue
                k = out[0]
                a = steps[k - 1] + (steps[k] - steps[k - 1]) * side[e, k - 1] / (side[e, k - 1] - side[e, k])
                xq = xm.copy()
                xq[j] += way * a
                found.append((a, f"edge {e} via {symbol_name(c)} {'+' if way > 0 else '-'}{a:.3g}", xq))
    found.sort(key=lambda f: f[0])
    return [(where, x) for _, where, x in found]


def direct_converged_cost(
    problem,
    T: float | None = None,
    start: Mapping | None = None,
    end: Mapping | None = None,
    *,
    rel_tol: float = 1e-6,
    intervals: int = 4,
    max_intervals: int = 1024,
    **kwargs,
) -> "Solution":
    """Double N from ``intervals`` until the LG cost changes by less than ``rel_tol`` (relative).

    Each solve after the first is warm-started from the previous solution.
    Returns the finest solution; ``info["history"]`` holds [(N, cost), ...] and
    ``info["cost_change"]`` the last relative change.  Raises
    :class:`~bhutils.errors.ConvergenceError` if ``max_intervals`` is passed first.
    """
    if not rel_tol > 0:
        raise ValueError("rel_tol must be positive")
    history = []
    prev = None
    N = int(intervals)
    kwargs = dict(kwargs)
    prob = direct_problem(problem, cost=kwargs.pop("cost", None), lagrangian=kwargs.pop("lagrangian", None),
                          kind=kwargs.pop("kind", None))
    raise_on_failure = kwargs.pop("raise_on_failure", True)
    while True:
        # Coarse grids may fail the verification (it measures their discretisation error); only IPOPT's
        # failure stops the doubling, and the solution returned must be verified.
        sol = solve_direct(prob, T, start, end, intervals=N, raise_on_failure=False, **kwargs)
        if not sol.solver_success:
            if raise_on_failure:
                raise ConvergenceError(f"IPOPT failed at N = {N} ({sol.reason}); history {history}", solution=sol)
            return sol
        history.append((N, sol.attempt_cost))
        if prev is not None:
            change = abs(sol.attempt_cost - prev.attempt_cost) / max(abs(sol.attempt_cost), 1e-300)
            if change < rel_tol and sol.converged:
                sol.info.update(history=history, cost_change=change)
                return sol
        if 2 * N > max_intervals:
            sol.info.update(history=history)
            if not raise_on_failure:
                return sol
            raise ConvergenceError(
                f"the direct cost did not settle to {rel_tol:g} (or the solution was not verified: "
                f"{sol.reason or 'verified'}) by N = {N}: history {history}; raise max_intervals", solution=sol
            )
        prev = sol
        kwargs["guess"] = sol
        kwargs["starts"] = 1
        N *= 2
