"""Boltzmann–Hamel equations for optimal control (paper §4 Theorem 1, §5 Theorem 2).

Theorem 1 (kinematic problem, eqs. 9–11) turns a cost C(q, u^I) whose controls
are the free quasi-velocities into 2n first-order equations for
(q, u^I, μ_σ):

.. math::

   \\frac{d}{dt}\\frac{\\partial C}{\\partial u^I} - \\frac{\\partial C}{\\partial\\theta^I}
   - \\frac{\\partial C}{\\partial u^J}\\gamma^J_{SI}u^S = \\mu_\\tau\\gamma^\\tau_{SI}u^S,\\qquad
   -\\frac{\\partial C}{\\partial\\theta^\\sigma} - \\frac{\\partial C}{\\partial u^J}\\gamma^J_{S\\sigma}u^S
   = -\\dot\\mu_\\sigma + \\mu_\\tau\\gamma^\\tau_{S\\sigma}u^S,\\qquad
   \\dot q^i = \\Phi^i_S u^S.

Theorem 2 (dynamic problem, eqs. 12–14, 24) does the same for a cost
g(q, q̇, Q) in the free quasi-forces: through eq. (5) it becomes C(q, u^I, a^I),
and with κ_J = ∂C/∂u^J − d/dt ∂C/∂a^J (eq. 12) one gets 4n − 2m first-order
equations for (q, u^A, a^A, ȷ^A, μ_σ).
"""

from __future__ import annotations

import sympy as sp

from .basis import (SIMPLIFY_NODES, Derivatives, QuasiBasis, Substitution, _dot_name, identically_singular,
                    node_count, replace)
from .errors import CostError, SingularError
from .mechanics import FORMS, _check_form, explicit_is_cheap, quasi_forces
from .system import ControlProblem, FirstOrderSystem

__all__ = ["kinematic_cost", "kinematic_optimal_control", "dynamic_cost", "dynamic_optimal_control", "FORMS"]

#: The right-hand sides of the theorems get the full simplifier up to this many nodes
#: when they contain functions (the paper's examples reach 73); larger ones are left
#: as derived, their shared subexpressions intact (see :func:`bhutils.basis.tidy`).
ROW_NODES = 150


def _tidy(basis: QuasiBasis, expr) -> sp.Expr:
    """Theorem 1's rows: the basis' simplifier, as far as affordable."""
    return basis.tidy(expr, limit=ROW_NODES)


def _tidy2(basis: QuasiBasis, expr) -> sp.Expr:
    """Theorem 2's rows: rational ones (the rigid body's) canonical by expansion, others simplified."""
    return basis.tidy(expr, limit=ROW_NODES, canonical=True)


def _small_form(basis: QuasiBasis, expr) -> sp.Expr:
    """Expanded and simplified if that stays small (the paper's C, κ), else as derived."""
    out = _expanded_if_small(expr)
    return _tidy2(basis, out) if out is not expr or not expr.atoms(sp.Function) else expr


def _simplify(basis: QuasiBasis, expr) -> sp.Expr:
    """The basis' simplifier, with a fast path for expressions free of functions of q.

    Rational functions of symbols only (the rigid body's C, κ and snaps) are
    brought to a canonical form by expanding / cancelling, which is exact and
    much faster than the coefficient-wise trigonometric simplifier.
    """
    expr = sp.sympify(expr)
    if expr.atoms(sp.Function):
        return basis.simplify(expr)
    expanded = sp.expand(expr)
    if not any(p.exp.is_negative and not p.base.is_number for p in expanded.atoms(sp.Pow)):
        return expanded  # a polynomial: the expanded form is canonical
    num, den = sp.fraction(sp.cancel(expr))
    return sp.expand(num) / sp.factor(den)


def _hamel_terms(basis: QuasiBasis, p: dict, r: int) -> sp.Expr:
    """p_J γ^J_{Sr} u^S + μ_τ γ^τ_{Sr} u^S, with J, S over the free indices only (u^σ = 0).

    ``p`` maps each free index J to ∂C/∂u^J (Theorem 1) or κ_J (Theorem 2).  The
    sum runs over the nonzero γ^s_{Sr} only (:attr:`QuasiBasis.gamma_by_last`).
    """
    m, u, mu = basis.m, basis.u, basis.mu
    return sp.Add(*[(p[s] if s >= m else mu[s]) * g * u[S]
                    for s, S, g in basis.gamma_by_last.get(r, ()) if S >= m and (s < m or p[s] != 0)])


