"""Issue 12, item 3: a dynamic optimal-control problem of robot scale, indirect against direct.

The planar k-link arm (``examples.planar_arm``) is solved by Theorem 2 in its mass-matrix
form (the form every arm with k ≥ 4 links takes: the snap equations stay implicit and the
solver factorises the mass matrix numerically) with the default ``bhutils.solve``, and its
cost is compared with the direct LG collocation of the *original* problem, which never uses
the theorem.  The 6-link arm is the benchmark's (``benchmarks/scaling.py``); the test uses
4 links, the smallest arm in mass-matrix form, to stay fast.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("casadi")

from bhutils import compile_problem, examples, solve  # noqa: E402
from bhutils.direct import solve_direct  # noqa: E402
from bhutils.optimal import dynamic_optimal_control  # noqa: E402

K_LINKS = 4


@pytest.fixture(scope="module")
def arm():
    ex = examples.planar_arm(K_LINKS)
    S = dynamic_optimal_control(ex.basis, ex.lagrangian, ex.cost)
    return ex, S


def test_the_arm_is_a_mass_matrix_system_with_at_least_six_coordinates_of_state(arm):
    _, S = arm
    assert S.mass is not None  # the implicit (descriptor) form: no symbolic inverse of the mass matrix
    assert S.size == 4 * K_LINKS and S.size >= 6


def test_mass_matrix_jacobian_matches_finite_differences(arm):
    # The kernels use ∂f/∂x from the implicit function theorem (bvp.model): check it independently.
    _, S = arm
    model = compile_problem(S).model
    rng = np.random.default_rng(5)
    x = 0.4 * rng.standard_normal(model.n)
    p = np.zeros(model.p.shape[0])
    J = np.array(model.FJ(x, p)[1])
    eps = 1e-6
    f = lambda y: np.array(model.Faug(y, p)).ravel()[: model.n]  # noqa: E731
    Jfd = np.column_stack([(f(x + eps * e) - f(x - eps * e)) / (2 * eps) for e in np.eye(model.n)])
    assert np.max(np.abs(J - Jfd)) <= 1e-6 * max(1.0, np.max(np.abs(J)))


def test_indirect_cost_equals_direct_cost(arm):
    ex, S = arm
    sol = solve(S, ex.T, ex.start, ex.end)
    assert sol.converged and sol.status == 0
    assert all(c.ok for c in sol.checks)
    direct = solve_direct(ex, intervals=16, guess=sol)  # the same extremal: the arm has several minima
    assert direct.converged
    assert abs(sol.cost - direct.cost) <= 1e-6 * abs(direct.cost)
    # and the direct method from its own default guess finds no cheaper motion
    own = solve_direct(ex, intervals=16, raise_on_failure=False)
    if own.converged:
        assert own.cost >= sol.cost * (1 - 1e-6)
