"""Classical multiplier formulations, for comparison with the minimal forms.

The paper's claims are savings against these: the Lagrange–d'Alembert
equations with multipliers (2n first-order equations plus m algebraic ones,
"2n + m") for mechanics, and the Lagrange-multiplier / Pontryagin forms of
the optimal-control problems (2n + m kinematic, 4n + m dynamic).
Each is returned as a :class:`~bhutils.system.FirstOrderSystem` in ordinary
coordinates so that it can be solved and compared with the same tools.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import sympy as sp
from sympy.printing.conventions import split_super_sub

from .basis import QuasiBasis, identically_singular
from .errors import CostError, ShapeError, SingularError, SymbolError
from .optimal import kinematic_cost
from .system import ControlProblem, FirstOrderSystem

__all__ = [
    "lagrange_dalembert",
    "kinematic_lagrange_multipliers",
    "kinematic_pmp",
    "vakonomic",
    "dynamic_classical",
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
    if not (Hw.free_symbols & set(w)):
        # C quadratic in w: one linear solve.
        J = sp.Matrix(stationarity).jacobian(w)
        w0 = sp.Matrix(stationarity).subs({v: 0 for v in w})
        sol = [dict(zip(w, J.LUsolve(-w0)))]
    else:
        sol = sp.solve(stationarity, list(w), dict=True)
    if len(sol) != 1 or set(sol[0]) != set(w):
        raise CostError(
            f"∂H/∂w = 0 does not determine the controls uniquely ({len(sol)} solutions found); "
            "kinematic_pmp needs an explicit w(q, p)"
        )
    wsol = {v: basis.simplify(sol[0][v]) for v in w}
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


def dynamic_classical(basis: QuasiBasis, lagrangian, cost, *, parameters: Sequence[sp.Symbol] = ()) -> FirstOrderSystem:
    """The dynamic problem in classical form: Euler–Poisson equations with multipliers ("4n + m").

    ℓ(q, q̇, q̈) = g(q, q̇, Q(q, q̇, q̈)) + μ_σ a^σ_i q̇^i, where the free quasi-forces
    are read off Lagrange's equations in ordinary coordinates,
    Q_I = Φ^j_I (M q̈ + h)_j with M = ∂²L/∂q̇², h = (∂²L/∂q̇∂q) q̇ − ∂L/∂q (the
    multiplier term λ_σ a^σ drops out since a^σ Φ_I = 0).  The Euler–Poisson
    equations ∂ℓ/∂q − d/dt ∂ℓ/∂q̇ + d²/dt² ∂ℓ/∂q̈ = 0 and the constraints
    differentiated three times, d³/dt³(a q̇) = 0, are linear in (q⁗, μ̇):

        [[∂²g/∂q̈², −aᵀ], [a, 0]] (q⁗, μ̇) = rhs.

    States (q, q̇, q̈, q⃛, μ): 4n + m, mass-matrix form.  ``fixed_start`` =
    ``fixed_end`` = (q, q̇).  A cost written in u^I, a^I is read with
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
        fixed_start=tuple(q) + qd,
        fixed_end=tuple(q) + qd,
        controls={str(basis.Q[I]): Qf[k] for k, I in enumerate(basis.free)},
        cost=g,
        coordinates=tuple(q),
        formulation="dynamic-euler-poisson",
        count_formula="4n+m",
        basis=basis,
        problem=ControlProblem("dynamic", basis, cost, lagrangian, params),
        multipliers=tuple(mu),
    )
