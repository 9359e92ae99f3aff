"""Shooting kernels and the condensed Newton step of bhutils.bvp, against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

pytest.importorskip("casadi")

from bhutils import bvp, examples, native  # noqa: E402
from bhutils.optimal import dynamic_optimal_control, kinematic_optimal_control  # noqa: E402


@pytest.fixture(scope="module")
def disc():
    """The falling disc's Theorem 1 system (10 states, one parameter), compiled."""
    E = examples.falling_disc()
    S = kinematic_optimal_control(E.basis, E.cost)
    return bvp.compile(S, dict(E.values))


@pytest.fixture(scope="module")
def body():
    E = examples.rigid_body(inertia=(1, 2, 3))
    return bvp.compile(dynamic_optimal_control(E.basis, E.lagrangian, E.cost))


def _nodes(cp, M, seed=0):
    rng = np.random.default_rng(seed)
    return 0.3 * rng.standard_normal((cp.n, M)) + np.linspace(0.5, 1.0, cp.n)[:, None]


@pytest.mark.parametrize("which", ["disc", "body"])
def test_segments_integrate_like_solve_ivp(which, request):
    cp = request.getfixturevalue(which)
    M, K, T = 4, 6, 0.4
    V = _nodes(cp, M)
    h = T / (M * K)
    X, c, _ = cp.model.kernels(M).propagate(V, cp.p, h, K)
    f = cp.model.points.ode_rhs(cp.p)
    for j in range(M):
        ref = solve_ivp(f, (0.0, K * h), np.append(V[:, j], 0.0), method="DOP853", rtol=1e-13, atol=1e-13)
        assert np.max(np.abs(X[:, j] - ref.y[:-1, -1]) / (1 + np.abs(ref.y[:-1, -1]))) < 1e-9
        assert abs(c[j] - ref.y[-1, -1]) < 1e-9 * (1 + abs(ref.y[-1, -1]))


@pytest.mark.parametrize("which", ["disc", "body"])
def test_transition_matrix_is_the_derivative_of_the_discrete_map(which, request):
    cp = request.getfixturevalue(which)
    M, K, h = 3, 2, 0.05
    kern = cp.model.kernels(M)
    V = _nodes(cp, M, seed=2)
    X, _, P = kern.propagate(V, cp.p, h, K, jac=True)
    X0, _, _ = kern.propagate(V, cp.p, h, K)
    assert np.array_equal(X, X0)  # the state part does not depend on whether the matrix is propagated
    n, eps = cp.n, 1e-6
    for j in range(M):
        G = P[:, j * n : (j + 1) * n]
        fd = np.empty((n, n))
        for i in range(n):
            dV = np.zeros_like(V)
            dV[i, j] = eps
            fd[:, i] = (kern.propagate(V + dV, cp.p, h, K)[0][:, j] - kern.propagate(V - dV, cp.p, h, K)[0][:, j]) / (2 * eps)
        assert np.max(np.abs(G - fd)) < 1e-7 * (1 + np.max(np.abs(G)))


