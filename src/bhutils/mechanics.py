"""The Boltzmann–Hamel equations of nonholonomic mechanics (paper §3, eqs. 5–6).

For a Lagrangian L(q, q̇) rewritten in quasi-velocities, 𝓛(q, u) = L(q, Φu),

.. math::

   \\frac{d}{dt}\\frac{\\partial 𝓛}{\\partial u^I} - \\frac{\\partial 𝓛}{\\partial\\theta^I}
   - \\frac{\\partial 𝓛}{\\partial u^j}\\gamma^j_{KI}u^K = Q_I, \\qquad
   \\dot q^i = \\Phi^i_J u^J,

with the constraints u^σ = 0 applied only after the partial derivatives are
taken (the paper insists on this: using the constrained Lagrangian is wrong).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import sympy as sp

from .basis import SIMPLIFY_NODES, Derivatives, QuasiBasis, identically_singular, node_count
from .errors import ShapeError, SingularError
from .system import FirstOrderSystem

__all__ = [
    "BHTerms",
    "boltzmann_hamel_terms",
    "quasi_forces",
    "boltzmann_hamel",
    "quasi_lagrangian",
    "constrained_lagrangian",
    "explicit_is_cheap",
]

#: Forms of the equations a builder can return (see :func:`boltzmann_hamel`).
FORMS = ("auto", "explicit", "mass-matrix")


def _check_form(form: str) -> None:
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}; got {form!r}")


def explicit_is_cheap(M: sp.MatrixBase, states, max_size: int = 3) -> bool:
    """True if solving ``M x = b`` symbolically is cheap: M diagonal, constant in the states, or ≤ 3×3.

    Otherwise the builders keep M as the mass matrix of a mass-matrix system and the
    solver factorises it numerically at every evaluation.
    """
    if M.shape[0] <= max_size or M.is_diagonal():
        return True
    return not (M.free_symbols & set(states))


def quasi_lagrangian(basis: QuasiBasis, lagrangian) -> sp.Expr:
    """𝓛(q, u) = L(q, q̇(q, u)), the unconstrained Lagrangian in quasi-velocities (§3).

    Expanded and simplified (the paper's examples); a Lagrangian whose expansion
    exceeds :data:`~bhutils.basis.SIMPLIFY_NODES` nodes (e.g. the kinetic energy of a
    long chain of links, written as ½Σ|v_i|²) is kept as given, unexpanded, unless
    the basis has a simplifier of its own (:attr:`~bhutils.basis.QuasiBasis.own_simplifier`),
    which is always applied to the expanded 𝓛.
    """
    L = basis.to_quasi(lagrangian)
    if basis.own_simplifier:  # part of the model (the bicycle's yaw): applied whatever the size
        return basis.simplify(sp.expand(L))
    if node_count(L, SIMPLIFY_NODES) > SIMPLIFY_NODES:
        return L
    expanded = sp.expand(L)
    if node_count(expanded, SIMPLIFY_NODES) > SIMPLIFY_NODES:
        return L
    return basis.simplify(expanded)


def constrained_lagrangian(basis: QuasiBasis, lagrangian) -> sp.Expr:
    """𝓛 with u^σ = 0 substituted: the constrained Lagrangian in the free quasi-velocities."""
    return basis.tidy(basis.constrain(quasi_lagrangian(basis, lagrangian)))


@dataclass(frozen=True)
class BHTerms:
    """Eq. (5) on the constraint manifold, written as ``M a + h = Q``.

    ``M`` is the (n−m)×(n−m) Hessian ∂²𝓛/∂u^I∂u^J, ``h`` collects every term
    without a quasi-acceleration, ``a`` are the free quasi-accelerations.
    """

    M: sp.Matrix
    h: sp.Matrix
    a: tuple


def _check_lagrangian(basis: QuasiBasis, lagrangian, parameters: Sequence[sp.Symbol]) -> sp.Expr:
    L = sp.sympify(lagrangian)
    basis.check_symbols("The Lagrangian", L, basis.qdot, parameters)
    return L


def boltzmann_hamel_terms(
    basis: QuasiBasis, lagrangian, parameters: Sequence[sp.Symbol] = ()
) -> BHTerms:
    """The mass matrix and bias of eq. (5): ``M a^J + h_I = Q_I`` with u^σ = a^σ = 0.

    Derivatives are taken with :class:`~bhutils.basis.Derivatives` (memoised, so
    a large Lagrangian's shared subexpressions stay shared), the Hamel term runs
    over the nonzero γ only, and entries are simplified as far as their size makes
    affordable (:func:`~bhutils.basis.tidy`).

    Raises
    ------
    SingularError
        If the Lagrangian is not regular in the free quasi-velocities (det M ≡ 0).
    """
    L = _check_lagrangian(basis, lagrangian, parameters)
    m, n = basis.m, basis.n
    Lq = quasi_lagrangian(basis, L)
    qdot = basis.kinematics
    # Along admissible motions u̇^σ = 0, so the transport term d/dt ∂𝓛/∂u^I − ∂p_I/∂u^J a^J
    # is the derivative along q̇ = Φ_S u^S at fixed u.
    D = Derivatives(dict(zip(basis.q, qdot)))
    p = [D.partial(Lq, ui) for ui in basis.u]
    dL_dtheta = basis.theta_gradient({j: D.partial(Lq, c) for j, c in enumerate(basis.q)
                                      if c in Lq.free_symbols})
    uf = basis.u_free
    rows_M, rows_h = [], []
    for I in basis.free:
        transport = D.dt(p[I])
        hamel = sp.Add(*[p[j] * g * basis.u[K] for j, K, g in basis.gamma_by_last.get(I, ()) if K >= m])
        h = basis.constrain(transport - dL_dtheta[I] - hamel)
        rows_h.append(basis.tidy(h))
        rows_M.append([basis.tidy(basis.constrain(D.partial(p[I], basis.u[J]))) for J in basis.free])
    M = sp.Matrix(rows_M) if rows_M else sp.zeros(0, 0)
    if n - m and identically_singular(M):
        raise SingularError(
            "the Lagrangian is not regular in the free quasi-velocities: "
            f"det(∂²𝓛/∂u^I∂u^J) ≡ 0 for u^I = {list(uf)}"
        )
    return BHTerms(M=M, h=sp.Matrix(rows_h), a=basis.a[m:])


def quasi_forces(basis: QuasiBasis, lagrangian, parameters: Sequence[sp.Symbol] = ()) -> sp.Matrix:
    """The free quasi-forces Q_I(q, u, a) that produce a motion, eq. (5) read as an algebraic map.

    This is how controls are recovered from a dynamic optimal-control solution
    (for the rigid body these are Euler's equations, eq. 17).
    """
    terms = boltzmann_hamel_terms(basis, lagrangian, parameters)
    a = terms.a
    return sp.Matrix(len(a), 1, [basis.tidy(sp.Add(*[terms.M[i, j] * a[j] for j in range(len(a))]) + terms.h[i])
                                 for i in range(len(a))])


def boltzmann_hamel(
    basis: QuasiBasis,
    lagrangian,
    forces: Sequence | None = None,
    *,
    quasi_forces: Sequence | None = None,
    parameters: Sequence[sp.Symbol] = (),
    inputs: Sequence[sp.Symbol] = (),
    form: str = "auto",
) -> FirstOrderSystem:
    """The Boltzmann–Hamel equations (eqs. 5–6) as 2n − m first-order equations.

    Parameters
    ----------
    basis : QuasiBasis
    lagrangian : sympy expression
        The *unconstrained* Lagrangian L(q, q̇) in ``basis.q`` and ``basis.qdot``.
    forces : sequence of n expressions, optional
        Applied forces F_i in ordinary coordinates; Q_i = Φ^j_i F_j.
    quasi_forces : sequence, optional
        Alternatively the quasi-forces directly: n−m entries (free) or n entries.
    parameters : sequence of Symbol
        Constants used by L or the forces, beyond ``basis.parameters``.
    inputs : sequence of Symbol
        Exogenous inputs (e.g. torques M_x) that the forces may mention.
    form : {"auto", "explicit", "mass-matrix"}
        ``"explicit"`` solves eq. (5) for the quasi-accelerations symbolically,
        u̇^I = M⁻¹(Q_I − h_I).  ``"mass-matrix"`` keeps it as M u̇ = Q − h: the
        system's ``mass`` is diag(1, …, 1, M) and the solver factorises M
        numerically at every evaluation, which a large M with state-dependent
        entries needs (its symbolic inverse is enormous).  ``"auto"`` (default)
        is explicit when M is diagonal, constant or at most 3×3 (every example
        of the paper), mass-matrix otherwise.

    Returns
    -------
    FirstOrderSystem
        States (q, u^I); ẋ = (Φ_J u^J, M⁻¹(Q_I − h_I)), or in mass-matrix form.
    """
    _check_form(form)
    if forces is not None and quasi_forces is not None:
        raise ValueError("give either forces (ordinary coordinates) or quasi_forces, not both")
    params = tuple(basis.parameters) + tuple(p for p in parameters if p not in basis.parameters)
    inputs = tuple(inputs)
    terms = boltzmann_hamel_terms(basis, lagrangian, parameters)
    n, m = basis.n, basis.m
    if forces is not None:
        F = sp.Matrix(list(forces))
        if F.shape != (n, 1):
            raise ShapeError(f"forces must have n = {n} entries (one per coordinate); got {F.shape[0]}")
        basis.check_symbols("The forces", F, basis.qdot, parameters, inputs)
        Qall = basis.Phi.T * basis.constrain(basis.to_quasi(F))
        Q = sp.Matrix([Qall[I] for I in basis.free])
    elif quasi_forces is not None:
        Qg = sp.Matrix(list(quasi_forces))
        if Qg.shape[0] not in (n, n - m):
            raise ShapeError(f"quasi_forces must have n−m = {n - m} or n = {n} entries; got {Qg.shape[0]}")
        basis.check_symbols("The quasi-forces", Qg, basis.u, parameters, inputs)
        Q = Qg[m:, :] if Qg.shape[0] == n and m else Qg
        Q = basis.constrain(Q)
    else:
        Q = sp.zeros(n - m, 1)
    states = tuple(basis.q) + tuple(basis.u_free)
    explicit = form == "explicit" or (form == "auto" and explicit_is_cheap(terms.M, states))
    mass = None
    if explicit:
        acc = terms.M.LUsolve(Q - terms.h) if n - m else sp.zeros(0, 1)
        rhs = list(basis.kinematics) + [basis.tidy(e) for e in acc]
    else:
        rhs = list(basis.kinematics) + [basis.tidy(e) for e in Q - terms.h]
        mass = sp.diag(sp.eye(n), terms.M)
    return FirstOrderSystem(
        states=states,
        mass=mass,
        rhs=sp.Matrix(rhs),
        parameters=params,
        inputs=inputs,
        name="Boltzmann-Hamel equations (eqs. 5-6)",
        coordinates=tuple(basis.q),
        formulation="boltzmann-hamel",
        count_formula="2n-m",
        basis=basis,
    )
