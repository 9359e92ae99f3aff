"""bhutils.sweep: continuation along a family, branch switches, folds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bhutils import dynamic_optimal_control, examples, kinematic_optimal_control, sweep
from bhutils.attitude import axis_angle, axis_angle_matrix, euler_angles, euler_matrix
from bhutils.errors import BHError


def test_heisenberg_family_is_pi_a_over_t():
    E = examples.heisenberg()
    S = kinematic_optimal_control(E.basis, E.cost)
    z = E.basis.q[2]
    a = np.linspace(0.5, 2.0, 6)
    fam = sweep(S, lambda v: {"T": 1.0, "start": E.start, "end": {**E.end, z: v}}, a)
    assert np.allclose(fam.best_cost, math.pi * a, rtol=1e-8)
    assert not fam.folds and not fam.switches and fam.solves == len(a)  # one solve per member: continuation


def test_the_sphere_switches_branch_where_the_short_and_long_way_exchange():
    """Rotating by α about a fixed axis: 6α² the short way, 6(2π − α)² the long way; they cross at α = π."""
    E = examples.rigid_body(inertia=(1, 1, 1))
    S = dynamic_optimal_control(E.basis, E.lagrangian, E.cost)
    _, axis = axis_angle(euler_matrix(math.pi, -math.pi / 4, math.pi / 5))
    ps, th, ph = E.basis.q

    def member(alpha):
        e = euler_angles(axis_angle_matrix(alpha, axis))
        return {"T": 1.0, "start": E.start, "end": {**E.end, ps: e[0], th: e[1], ph: e[2]}}

    alphas = np.array([2.95, 3.1, 3.3])
    fam = sweep(S, member, alphas)
    exact = np.minimum(6 * alphas**2, 6 * (2 * math.pi - alphas) ** 2)
    assert np.allclose(fam.best_cost, exact, rtol=1e-7)
    assert len(fam.switches) == 1 and fam.switches[0][0] == pytest.approx(3.3)
    short, long_ = sorted(fam.branches, key=lambda b: b.costs[0])[:2]
    assert np.allclose(short.costs, 6 * alphas**2, rtol=1e-7)
    assert np.allclose(long_.costs, 6 * (2 * math.pi - alphas) ** 2, rtol=1e-7)


def test_a_branch_that_reaches_a_chart_singularity_ends_there():
    """The falling disc's tilt θ → 0 is a singularity of its chart (Ψ is singular): the branch ends before it."""
    E = examples.falling_disc()
    S = kinematic_optimal_control(E.basis, E.cost)
    th = E.basis.q[1]
    fam = sweep(S, lambda v: {"T": 1.0, "start": E.start, "end": {**E.end, th: v}, "parameters": E.values},
                [math.pi / 2, 1.2, 0.0], max_halvings=1)
    (b,) = fam.branches
    assert b.values == [math.pi / 2, 1.2] and b.ended and "Singular" in b.ended
    assert fam.folds and fam.folds[0][0] <= 1.2


def test_bad_families_are_refused():
    E = examples.heisenberg()
    S = kinematic_optimal_control(E.basis, E.cost)
    with pytest.raises(BHError, match="dict with 'T'"):
        sweep(S, lambda v: (1.0, E.start, E.end), [1.0])
    with pytest.raises(BHError, match="finite"):
        sweep(S, lambda v: {"T": 1.0, "start": E.start, "end": E.end}, [1.0, float("nan")])