@pytest.mark.parametrize("k", [1, 7, 8, 9, 63, 64, 65, 130])
def test_pointwise_maps_any_number_of_points(disc, k):
    rng = np.random.default_rng(k)
    X = 0.5 + 0.2 * rng.standard_normal((disc.n, k))
    f, J = disc.model.points.pointwise("fj", X, disc.p)
    assert f.shape == (disc.n, k) and J.shape == (disc.n, disc.n * k)
    for i in sorted({0, k // 2, k - 1}):
        fi, Ji = disc.model.FJ(X[:, i], disc.p)
        assert np.allclose(f[:, i], np.array(fi).ravel(), rtol=1e-14, atol=1e-14)
        assert np.allclose(J[:, i * disc.n : (i + 1) * disc.n], np.array(Ji), rtol=1e-14, atol=1e-14)


def _random_problem(n, M, nS, seed):
    rng = np.random.default_rng(seed)
    Jseg = rng.standard_normal((n, n * M)) / np.sqrt(n) + np.tile(np.eye(n), (1, M))
    S = np.sort(rng.choice(n, nS, replace=False))
    E = np.sort(rng.choice(n, n - nS, replace=False))
    r = rng.standard_normal(nS + n * (M - 1) + len(E))
    V = rng.standard_normal((n, M))
    return Jseg, r, V, S, E


@pytest.mark.parametrize("seed", range(4))
def test_condensed_step_equals_the_full_newton_step(seed):
    n, M, nS = 6, 9, 3
    Jseg, r, V, S, E = _random_problem(n, M, nS, seed)
    factor = bvp.newton.Condensed(Jseg, n, M, S, E)
    assert factor.ok
    delta, rank, unexplained = factor.step(r, V)
    J = bvp.newton.assemble_jacobian(Jseg, n, M, S, E)
    full = np.linalg.solve(J, -r)
    assert rank == n * M
    assert np.max(np.abs(delta - full)) < 1e-9 * (1 + np.max(np.abs(full)))
    assert unexplained < 1e-12 and np.linalg.norm(J @ delta + r) < 1e-9 * np.linalg.norm(r)


def test_condensed_step_on_a_singular_family_stays_bounded():
    # The Heisenberg extremals are a one-parameter family: at a converged solution the
    # Jacobian has a null direction, and the truncated SVD must not step along it.
    E = examples.heisenberg(a=1.0, T=1.0)
    S_ = kinematic_optimal_control(E.basis, E.cost)
    sol = bvp.solve(S_, E.T, E.start, E.end)
    cp = sol._compiled
    M = sol.info["segments"]
    K = sol.info["steps_per_segment"]
    V = sol.x[:, :: 4 * K][:, :M]
    idx = {s: i for i, s in enumerate(S_.states)}
    Si = np.array([idx[s] for s in S_.fixed_start])
    Ei = np.array([idx[s] for s in S_.fixed_end])
    kern, h = cp.model.kernels(M), E.T / (M * K)
    e_val = np.array([E.end[s] for s in S_.fixed_end])
    s_val = np.zeros(len(Si))

    def linearise(W):
        xe, _, Jseg = kern.propagate(W, cp.p, h, K, jac=True)
        return bvp.newton.residual(W, xe, Si, s_val, Ei, e_val), bvp.newton.Condensed(Jseg, cp.n, M, Si, Ei)

    # At the extremal itself H is singular (the family's tangent) and the step stays at round-off.
    r, factor = linearise(V)
    assert factor.rank < factor.nF
    delta, rank, _ = factor.step(r, V)
    assert rank < cp.n * M and np.max(np.abs(delta)) < 1e-8
    # Near it, the step is bounded and Newton's: the residual falls quadratically.
    W = V + 1e-4 * np.random.default_rng(0).standard_normal(V.shape)
    r, factor = linearise(W)
    delta, _, _ = factor.step(r, W)
    assert np.max(np.abs(delta)) < 1e-2
    W2 = W + delta.reshape(cp.n, M, order="F")
    r2 = bvp.newton.residual(W2, kern.propagate(W2, cp.p, h, K)[0], Si, s_val, Ei, e_val)
    assert np.max(np.abs(r2)) < 1e-3 * np.max(np.abs(r))


def test_unstable_products_fall_back_to_the_full_system():
    n, M = 4, 40
    Jseg = np.tile(4.0 * np.eye(n), (1, M))  # growth 4^39 over the horizon
    S, E = np.array([0, 1]), np.array([2, 3])
    factor = bvp.newton.Condensed(Jseg, n, M, S, E)
    assert not factor.ok
    r = np.ones(len(S) + n * (M - 1) + len(E))
    delta, rank, unexplained, f = bvp.newton.step(Jseg, r, np.zeros((n, M)), n, M, S, E)
    assert f is None and delta.shape == (n * M,)
    # The full block system, built dense only for its rank-revealing least squares (the end rows are 4^39
    # times the start's: the LU step is refused): the step leaves the residual that least squares leaves.
    J = bvp.newton.assemble_jacobian(Jseg, n, M, S, E)
    best = np.linalg.lstsq(J, -r, rcond=1e-12)[0]
    left = np.linalg.norm(J @ best + r) / np.linalg.norm(r)
    assert rank < n * M and unexplained == pytest.approx(left, rel=1e-6)
    assert np.linalg.norm(J @ delta + r) / np.linalg.norm(r) == pytest.approx(left, rel=1e-6)


def _noisy_linear_problem(size, floor, M=4):
    """A fake two-point problem whose flow is x ↦ A x with a round-off floor of ``floor`` relative to |x|.

    Two states, the first fixed at the start, the second at the end (to ``size``); every
    evaluation of the flow adds noise of relative size ``floor``, as the mass-matrix solves
    of a long arm do.
    """
    from types import SimpleNamespace

    A = np.array([[1.0, 0.0], [0.3, 1.0]])
    rng = np.random.default_rng(0)

    def propagate(V, p, h, K, jac=False):
        xe = A @ V
        xe = xe * (1 + floor * rng.standard_normal(xe.shape))
        cost = np.zeros(V.shape[1])
        return xe, cost, (np.tile(A, (1, V.shape[1])) if jac else None)

    model = SimpleNamespace(kernels=lambda M_: SimpleNamespace(propagate=propagate), start_conditions=None)
    cp = SimpleNamespace(model=model, n=2, p=np.zeros(0))
    tp = SimpleNamespace(cp=cp, T=1.0, S=np.array([0]), s_val=np.array([0.5 * size]), E=np.array([1]),
                         e_val=np.array([size]))
    return tp, np.ones((2, M))


@pytest.mark.parametrize("size", [1.0, 1e7])
def test_newton_convergence_is_relative_to_the_states_size(size):
    """Round-off 1e-15 relative to states of size 1e7 is 1e-8 absolute, above tol = 1e-9: the test must scale.

    An absolute max-norm test stagnates there; the relative one (1 + |value| per row, as the
    integration-error estimate and the verification measure) converges.
    """
    from bhutils.bvp.newton import newton, residual_scale

    tp, V0 = _noisy_linear_problem(size, 1e-15)
    res = newton(tp, V0.shape[1], 1, V0, tol=1e-9, max_iter=20, polish=False)
    assert res.ok, res.reason
    w = residual_scale(res.V, tp.S, tp.s_val, tp.E, tp.e_val)
    assert w.shape == (1 + 2 * (V0.shape[1] - 1) + 1,) and w[0] == 1 + 0.5 * size and w[-1] == 1 + size
    if size > 1:
        assert res.residual > 1e-9  # the plain max-norm is above tol: an absolute test would have failed


def test_newton_does_not_accept_a_residual_above_the_relative_tolerance():
    """The scaling is 1 + |value|, not |value|: a residual of 1e-6 relative on large states is not converged."""
    from bhutils.bvp.newton import newton

    tp, V0 = _noisy_linear_problem(1e7, 1e-6)
    res = newton(tp, V0.shape[1], 1, V0, tol=1e-9, max_iter=20, polish=False)
    assert not res.ok and res.residual > 1e-9 * (1 + 1e7)


@pytest.mark.parametrize("coupling, max_segments, expected", [(1e4, 128, 16), (1e6, 128, 128), (1e6, 1024, 1024)])
def test_the_first_mesh_follows_the_sensitivity_of_a_segment(coupling, max_segments, expected):
    """A flow x ↦ (1 + h B) x with a coupling B₀₁: one of 16 segments amplifies by about B₀₁/16.  The first
    mesh doubles the 16 default segments until that is at most SEGMENT_GROWTH (10³), within max_segments;
    the linearisation is handed on only for the mesh it was made on."""
    from types import SimpleNamespace

    from bhutils.bvp.globalise import SEGMENT_GROWTH, first_mesh
    from bhutils.bvp.seeding import Seed

    B = np.array([[0.0, coupling], [0.0, 0.0]])

    def propagate(V, p, h, K, jac=False):
        A = np.eye(2) + h * K * B
        return A @ V, np.zeros(V.shape[1]), np.tile(A, (1, V.shape[1])) if jac else None

    model = SimpleNamespace(kernels=lambda M_: SimpleNamespace(propagate=propagate))
    tp = SimpleNamespace(cp=SimpleNamespace(model=model, n=2, p=np.zeros(0)), T=1.0, S=np.array([0]),
                         s_val=np.array([1.0]))
    seed = Seed(label="flat", kind="guess", t=np.linspace(0, 1, 9), X=np.ones((2, 9)))
    M, lin = first_mesh(tp, seed, 16, 2, max_segments)
    assert M == expected
    assert 1 + coupling / M <= SEGMENT_GROWTH or M == max_segments
    assert (lin is not None) == (M == 16)
    if lin is not None:
        V, xe, J = lin
        assert V.shape == (2, 16) and J.shape == (2, 32) and np.allclose(xe, propagate(V, None, 1 / 32, 2)[0])


@pytest.mark.parametrize("M", [16, 37, 128])
def test_segments_shared_among_threads_give_the_one_thread_result_exactly(body, M, monkeypatch):
    """The blocks of segments that threads advance are computed by the same code: bit for bit the same."""
    from bhutils import shooting

    monkeypatch.setenv("BHUTILS_THREADS", "3")
    shared = shooting.SegmentKernels(body.model, M)
    assert shared.backend == "native", native.status()  # the suite needs a C compiler (tests/test_native.py)
    assert len(shared._parts) == 3
    covered = sorted(i + j for part in shared._parts for _, i, C in part for j in range(C))
    assert covered == list(range(M))  # the blocks cover every segment once
    shared._shared = [True, True]
    monkeypatch.setenv("BHUTILS_THREADS", "1")
    alone = shooting.SegmentKernels(body.model, M)
    assert len(alone._parts) == 1 and alone._shared == [False, False]
    V = _nodes(body, M, seed=M)
    for jac in (False, True):
        a = alone.propagate(V, body.p, 0.01, 3, jac=jac)
        b = shared.propagate(V, body.p, 0.01, 3, jac=jac)
        assert all((x is None and y is None) or np.array_equal(x, y) for x, y in zip(a, b))


def test_a_slow_step_is_shared_and_a_fast_one_is_not(body, monkeypatch):
    from bhutils import shooting

    monkeypatch.setenv("BHUTILS_THREADS", "2")
    k = shooting.SegmentKernels(body.model, 32)
    assert k.backend == "native", native.status()
    assert k._shared == [None, None]  # undecided until the first, timed, call
    V = _nodes(body, 32)
    monkeypatch.setattr(shooting, "PARALLEL_MIN_TIME", 0.0)
    k.step(V, body.p, 0.01)
    monkeypatch.setattr(shooting, "PARALLEL_MIN_TIME", 1e3)
    k.stepjac(V, np.tile(np.eye(body.n), (1, 32)), body.p, 0.01)
    assert k._shared == [True, False]


@pytest.mark.parametrize("value", ["0", "-2", "two"])
def test_a_bad_thread_count_is_named(value, monkeypatch):
    from bhutils import shooting

    monkeypatch.setenv("BHUTILS_THREADS", value)
    with pytest.raises(ValueError, match="BHUTILS_THREADS must be a positive integer"):
        shooting.segment_threads()