def _expanded_if_small(expr) -> sp.Expr:
    """sympy.expand(expr) if the expression and its expansion stay small, else expr unchanged."""
    if node_count(expr, SIMPLIFY_NODES) > SIMPLIFY_NODES:
        return expr
    out = sp.expand(expr)
    return out if node_count(out, SIMPLIFY_NODES) <= SIMPLIFY_NODES else expr


def _solve_explicit(H: sp.Matrix, b: list) -> list:
    """H⁻¹ b symbolically: division for a diagonal H, LU otherwise (only used where that is cheap)."""
    if H.is_diagonal():
        return [bi / H[i, i] for i, bi in enumerate(b)]
    return list(H.LUsolve(sp.Matrix(b)))


def _want_explicit(form: str, H: sp.Matrix, states, cheap) -> bool:
    _check_form(form)
    return form == "explicit" or (form == "auto" and cheap(H, states))


def kinematic_cost(basis: QuasiBasis, cost) -> sp.Expr:
    """Validate a kinematic cost and return it as C(q, u^I).

    A cost written in the velocities q̇ is rewritten in quasi-velocities first
    and restricted to admissible motions (u^σ = 0), as the dynamic path does.
    It must then depend only on the coordinates, the declared parameters and
    the free quasi-velocities: the paper's derivation (§4.1) uses that C does
    not depend on the constrained u^σ.
    """
    C = sp.sympify(cost)
    if C.free_symbols & set(basis.qdot):
        # A cost in the velocities: on admissible motions q̇ = Φ_I u^I, so u^σ = 0 is applied too.
        C = basis.constrain(basis.to_quasi(C))
    bad = C.free_symbols & set(basis.u_constrained)
    if bad:
        raise CostError(
            f"the cost depends on the constrained quasi-velocities {sorted(map(str, bad))}; "
            "C(q, u) may only use the free quasi-velocities u^I (the controls), since u^σ ≡ 0"
        )
    unknown = C.free_symbols - basis.allowed_symbols(basis.u_free)
    if unknown:
        raise CostError(
            f"the cost mentions symbols that are neither coordinates, free quasi-velocities nor declared "
            f"parameters: {sorted(map(str, unknown))}"
        )
    return C


