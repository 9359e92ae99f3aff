"""Bring your own system: each friction point a new user met, fixed or refused with the cause and next step."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from bhutils import (BHError, ConvergenceError, ShapeError, SingularError, control_basis, direct, examples,
                     dynamic_optimal_control, kinematic_optimal_control, solve)


@pytest.fixture(scope="module")
def car():
    E = examples.car()
    return E, kinematic_optimal_control(E.basis, E.cost)


def test_a_control_system_as_vector_fields_keeps_its_control_names(car):
    E, S = car
    x, y, th, ph = E.basis.q
    # The natural form: q̇ = g_v v + g_w w, two lines.
    B = control_basis([x, y, th, ph], [[sp.cos(th), 0], [sp.sin(th), 0], [sp.tan(ph), 0], [0, 1]], ["v", "w"])
    v, w = B.u_free
    assert (str(v), str(w)) == ("v", "w") and B.m == 2
    assert sp.simplify(B.Phi[:, 2:] - sp.Matrix([[sp.cos(th), 0], [sp.sin(th), 0], [sp.tan(ph), 0], [0, 1]])) == \
        sp.zeros(4, 2)
    # The constraint rows annihilate the fields and Ψ has no singularity of its own (only tan φ's).
    assert sp.simplify(B.Psi[:2, :] * B.Phi[:, 2:]) == sp.zeros(2, 2)
    assert sp.simplify(B.det_Psi * sp.cos(ph)) != 0
    sol = solve(S, E.T, E.start, E.end)
    assert sol.converged and set(sol.controls) == {"v", "w"}
    # v is the speed: ẋ = cos θ v along the solution.
    t = np.linspace(0.0, E.T, 4001)
    X = sol.sol(t)
    ix, ith, iv = (S.states.index(s) for s in (x, th, v))
    xdot = np.gradient(X[ix], t, edge_order=2)
    assert np.max(np.abs(xdot - np.cos(X[ith]) * X[iv])) < 1e-4 * (1 + np.max(np.abs(X[iv])))


def test_a_dynamic_end_point_uses_the_control_names():
    E = examples.chaplygin_sleigh()
    v, omega = E.basis.u_free
    assert (str(v), str(omega)) == ("v", "omega")
    S = dynamic_optimal_control(E.basis, E.lagrangian, E.cost)
    start = {**{str(q): 0.0 for q in E.basis.q}, "v": 0.0, "omega": 0.0}  # by name, as a user writes it
    sol = solve(S, E.T, start, E.end)
    assert sol.converged and set(sol.controls) == {"Q_v", "Q_omega"}


def test_guesses_as_users_have_them(car):
    E, S = car
    ref = solve(S, E.T, E.start, E.end)
    coords = np.array([ref.sol(np.linspace(0, E.T, 21))[i] for i in range(4)])  # the coordinates only
    dsol = direct.solve_direct(S, E.T, E.start, E.end, intervals=16)  # a Solution of another method
    for g in (coords, dsol, {"x": coords[0], "y": coords[1], "theta": coords[2], "phi": coords[3]},
              lambda t: np.array([ref.sol(t)[i] for i in range(4)]), [coords, dsol]):
        again = solve(S, E.T, E.start, E.end, guess=g)
        assert again.converged and again.cost == pytest.approx(ref.cost, rel=1e-9)
    with pytest.raises(ShapeError, match="lacks the coordinates"):
        solve(S, E.T, E.start, E.end, guess={"x": coords[0]})
    with pytest.raises(BHError, match="non-finite"):
        solve(S, E.T, E.start, E.end, guess=lambda t: np.full((4, len(t)), np.nan))


def test_a_kinematic_cost_in_ordinary_velocities_is_restricted_to_admissible_motions():
    E = examples.heisenberg()
    B = E.basis
    xd, yd, zd = B.qdot
    # ½|q̇|² mentions ż, i.e. the constrained quasi-velocity, which vanishes on admissible motions.
    S = kinematic_optimal_control(B, (xd**2 + yd**2 + zd**2) / 2)
    x, y, _ = B.q
    u2, u3 = B.u_free
    assert sp.simplify(S.cost - (u2**2 + u3**2 + (y * u2 - x * u3) ** 2) / 2) == 0
    assert solve(S, 1.0, E.start, E.end).converged


def test_psi_singular_at_an_end_point_is_refused_before_any_numerics():
    E = examples.falling_disc()
    S = kinematic_optimal_control(E.basis, E.cost)
    start = {**E.start, E.basis.q[1]: 0.0}  # θ = 0: φ and ψ turn about the same axis
    with pytest.raises(SingularError, match="singular at the start point.*theta = 0"):
        solve(S, E.T, start, E.end, parameters=E.values)


def test_an_integrable_constraint_is_recognised():
    x, y, z = sp.symbols("x y z")
    # d(xy − z) = y dx + x dy − dz: holonomic, disguised as a nonholonomic row.
    B = control_basis([x, y, z], [[1, 0], [0, 1], [y, x]], ["v_x", "v_y"])
    S = kinematic_optimal_control(B, sum(u**2 for u in B.u_free) / 2)
    # Wholly integrable: the multiplier of the constraint is not determined, so Newton's equation is
    # singular even on the leaf.  From a seed with the collocation's own estimate of the multiplier, the
    # truncated Newton step leaves it where it is and converges to the straight line on the leaf, whose cost
    # ½(x(1)² + y(1)²) is the minimum; the extremal is flagged, and its undetermined multiplier warns.
    with pytest.warns(UserWarning, match="possibly-abnormal"):
        sol = solve(S, 1.0, {x: 0, y: 0, z: 0}, {x: 1.0, y: 0.5, z: 0.5})  # xy − z = 0 at both ends
    assert sol.converged and sol.cost == pytest.approx(0.5 * (1.0**2 + 0.5**2), rel=1e-12)
    assert {"holonomic-constraint", "possibly-abnormal"} <= set(sol.flags)
    # From multipliers recovered by differentiating the seeds' coordinates it fails, and names the cause and
    # the next step (coordinates on the leaf).
    from bhutils.bvp import seeding

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(seeding, "ESTIMATED", {})
        with pytest.raises(ConvergenceError, match="not completely nonholonomic.*coordinates on the leaf"):
            solve(S, 1.0, {x: 0, y: 0, z: 0}, {x: 1.0, y: 0.5, z: 0.5})
    with pytest.raises(ConvergenceError, match="not completely nonholonomic"):
        solve(S, 1.0, {x: 0, y: 0, z: 0}, {x: 1.0, y: 0.5, z: 0.0})  # off the leaf: unreachable


def test_a_failed_solve_is_unmistakably_not_a_result(car):
    E, S = car
    with pytest.raises(ConvergenceError) as err:
        # One Newton iteration from a random smooth seed (a collocation seed is now good enough for it).
        solve(S, E.T, E.start, E.end, max_iter=1, starts=1, max_segments=16, seeding="random")
    sol = err.value.solution
    assert not sol.converged and sol.status != 0 and math.isnan(sol.cost)
    assert math.isfinite(sol.attempt_cost) or math.isnan(sol.attempt_cost)
    assert "NOT a solution" in repr(sol)
    assert "next step" in str(err.value).lower() or "pass" in str(err.value)
