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


def test_edge_probes_start_on_the_margin_and_find_the_edge_motion():
    """The probes' paths pass through points where an edge function equals the chart's margin."""
    from bhutils.direct import _edge_points, _prepare, _transcription, collocation_edge_probes

    car = E.car()
    S = kinematic_optimal_control(car.basis, car.cost)
    prob = direct_problem(S)
    end = {**car.end, **{c: CAR_END[str(c)] for c in car.basis.q}}
    _, Tf, x0, xT, values = _prepare(prob, car.T, car.start, end, None, None, None, None)
    tr = _transcription(prob, values, Tf, x0, xT, 3, 3, 1e-2, 3000, None, None, True)
    tr.set_endpoints(x0, xT)
    sign, margin = tr.chart_bounds
    points = _edge_points(prob, tr, x0, xT, np.pi)
    assert len(points) == 2  # φ to +π/2 and to −π/2, from the midpoint
    phi = list(prob.states).index(car.basis.q[3])
    for _, x in points:
        assert abs(np.cos(x[phi])) == pytest.approx(margin[0], rel=1e-3)  # interpolated between samples
        assert np.delete(x, phi) == pytest.approx(np.delete(0.5 * (x0 + xT), phi))
    probes = collocation_edge_probes(prob, car.T, car.start, end, intervals=12, tol=1e-8)
    assert [w for w, _ in probes] == [w for w, _ in points]
    # One probe's collocation stays on the edge, and it is cheaper than any extremal inside.
    pressed = [s for _, s in probes if s is not None and on_boundary(s)]
    assert pressed and min(s.attempt_cost for s in pressed) < 4.7
    heis = E.heisenberg()
    assert collocation_edge_probes(kinematic_optimal_control(heis.basis, heis.cost), heis.T, heis.start,
                                   heis.end) == []


# A draw of benchmarks/robustness.py (car, seed 2026, draw 8): none of the three random starts of the seeding
# multistart of that time came near φ = π/2, where the cheapest motion turns (of today's six, start 4 does).
CAR_END = {"x": 0.05894588461736139, "y": -0.5839008784049895, "theta": 0.8429049848850552,
           "phi": 0.33299552959090506}


def test_the_edge_probes_flag_a_cheaper_motion_that_the_multistart_missed():
    car = E.car()
    S = kinematic_optimal_control(car.basis, car.cost)
    end = {**car.end, **{c: CAR_END[str(c)] for c in car.basis.q}}
    for starts, first in ((3, "edge probe"), (None, "collocation 4")):
        with pytest.warns(UserWarning, match="cheaper-at-singularity"):
            sol = solve(S, car.T, car.start, end, starts=starts)
        assert sol.converged and "cheaper-at-singularity" in sol.flags
        edge = [c for c in sol.info["cheaper_seeds"] if c["where"] == "chart's edge"]
        assert any(c["seed"].startswith(first) and c["cost"] < sol.cost for c in edge)
        assert "edge probe" in sol.info["seeding"]


def test_edge_evidence_survives_a_stage_that_replaces_the_solution():
    """The rescue, the cross-check and the representatives keep the seeds' edge minima."""
    from types import SimpleNamespace

    from bhutils.bvp.search import flag_cheaper_edge

    def sol(cost, converged=True, minima=()):
        return SimpleNamespace(converged=converged, cost=cost, flags=[],
                               info={"edge_minima": [{"seed": f"s{c}", "cost": c} for c in minima]})

    failed = sol(float("nan"), converged=False, minima=(4.7, 9.0))
    second = sol(7.9)
    flag_cheaper_edge(second, failed)
    assert second.flags == ["cheaper-at-singularity"]
    assert second.info["cheaper_seeds"] == [{"seed": "s4.7", "cost": 4.7, "where": "chart's edge"}]
    assert len(second.info["edge_minima"]) == 2
    same = sol(4.7)
    flag_cheaper_edge(same, failed)  # equal cost (within 1e-6) is no evidence
    assert same.flags == [] and "cheaper_seeds" not in same.info
    unconverged = sol(7.9, converged=False)
    flag_cheaper_edge(unconverged, failed)
    assert unconverged.flags == []


def test_a_collocation_that_passes_through_the_edge_between_its_points_is_no_evidence():
    """On 12 intervals a plate–ball collocation slips through gimbal lock (cos θ = 0) between its LG
    points, where chart=True does not look, and costs half of every motion that stays inside; as the
    grid is refined its cost rises past the interior minimum.  It must not flag the minimum."""
    import warnings

    ball = E.plate_ball(end=(1, 0.5, 0.3, 0.2, -0.1))
    S = kinematic_optimal_control(ball.basis, ball.cost)
    from bhutils.direct import collocation_edge_probes

    probes = dict(collocation_edge_probes(S, ball.T, ball.start, ball.end, intervals=12, tol=1e-8))
    through = [s for s in probes.values() if s is not None and s.info["chart_crossed"]]
    assert through and min(s.attempt_cost for s in through) < 9.0  # far below the minimum, 14.3646
    fine = dict(collocation_edge_probes(S, ball.T, ball.start, ball.end, intervals=32, tol=1e-8))
    assert all(s is not None and not s.info["chart_crossed"] for s in fine.values())
    # An end point of benchmarks/solve_times.py (plate_ball, moved end point 3): a multistart seed's 4× finer
    # collocation slips through too.  Before the crossing check the default warned cheaper-at-singularity.
    start = dict(zip(ball.basis.q, [0.007537869222837602, -0.004443143040835849, -0.014596139799103552,
                                    0.00885953360776327, 0.001014172899029036]))
    end = dict(zip(ball.basis.q, [0.9924096750223582, 0.49943341435327154, 0.31557951337396, 0.21736174063825,
                                  -0.1056881921316372]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no SolutionWarning
        sol = solve(S, ball.T, start, end)
    assert sol.converged and "cheaper-at-singularity" not in sol.flags
    assert abs(sol.cost - 13.688358561016699) < 1e-8 * sol.cost


def test_an_edge_seed_that_crosses_between_its_points_is_judged_on_the_fine_grid(disc):
    """A draw of benchmarks/robustness.py (falling disc, seed 2026, draw 19): the seed that presses
    against θ = π has a 4× finer collocation that slips through the edge between its points; on 32
    intervals it stays on the chart's side and is still cheaper than the extremal, so the flag stands."""
    ex, S, _ = disc
    end = {**ex.end, **{c: v for c, v in zip(ex.basis.q, (1.070114622433279, 1.8578064278091801,
                                                           -0.5016309069483391, 1.286186096669376,
                                                           -0.18744367336758705))}}
    with pytest.warns(UserWarning, match="cheaper-at-singularity"):
        sol = solve(S, ex.T, ex.start, end, parameters=ex.values)
    assert sol.converged and "cheaper-at-singularity" in sol.flags
    edge = [c for c in sol.info["cheaper_seeds"] if c["where"] == "chart's edge"]
    assert edge and all(c["seed"].endswith("(32 intervals)") and c["cost"] < sol.cost for c in edge)
    assert sol.info["edge_minima"] == [{"seed": c["seed"], "cost": c["cost"]} for c in edge]