def kinematic_optimal_control(basis: QuasiBasis, cost, *, form: str = "auto") -> FirstOrderSystem:
    """Theorem 1: the kinematic optimal-control Boltzmann–Hamel equations (eqs. 9–11).

    Parameters
    ----------
    basis : QuasiBasis
        Constraint rows first; the free quasi-velocities ``basis.u[m:]`` are the controls.
    cost : sympy expression
        The running cost C(q, u^I) (or g(q, q̇), rewritten through Φ).
    form : {"auto", "explicit", "mass-matrix"}
        ``"explicit"`` solves eq. (9) for u̇^I symbolically through the Hessian
        H_IJ = ∂²C/∂u^I∂u^J; ``"mass-matrix"`` keeps H u̇ = (rhs) with
        ``mass = diag(1, H, 1)``, factorised numerically by the solver.
        ``"auto"`` (default) is explicit when H is diagonal, constant or at most
        3×3 (the usual quadratic costs, and every example of the paper).

    Returns
    -------
    FirstOrderSystem
        States (q, u^I, μ_σ), 2n in all.  Eq. (9) is solved for u̇^I through the
        Hessian H_IJ = ∂²C/∂u^I∂u^J:
        u̇ = H⁻¹(∂C/∂θ^I + ∂C/∂u^J γ^J_{SI}u^S + μ_τγ^τ_{SI}u^S − ∂²C/∂u^I∂q^k q̇^k).
        ``fixed_start`` and ``fixed_end`` are the coordinates q; u and μ are free.

    Raises
    ------
    CostError
        If C depends on u^σ or unknown symbols, or its Hessian in u^I is singular.

    Notes
    -----
    The Hamel terms run over the nonzero γ only and every derivative is taken
    once per distinct subexpression (:class:`~bhutils.basis.Derivatives`), so the
    derivation grows with the nonzeros of Ψ, Φ and γ rather than with n³.
    """
    _check_form(form)
    C = kinematic_cost(basis, cost)
    n, m = basis.n, basis.m
    uf, mu = basis.u_free, basis.mu
    if n == m:
        raise CostError("there are no free quasi-velocities (m = n), so no controls")
    qdot = basis.kinematics
    D = Derivatives(dict(zip(basis.q, qdot)))  # along q̇ = Φ_S u^S at fixed u: the transport term
    dC_du = {J: D.partial(C, basis.u[J]) for J in basis.free}
    H = sp.Matrix(len(uf), len(uf), lambda i, j: D.partial(dC_du[m + i], uf[j])
                  if uf[j] in dC_du[m + i].free_symbols else 0)
    if identically_singular(H):
        raise CostError(
            "the cost is not strictly convex in the controls: its Hessian ∂²C/∂u^I∂u^J is singular, "
            "so eq. (9) cannot be solved for the quasi-accelerations"
        )
    dC_dtheta = basis.theta_gradient({j: D.partial(C, c) for j, c in enumerate(basis.q) if c in C.free_symbols})

    rhs_I = [dC_dtheta[I] + _hamel_terms(basis, dC_du, I) - D.dt(dC_du[I]) for I in basis.free]
    mudot = [_tidy(basis, dC_dtheta[s] + _hamel_terms(basis, dC_du, s)) for s in basis.constrained]
    states = tuple(basis.q) + tuple(uf) + tuple(mu)
    mass = None
    if _want_explicit(form, H, states, explicit_is_cheap):
        udot = [_tidy(basis, e) for e in _solve_explicit(H, rhs_I)]
    else:
        udot = [_tidy(basis, e) for e in rhs_I]
        mass = sp.diag(sp.eye(n), H, sp.eye(m))
    return FirstOrderSystem(
        states=states,
        rhs=sp.Matrix(list(qdot) + udot + mudot),
        mass=mass,
        parameters=tuple(basis.parameters),
        name="kinematic optimal control, Boltzmann-Hamel form (Theorem 1, eqs. 9-11)",
        fixed_start=tuple(basis.q),
        fixed_end=tuple(basis.q),
        controls={str(u): u for u in uf},
        cost=C,
        coordinates=tuple(basis.q),
        formulation="kinematic-boltzmann-hamel",
        count_formula="2n",
        basis=basis,
        problem=ControlProblem("kinematic", basis, cost),
        multipliers=tuple(mu),
        hessian=H,
    )


def _dynamic_integrand(basis: QuasiBasis, lagrangian, cost, params: tuple):
    """(g̃, Q_I): the cost with q̇ = Φ_S u^S and the constraints applied, still in the symbols Q_I,
    and the free quasi-forces Q_I(q, u, a) of eq. (5) (``None`` without a Lagrangian).

    Validates the cost as :func:`dynamic_cost` documents.
    """
    m = basis.m
    g = sp.sympify(cost)
    syms = g.free_symbols
    bad = syms & set(basis.u_constrained + basis.a[:m])
    if bad:
        raise CostError(
            f"the cost depends on the constrained quasi-velocities/quasi-accelerations {sorted(map(str, bad))}; "
            "C(q, u, a) may only use the free u^I, a^I, since u^σ = a^σ ≡ 0 on the constraint"
        )
    bad = syms & set(basis.Q[:m])
    if bad:
        raise CostError(
            f"the cost mentions the constrained quasi-forces {sorted(map(str, bad))}: Q^σ are constraint "
            "reactions, not controls; the cost may only use the free quasi-forces Q_I"
        )
    allowed = basis.allowed_symbols(params, basis.qdot, basis.u_free, basis.a[m:], basis.Q[m:])
    unknown = syms - allowed
    if unknown:
        raise CostError(
            "the cost mentions symbols that are neither coordinates, velocities, free quasi-velocities, "
            f"quasi-accelerations, free quasi-forces nor declared parameters: {sorted(map(str, unknown))}"
        )
    Qf = None
    if lagrangian is not None:
        try:
            Qf = quasi_forces(basis, lagrangian, params)
        except SingularError as exc:
            raise SingularError(
                "the forces cannot be solved for: eq. (5) does not express the quasi-forces Q_I(q, u, a) "
                f"through the quasi-accelerations ({exc})"
            ) from exc
    elif syms & set(basis.Q[m:]):
        raise CostError("the cost is written in the quasi-forces Q_I, so a Lagrangian is needed to express them")
    if syms & set(basis.qdot):
        g = basis.constrain(basis.to_quasi(g))
    return g, Qf


