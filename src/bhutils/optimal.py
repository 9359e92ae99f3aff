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

from .basis import QuasiBasis, identically_singular
from .errors import CostError, SingularError
from .mechanics import quasi_forces
from .system import ControlProblem, FirstOrderSystem

__all__ = ["kinematic_cost", "kinematic_optimal_control", "dynamic_cost", "dynamic_optimal_control"]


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

    ``p`` maps each free index J to ∂C/∂u^J (Theorem 1) or κ_J (Theorem 2).
    """
    gamma, u, mu = basis.gamma, basis.u, basis.mu
    total = sum(p[J] * gamma[J, S, r] * u[S] for J in basis.free for S in basis.free)
    total += sum(mu[t] * gamma[t, S, r] * u[S] for t in basis.constrained for S in basis.free)
    return total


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


def kinematic_optimal_control(basis: QuasiBasis, cost) -> FirstOrderSystem:
    """Theorem 1: the kinematic optimal-control Boltzmann–Hamel equations (eqs. 9–11).

    Parameters
    ----------
    basis : QuasiBasis
        Constraint rows first; the free quasi-velocities ``basis.u[m:]`` are the controls.
    cost : sympy expression
        The running cost C(q, u^I) (or g(q, q̇), rewritten through Φ).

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
    """
    C = kinematic_cost(basis, cost)
    n, m = basis.n, basis.m
    uf, mu = basis.u_free, basis.mu
    if n == m:
        raise CostError("there are no free quasi-velocities (m = n), so no controls")
    H = sp.hessian(C, uf)
    if identically_singular(H):
        raise CostError(
            "the cost is not strictly convex in the controls: its Hessian ∂²C/∂u^I∂u^J is singular, "
            "so eq. (9) cannot be solved for the quasi-accelerations"
        )
    dC_du = {J: sp.diff(C, basis.u[J]) for J in basis.free}
    dC_dtheta = basis.d_dtheta(C)
    qdot = basis.kinematics

    def hamel_terms(r: int) -> sp.Expr:
        return _hamel_terms(basis, dC_du, r)

    rhs_I = []
    for I in basis.free:
        transport = sum(sp.diff(dC_du[I], c) * qd for c, qd in zip(basis.q, qdot))
        rhs_I.append(dC_dtheta[I] + hamel_terms(I) - transport)
    udot = H.LUsolve(sp.Matrix(rhs_I))
    mudot = [dC_dtheta[s] + hamel_terms(s) for s in basis.constrained]
    rhs = list(qdot) + [basis.simplify(e) for e in udot] + [basis.simplify(e) for e in mudot]
    return FirstOrderSystem(
        states=tuple(basis.q) + tuple(uf) + tuple(mu),
        rhs=sp.Matrix(rhs),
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


def dynamic_cost(basis: QuasiBasis, lagrangian, cost, *, parameters=()) -> tuple[sp.Expr, sp.Matrix | None]:
    """Validate a dynamic cost and return (C(q, u^I, a^I), Q_I(q, u, a)) (paper §5.1).

    The cost g(q, q̇, Q) may use the coordinates, the declared parameters, the
    velocities q̇ (rewritten through q̇ = Φ_I u^I), the free quasi-forces
    ``basis.Q[m:]`` (the controls) and, written directly, the free
    quasi-velocities and quasi-accelerations u^I, a^I.  The quasi-forces are
    replaced by eq. (5) read as an algebraic map, Q_I = M_IJ a^J + h_I, with
    u^σ = a^σ = 0 applied.  A cost without any Q is taken to be C(q, u^I, a^I)
    already; then ``lagrangian`` may be ``None`` (and no control expressions exist).

    Returns C (simplified once, before any differentiation) and the column of
    free quasi-forces Q_I(q, u, a) (``None`` without a Lagrangian).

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
    params = tuple(parameters)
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
    if Qf is not None:
        g = g.subs(dict(zip(basis.Q[m:], Qf)), simultaneous=True)
    return _simplify(basis, sp.expand(g)), Qf


