"""Motions that press against the chart's edge, det Ψ = 0 or a pole of Ψ or Φ (issue 11).

The falling disc's Ψ has det Ψ = sin θ (up to sign): at θ = 0 or π the disc lies
flat, φ̇ = u/sin θ has no limit and the necessary conditions written in these
coordinates break down.  To some end points a collocation finds motions that
cross θ = π *between* its collocation points, cheaper than every extremal inside
the chart: the dynamics q̇ = Φ u do not allow them.  The tests pin that the
direct method can be kept inside the chart, that the default indirect solve
says so when cheaper motions press against the edge, and the sparse Newton step
that makes the failing seeds of such problems cheap.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from bhutils import examples as E
from bhutils.bvp import newton, solve
from bhutils.bvp.seeding import on_boundary
from bhutils.direct import CHART_MARGIN, collocation_starts, direct_problem
from bhutils.optimal import kinematic_optimal_control
from bhutils.solution import FLAGS

# A draw of benchmarks/robustness.py (falling disc, seed 2026, draw 1).
END = {"phi": -0.6444713278639167, "theta": 1.9128690995149746, "psi": 1.7086820395299496,
       "x": -1.1131236074045248, "y": -0.08403728780474062}


@pytest.fixture(scope="module")
def disc():
    ex = E.falling_disc()
    S = kinematic_optimal_control(ex.basis, ex.cost)
    end = {**ex.end, **{c: END[str(c)] for c in ex.basis.q}}
    return ex, S, end


def _theta(sol, T):
    t = np.linspace(0.0, T, 801)
    return np.asarray(sol.sol(t))[[str(s) for s in sol.states].index("theta")]


def test_an_unconstrained_collocation_crosses_the_singularity_and_chart_true_keeps_it_inside(disc):
    ex, S, end = disc
    prob = direct_problem(S)
    assert sp.simplify(ex.basis.det_Psi ** 2 - sp.sin(ex.basis.q[1]) ** 2) == 0
    free = collocation_starts(prob, ex.T, ex.start, end, parameters=ex.values, intervals=16, tol=1e-8,
                              starts=2, seed=0)
    kept = collocation_starts(prob, ex.T, ex.start, end, parameters=ex.values, intervals=16, tol=1e-8,
                              starts=2, seed=0, chart=True)
    th_free = _theta(free[1], ex.T)
    assert th_free.max() > np.pi  # the disc "passes through flat" between collocation points
    assert free[1].info["chart_slack"] is None  # no chart constraint was imposed
    for sol in kept:
        th = _theta(sol, ex.T)
        assert np.sin(th[::20]).min() > 0  # the disc never lies flat (sampled at the LG-grid scale)
        assert sol.info["chart_slack"] >= 1 - 1e-6
    # The second start is pressed against the margin: its cost is below every interior extremal.
    assert on_boundary(kept[1]) and not on_boundary(kept[0])
    assert kept[1].attempt_cost < kept[0].attempt_cost
    assert CHART_MARGIN == pytest.approx(1e-2)


def test_the_default_flags_cheaper_motions_at_the_singularity(disc):
    ex, S, end = disc
    with pytest.warns(UserWarning, match="cheaper-at-singularity"):
        sol = solve(S, ex.T, ex.start, end, parameters=ex.values)
    assert sol.converged
    assert "cheaper-at-singularity" in sol.flags and "cheaper-at-singularity" in FLAGS
    edge = [c for c in sol.info["cheaper_seeds"] if c["where"] == "chart's edge"]
    assert edge and all(c["cost"] < sol.cost for c in edge)
    # The extremal returned stays inside the chart.
    th = np.asarray(sol.x)[list(sol.states).index(ex.basis.q[1])]
    assert np.sin(th).min() > 0.1


def test_the_sparse_newton_step_equals_the_dense_one():
    rng = np.random.default_rng(5)
    n, M = 6, 40
    S, E_ = np.arange(3), np.arange(3, 6)
    Jseg = rng.standard_normal((n, n * M))
    J = newton.assemble_jacobian(Jseg, n, M, S, E_)
    Jsp = newton.sparse_jacobian(Jseg, n, M, S, E_)
    assert np.array_equal(Jsp.toarray(), J)
    r = rng.standard_normal(J.shape[0])
    delta, rank, unexplained = newton._full_step(J, r, np.zeros((n, M)), Jsp)
    assert rank == n * M and unexplained < 1e-10
    assert np.allclose(delta, np.linalg.solve(J, -r), rtol=1e-9, atol=1e-12)
    # A singular J falls back to the rank-revealing least-squares step.
    Jsing = J.copy()
    Jsing[:, 0] = 0.0
    from scipy.sparse import csc_matrix

    d2, rank2, _ = newton._full_step(Jsing, r, np.zeros((n, M)), csc_matrix(Jsing))
    assert rank2 < n * M and np.all(np.isfinite(d2))


def test_the_chart_edges_are_det_psi_and_the_poles_of_psi_and_phi():
    from bhutils.direct import chart_edges

    car, body, heis = E.car(), E.rigid_body(inertia=(1, 2, 3)), E.heisenberg()
    phi, theta = car.basis.q[3], body.basis.q[1]
    assert chart_edges(car.basis) == [sp.cos(phi)]  # det Ψ = 1, but θ̇ = tan φ v
    assert [sp.simplify(f**2 - sp.cos(theta) ** 2) for f in chart_edges(body.basis)] == [0]
    assert chart_edges(heis.basis) == []  # constant det Ψ, polynomial Ψ and Φ: no edge