def dynamic_cost(basis: QuasiBasis, lagrangian, cost, *, parameters=()) -> tuple[sp.Expr, sp.Matrix | None]:
    """Validate a dynamic cost and return (C(q, u^I, a^I), Q_I(q, u, a)) (paper §5.1).

    The cost g(q, q̇, Q) may use the coordinates, the declared parameters, the
    velocities q̇ (rewritten through q̇ = Φ_I u^I), the free quasi-forces
    ``basis.Q[m:]`` (the controls) and, written directly, the free
    quasi-velocities and quasi-accelerations u^I, a^I.  The quasi-forces are
    replaced by eq. (5) read as an algebraic map, Q_I = M_IJ a^J + h_I, with
    u^σ = a^σ = 0 applied.  A cost without any Q is taken to be C(q, u^I, a^I)
    already; then ``lagrangian`` may be ``None`` (and no control expressions exist).

    Returns C (expanded and simplified once, before any differentiation, unless
    that expansion would be large: then Q stays a shared subexpression) and the
    column of free quasi-forces Q_I(q, u, a) (``None`` without a Lagrangian).

    Raises
    ------
    CostError
        The cost depends on u^σ, a^σ, on the constrained quasi-forces Q^σ, or on
        unknown symbols; or it uses Q but no Lagrangian is given.
    SingularError
        The forces cannot be solved for: the Lagrangian is not regular in the
        free quasi-velocities, so eq. (5) does not determine Q_I(q, u, a)
        as a map invertible in the quasi-accelerations.
    """
    g, Qf = _dynamic_integrand(basis, lagrangian, cost, tuple(parameters))
    if Qf is not None:
        g = replace(g, dict(zip(basis.Q[basis.m:], Qf)))
    return _small_form(basis, g), Qf


class _NotAffine(Exception):
    pass


def _affine_split(D, expr, Z: frozenset, memo: dict):
    """(rest, {z: coefficient}) with expr = rest + Σ coefficient·z, in one pass over the graph.

    Raises _NotAffine if expr is not affine in the symbols Z jointly.
    """
    hit = memo.get(expr)
    if hit is not None:
        return hit
    if not (D.free_symbols(expr) & Z):
        out = (expr, {})
    elif expr.is_Symbol:
        out = (sp.S.Zero, {expr: sp.S.One})
    elif expr.is_Add:
        rest, coeffs = [], {}
        for a in expr.args:
            r, c = _affine_split(D, a, Z, memo)
            rest.append(r)
            for z, v in c.items():
                coeffs.setdefault(z, []).append(v)
        out = (sp.Add(*rest), {z: sp.Add(*v) for z, v in coeffs.items()})
    elif expr.is_Mul:
        dep = [a for a in expr.args if D.free_symbols(a) & Z]
        if len(dep) > 1:
            raise _NotAffine
        other = sp.Mul(*[a for a in expr.args if a is not dep[0]])
        r, c = _affine_split(D, dep[0], Z, memo)
        # Never form 0·x: sympy then asks whether x is finite, a deep query on a large x.
        out = (other * r if r != 0 else sp.S.Zero, {z: other * v for z, v in c.items()})
    else:
        raise _NotAffine
    memo[expr] = out
    return out


def _split_rows(D, rows: list, Z: frozenset):
    """The affine splits of all rows in Z, or None if some row is not affine in Z."""
    memo: dict = {}
    try:
        return [_affine_split(D, e, Z, memo) for e in rows]
    except _NotAffine:
        return None


