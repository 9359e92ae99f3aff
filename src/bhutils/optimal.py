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
"""

from __future__ import annotations

import sympy as sp

from .basis import QuasiBasis, identically_singular
from .errors import CostError
from .system import FirstOrderSystem

__all__ = ["kinematic_cost", "kinematic_optimal_control"]


def kinematic_cost(basis: QuasiBasis, cost) -> sp.Expr:
    """Validate a kinematic cost and return it as C(q, u^I).

    A cost written in the velocities q̇ is rewritten in quasi-velocities first.
    It must then depend only on the coordinates, the declared parameters and
    the free quasi-velocities: the paper's derivation (§4.1) uses that C does
    not depend on the constrained u^σ.
    """
    C = sp.sympify(cost)
    if C.free_symbols & set(basis.qdot):
        C = basis.to_quasi(C)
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
    uf, mu, gamma = basis.u_free, basis.mu, basis.gamma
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
        # ∂C/∂u^J γ^J_{Sr} u^S + μ_τ γ^τ_{Sr} u^S, with S over the free indices only (u^σ = 0).
        total = sum(dC_du[J] * gamma[J, S, r] * basis.u[S] for J in basis.free for S in basis.free)
        total += sum(mu[t] * gamma[t, S, r] * basis.u[S] for t in basis.constrained for S in basis.free)
        return total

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
        info={"n": n, "m": m, "formulation": "kinematic-boltzmann-hamel", "count_formula": "2n",
              "multipliers": tuple(mu), "hessian": H},
    )