def dynamic_optimal_control(basis: QuasiBasis, lagrangian, cost, *, parameters=()) -> FirstOrderSystem:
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

    Returns
    -------
    FirstOrderSystem
        States (q, u^A, a^A, ȷ^A, μ_σ), 4n − 2m in all, with q̇ = Φ_S u^S (eq. 24),
        u̇ = a, ȧ = ȷ, the snaps from eq. (13) and μ̇ from eq. (14).  Eq. (13)
        contains κ̇_A = D_A − (∂²C/∂a^A∂a^B) ȷ̇^B, where D_A is everything without
        a snap, so

        ȷ̇ = H⁻¹(D_A − ∂C/∂θ^A − κ_J γ^J_{SA}u^S − μ_τ γ^τ_{SA}u^S),  H_AB = ∂²C/∂a^A∂a^B,
        μ̇_σ = ∂C/∂θ^σ + κ_J γ^J_{Sσ}u^S + μ_τ γ^τ_{Sσ}u^S.

        ``fixed_start`` = ``fixed_end`` = (q, u^A); ``controls`` maps "Q_<label>"
        to Q_I(q, u, a) (eq. 5; Euler's eqs. 17 for the rigid body); ``cost`` is C.
        ``kappa`` holds κ_J (eq. 12) in the states, ``cost`` is C and ``problem`` the original problem.
        Only non-singularity of H is needed for the explicit form; a non-convex C
        with invertible H is accepted (its extremals need not be minima).

    Raises
    ------
    CostError
        Bad cost dependence (see :func:`dynamic_cost`) or H singular (C not
        strictly convex in the quasi-accelerations).
    SingularError
        The forces cannot be solved for (Lagrangian not regular).
    SymbolError
        The Lagrangian mentions unknown symbols.
    """
    params = tuple(parameters)
    C, Qf = dynamic_cost(basis, lagrangian, cost, parameters=params)
    n, m = basis.n, basis.m
    if n == m:
        raise CostError("there are no free quasi-velocities (m = n), so no controls")
    uf, af, jf, mu = basis.u_free, basis.a[m:], basis.jerk[m:], basis.mu
    qdot = basis.kinematics

    def ddt(expr):
        """d/dt along q̇ = Φ_S u^S, u̇ = a, ȧ = ȷ (no snap terms)."""
        out = sum(sp.diff(expr, c) * qd for c, qd in zip(basis.q, qdot))
        out += sum(sp.diff(expr, x) * xd for x, xd in zip(uf + af, af + jf))
        return out

    H = sp.hessian(C, af)
    if identically_singular(H):
        raise CostError(
            "the cost is not strictly convex in the quasi-accelerations: its Hessian ∂²C/∂a^A∂a^B is "
            "singular, so eq. (13) cannot be solved for the snaps ȷ̇"
        )
    H = H.applyfunc(lambda e: _simplify(basis, e))
    kappa = {J: _simplify(basis, sp.diff(C, basis.u[J]) - ddt(sp.diff(C, basis.a[J]))) for J in basis.free}
    dC_dtheta = basis.d_dtheta(C)
    b = [ddt(kappa[A]) - dC_dtheta[A] - _hamel_terms(basis, kappa, A) for A in basis.free]
    snap = H.LUsolve(sp.Matrix(b))
    mudot = [dC_dtheta[s] + _hamel_terms(basis, kappa, s) for s in basis.constrained]
    rhs = list(qdot) + list(af) + list(jf) + [_simplify(basis, e) for e in snap] + [_simplify(basis, e) for e in mudot]
    controls = {} if Qf is None else {str(basis.Q[I]): Qf[k] for k, I in enumerate(basis.free)}
    allp = tuple(basis.parameters) + tuple(p for p in params if p not in basis.parameters)
    return FirstOrderSystem(
        states=tuple(basis.q) + tuple(uf) + tuple(af) + tuple(jf) + tuple(mu),
        rhs=sp.Matrix(rhs),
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
        hessian=H,
        kappa=tuple(kappa[J] for J in basis.free),
    )