def dynamic_optimal_control(basis: QuasiBasis, lagrangian, cost, *, parameters=(),
                            form: str = "auto") -> FirstOrderSystem:
    """Theorem 2: the dynamic optimal-control Boltzmann–Hamel equations (eqs. 12–14, 24).

    Parameters
    ----------
    basis : QuasiBasis
        Constraint rows first.
    lagrangian : sympy expression or None
        The unconstrained L(q, q̇); eq. (5) turns the quasi-forces into
        Q_I(q, u, a).  ``None`` is allowed if the cost is already C(q, u^I, a^I).
    cost : sympy expression
        g(q, q̇, Q) in the free quasi-forces ``basis.Q[m:]`` (see :func:`dynamic_cost`).
    parameters : sequence of Symbol
        Constants of L or the cost beyond ``basis.parameters``.
    form : {"auto", "explicit", "mass-matrix"}
        How eq. (13) is solved for the snaps ȷ̇ (see Returns).  ``"auto"``
        (default) is explicit when H = ∂²C/∂a^A∂a^B is diagonal, constant in the
        states (every example of the paper) or at most 3×3, mass-matrix
        otherwise: the symbolic solution of a larger state-dependent H grows
        about tenfold per control (the 4-, 5- and 6-link arms' snap equations
        have 1.3·10⁶, 1.5·10⁷, 1.5·10⁸ nodes written out).

    Returns
    -------
    FirstOrderSystem
        States (q, u^A, a^A, ȷ^A, μ_σ), 4n − 2m in all, with q̇ = Φ_S u^S (eq. 24),
        u̇ = a, ȧ = ȷ, the snaps from eq. (13) and μ̇ from eq. (14).  Eq. (13)
        contains κ̇_A = D_A − (∂²C/∂a^A∂a^B) ȷ̇^B, where D_A is everything without
        a snap, so

        ȷ̇ = H⁻¹(D_A − ∂C/∂θ^A − κ_J γ^J_{SA}u^S − μ_τ γ^τ_{SA}u^S),  H_AB = ∂²C/∂a^A∂a^B,
        μ̇_σ = ∂C/∂θ^σ + κ_J γ^J_{Sσ}u^S + μ_τ γ^τ_{Sσ}u^S.

        With ``form="explicit"`` these are the right-hand sides.  With
        ``form="mass-matrix"`` nothing is inverted symbolically: the system is a
        mass-matrix (descriptor) system ``mass · (ẋ, z) = rhs`` whose algebraic
        unknowns z are the free quasi-forces Q_I and their first two time
        derivatives Q̇_I, Q̈_I (``algebraic``), with the rows
        Q = M a + h, Q̇ = d/dt(M a + h), Q̈ − M ȷ̇ = (the rest of d²/dt²(M a + h)),
        and eqs. (13)–(14) written linearly in ȷ̇ and z.  Eliminating z gives back
        H ȷ̇ = (…) above; the solver factorises the matrix numerically at every
        evaluation.  (A group of z in which the equations are not affine, e.g.
        Q for a cost not quadratic in Q, is substituted instead.)

        ``fixed_start`` = ``fixed_end`` = (q, u^A); ``controls`` maps "Q_<label>"
        to Q_I(q, u, a) (eq. 5; Euler's eqs. 17 for the rigid body); ``cost`` is C.
        ``kappa`` holds κ_J (eq. 12) in the states, ``cost`` is C and ``problem`` the original problem.
        Only non-singularity of H is needed; a non-convex C with invertible H is
        accepted (its extremals need not be minima).

    Raises
    ------
    CostError
        Bad cost dependence (see :func:`dynamic_cost`) or H singular (C not
        strictly convex in the quasi-accelerations).
    SingularError
        The forces cannot be solved for (Lagrangian not regular).
    SymbolError
        The Lagrangian mentions unknown symbols.

    Notes
    -----
    The derivation never differentiates C with the forces substituted: it works
    on g̃(q, u, a, Q) with Q_I, Q̇_I, Q̈_I as symbols and applies the chain rule
    (∂C/∂x = ∂g̃/∂x + ∂g̃/∂Q_I ∂Q_I/∂x), so each derivative is of a small
    expression, and d/dt is taken once per distinct subexpression
    (:class:`~bhutils.basis.Derivatives`).  For the paper's examples every
    expression is then small and is simplified to the same canonical form as
    before; for a large system nothing big is expanded or simplified.
    """
    _check_form(form)
    params = tuple(parameters)
    n, m = basis.n, basis.m
    g, Qf = _dynamic_integrand(basis, lagrangian, cost, params)
    if n == m:
        raise CostError("there are no free quasi-velocities (m = n), so no controls")
    uf, af, jf, mu = basis.u_free, basis.a[m:], basis.jerk[m:], basis.mu
    k = n - m
    qdot = basis.kinematics
    P = tuple(basis.Q[m:]) if Qf is not None and g.free_symbols & set(basis.Q[m:]) else ()
    P1 = tuple(sp.Symbol(_dot_name(s)) for s in P)       # Q̇_I
    P2 = tuple(sp.Symbol(_dot_name(s, "ddot")) for s in P)   # Q̈_I
    rates = dict(zip(basis.q, qdot))
    rates.update(zip(uf + af, af + jf))
    rates.update(zip(P + P1, P1 + P2))
    D = Derivatives(rates)
    Q = list(Qf) if P else []

    def total_partial(expr, x):
        """∂/∂x of an expression in (q, u, a, Q) with Q = Q(q, u, a) (the chain rule)."""
        terms = [D.partial(expr, x)]
        for Pi, Qi in zip(P, Q):
            if Pi in D.free_symbols(expr) and x in D.free_symbols(Qi):
                dQ = D.partial(Qi, x)
                if dQ != 0:
                    terms.append(D.partial(expr, Pi) * dQ)
        return sp.Add(*terms)

    C_u = {J: total_partial(g, basis.u[J]) for J in basis.free}
    C_a = {J: total_partial(g, basis.a[J]) for J in basis.free}
    coords = set().union(g.free_symbols, *[Qi.free_symbols for Qi in Q])
    dC_dtheta = basis.theta_gradient({j: total_partial(g, c) for j, c in enumerate(basis.q) if c in coords})
    H = sp.Matrix(k, k, lambda A, B: total_partial(C_a[m + A], af[B]))
    subs0 = dict(zip(P, Q))
    to_states = Substitution(subs0)
    H_states = H.applyfunc(lambda e: _tidy2(basis, to_states(e)))
    if identically_singular(H_states):
        raise CostError(
            "the cost is not strictly convex in the quasi-accelerations: its Hessian ∂²C/∂a^A∂a^B is "
            "singular, so eq. (13) cannot be solved for the snaps ȷ̇"
        )
    kappa = {J: C_u[J] - D.dt(C_a[J]) for J in basis.free}                       # eq. (12)
    E = [D.dt(kappa[A]) - dC_dtheta[A] - _hamel_terms(basis, kappa, A) for A in basis.free]   # eq. (13) w/o snaps
    mudot = [dC_dtheta[s] + _hamel_terms(basis, kappa, s) for s in basis.constrained]          # eq. (14)
    DQ = [D.dt(Qi) for Qi in Q]
    subs1 = Substitution({**subs0, **dict(zip(P1, DQ))})
    states = tuple(basis.q) + tuple(uf) + tuple(af) + tuple(jf) + tuple(mu)
    kinematic_rows = list(qdot) + list(af) + list(jf)
    mass, algebraic = None, ()
    if _want_explicit(form, H_states, states, explicit_is_cheap):
        D2Q = [D.dt(e) for e in DQ]
        subs2 = Substitution({**subs0, **dict(zip(P1, DQ)), **dict(zip(P2, D2Q))})
        b = [_tidy2(basis, subs2(e)) for e in E]
        snap = [_tidy2(basis, e) for e in _solve_explicit(H_states, b)]
        rhs = kinematic_rows + snap + [_tidy2(basis, subs1(e)) for e in mudot]
    else:
        rhs, mass, algebraic = _descriptor_form(basis, D, kappa, E, mudot, kinematic_rows, P, P1, P2, Q, DQ)
    controls = {} if Qf is None else {str(basis.Q[I]): Qf[i] for i, I in enumerate(basis.free)}
    allp = tuple(basis.parameters) + tuple(p for p in params if p not in basis.parameters)
    C = _small_form(basis, to_states(g))
    return FirstOrderSystem(
        states=states,
        rhs=sp.Matrix(rhs),
        mass=mass,
        algebraic=algebraic,
        parameters=allp,
        name="dynamic optimal control, Boltzmann-Hamel form (Theorem 2, eqs. 12-14, 24)",
        fixed_start=tuple(basis.q) + tuple(uf),
        fixed_end=tuple(basis.q) + tuple(uf),
        controls=controls,
        cost=C,
        coordinates=tuple(basis.q),
        formulation="dynamic-boltzmann-hamel",
        count_formula="4n-2m",
        basis=basis,
        problem=ControlProblem("dynamic", basis, cost, lagrangian, params),
        multipliers=tuple(mu),
        hessian=H_states,
        kappa=tuple(_tidy2(basis, subs1(kappa[J])) for J in basis.free),
    )


