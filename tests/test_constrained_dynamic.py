"""A constrained dynamic problem whose multipliers move, and the invariance under mixing the constraints.

§5.2's disc has a cost free of the coordinates, so ∂C/∂θ^σ = 0 and its μ_σ
are constant: the μ̇ equation (14) is never exercised.  Here the cost also
penalises the distance from the origin,

    g = ½(Q₃² + Q₄²) + ½k(x² + y²),

so μ̇_σ = ∂C/∂θ^σ = k(x, y) ≠ 0 (the no-slip directions X_σ = ∂_x, ∂_y carry no
Hamel terms).  Theorem 2's solution is checked against the direct method
(IPOPT on the original problem, no necessary conditions) and, symbolically,
against the Euler–Poisson and Pontryagin forms.

Invariance: replacing the constraint rows a^σ by A(q)a^σ (A invertible)
changes neither the constraint distribution nor the free quasi-velocities, so
it must leave the extremals (q(t), u^I(t)) and the cost unchanged, while the
multipliers transform as the rows do: μ_σ u^σ = μ'_τ u'^τ with u' = A u^σ gives
μ = Aᵀμ', i.e. μ' = A⁻ᵀμ.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from bhutils import QuasiBasis, examples, solve
from bhutils.classical import FormMap, euler_poisson_map, pmp_theorem2_map
from bhutils.direct import solve_direct
from bhutils.optimal import dynamic_optimal_control

from test_basis import is_zero

K = 20  # weight of the distance penalty


def disc_problem():
    E = examples.vertical_disc(dynamic=True)
    x, y = E.basis.q[:2]
    return E, E.cost + K * (x**2 + y**2) / 2


def mixed_basis(B, A):
    """The same quasi-basis with the constraint rows replaced by A(q)·rows."""
    Psi = (sp.diag(A, sp.eye(B.n - B.m)) * B.Psi).applyfunc(sp.simplify)
    return QuasiBasis(B.q, Psi, B.m, parameters=B.parameters)


def rotation(phi):
    return sp.Matrix([[sp.cos(phi), sp.sin(phi)], [-sp.sin(phi), sp.cos(phi)]])


def test_multipliers_move_and_theorem_2_matches_the_direct_method():
    E, cost = disc_problem()
    B = E.basis
    x, y = B.q[:2]
    S = dynamic_optimal_control(B, E.lagrangian, cost)
    mu1, mu2 = B.mu
    assert S[mu1] == K * x and S[mu2] == K * y  # eq. (14): μ̇_σ = ∂C/∂θ^σ
    sol = solve(S, E.T, E.start, E.end)
    direct = solve_direct((B, E.lagrangian, cost), E.T, E.start, E.end, intervals=40)
    assert sol.converged and direct.converged
    assert abs(direct.cost - sol.cost) <= 1e-6 * sol.cost
    t = direct.t
    X = sol.sol(t)
    assert np.max(np.abs(np.array([direct[c] for c in B.q]) - X[: B.n])) < 1e-5
    for mu in B.mu:
        along = X[S.states.index(mu)]
        assert np.ptp(along) > 1.0  # μ is not constant
        # The direct method's costate estimate μ_σ = −p·Φ_σ (bhutils.direct) is Theorem 2's μ.
        assert np.max(np.abs(direct.costates[mu] - along)) < 1e-3 * np.ptp(along)


def test_coordinate_dependent_cost_in_the_other_forms():
    """Euler–Poisson (4n + m) and Pontryagin (4n − 2m) are Theorem 2 for this cost too, symbolically."""
    E, cost = disc_problem()
    S = dynamic_optimal_control(E.basis, E.lagrangian, cost)
    for phi in (euler_poisson_map(S), pmp_theorem2_map(S)):
        assert all(is_zero(e) for e in phi.inverse_residual())
        assert all(is_zero(e) for e in phi.vector_field_residual())


@pytest.mark.parametrize("which", ["rotation by phi", "shear and scaling"])
def test_mixing_the_constraint_rows_is_a_change_of_multipliers(which):
    """Theorem 2 in the basis with rows A(q)a^σ is Theorem 2 in the original one under μ' = A⁻ᵀμ."""
    E, cost = disc_problem()
    B = E.basis
    x, y, th, ph = B.q
    A = rotation(ph) if which == "rotation by phi" else sp.Matrix([[1, x], [0, 2 + sp.sin(ph)]])
    B2 = mixed_basis(B, A)
    assert B2.Phi[:, B.m:] == B.Phi[:, B.m:]  # the free quasi-velocities are the same
    S = dynamic_optimal_control(B, E.lagrangian, cost)
    S2 = dynamic_optimal_control(B2, E.lagrangian, cost)
    assert S2.states == S.states and is_zero(S2.cost - S.cost)
    mu = sp.Matrix(B.mu)
    same = {s: s for s in S.states if s not in B.mu}
    forward = {**same, **dict(zip(B2.mu, A.inv().T * mu))}
    backward = {**same, **dict(zip(B.mu, A.T * sp.Matrix(B2.mu)))}
    phi = FormMap(S, S2, forward, backward)
    assert all(is_zero(e) for e in phi.inverse_residual())
    assert all(is_zero(e) for e in phi.vector_field_residual())


def test_mixing_the_constraint_rows_leaves_the_extremal_unchanged():
    """Solved from scratch in both bases: same cost, q(t), u^I(t); μ' = A(φ)⁻ᵀμ along the motion."""
    E, cost = disc_problem()
    B = E.basis
    ph = B.q[3]
    A = rotation(ph)
    S = dynamic_optimal_control(B, E.lagrangian, cost)
    S2 = dynamic_optimal_control(mixed_basis(B, A), E.lagrangian, cost)
    sol = solve(S, E.T, E.start, E.end)
    sol2 = solve(S2, E.T, E.start, E.end)
    assert sol.converged and sol2.converged
    assert abs(sol2.cost - sol.cost) <= 1e-9 * sol.cost
    t = np.linspace(0.0, E.T, 201)
    X, X2 = sol.sol(t), sol2.sol(t)
    motion = [S.states.index(s) for s in B.q + B.u_free]
    assert np.max(np.abs(X2[motion] - X[motion])) < 1e-7
    imu = [S.states.index(m) for m in B.mu]
    phi_t = X[S.states.index(ph)]
    law = sp.lambdify([ph] + list(B.mu), list(A.inv().T * sp.Matrix(B.mu)))(phi_t, *X[imu])
    assert np.max(np.abs(X2[imu] - np.array(law))) < 1e-6 * (1 + np.max(np.abs(X[imu])))
    assert np.max(np.abs(X2[imu] - X[imu])) > 1.0  # the law is not the identity here
