"""Tests of bhutils.conjugate: Jacobi's second-order condition along extremals.

The reference is the Heisenberg system, whose extremals are known in closed
form.  With u₂ + iu₃ = s e^{i(α + ωt)} (Theorem 1: u̇ = 2μ J u, so ω = 2μ),
the end point map from the unknown initial values (s, α, ω) has Jacobian
determinant proportional to

    sin(ωt/2) · ((ωt/2) cos(ωt/2) − sin(ωt/2)),

so the conjugate times are |ω|t = 2πk (the circle closes: every rotated
circle α ↦ α + δα ends at the same point) and |ω|t = 2τ_k with tan τ_k = τ_k
(τ₁ ≈ 4.4934).  The optimal extremal to (0, 0, a) is one full circle in time T
(|ω| = 2π/T, cost π|a|/T): its first conjugate time is T itself.  The circle
traversed twice (|ω| = 4π/T, cost 2π|a|/T) is also an extremal, and it passes
two conjugate points, T/2 and τ₁T/(2π), before T.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import sympy as sp
from scipy.optimize import brentq

from bhutils import BHError, ConvergenceError, FirstOrderSystem, QuasiBasis, build_solution, examples, solve
from bhutils.classical import dynamic_pmp, kinematic_lagrange_multipliers, kinematic_pmp
from bhutils.conjugate import conjugate_times
from bhutils.optimal import dynamic_optimal_control, kinematic_optimal_control


def tan_roots(count: int) -> list[float]:
    """The positive roots τ_k of tan τ = τ, one in each (kπ, kπ + π/2)."""
    return [brentq(lambda s: math.sin(s) - s * math.cos(s), k * math.pi + 1e-9, k * math.pi + math.pi / 2 - 1e-9)
            for k in range(1, count + 1)]


def heisenberg_conjugate_times(loops: int, T: float, upto: float) -> list[float]:
    """Analytic conjugate times in (0, upto] of the Heisenberg extremal that loops `loops` times in T."""
    omega = 2 * math.pi * loops / T
    closures = [2 * math.pi * k / omega for k in range(1, 100)]
    other = [2 * tau / omega for tau in tan_roots(100)]
    return sorted(t for t in closures + other if t <= upto * (1 + 1e-12))


def heisenberg_loops(S, a: float, T: float, loops: int, alpha: float = 0.3, k: int = 401):
    """The extremal (x, y, z, u₂, u₃, μ) that runs `loops` times round one circle, z(T) = a (a guess)."""
    omega = -2 * math.pi * loops / T  # ω < 0 gives z(T) > 0
    s = math.sqrt(2 * math.pi * loops * a) / T
    t = np.linspace(0.0, T, k)
    theta = alpha + omega * t
    zeta = (s / (1j * omega)) * (np.exp(1j * theta) - np.exp(1j * alpha))
    z = -(s**2 / omega) * (t - np.sin(omega * t) / omega)
    X = np.vstack([zeta.real, zeta.imag, z, s * np.cos(theta), s * np.sin(theta), np.full_like(t, omega / 2)])
    assert [str(v) for v in S.states] == ["x", "y", "z", "u_2", "u_3", "mu_1"]
    return t, X


@pytest.mark.parametrize("a, T", [(1.0, 1.0), (0.5, 2.0)])
def test_heisenberg_minimum_is_conjugate_exactly_at_T(a, T):
    E = examples.heisenberg(a=a, T=T)
    sol = solve(kinematic_optimal_control(E.basis, E.cost), E.T, E.start, E.end)
    assert sol.converged and abs(sol.cost - math.pi * a / T) <= 1e-9 * sol.cost  # one loop
    res = conjugate_times(sol, extend=0.5)
    assert res.times == (T,) and res.kinds == ("sign change",) and res.first == T
    assert res.interior == ()
    expected_later = heisenberg_conjugate_times(1, T, 1.5 * T)[1:]
    assert len(res.later) == len(expected_later) == 1
    assert abs(res.later[0] - expected_later[0]) <= 1e-8 * T  # τ₁T/π
    assert res.kernel.shape[1] == 0 and res.cokernel.shape[1] == 0 and res.quotient == ""
    assert abs(res.legendre - 1.0) < 1e-12  # ∂²C/∂u² = I: strengthened Legendre condition
    assert res.searched_from <= 0.01 * T


@pytest.mark.parametrize("form", [kinematic_pmp, kinematic_lagrange_multipliers])
def test_conjugate_times_do_not_depend_on_the_formulation(form):
    """The same extremal in Pontryagin (q, p) and multiplier (q, q̇, μ; start conditions) form."""
    E = examples.heisenberg()
    sol = solve(form(E.basis, E.cost), E.T, E.start, E.end)
    res = conjugate_times(sol, extend=0.5)
    assert res.times == (E.T,) and res.interior == ()
    assert abs(res.later[0] - heisenberg_conjugate_times(1, E.T, 1.5)[1]) <= 1e-8


def test_heisenberg_double_loop_passes_its_conjugate_points():
    E = examples.heisenberg()
    S = kinematic_optimal_control(E.basis, E.cost)
    a, T = 1.0, E.T
    sol = solve(S, T, E.start, E.end, guess=heisenberg_loops(S, a, T, loops=2))
    assert sol.converged and abs(sol.cost - 2 * math.pi * a / T) <= 1e-9 * sol.cost
    res = conjugate_times(sol)
    expected = heisenberg_conjugate_times(2, T, T)
    assert len(expected) == 3 and expected[0] == pytest.approx(T / 2) and expected[-1] == pytest.approx(T)
    assert len(res.times) == 3 and np.allclose(res.times, expected, rtol=0, atol=1e-8 * T)
    assert res.first == pytest.approx(T / 2, abs=1e-8) and len(res.interior) == 2
    # A cheaper extremal with the same end points exists: the one-loop circle.
    assert sol.cost > 1.9 * math.pi * a / T


def test_disc_minima_have_no_conjugate_point():
    """The dynamic disc (Theorem 2 and Pontryagin: the same later conjugate time) and the falling disc."""
    E = examples.vertical_disc(dynamic=True)
    later = []
    for form in (dynamic_optimal_control, dynamic_pmp):
        sol = solve(form(E.basis, E.lagrangian, E.cost), E.T, E.start, E.end)
        res = conjugate_times(sol, extend=0.5)
        assert res.first is None and res.times == () and res.searched_from < 0.2 * E.T
        later.append(res.later)
    assert len(later[0]) == 1 and later[0][0] > E.T
    assert abs(later[0][0] - later[1][0]) <= 1e-8 * E.T  # a conjugate time is a property of the extremal
    F = examples.falling_disc()
    sol = solve(kinematic_optimal_control(F.basis, F.cost), F.T, F.start, F.end, parameters=F.values)
    res = conjugate_times(sol)
    assert res.first is None and res.times == () and res.legendre > 0


def test_a_multiplier_that_never_acts_is_quotiented_out():
    """Heisenberg with a second, holonomic constraint ẇ = ẋ: μ₂ moves nothing, w − x never changes.

    Y_E is singular for every t; the kernel (μ₂) and cokernel (x − w) are
    removed and the double loop's conjugate times are found as before.
    """
    x, y, z, w = sp.symbols("x y z w", real=True)
    B = QuasiBasis([x, y, z, w], sp.Matrix([[y, -x, -1, 0], [-1, 0, 0, 1], [1, 0, 0, 0], [0, 1, 0, 0]]), 2)
    u3, u4 = B.u_free
    S = kinematic_optimal_control(B, (u3**2 + u4**2) / 2)
    H = examples.heisenberg()
    t, X = heisenberg_loops(kinematic_optimal_control(H.basis, H.cost), 1.0, 1.0, loops=2)
    guess = (t, np.vstack([X[:3], X[0], X[3:], np.zeros_like(t)]))  # w = x, μ₂ = 0
    sol = solve(S, 1.0, {x: 0.0, y: 0.0, z: 0.0, w: 0.0}, {x: 0.0, y: 0.0, z: 1.0, w: 0.0}, guess=guess)
    assert sol.converged
    res = conjugate_times(sol)
    assert res.kernel.shape[1] == 1 and res.cokernel.shape[1] == 1
    direction = res.directions @ res.kernel[:, 0]
    assert np.allclose(np.abs(direction), [0, 0, 0, 0, 0, 0, 0, 1], atol=1e-8)  # μ₂
    combination = res.cokernel[:, 0] / res.cokernel[0, 0]
    assert np.allclose(combination, [1, 0, 0, -1], atol=1e-8)  # x − w, the end states being (x, y, z, w)
    assert res.quotient != ""
    assert np.allclose(res.times, heisenberg_conjugate_times(2, 1.0, 1.0), rtol=0, atol=1e-8)


@pytest.mark.parametrize("dim", [1, 2])
def test_jacobi_s_oscillator(dim):
    """Jacobi's example: ∫ ½(|ẋ|² − |x|²) dt, Euler–Lagrange ẍ = −x, conjugate points at t = kπ.

    Its Jacobi fields are sin t · c, so Y_E(t) = sin t · I: in one dimension det
    changes sign at kπ, in two (an isotropic oscillator) det = sin²t only
    touches zero, and the conjugate points are found from σ_min instead.
    """
    xs = sp.symbols(f"x1:{dim + 1}")
    vs = sp.symbols(f"v1:{dim + 1}")
    S = FirstOrderSystem(states=xs + vs, rhs=list(vs) + [-x for x in xs], fixed_start=xs, fixed_end=xs,
                         cost=sum(v**2 - x**2 for x, v in zip(xs, vs)) / 2)
    T = 10.0  # past three conjugate points
    sol = solve(S, T, {x: 0.0 for x in xs}, {x: 1.0 for x in xs})
    assert sol.converged
    res = conjugate_times(sol)
    assert np.allclose(res.times, [math.pi, 2 * math.pi, 3 * math.pi], rtol=0, atol=1e-7)
    assert res.kinds == (("sign change",) if dim == 1 else ("touch",)) * 3
    assert res.legendre is None  # no Hessian recorded for a hand-made system


def test_bad_solutions_are_refused():
    E = examples.heisenberg()
    sol = solve(kinematic_optimal_control(E.basis, E.cost), E.T, E.start, E.end)
    with pytest.raises(ConvergenceError, match="not converged"):
        conjugate_times(replace(sol, converged=False, reason="boundary residual 1 > tol 1e-09"))
    with pytest.raises(BHError, match="no system"):
        conjugate_times(replace(sol, system=None))
    q, v = sp.symbols("q v")
    ivp = FirstOrderSystem(states=(q, v), rhs=[v, -q], fixed_start=(q, v))
    t = np.linspace(0.0, 1.0, 201)
    free = build_solution(ivp, 1.0, {q: 1.0, v: 0.0}, {}, t, np.vstack([np.cos(t), -np.sin(t)]))
    assert free.converged
    with pytest.raises(BHError, match="no fixed_end"):
        conjugate_times(free)
