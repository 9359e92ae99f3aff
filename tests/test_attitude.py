"""Tests of bhutils.attitude: rotation helpers, and the rigid body's reorientation solved on SO(3).

The SO(3) solve never uses Euler angles, so its agreement with the cheapest
Euler-angle representative of the end attitude (solved by bhutils.direct in
the chart) and with the sphere's closed-form eigen-axis rotation is evidence.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from scipy.spatial.transform import Rotation

pytest.importorskip("casadi")

from bhutils import BHError, ConvergenceError, ShapeError, examples  # noqa: E402
from bhutils.attitude import (  # noqa: E402
    OMEGA,
    QUATERNION,
    axis_angle,
    axis_angle_matrix,
    check_rotation,
    euler_matrix,
    matrix_to_quaternion,
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_to_matrix,
    solve_attitude_direct,
)
from bhutils.direct import solve_direct  # noqa: E402

PAPER_END = (math.pi, -math.pi / 4, math.pi / 5)
R1 = euler_matrix(*PAPER_END)


def random_rotations(k, seed=0):
    return Rotation.random(k, random_state=seed).as_matrix()


def near_pi_rotations():
    """Rotations by π and by π − ε about assorted axes, where axis extraction from R − Rᵀ fails."""
    out = []
    for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 2, 3], [-0.3, 0.1, 0.9]):
        for eps in (0.0, 1e-12, 1e-8, 1e-4):
            out.append((math.pi - eps, np.asarray(axis, float) / np.linalg.norm(axis)))
    return out


# ----------------------------------------------------------------------------- helpers
def test_euler_matrix_is_type_one_zyx_and_matches_scipy():
    rng = np.random.default_rng(1)
    for angles in rng.uniform(-3, 3, (20, 3)):
        expected = Rotation.from_euler("ZYX", angles).as_matrix()  # intrinsic z, then y, then x
        assert np.allclose(euler_matrix(*angles), expected, atol=1e-14)


@pytest.fixture(scope="module")
def rigid123():
    return examples.rigid_body(inertia=(1, 2, 3))


def test_euler_angle_rates_give_the_papers_body_angular_velocity(rigid123):
    # (RᵀṘ)^∨ by central differences equals Ψ(q) q̇ with bhutils' rigid-body Ψ (rows ω_x, ω_y, ω_z).
    B = rigid123.basis
    Psi = sp.lambdify(B.q, B.Psi, "numpy")
    rng = np.random.default_rng(2)
    for _ in range(5):
        q, qd = rng.uniform(-1.2, 1.2, 3), rng.uniform(-1, 1, 3)
        h = 1e-6
        Rdot = (euler_matrix(*(q + h * qd)) - euler_matrix(*(q - h * qd))) / (2 * h)
        W = euler_matrix(*q).T @ Rdot
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        assert np.allclose(W, -W.T, atol=1e-8)
        assert np.allclose(omega, np.asarray(Psi(*q), float) @ qd, atol=1e-8)


def test_quaternion_matrix_round_trip_and_scipy():
    for R in list(random_rotations(30)) + [axis_angle_matrix(a, n) for a, n in near_pi_rotations()]:
        q = matrix_to_quaternion(R)
        assert abs(np.linalg.norm(q) - 1) < 1e-14 and q[0] >= 0
        assert np.allclose(quaternion_to_matrix(q), R, atol=1e-12)
        assert np.allclose(quaternion_to_matrix(-q), R, atol=1e-12)
        x, y, z, w = Rotation.from_matrix(R).as_quat()  # scipy: scalar last
        ref = np.array([w, x, y, z])
        assert min(np.linalg.norm(q - ref), np.linalg.norm(q + ref)) < 1e-10


def test_quaternion_product_and_conjugate_are_matrix_product_and_transpose():
    Rs = random_rotations(10, seed=3)
    for A, B in zip(Rs[:5], Rs[5:]):
        p, q = matrix_to_quaternion(A), matrix_to_quaternion(B)
        assert np.allclose(quaternion_to_matrix(quaternion_multiply(p, q)), A @ B, atol=1e-12)
        assert np.allclose(quaternion_to_matrix(quaternion_conjugate(p)), A.T, atol=1e-12)
        assert np.allclose(quaternion_multiply(p, quaternion_conjugate(p)), [1, 0, 0, 0], atol=1e-14)


def test_axis_angle_against_scipy_and_rodrigues_including_near_pi():
    for R in random_rotations(30, seed=4):
        a, n = axis_angle(R)
        rv = Rotation.from_matrix(R).as_rotvec()
        assert abs(a - np.linalg.norm(rv)) < 1e-12
        assert np.allclose(a * n, rv, atol=1e-10)
    for angle, axis in near_pi_rotations():
        a, n = axis_angle(axis_angle_matrix(angle, axis))
        assert abs(a - angle) < 1e-12
        assert abs(np.linalg.norm(n) - 1) < 1e-14
        assert np.allclose(axis_angle_matrix(a, n), axis_angle_matrix(angle, axis), atol=1e-12)
        if angle < math.pi:  # below π the axis is unique, with its sign
            assert np.allclose(n, axis, atol=1e-10)
    assert axis_angle(np.eye(3))[0] == 0.0


def test_axis_angle_near_pi_is_accurate_where_the_skew_part_is_not():
    angle, axis = math.pi - 1e-9, np.array([0.0, 0.6, 0.8])
    a, n = axis_angle(axis_angle_matrix(angle, axis))
    assert abs(a - angle) < 1e-12 and np.allclose(n, axis, atol=1e-12)


def test_the_papers_end_attitude_is_one_rotation_by_alpha():
    alpha, n = axis_angle(R1)
    assert abs(alpha - 2.904527) < 1e-6
    assert abs(6 * alpha**2 - 50.6176) < 1e-4 and abs(6 * (2 * math.pi - alpha) ** 2 - 68.4920) < 1e-4
    # ψ(1) = π and ψ(1) = −π are the same attitude
    assert np.allclose(euler_matrix(-math.pi, *PAPER_END[1:]), R1, atol=1e-14)


def test_check_rotation_rejects_what_is_not_a_rotation():
    with pytest.raises(BHError, match="reflection"):
        check_rotation(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(BHError, match="not a rotation"):
        check_rotation(np.eye(3) * 1.01)
    with pytest.raises(ShapeError):
        check_rotation(np.eye(2))
    with pytest.raises(BHError):
        check_rotation([[np.nan, 0, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(BHError):
        quaternion_to_matrix([0, 0, 0, 0])


# ----------------------------------------------------------------------------- the SO(3) solve
@pytest.fixture(scope="module")
def sphere():
    return solve_attitude_direct((1, 1, 1), 1.0, np.eye(3), R1, starts=4)


@pytest.fixture(scope="module")
def body123():
    return solve_attitude_direct((1, 2, 3), 1.0, np.eye(3), R1, starts=4, intervals=12)


def test_sphere_minimum_is_six_alpha_squared(sphere):
    alpha = axis_angle(R1)[0]
    assert sphere.converged
    assert abs(sphere.cost - 6 * alpha**2) <= 1e-6 * 6 * alpha**2
    assert sphere.info["end_residual"] <= 1e-8 and sphere.info["norm_residual"] <= 1e-8
    assert sphere.states == tuple(QUATERNION) + tuple(OMEGA)


def test_sphere_moves_by_the_eigen_axis_rotation(sphere):
    # θ(t) = α(3t² − 2t³) about the fixed axis n of R1: q(t) = ±exp(½θ(t) n), ω = θ̇ n, M = θ̈ n.
    alpha, n = axis_angle(R1)
    sign = sphere.info["end_cover"]
    N = sphere.info["intervals"]

    def exact(t):
        th = alpha * (3 * t**2 - 2 * t**3)
        return (np.column_stack([np.cos(th / 2), np.sin(th / 2)[:, None] * n]).T,
                np.outer(n, alpha * (6 * t - 6 * t**2)))

    # at the interval ends (the Gauss method's steps, superconvergent) and between them
    for t, tol in ((np.linspace(0.0, 1.0, N + 1), 1e-8), (np.linspace(0.0, 1.0, 101), 1e-5)):
        q_exact, omega_exact = exact(t)
        x = sphere.sol(t)
        assert np.max(np.abs(sign * x[:4] - q_exact)) < tol
        assert np.max(np.abs(x[4:] - omega_exact)) < 10 * tol  # ω does not depend on the cover
    M = np.array([sphere.controls[c] for c in ("M_x", "M_y", "M_z")])
    tm = sphere.t
    assert np.max(np.abs(M - np.outer(n, alpha * (6 - 12 * tm)))) < 1e-3 * alpha * 6


def test_long_way_start_ends_higher_and_the_cheapest_is_returned(sphere):
    alpha = axis_angle(R1)[0]
    costs = np.array(sphere.info["start_costs"])
    assert np.all(np.isfinite(costs))
    # start 1 turns the long way round: it converges to the chart-literal cost 6(2π − α)², not to 6α²
    assert abs(costs[1] - 6 * (2 * math.pi - alpha) ** 2) < 1e-6 * costs[1]
    assert costs[1] > 1.3 * costs[0]
    assert abs(sphere.cost - costs.min()) < 1e-7 * sphere.cost
    # two distinct minima, the short and the long way round, the cheapest first
    assert [round(e["cost"], 3) for e in sphere.extremals] == [round(costs[0], 3), round(costs[1], 3)]
    assert sphere.info["best_start"] == 0


def test_body_123_minimum_is_the_cheapest_euler_representative(body123, rigid123):
    assert body123.converged
    assert abs(body123.cost - 247.1696) < 5e-5
    assert body123.cost < 274.7537
    # the chart: the same attitude written with ψ(1) = π and with ψ(1) = −π, each solved by bhutils.direct
    E = rigid123
    psi = E.basis.q[0]
    chart = []
    for end_psi, N in ((math.pi, 32), (-math.pi, 64)):  # the short way θ nears −π/2: a finer grid
        end = dict(E.end)
        end[psi] = end_psi
        chart.append(solve_direct(E, end=end, intervals=N, details=False).cost)
    assert abs(chart[0] - 274.7537) < 5e-5 and abs(chart[1] - 247.1696) < 5e-5
    assert abs(body123.cost - min(chart)) < 1e-8 * body123.cost
    assert max(body123.info["start_costs"]) > body123.cost + 20  # some start went the long way


def test_rest_to_rest_boundary_values_hold(body123):
    x = body123.x
    assert np.allclose(x[:, 0], [1, 0, 0, 0, 0, 0, 0], atol=1e-12)
    assert np.allclose(x[4:, -1], 0, atol=1e-12)
    q1 = matrix_to_quaternion(R1)
    assert min(np.linalg.norm(x[:4, -1] - q1), np.linalg.norm(x[:4, -1] + q1)) < 1e-8


def test_bad_input_is_rejected():
    reflection = np.diag([1.0, -1.0, 1.0])
    with pytest.raises(BHError, match="rotation"):
        solve_attitude_direct((1, 1, 1), 1.0, np.eye(3), reflection)
    with pytest.raises(BHError, match="positive"):
        solve_attitude_direct((1, -2, 3), 1.0, np.eye(3), R1)
    with pytest.raises(BHError, match="positive"):
        solve_attitude_direct((1, 1, 1), 0.0, np.eye(3), R1)
    with pytest.raises(ShapeError):
        solve_attitude_direct((1, 1), 1.0, np.eye(3), R1)
    with pytest.raises(ShapeError):
        solve_attitude_direct((1, 1, 1), 1.0, np.eye(3), R1, omega1=(0, 0))
    with pytest.raises(BHError, match="starts"):
        solve_attitude_direct((1, 1, 1), 1.0, np.eye(3), R1, starts=0)


def test_unsettled_grid_raises_with_the_attempt():
    with pytest.raises(ConvergenceError, match="settle") as info:
        solve_attitude_direct((1, 1, 1), 1.0, np.eye(3), R1, starts=1, intervals=4, max_intervals=4)
    attempt = info.value.solution
    assert attempt is not None and not attempt.converged
    assert np.isnan(attempt.cost)  # not a result: the value of the attempt is kept apart
    assert abs(attempt.attempt_cost - 6 * axis_angle(R1)[0] ** 2) < 1e-3 * attempt.attempt_cost


def test_no_converged_start_raises():
    with pytest.raises(ConvergenceError, match="no start"):
        solve_attitude_direct((1, 2, 3), 1.0, np.eye(3), R1, starts=1, max_iter=1)


def test_default_solve_searches_the_representatives_and_records_them():
    """solve() on the declared Euler chart: the short way (6α²), the literal end point's cost (6(2π − α)²),
    and the images behind θ = ±π/2 (det Ψ = −cos θ changes sign) skipped with that reason."""
    from bhutils import dynamic_optimal_control, solve

    E = examples.rigid_body(inertia=(1, 1, 1))
    S = dynamic_optimal_control(E.basis, E.lagrangian, E.cost)
    sol = solve(S, E.T, E.start, E.end)
    alpha, _ = axis_angle(R1)
    rep = sol.representative
    assert not rep["is_literal"] and abs(sol.cost - 6 * alpha**2) < 1e-8 * sol.cost
    assert abs(rep["literal_cost"] - 6 * (2 * math.pi - alpha) ** 2) < 1e-8 * rep["literal_cost"]
    ps, th, ph = E.basis.q
    assert rep["end"][ps] == pytest.approx(-math.pi) and rep["end"][th] == pytest.approx(-math.pi / 4)
    behind = [c for c in rep["candidates"] if abs(c["end"]["theta"]) > math.pi / 2]
    assert behind and all(c["cost"] is None and "chart singularity" in c["note"] for c in behind)
    literal = solve(S, E.T, E.start, E.end, representatives=False)
    assert literal.representative is None and abs(literal.cost - rep["literal_cost"]) < 1e-9 * literal.cost