def _descriptor_form(basis, D, kappa, E, mudot, kinematic_rows, P, P1, P2, Q, DQ):
    """Theorem 2 as ``mass · (ẋ, z) = rhs`` with z = (Q, Q̇, Q̈) (see dynamic_optimal_control).

    Here Q̈ (the symbols P2) is the full second derivative of Q, snaps included, so
    that d/dt of κ is exact with D(Q̇) = Q̈, and eq. (13) reads
    E_A + Σ_B (∂κ_A/∂ȷ_B) ȷ̇_B = 0 with ∂κ_A/∂ȷ_B taken at fixed Q, Q̇.  E_A is affine
    in Q̈; Q̇ and Q are kept as unknowns too if the equations stay affine in the
    unknowns jointly (a cost quadratic in Q), and are substituted by their
    expressions in the states otherwise.  Returns (rhs, mass, algebraic).
    """
    n, m = basis.n, basis.m
    k = n - m
    af, jf = basis.a[m:], basis.jerk[m:]
    rows = E + mudot
    K = [[D.partial(kappa[m + A], jf[B]) for B in range(k)] for A in range(k)]
    groups = [P, P1, P2]
    splits = None
    for first in range(3):                 # keep (Q, Q̇, Q̈), else (Q̇, Q̈), else Q̈ alone
        kept = groups[first:] if P else []
        subs = {}
        if first > 0:
            subs.update(zip(P, Q))
        if first > 1:
            subs.update(zip(P1, DQ))
        sub = Substitution(subs)
        trial = [sub(e) for e in rows]
        splits = _split_rows(D, trial, frozenset(z for g in kept for z in g))
        if splits is not None:
            break
    if splits is None:  # pragma: no cover - E is affine in Q̈ by construction
        raise CostError("internal error: eq. (13) is not affine in the second derivative of the forces")
    K = [[sub(c) for c in row] for row in K]
    zsyms = [z for g in kept for z in g]
    N = len(kinematic_rows) + k + m          # the states (q, u, a, ȷ, μ)
    col = {z: N + i for i, z in enumerate(zsyms)}
    snap = len(kinematic_rows)               # column of ȷ̇_1 among the states
    mass = sp.zeros(N + len(zsyms), N + len(zsyms))
    for i in range(len(kinematic_rows)):
        mass[i, i] = 1
    rhs = list(kinematic_rows)
    for A in range(k):                       # eq. (13): K ȷ̇ + (∂E/∂z) z = −E(z = 0)
        row = snap + A
        rest, coeffs = splits[A]
        for B in range(k):
            mass[row, snap + B] = _tidy2(basis, K[A][B])
        for z, c in coeffs.items():
            mass[row, col[z]] = _tidy2(basis, c)
        rhs.append(_tidy2(basis, -rest))
    for s_ in range(m):                      # eq. (14): μ̇ − (∂μ̇/∂z) z = μ̇(z = 0)
        row = snap + k + s_
        rest, coeffs = splits[k + s_]
        mass[row, row] = 1
        for z, c in coeffs.items():
            mass[row, col[z]] = _tidy2(basis, -c)
        rhs.append(_tidy2(basis, rest))
    for grp in kept:                         # the rows defining Q, Q̇, Q̈
        for I, z in enumerate(grp):
            row = col[z]
            mass[row, row] = 1
            if grp is P:
                rhs.append(_tidy2(basis, Q[I]))
            elif grp is P1:
                rhs.append(_tidy2(basis, DQ[I]))
            else:
                # Q̈_I = d/dt Q̇_I without snaps + Σ_B ∂Q̇_I/∂ȷ_B ȷ̇_B, and ∂Q̇_I/∂ȷ_B = ∂Q_I/∂a_B.
                for B in range(k):
                    c = D.partial(Q[I], af[B])
                    if c != 0:
                        mass[row, snap + B] = -_tidy2(basis, c)
                rhs.append(_tidy2(basis, D.dt(DQ[I])))
    return rhs, mass, tuple(zsyms)
