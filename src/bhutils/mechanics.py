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

from .basis import QuasiBasis, identically_singular
from .errors import ShapeError, SingularError
from .system import FirstOrderSystem

__all__ = [
    "BHTerms",
    "boltzmann_hamel_terms",
    "quasi_forces",
    "boltzmann_hamel",
    "quasi_lagrangian",
    "constrained_lagrangian",
]


def quasi_lagrangian(basis: QuasiBasis, lagrangian) -> sp.Expr:
    """𝓛(q, u) = L(q, q̇(q, u)), the unconstrained Lagrangian in quasi-velocities (§3)."""
    return basis.simplify(sp.expand(basis.to_quasi(lagrangian)))


def constrained_lagrangian(basis: QuasiBasis, lagrangian) -> sp.Expr:
    """𝓛 with u^σ = 0 substituted: the constrained Lagrangian in the free quasi-velocities."""
    return basis.simplify(basis.constrain(quasi_lagrangian(basis, lagrangian)))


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

    Raises
    ------
    SingularError
        If the Lagrangian is not regular in the free quasi-velocities (det M ≡ 0).
    """
    L = _check_lagrangian(basis, lagrangian, parameters)
    m, n = basis.m, basis.n
    Lq = quasi_lagrangian(basis, L)
    p = [sp.diff(Lq, ui) for ui in basis.u]
    dL_dtheta = basis.d_dtheta(Lq)
    gamma = basis.gamma
    qdot = basis.kinematics
    uf = basis.u_free
    rows_M, rows_h = [], []
    for I in basis.free:
        # d/dt ∂𝓛/∂u^I = ∂p_I/∂q q̇ + ∂p_I/∂u^J a^J; u̇^σ = 0 along admissible motions.
        transport = sum(sp.diff(p[I], c) * qd for c, qd in zip(basis.q, qdot))
        hamel = sum(p[j] * gamma[j, K, I] * basis.u[K] for j in range(n) for K in basis.free)
        h = basis.constrain(transport - dL_dtheta[I] - hamel)
        rows_h.append(basis.simplify(h))
        rows_M.append([basis.simplify(basis.constrain(sp.diff(p[I], basis.u[J]))) for J in basis.free])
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
    return sp.Matrix([basis.simplify(e) for e in terms.M * sp.Matrix(terms.a) + terms.h])


def boltzmann_hamel(
    basis: QuasiBasis,
    lagrangian,
    forces: Sequence | None = None,
    *,
    quasi_forces: Sequence | None = None,
    parameters: Sequence[sp.Symbol] = (),
    inputs: Sequence[sp.Symbol] = (),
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

    Returns
    -------
    FirstOrderSystem
        States (q, u^I); ẋ = (Φ_J u^J, M⁻¹(Q_I − h_I)).
    """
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
    acc = terms.M.LUsolve(Q - terms.h) if n - m else sp.zeros(0, 1)
    rhs = list(basis.kinematics) + [basis.simplify(e) for e in acc]
    return FirstOrderSystem(
        states=tuple(basis.q) + tuple(basis.u_free),
        rhs=sp.Matrix(rhs),
        parameters=params,
        inputs=inputs,
        name="Boltzmann-Hamel equations (eqs. 5-6)",
        coordinates=tuple(basis.q),
        formulation="boltzmann-hamel",
        count_formula="2n-m",
        basis=basis,
    )
