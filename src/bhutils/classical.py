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

import sympy as sp

from .basis import QuasiBasis, identically_singular
from .errors import ShapeError, SingularError
from .system import FirstOrderSystem

__all__ = ["lagrange_dalembert"]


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
    q, qd = sp.Matrix(basis.q), sp.Matrix(basis.qdot)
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
        info={"n": n, "m": m, "formulation": "lagrange-multipliers", "count_formula": "2n+m"},
    )
