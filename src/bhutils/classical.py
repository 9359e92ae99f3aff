"""Classical multiplier formulations, for comparison with the minimal forms.

The paper's claims are savings against these: the Lagrange–d'Alembert
equations with multipliers (2n first-order equations plus m algebraic ones,
"2n + m") for mechanics, and the Lagrange-multiplier / Pontryagin forms of
the optimal-control problems (2n + m kinematic, 4n + m dynamic).
Each is returned as a :class:`~bhutils.system.FirstOrderSystem` in ordinary
coordinates so that it can be solved and compared with the same tools.

The minimum principle on the minimal state (q, u^I) of the dynamic problem,
:func:`dynamic_pmp`, has 4n − 2m equations like Theorem 2; :func:`pmp_theorem2_map`
and :func:`euler_poisson_map` are the changes of variables (a :class:`FormMap`)
that carry Theorem 2's (q, u, a, ȷ, μ) to the Pontryagin costates and to the
Euler–Poisson states, with the residuals that prove the flows to be the same.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import sympy as sp
from sympy.printing.conventions import split_super_sub

from .basis import QuasiBasis, identically_singular
from .errors import BHError, CostError, ShapeError, SingularError, SymbolError
from .optimal import _simplify, dynamic_cost, kinematic_cost
from .system import ControlProblem, FirstOrderSystem, symbol_name

__all__ = [
    "lagrange_dalembert",
    "kinematic_lagrange_multipliers",
    "kinematic_pmp",
    "vakonomic",
    "dynamic_pmp",
    "FormMap",
    "pmp_theorem2_map",
    "kinematic_pmp_map",
    "euler_poisson_map",
    "dynamic_classical",
    "ordinary_boundary",
]


def lagrange_dalembert(
    basis: QuasiBasis,
    lagrangian,
    forces: Sequence | None = None,
    *,
    parameters: Sequence[sp.Symbol] = (),
    inputs: Sequence[sp.Symbol] = (),
) -> FirstOrderSystem:
    """Lagrange's equations with multipliers for the constraints a^σ_i q̇^i = 0 (§1, "2n + m").

    .. math::

       \\frac{d}{dt}\\frac{\\partial L}{\\partial\\dot q^i} - \\frac{\\partial L}{\\partial q^i}
       = F_i + \\lambda_\\sigma a^\\sigma_i, \\qquad a^\\sigma_i\\ddot q^i + \\dot a^\\sigma_i\\dot q^i = 0.

    The result is in mass-matrix form (as sympy's ``LagrangesMethod``): states
    (q, q̇), algebraic unknowns λ, and ``mass · (q̇, q̈, λ) = rhs``; its
    :attr:`~bhutils.system.FirstOrderSystem.count` is 2n + m.  Numerically the
    multipliers are solved for point by point.
    """
    L = sp.sympify(lagrangian)
    basis.check_symbols("The Lagrangian", L, basis.qdot, parameters)
    n, m = basis.n, basis.m
    qd = sp.Matrix(basis.qdot)
    lam = sp.Matrix([sp.Symbol(f"lambda_{k}") for k in basis.labels[:m]])
    F = sp.zeros(n, 1) if forces is None else sp.Matrix(list(forces))
    if F.shape != (n, 1):
        raise ShapeError(f"forces must have n = {n} entries; got {F.shape[0]}")
    basis.check_symbols("The forces", F, basis.qdot, parameters, inputs)
    p = sp.Matrix([sp.diff(L, v) for v in basis.qdot])
    Mq = p.jacobian(basis.qdot)
    if identically_singular(Mq):
        raise SingularError("the Lagrangian is not regular: det(∂²L/∂q̇∂q̇) ≡ 0")
    grad = sp.Matrix([sp.diff(L, c) for c in basis.q])
    A = basis.Psi[:m, :]
    Adot = sp.Matrix(m, n, lambda i, j: (sp.Matrix([A[i, j]]).jacobian(basis.q) * qd)[0]) if m else sp.zeros(0, n)
    # Sympy's LagrangesMethod layout: the unknowns (q̇, q̈, λ) solve a (2n+m)-square system.
    # It is kept in mass-matrix form: eliminating λ symbolically costs minutes on the falling disc.
    Mq = Mq.applyfunc(basis.simplify)
    K = sp.diag(sp.eye(n), sp.BlockMatrix([[Mq, -A.T], [A, sp.zeros(m, m)]]).as_explicit() if m else Mq)
    b = sp.Matrix(list(qd) + list((grad + F - p.jacobian(basis.q) * qd).applyfunc(basis.simplify))
                  + list(-Adot * qd))
    params = tuple(basis.parameters) + tuple(p for p in parameters if p not in basis.parameters)
    return FirstOrderSystem(
        states=tuple(basis.q) + tuple(basis.qdot),
        rhs=b,
        mass=K,
        algebraic=tuple(lam),
        parameters=params,
        inputs=tuple(inputs),
        name="Lagrange-d'Alembert with multipliers",
        coordinates=tuple(basis.q),
        formulation="lagrange-multipliers",
        count_formula="2n+m",
        basis=basis,
    )


# ---------------------------------------------------------------- optimal control
def _derived_symbols(coordinates, suffix: str) -> tuple[sp.Symbol, ...]:
    """'x' -> 'xddot' etc. (sympy typesets \\ddot{x}); subscripts kept: 'q_1' -> 'qddot_1'."""
    out = []
    for c in coordinates:
        base, sups, subs = split_super_sub(c.name)
        name = base + suffix + ("_" + "_".join(subs) if subs else "") + ("^" + "^".join(sups) if sups else "")
        out.append(sp.Symbol(name))
    return tuple(out)


def _time_derivative(expr, pairs) -> sp.Expr:
    """d/dt expr = Σ ∂expr/∂x ẋ over the (x, ẋ) pairs given."""
    return sum((sp.diff(expr, x) * xd for x, xd in pairs), sp.Integer(0))


def _first_order_lagrange_problem(basis: QuasiBasis, g, name: str, formulation: str,
                                  problem: ControlProblem) -> FirstOrderSystem:
    """Euler–Lagrange equations of ℓ = g(q, q̇) + μ_σ a^σ_i q̇^i with the constraints, mass-matrix form.

    With p_i = ∂g/∂q̇^i + μ_σ a^σ_i the equations are ṗ = ∂ℓ/∂q, i.e.

        G q̈ + a^σ μ̇_σ = ∂g/∂q − (∂²g/∂q̇∂q) q̇ + μ_σ(∂a^σ_j/∂q^i − ∂a^σ_i/∂q^j) q̇^j,   a q̈ + ȧ q̇ = 0,

    G = ∂²g/∂q̇²; unknowns (q̇, q̈, μ̇), states (q, q̇, μ): 2n + m.
    """
    n, m = basis.n, basis.m
    q, qd, mu = basis.q, basis.qdot, basis.mu
    qdd = _derived_symbols(q, "ddot")
    A = basis.Psi[:m, :]
    grad_v = sp.Matrix([sp.diff(g, v) for v in qd])
    G = grad_v.jacobian(qd)
    rhs_el = []
    for i in range(n):
        r = sp.diff(g, q[i]) - sum(sp.diff(grad_v[i], q[j]) * qd[j] for j in range(n))
        r += sum(mu[s] * (sp.diff(A[s, j], q[i]) - sp.diff(A[s, i], q[j])) * qd[j]
                 for s in range(m) for j in range(n))
        rhs_el.append(basis.simplify(r))
    Adot_qd = [-sum(sp.diff(A[s, i], q[j]) * qd[j] * qd[i] for i in range(n) for j in range(n)) for s in range(m)]
    G = G.applyfunc(basis.simplify)
    bordered = sp.BlockMatrix([[G, A.T], [A, sp.zeros(m, m)]]).as_explicit() if m else G
    if identically_singular(bordered):
        raise CostError(
            "the cost is not strictly convex in the controls: the bordered Hessian "
            "[[∂²g/∂q̇², aᵀ], [a, 0]] is singular, so the equations cannot be solved for (q̈, μ̇)"
        )
    K = sp.diag(sp.eye(n), bordered)
    return FirstOrderSystem(
        states=tuple(q) + tuple(qd) + tuple(mu),
        rhs=sp.Matrix(list(qd) + rhs_el + [basis.simplify(e) for e in Adot_qd]),
        mass=K,
        parameters=tuple(basis.parameters),
        name=name,
        fixed_start=tuple(q),
        fixed_end=tuple(q),
        coordinates=tuple(q),
        formulation=formulation,
        count_formula="2n+m",
        basis=basis,
        problem=problem,
        accelerations=qdd,
        multipliers=tuple(mu),
        cost=g,
        # The equations carry only the differentiated constraints: the constraints themselves hold at t = 0.
        start_conditions=tuple(basis.simplify((A[s, :] * sp.Matrix(qd))[0]) for s in range(m)),
    )


def kinematic_lagrange_multipliers(basis: QuasiBasis, cost) -> FirstOrderSystem:
    """The kinematic problem by Lagrange multipliers in ordinary coordinates ("2n + m").

    Minimise ∫ g(q, q̇) dt, g(q, q̇) = C(q, Ψ^I q̇), subject to a^σ_i q̇^i = 0: the
    Euler–Lagrange equations of ℓ = g + μ_σ a^σ_i q̇^i together with the
    differentiated constraints.  ∂²g/∂q̇² has rank n − m only, the bordered
    matrix [[∂²g/∂q̇², aᵀ], [a, 0]] is invertible, so the system is kept in
    mass-matrix form: states (q, q̇, μ), ``mass · (q̇, q̈, μ̇) = rhs``, 2n + m
    equations.  Its μ are the μ of Theorem 1 (p_i = ∂ℓ/∂q̇^i = Ψ^a_i (μ, ∂C/∂u)_a).
    ``fixed_start`` = ``fixed_end`` = q; the controls are w^I = Ψ^I_i q̇^i.
    """
    C = kinematic_cost(basis, cost)
    g = basis.to_ordinary(C)
    S = _first_order_lagrange_problem(
        basis, g, "kinematic optimal control, Lagrange multipliers in ordinary coordinates",
        "kinematic-lagrange-multipliers", ControlProblem("kinematic", basis, cost),
    )
    controls = {str(basis.u[I]): basis.simplify((basis.Psi[I, :] * sp.Matrix(basis.qdot))[0]) for I in basis.free}
    return replace(S, controls=controls)


def vakonomic(basis: QuasiBasis, lagrangian) -> FirstOrderSystem:
    """The vakonomic equations: Euler–Lagrange of L(q, q̇) + μ_σ a^σ_i q̇^i with the constraints (2n + m).

    These are the equations of "Lagrange's problem" (extremise ∫L among curves
    satisfying the constraints), in mass-matrix form as
    :func:`kinematic_lagrange_multipliers`.  Theorem 1 with C the *constrained*
    Lagrangian gives the same motions (§4.1's remark); its multipliers differ by
    ∂𝓛/∂u^σ on the constraint, because L and the constrained Lagrangian differ
    off the constraint by terms linear in u^σ.
    """
    L = sp.sympify(lagrangian)
    basis.check_symbols("The Lagrangian", L, basis.qdot)
    return _first_order_lagrange_problem(basis, L, "vakonomic equations (Lagrange multipliers)", "vakonomic",
                                         ControlProblem("kinematic", basis, L))



def _solve_stationarity(basis: QuasiBasis, stationarity, w, hessian, who: str) -> dict:
    """Solve ∂H/∂w = 0 for the controls w (one linear solve when the cost is quadratic in w)."""
    if not (hessian.free_symbols & set(w)):
        J = sp.Matrix(stationarity).jacobian(w)
        w0 = sp.Matrix(stationarity).subs({v: 0 for v in w})
        sol = [dict(zip(w, J.LUsolve(-w0)))]
    else:
        sol = sp.solve(stationarity, list(w), dict=True)
    if len(sol) != 1 or set(sol[0]) != set(w):
        raise CostError(
            f"∂H/∂w = 0 does not determine the controls uniquely ({len(sol)} solutions found); "
            f"{who} needs an explicit w(q, p)"
        )
    return {v: basis.simplify(sol[0][v]) for v in w}

def kinematic_pmp(basis: QuasiBasis, cost) -> FirstOrderSystem:
    """Pontryagin's maximum principle for the kinematic problem, normal extremals ("2n").

    q̇ = X_I(q) w^I with X_I = Φ_I (the free columns of Φ), running cost C(q, w),
    Hamiltonian H = p_i X^i_I w^I − C(q, w).  The controls solve ∂H/∂w = 0,
    i.e. p·X_I = ∂C/∂w^I; they are eliminated symbolically, and
    q̇ = ∂H/∂p, ṗ = −∂H/∂q.  States (q, p), 2n; ``controls`` = w(q, p) (named
    like the free quasi-velocities, which they are).  In quasi-components,
    P_a = p_i Φ^i_a equals (μ_σ, ∂C/∂u^I): p = Ψᵀ(μ, ∂C/∂u).

    Raises
    ------
    CostError
        If ∂H/∂w = 0 cannot be solved uniquely for w (singular Hessian, or several
        or no solutions).
    """
    C = kinematic_cost(basis, cost)
    n, m = basis.n, basis.m
    q, w = basis.q, basis.u_free
    p = tuple(sp.Symbol(f"p_{c.name}") for c in q)
    clash = set(p) & basis.allowed_symbols(w)
    if clash:
        raise SymbolError(f"costate names clash with coordinates or parameters: {sorted(map(str, clash))}")
    X = basis.Phi[:, m:]
    Hw = sp.hessian(C, w)
    if identically_singular(Hw):
        raise CostError(
            "the cost is not strictly convex in the controls: ∂²C/∂w² is singular, so ∂H/∂w = 0 "
            "cannot be solved for the controls w"
        )
    P = sp.Matrix(p)
    stationarity = [(X[:, k].T * P)[0] - sp.diff(C, w[k]) for k in range(n - m)]
    wsol = _solve_stationarity(basis, stationarity, w, Hw, "kinematic_pmp")
    Hamiltonian = (P.T * X * sp.Matrix(w))[0] - C
    qdot = [basis.simplify(e.subs(wsol)) for e in X * sp.Matrix(w)]
    pdot = [basis.simplify(-sp.diff(Hamiltonian, c).subs(wsol)) for c in q]
    return FirstOrderSystem(
        states=tuple(q) + p,
        rhs=sp.Matrix(qdot + pdot),
        parameters=tuple(basis.parameters),
        name="kinematic optimal control, Pontryagin maximum principle (normal extremals)",
        fixed_start=tuple(q),
        fixed_end=tuple(q),
        controls={str(v): wsol[v] for v in w},
        cost=basis.simplify(C.subs(wsol)),
        coordinates=tuple(q),
        formulation="kinematic-pmp",
        count_formula="2n",
        basis=basis,
        problem=ControlProblem("kinematic", basis, cost),
        costates=tuple(p),
        hamiltonian=Hamiltonian,
    )


def dynamic_pmp(basis: QuasiBasis, lagrangian, cost, *, parameters: Sequence[sp.Symbol] = ()) -> FirstOrderSystem:
    """Pontryagin's maximum principle for the dynamic problem on the minimal state (q, u^I) ("4n − 2m").

    The problem of §5.1 as an optimal-control problem on the constraint
    manifold: states (q, u^I), dynamics q̇ = Φ_I u^I (eq. 24) and u̇^I = a^I,
    controls the free quasi-accelerations a^I (equivalently the free
    quasi-forces Q_I = M_IJ a^J + h_I of eq. 5, an invertible map), running
    cost C(q, u^I, a^I) (:func:`~bhutils.optimal.dynamic_cost`).  With the
    normal Hamiltonian (the sign convention of :func:`kinematic_pmp`)

        H = p_q·Φ_I u^I + p_u·a − C(q, u, a),

    ∂H/∂a = 0 reads p_u = ∂C/∂a and is solved for a(q, u, p_u) (this needs
    ∂²C/∂a² invertible, Theorem 2's Hessian); then q̇ = ∂H/∂p_q, u̇ = ∂H/∂p_u,
    ṗ_q = −∂H/∂q, ṗ_u = −∂H/∂u.  States (q, u^I, p_q, p_u): n + (n − m) + n +
    (n − m) = 4n − 2m, the count of Theorem 2.  :func:`pmp_theorem2_map` proves
    that the two systems are the same vector field in different coordinates.

    Returns
    -------
    FirstOrderSystem
        ``fixed_start`` = ``fixed_end`` = (q, u^I), as Theorem 2; ``costates`` =
        (p_q, p_u); ``controls`` maps "Q_<label>" to Q_I(q, u, a(q, u, p_u))
        (with no Lagrangian: "a_<label>" to a(q, u, p_u)); ``cost`` is C at the
        optimal control, ``hamiltonian`` is H with a as symbols, ``hessian`` ∂²C/∂a².

    Raises
    ------
    CostError
        Bad cost dependence (see :func:`~bhutils.optimal.dynamic_cost`), C not
        strictly convex in a, or ∂H/∂a = 0 without a unique solution.
    SingularError
        The forces cannot be solved for (Lagrangian not regular).
    """
    params = tuple(parameters)
    C, Qf = dynamic_cost(basis, lagrangian, cost, parameters=params)
    n, m = basis.n, basis.m
    if n == m:
        raise CostError("there are no free quasi-velocities (m = n), so no controls")
    q, uf, af = basis.q, basis.u_free, basis.a[m:]
    p_q = tuple(sp.Symbol(f"p_{c.name}") for c in q)
    p_u = tuple(sp.Symbol(f"p_{u.name}") for u in uf)
    clash = set(p_q + p_u) & basis.allowed_symbols(params, uf, af)
    if clash:
        raise SymbolError(f"costate names clash with coordinates or parameters: {sorted(map(str, clash))}")
    Ha = sp.hessian(C, af)
    if identically_singular(Ha):
        raise CostError(
            "the cost is not strictly convex in the quasi-accelerations: ∂²C/∂a² is singular, so "
            "∂H/∂a = 0 cannot be solved for the controls a"
        )
    X = basis.Phi[:, m:]
    qdot = list(basis.kinematics)
    stationarity = [p_u[k] - sp.diff(C, af[k]) for k in range(n - m)]
    asol = _solve_stationarity(basis, stationarity, af, Ha, "dynamic_pmp")
    Hamiltonian = (sp.Matrix(p_q).T * X * sp.Matrix(uf))[0] + sum(pk * ak for pk, ak in zip(p_u, af)) - C
    # ∂H/∂a = 0 at a(q, u, p_u), so the partials of H at fixed a are those of the maximised H.
    pqdot = [_simplify(basis, -sp.diff(Hamiltonian, c).subs(asol)) for c in q]
    pudot = [_simplify(basis, -sp.diff(Hamiltonian, v).subs(asol)) for v in uf]
    if Qf is None:
        controls = {str(a): asol[a] for a in af}
    else:
        controls = {str(basis.Q[I]): _simplify(basis, Qf[k].subs(asol)) for k, I in enumerate(basis.free)}
    allp = tuple(basis.parameters) + tuple(p for p in params if p not in basis.parameters)
    return FirstOrderSystem(
        states=tuple(q) + tuple(uf) + p_q + p_u,
        rhs=sp.Matrix(qdot + [asol[a] for a in af] + pqdot + pudot),
        parameters=allp,
        name="dynamic optimal control, Pontryagin maximum principle on (q, u) (normal extremals)",
        fixed_start=tuple(q) + tuple(uf),
        fixed_end=tuple(q) + tuple(uf),
        controls=controls,
        cost=_simplify(basis, C.subs(asol)),
        coordinates=tuple(q),
        formulation="dynamic-pmp",
        count_formula="4n-2m",
        basis=basis,
        problem=ControlProblem("dynamic", basis, cost, lagrangian, params),
        costates=p_q + p_u,
        hessian=Ha,
        hamiltonian=Hamiltonian,
    )


@dataclass(frozen=True)
class FormMap:
    """A change of variables between two formulations of one optimal-control problem.

    ``forward`` expresses each state of ``target`` in the states of ``source``
    (a map φ), ``backward`` each state of ``source`` in those of ``target``.
    The claim that both systems have the same extremals is the pair of checks
    :meth:`inverse_residual` (the maps are inverse on the image of φ) and
    :meth:`vector_field_residual` (φ carries the source flow onto the target
    flow).  Built by :func:`pmp_theorem2_map` and :func:`euler_poisson_map`.

    Attributes
    ----------
    source, target : FirstOrderSystem
    forward : dict
        Target state → expression in the source states (and parameters).
    backward : dict
        Source state → expression in the target states (and parameters).
    """

    source: FirstOrderSystem
    target: FirstOrderSystem
    forward: dict
    backward: dict

    def _simplify(self, expr):
        return _simplify(self.source.basis, expr)

    def inverse_residual(self) -> sp.Matrix:
        """(backward ∘ forward)(x) − x on the source states, simplified (zero: the maps are inverse)."""
        back = [sp.sympify(self.backward[s]).subs(self.forward, simultaneous=True) for s in self.source.states]
        return sp.Matrix([self._simplify(b - s) for b, s in zip(back, self.source.states)])

    def _pushed(self, rows=None):
        """The residual expressions of the target rows (all by default), before simplification."""
        T, phi = self.target, self.forward
        xdot = [self.source.time_derivative(phi[s]) for s in T.states]
        if T.mass is None:
            rows = range(T.size) if rows is None else rows
            return [T.rhs[i].subs(phi, simultaneous=True) - xdot[i] for i in rows]
        if T.algebraic:
            raise BHError("vector_field_residual needs a target whose mass-matrix unknowns are all ẋ")
        rows = range(T.count) if rows is None else rows
        M = T.mass.subs(phi, simultaneous=True)
        r = T.rhs.subs(phi, simultaneous=True)
        return [sum((M[i, j] * xdot[j] for j in range(T.size) if M[i, j] != 0), sp.Integer(0)) - r[i]
                for i in rows]

    def vector_field_residual(self, states=None) -> sp.Matrix:
        """f_target(φ(x)) − Dφ(x)·f_source(x), simplified: zero iff φ carries one flow onto the other.

        Dφ·f_source is the time derivative of φ along the source system.  For a
        mass-matrix target M ẋ = r the residual is M(φ)·Dφ f_source − r(φ).
        ``states`` restricts the check to the rows of some target states.
        """
        rows = None if states is None else [self.target.states.index(s) for s in states]
        return sp.Matrix([self._simplify(e) for e in self._pushed(rows)])

    def residual_at(self, point, parameters=None) -> np.ndarray:
        """The unsimplified :meth:`vector_field_residual` at one numerical source point, in 30 digits.

        For systems whose symbolic residual is too large to simplify, this
        checks the identity at (random) points instead.
        """
        values = {**_by_symbol(self.source.parameters, parameters, "the map"),
                  **_by_symbol(self.source.states, point, "the point")}
        return np.array([float(sp.sympify(e).subs(values).evalf(30)) for e in self._pushed()])

    def apply(self, x, parameters=None) -> np.ndarray:
        """Numbers: source states x (shape (n_source,) or (n_source, k)) → target states."""
        return _lambdify_map(self.source, self.target, self.forward, x, parameters)

    def apply_inverse(self, y, parameters=None) -> np.ndarray:
        """Numbers: target states y → source states."""
        return _lambdify_map(self.target, self.source, self.backward, y, parameters)

    def guess(self, solution, k: int = 401):
        """A (t, states) guess for the other system from a converged :class:`~bhutils.Solution` of either."""
        t = np.linspace(0.0, solution.T, k)
        states = tuple(solution.states)
        if states == tuple(self.source.states):
            return t, self.apply(solution.sol(t), solution.parameters)
        if states == tuple(self.target.states):
            return t, self.apply_inverse(solution.sol(t), solution.parameters)
        raise ShapeError(f"the solution's states {tuple(map(str, states))} are those of neither "
                         f"{self.source.name!r} nor {self.target.name!r}")


def _by_symbol(symbols, values, what) -> dict:
    byname = {symbol_name(k): v for k, v in dict(values or {}).items()}
    missing = [s for s in symbols if symbol_name(s) not in byname]
    if missing:
        raise SymbolError(f"{what} needs numbers for {sorted(map(str, missing))}")
    return {s: byname[symbol_name(s)] for s in symbols}


def _lambdify_map(src, dst, mapping, x, parameters):
    sub = _by_symbol(src.parameters, parameters, "the map")
    exprs = [sp.sympify(mapping[s]).subs(sub) for s in dst.states]
    x = np.asarray(x, dtype=float)
    out = sp.lambdify(src.states, exprs, modules="numpy", cse=True)(*x)
    return np.array([np.broadcast_to(np.asarray(o, dtype=float), x.shape[1:]) for o in out])


def _same_problem(a: FirstOrderSystem, b: FirstOrderSystem) -> None:
    pa, pb = a.problem, b.problem
    if pa is None or pb is None or a.basis is not b.basis or pa.cost != pb.cost or pa.lagrangian != pb.lagrangian:
        raise BHError(f"{a.name!r} and {b.name!r} are not built from the same basis, Lagrangian and cost")


def _companion(theorem2: FirstOrderSystem, builder) -> FirstOrderSystem:
    prob = theorem2.problem
    other = builder(prob.basis, prob.lagrangian, prob.cost, parameters=prob.parameters)
    values = {k: v for k, v in prob.values.items() if k in other.parameters}
    return other.subs(values) if values else other


def _check_theorem2(theorem2: FirstOrderSystem) -> None:
    if theorem2.formulation != "dynamic-boltzmann-hamel":
        raise BHError(f"the first system must come from dynamic_optimal_control (Theorem 2); "
                      f"got formulation {theorem2.formulation!r}")


def pmp_theorem2_map(theorem2: FirstOrderSystem, pmp: FirstOrderSystem | None = None) -> FormMap:
    """Theorem 2's (q, u, a, ȷ, μ) ↔ the dynamic Pontryagin states (q, u, p_q, p_u) (:func:`dynamic_pmp`).

    With P = (μ_σ, κ_I) (κ of eq. 12) and the convention H = p·f − C of
    :func:`dynamic_pmp`, the forward map is

        p_q = Ψᵀ (μ, κ)   (i.e. p_q·Φ_σ = μ_σ, p_q·Φ_I = κ_I),   p_u = ∂C/∂a,

    and the backward map recovers a from ∂C/∂a = p_u, ȷ = ȧ as the derivative of
    a(q, u, p_u) along the Pontryagin flow (ṗ_u = ∂C/∂u − κ, so this is eq. 12
    solved for ȷ) and μ_σ = p_q·Φ_σ.  (With the other common convention,
    H = C + p·f minimised, every costate changes sign: p_u = −∂C/∂a,
    μ_σ = −p_q·Φ_σ.)  ``vector_field_residual()`` = 0 and ``inverse_residual()`` = 0
    prove that Theorem 2 is the minimum principle on (q, u^I) written in the
    variables (a, ȷ, μ) instead of the costates.

    Parameters
    ----------
    theorem2 : FirstOrderSystem
        :func:`~bhutils.optimal.dynamic_optimal_control` of a problem.
    pmp : FirstOrderSystem, optional
        :func:`dynamic_pmp` of the same problem; built from ``theorem2.problem`` if omitted.

    Examples
    --------
    >>> from bhutils import examples
    >>> from bhutils.optimal import dynamic_optimal_control
    >>> E = examples.vertical_disc(dynamic=True)
    >>> phi = pmp_theorem2_map(dynamic_optimal_control(E.basis, E.lagrangian, E.cost))
    >>> phi.forward[sp.Symbol("p_u_3")], phi.backward[sp.Symbol("mu_2")]
    (9*a_3/4, p_y)
    >>> phi.vector_field_residual() == sp.zeros(12, 1) == phi.inverse_residual()
    True
    """
    _check_theorem2(theorem2)
    pmp = _companion(theorem2, dynamic_pmp) if pmp is None else pmp
    if pmp.formulation != "dynamic-pmp":
        raise BHError(f"pmp must come from dynamic_pmp; got formulation {pmp.formulation!r}")
    _same_problem(theorem2, pmp)
    B = theorem2.basis
    m, n = B.m, B.n
    p_q, p_u = pmp.costates[:n], pmp.costates[n:]
    af, jf = B.a[m:], B.jerk[m:]
    P = sp.Matrix(list(B.mu) + list(theorem2.kappa))
    forward = {s: s for s in tuple(B.q) + tuple(B.u_free)}
    forward.update(zip(p_q, (B.Psi.T * P).applyfunc(lambda e: _simplify(B, e))))
    forward.update({p: _simplify(B, sp.diff(theorem2.cost, a)) for p, a in zip(p_u, af)})
    a_of_p = [pmp[u] for u in B.u_free]  # a(q, u, p_u) is the Pontryagin u̇
    Pq = B.Phi.T * sp.Matrix(p_q)
    backward = {s: s for s in tuple(B.q) + tuple(B.u_free)}
    backward.update(zip(af, a_of_p))
    backward.update({j: _simplify(B, pmp.time_derivative(a)) for j, a in zip(jf, a_of_p)})
    backward.update({mu: _simplify(B, Pq[s]) for s, mu in enumerate(B.mu)})
    return FormMap(theorem2, pmp, forward, backward)


def kinematic_pmp_map(theorem1: FirstOrderSystem, pmp: FirstOrderSystem | None = None) -> FormMap:
    """Theorem 1's (q, u^I, μ) ↔ Pontryagin's (q, p) of :func:`kinematic_pmp`.

    The Legendre transform of the augmented integrand C + μ_σ u^σ with
    u = Ψ q̇ (Chapter 3, eq. ch3-pmp-map): the quasi-components of the costate
    are the multipliers and the control momenta,

        p = Ψᵀ (μ, ∂C/∂u)   (p·Φ_σ = μ_σ, p·Φ_I = ∂C/∂u^I),

    and back, u^I = w^I(q, p) (the controls Pontryagin's stationarity
    eliminates) and μ_σ = p·Φ_σ.  ``vector_field_residual()`` = 0 and
    ``inverse_residual()`` = 0 prove that Theorem 1 is the normal Pontryagin
    system written in (u^I, μ) instead of the costates; :meth:`FormMap.apply`
    maps a Theorem 1 solution's states to costates numerically.

    Parameters
    ----------
    theorem1 : FirstOrderSystem
        :func:`~bhutils.optimal.kinematic_optimal_control` of a problem.
    pmp : FirstOrderSystem, optional
        :func:`kinematic_pmp` of the same basis and cost; built if omitted.

    Examples
    --------
    >>> from bhutils import examples
    >>> from bhutils.optimal import kinematic_optimal_control
    >>> E = examples.heisenberg()
    >>> phi = kinematic_pmp_map(kinematic_optimal_control(E.basis, E.cost))
    >>> phi.forward[sp.Symbol("p_z")], phi.backward[sp.Symbol("mu_1")]
    (-mu_1, -p_z)
    >>> phi.vector_field_residual() == sp.zeros(6, 1) == phi.inverse_residual()
    True
    """
    if theorem1.formulation != "kinematic-boltzmann-hamel":
        raise BHError(f"the first system must come from kinematic_optimal_control (Theorem 1); "
                      f"got formulation {theorem1.formulation!r}")
    prob = theorem1.problem
    pmp = kinematic_pmp(prob.basis, prob.cost) if pmp is None else pmp
    if pmp.formulation != "kinematic-pmp":
        raise BHError(f"pmp must come from kinematic_pmp; got formulation {pmp.formulation!r}")
    _same_problem(theorem1, pmp)
    B = theorem1.basis
    m, n = B.m, B.n
    p = pmp.costates[:n]
    P = sp.Matrix(list(B.mu) + [sp.diff(theorem1.cost, u) for u in B.u_free])
    forward = {s: s for s in B.q}
    forward.update(zip(p, (B.Psi.T * P).applyfunc(lambda e: _simplify(B, e))))
    Pq = B.Phi.T * sp.Matrix(p)
    backward = {s: s for s in B.q}
    backward.update({u: pmp.controls[str(u)] for u in B.u_free})
    backward.update({mu: _simplify(B, Pq[s]) for s, mu in enumerate(B.mu)})
    return FormMap(theorem1, pmp, forward, backward)


def euler_poisson_map(theorem2: FirstOrderSystem, classical: FirstOrderSystem | None = None) -> FormMap:
    """Theorem 2's (q, u, a, ȷ, μ) ↔ the Euler–Poisson states (q, q̇, q̈, q⃛, μ) (:func:`dynamic_classical`).

    Forward: q̇ = Φ_S u^S (eq. 24) and q̈, q⃛ its time derivatives along Theorem 2
    (no snap enters), and μ_cl = μ − α + β̇ with α_σ = ∂ĝ/∂u^σ, β_σ = ∂ĝ/∂a^σ on
    the constraint, ĝ(q, u, a) the classical integrand in all quasi-variables
    (ĝ − C = α u^σ + β a^σ + O(u^σ, a^σ)², and β a^σ = d/dt(β u^σ) − β̇ u^σ).
    Backward: u = Ψq̇, a = d/dt u, ȷ = d/dt a and μ = μ_cl + α − β̇ in ordinary
    variables.  On the constraint the two systems have the same extremals; use
    :meth:`FormMap.residual_at` where the symbolic residual is too large.
    """
    _check_theorem2(theorem2)
    D = _companion(theorem2, dynamic_classical) if classical is None else classical
    if D.formulation != "dynamic-euler-poisson":
        raise BHError(f"classical must come from dynamic_classical; got formulation {D.formulation!r}")
    _same_problem(theorem2, D)
    B = theorem2.basis
    n, m = B.n, B.m
    q, qd = B.q, B.qdot
    qdd, q3 = D.states[2 * n:3 * n], D.states[3 * n:4 * n]
    mu_cl = D.states[4 * n:]
    # Quasi-variables of an arbitrary (not necessarily constrained) motion, and their inverses.
    u_all, a_all, j_all = sp.Matrix(B.u), sp.Matrix(B.a), sp.Matrix(B.jerk)
    quasi_pairs = list(zip(q, B.Phi * u_all)) + list(zip(B.u, B.a)) + list(zip(B.a, B.jerk))
    v_q = B.Phi * u_all
    a_q = v_q.applyfunc(lambda e: _time_derivative(e, quasi_pairs))
    j_q = a_q.applyfunc(lambda e: _time_derivative(e, quasi_pairs))
    ordinary_pairs = list(zip(q, qd)) + list(zip(qd, qdd)) + list(zip(qdd, q3))
    u_o = B.Psi * sp.Matrix(qd)
    a_o = u_o.applyfunc(lambda e: _time_derivative(e, ordinary_pairs))
    j_o = a_o.applyfunc(lambda e: _time_derivative(e, ordinary_pairs))
    ghat = sp.sympify(D.cost).subs(dict(zip(qd + qdd, list(v_q) + list(a_q))), simultaneous=True)
    on = {s: 0 for s in B.u[:m] + B.a[:m] + B.jerk[:m]}
    alpha = [sp.diff(ghat, B.u[s]).subs(on) for s in range(m)]
    beta = [sp.diff(ghat, B.a[s]).subs(on) for s in range(m)]
    beta_dot = [_time_derivative(b, quasi_pairs).subs(on) for b in beta]
    shift = [alpha[s] - beta_dot[s] for s in range(m)]  # μ_BH − μ_cl, in quasi-variables on the constraint
    constrained = dict(on)
    forward = {c: c for c in q}
    for syms, exprs in ((qd, v_q), (qdd, a_q), (q3, j_q)):
        forward.update({s: _simplify(B, e.subs(constrained)) for s, e in zip(syms, exprs)})
    forward.update({mc: _simplify(B, mu - d) for mc, mu, d in zip(mu_cl, B.mu, shift)})
    to_ordinary = dict(zip(B.u + B.a + B.jerk, list(u_o) + list(a_o) + list(j_o)))
    backward = {c: c for c in q}
    for syms, exprs in ((B.u, u_o), (B.a, a_o), (B.jerk, j_o)):
        backward.update({s: _simplify(B, exprs[i]) for i, s in enumerate(syms) if i >= m})
    backward.update({mu: _simplify(B, mc + sp.sympify(d).subs(to_ordinary, simultaneous=True))
                     for mu, mc, d in zip(B.mu, mu_cl, shift)})
    return FormMap(theorem2, D, forward, backward)


def _independent_velocities(basis: QuasiBasis) -> tuple[sp.Symbol, ...]:
    """n − m velocities that determine the others through the constraints a^σ_i q̇^i = 0.

    The m dependent ones are the first columns (in coordinate order) whose block
    of the constraint rows is a nonzero constant (invertible everywhere), else the
    first block that is not identically singular.
    """
    n, m = basis.n, basis.m
    A = basis.Psi[:m, :]
    fallback = None
    for cols in itertools.combinations(range(n), m):
        det = basis.simplify(A.extract(list(range(m)), list(cols)).det()) if m else sp.Integer(1)
        if det.is_number and det != 0:
            dependent = cols
            break
        if fallback is None and not identically_singular(A.extract(list(range(m)), list(cols))):
            fallback = cols
    else:
        dependent = fallback
    return tuple(v for i, v in enumerate(basis.qdot) if i not in dependent)


def ordinary_boundary(system: FirstOrderSystem, values, parameters=None) -> dict:
    """Boundary values {q, u^I} (as for Theorem 2) → the fixed states (q, q̇_free) of :func:`dynamic_classical`.

    The velocities are q̇ = Φ_I(q) u^I (eq. 24); the ones the system fixes are
    kept.  ``parameters`` gives numbers for the parameters of Φ, if it has any.

    Examples
    --------
    >>> from bhutils import examples
    >>> E = examples.vertical_disc(dynamic=True)
    >>> D = dynamic_classical(E.basis, E.lagrangian, E.cost)
    >>> sorted(map(str, ordinary_boundary(D, E.end)))
    ['phi', 'phidot', 'theta', 'thetadot', 'x', 'y']
    """
    if system.formulation != "dynamic-euler-poisson":
        raise BHError(f"ordinary_boundary is for dynamic_classical systems; got {system.formulation!r}")
    B = system.basis
    byname = {symbol_name(k): v for k, v in {**dict(parameters or {}), **dict(values)}.items()}
    kin = B.kinematics
    needed = list(B.q) + list(B.u_free) + sorted(kin.free_symbols & set(B.parameters), key=str)
    missing = [s for s in needed if symbol_name(s) not in byname]
    if missing:
        raise SymbolError(f"ordinary_boundary needs values for {sorted(map(str, missing))}")
    num = {s: float(byname[symbol_name(s)]) for s in needed}
    qdot = kin.subs(num).evalf()
    out = {c: num[c] for c in B.q}
    out.update({v: float(e) for v, e in zip(B.qdot, qdot) if v in system.fixed_start})
    return out


def dynamic_classical(basis: QuasiBasis, lagrangian, cost, *, parameters: Sequence[sp.Symbol] = ()) -> FirstOrderSystem:
    """The dynamic problem in classical form: Euler–Poisson equations with multipliers ("4n + m").

    ℓ(q, q̇, q̈) = g(q, q̇, Q(q, q̇, q̈)) + μ_σ a^σ_i q̇^i, where the free quasi-forces
    are read off Lagrange's equations in ordinary coordinates,
    Q_I = Φ^j_I (M q̈ + h)_j with M = ∂²L/∂q̇², h = (∂²L/∂q̇∂q) q̇ − ∂L/∂q (the
    multiplier term λ_σ a^σ drops out since a^σ Φ_I = 0).  The Euler–Poisson
    equations ∂ℓ/∂q − d/dt ∂ℓ/∂q̇ + d²/dt² ∂ℓ/∂q̈ = 0 and the constraints
    differentiated three times, d³/dt³(a q̇) = 0, are linear in (q⁗, μ̇):

        [[∂²g/∂q̈², −aᵀ], [a, 0]] (q⁗, μ̇) = rhs.

    States (q, q̇, q̈, q⃛, μ): 4n + m, mass-matrix form.  Only n − m velocities are
    independent on the constraint: ``fixed_start`` = ``fixed_end`` = (q, q̇_free),
    with q̇_free the velocities left after removing m whose columns of the
    constraint rows a^σ form an invertible block (:func:`ordinary_boundary`
    turns boundary values in (q, u^I) into these), and ``start_conditions`` =
    (a q̇, d/dt(a q̇), d²/dt²(a q̇)) at t = 0, since the equations carry only
    d³/dt³(a q̇) = 0; then a q̇ ≡ 0 and the end velocities follow.  That is
    2n + 2m conditions at the start and 2n − m at the end.  A cost written in u^I, a^I is read with
    u = Ψq̇, a = Ψq̈ + Ψ̇q̇.  Along constrained motions these μ differ from
    Theorem 2's by terms that vanish when g does not depend on u^σ, a^σ off the
    constraint (see the tests).
    """
    params = tuple(parameters)
    L = sp.sympify(lagrangian)
    basis.check_symbols("The Lagrangian", L, basis.qdot, params)
    n, m = basis.n, basis.m
    q, qd, mu = basis.q, basis.qdot, basis.mu
    qdd, q3, q4 = (_derived_symbols(q, s) for s in ("ddot", "dddot", "ddddot"))
    mudot = tuple(sp.Symbol(f"mudot_{k}") for k in basis.labels[:m])
    gcost = sp.sympify(cost)
    if gcost.free_symbols & set(basis.u_constrained + basis.a[:m]):
        raise CostError("the cost depends on the constrained quasi-velocities/quasi-accelerations u^σ, a^σ")
    if gcost.free_symbols & set(basis.Q[:m]):
        raise CostError("the cost mentions the constrained quasi-forces Q^σ, which are reactions, not controls")
    allowed = basis.allowed_symbols(params, qd, basis.u_free, basis.a[m:], basis.Q[m:])
    unknown = gcost.free_symbols - allowed
    if unknown:
        raise CostError(f"the cost mentions unknown symbols {sorted(map(str, unknown))}")
    pL = sp.Matrix([sp.diff(L, v) for v in qd])
    Mq = pL.jacobian(qd)
    if identically_singular(Mq):
        raise SingularError("the forces cannot be solved for: the Lagrangian is not regular, det(∂²L/∂q̇²) ≡ 0")
    h = pL.jacobian(q) * sp.Matrix(qd) - sp.Matrix([sp.diff(L, c) for c in q])
    F = Mq * sp.Matrix(qdd) + h
    Qf = (basis.Phi[:, m:].T * F).applyfunc(basis.simplify)
    Psi = basis.Psi
    u_all = Psi * sp.Matrix(qd)
    Psidot = sp.Matrix(n, n, lambda s, i: _time_derivative(Psi[s, i], zip(q, qd)))
    a_all = Psi * sp.Matrix(qdd) + Psidot * sp.Matrix(qd)
    sub = dict(zip(basis.Q[m:], Qf))
    sub.update(zip(basis.u_free, u_all[m:, :]))
    sub.update(zip(basis.a[m:], a_all[m:, :]))
    g = gcost.subs(sub, simultaneous=True)  # not expanded: derivatives of the compact form are far cheaper
    A = Psi[:m, :]
    ell = g + sum(mu[s] * (A[s, :] * sp.Matrix(qd))[0] for s in range(m))
    # Total time derivatives: one pass of sympy's chain rule on functions of t, instead of one
    # partial derivative per state symbol (5x fewer traversals of large trigonometric trees).
    t = sp.Dummy("t")
    fq = [sp.Function(f"q{i}")(t) for i in range(n)]
    fmu = [sp.Function(f"mu{s}")(t) for s in range(m)]
    to_f, from_f = {}, {}
    for i in range(n):
        for k, sym in enumerate((q[i], qd[i], qdd[i], q3[i], q4[i])):
            fk = fq[i].diff(t, k) if k else fq[i]
            to_f[sym], from_f[fk] = fk, sym
    for s in range(m):
        to_f[mu[s]], from_f[fmu[s]] = fmu[s], mu[s]
        from_f[fmu[s].diff(t)] = mudot[s]

    def D(e, k=1):
        return sp.sympify(e).xreplace(to_f).diff(t, k).xreplace(from_f)

    # Q is simplified once (above); simplifying the partials as well costs more than it saves.
    dl_dq = [sp.diff(ell, c) for c in q]
    dl_dv = [sp.diff(ell, c) for c in qd]
    dl_da = [sp.diff(ell, c) for c in qdd]
    dl_da_dot = [D(e) for e in dl_da]
    E = [dl_dq[i] - D(dl_dv[i]) + D(dl_da_dot[i]) for i in range(n)]
    cons = [(A[s, :] * sp.Matrix(qd))[0] for s in range(m)]
    cons3 = [D(c, 3) for c in cons]
    free_qd = _independent_velocities(basis)
    start_conditions = [basis.simplify(D(c, k)) if k else basis.simplify(c) for k in range(3) for c in cons]
    rows = E + cons3
    unknowns = list(q4) + list(mudot)
    K = sp.Matrix(rows).jacobian(unknowns)
    zero = {s: 0 for s in unknowns}
    rhs = [-r.subs(zero) for r in rows]
    # The Euler–Poisson rows read H q⁗ − aᵀμ̇ + ... = 0 with H = ∂²g/∂q̈².
    if identically_singular(K):
        raise CostError(
            "the cost is not strictly convex in the accelerations: the bordered matrix "
            "[[∂²g/∂q̈², −aᵀ], [a, 0]] is singular, so the Euler–Poisson equations cannot be solved for q⁗"
        )
    allp = tuple(basis.parameters) + tuple(p for p in params if p not in basis.parameters)
    return FirstOrderSystem(
        states=tuple(q) + qd + qdd + q3 + tuple(mu),
        rhs=sp.Matrix(list(qd) + list(qdd) + list(q3) + rhs),
        mass=sp.diag(sp.eye(3 * n), K),
        parameters=allp,
        name="dynamic optimal control, Euler-Poisson equations with multipliers",
        fixed_start=tuple(q) + free_qd,
        fixed_end=tuple(q) + free_qd,
        start_conditions=tuple(start_conditions),
        controls={str(basis.Q[I]): Qf[k] for k, I in enumerate(basis.free)},
        cost=g,
        coordinates=tuple(q),
        formulation="dynamic-euler-poisson",
        count_formula="4n+m",
        basis=basis,
        problem=ControlProblem("dynamic", basis, cost, lagrangian, params),
        multipliers=tuple(mu),
    )
