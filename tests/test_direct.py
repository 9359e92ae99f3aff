"""Tests of bhutils.direct: LG direct collocation of the *original* optimal-control problems.

The direct solver never uses the optimal-control theorems, so its agreement with
analytic optima (Heisenberg) and with the structure the theorems predict
(constant multipliers) is evidence, not a tautology.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

pytest.importorskip("casadi")

from bhutils import BHError, ConvergenceError, CostError, SymbolError, examples, kinematic_optimal_control  # noqa: E402
from bhutils.direct import direct_converged_cost, direct_problem, solve_direct  # noqa: E402


# ------------------------------------------------------------------ Heisenberg: analytic optimum
def heisenberg_optimum(a: float, T: float) -> float:
    """min ½∫(ẋ² + ẏ²) dt for a closed planar loop with ∮(y dx − x dy) = a.

    ż = yẋ − xẏ integrates to z(T) = ∮(y dx − x dy) = −2·(signed area), so the
    loop must enclose the area |a|/2.  For a loop of length ℓ, Cauchy–Schwarz
    gives ½∫|v|² dt ≥ ℓ²/(2T) (equality at constant speed) and the isoperimetric
    inequality ℓ² ≥ 4π·area = 2π|a| (equality for a circle).  Hence π|a|/T.
    """
    return math.pi * abs(a) / T


def test_heisenberg_optimum_formula_by_quadrature():
    # A circle of radius r through the origin, traversed once clockwise at constant speed in time T.
    a, T = 1.7, 1.3
    r = math.sqrt(abs(a) / (2 * math.pi))
    t = np.linspace(0.0, T, 20001)
    w = 2 * math.pi / T
    x, y = r * np.sin(w * t), r * (np.cos(w * t) - 1)
    xd, yd = r * w * np.cos(w * t), -r * w * np.sin(w * t)
    z = np.trapezoid(y * xd - x * yd, t)
    cost = np.trapezoid(0.5 * (xd**2 + yd**2), t)
    assert z == pytest.approx(a, rel=1e-8)
    assert cost == pytest.approx(heisenberg_optimum(a, T), rel=1e-8)


@pytest.mark.parametrize("a, T", [(1.0, 1.0), (-2.0, 1.5)])
def test_heisenberg_cost_matches_analytic_optimum(a, T):
    E = examples.heisenberg(a=a, T=T)
    exact = heisenberg_optimum(a, T)
    coarse = solve_direct(E, intervals=8)
    fine = solve_direct(E, intervals=32)
    err_coarse = abs(coarse.cost - exact) / exact
    err_fine = abs(fine.cost - exact) / exact
    assert err_fine < 1e-6
    assert err_fine < err_coarse / 100  # order 2·degree = 6: a factor ~4096 for N × 4
    assert fine.converged and fine.info["method"] == "direct" and fine.info["intervals"] == 32
    # endpoints are met exactly (they are variable bounds)
    assert np.allclose(fine.x[:, 0], [0, 0, 0], atol=1e-12)
    assert np.allclose(fine.x[:, -1], [0, 0, a], atol=1e-12)


def test_heisenberg_multiplier_estimate_is_theorem_1s_constant():
    # Theorem 1 gives u̇₂ = −2μu₃, u̇₃ = 2μu₂, μ̇ = 0: the velocity turns at the rate 2μ, and a
    # single circle in time T needs |2μ| = 2π/T; a > 0 needs a clockwise loop, so μ = −π/T.
    a, T = 1.0, 1.0
    E = examples.heisenberg(a=a, T=T)
    sol = solve_direct(E, intervals=32)
    mu = sol.costates[E.basis.mu[0]]
    assert np.ptp(mu) < 1e-8
    assert mu.mean() == pytest.approx(-math.copysign(math.pi / T, a), rel=1e-6)
    assert sol.info["stationarity"] < 1e-8  # ∂C/∂u^I = −p·Φ_I
    # u̇₂ = −2μu₃, u̇₃ = 2μu₂ keep the speed constant: the loop is a circle of length √(2π|a|)
    W = sol.info["lg"]["controls"]
    speed = np.hypot(W[0], W[1])
    assert np.allclose(speed, math.sqrt(2 * math.pi * abs(a)) / T, rtol=1e-6)


def test_converged_cost_doubling_reaches_tolerance():
    E = examples.heisenberg(a=1.0, T=1.0)
    sol = direct_converged_cost(E, rel_tol=1e-8, intervals=4)
    Ns = [N for N, _ in sol.info["history"]]
    assert Ns == [4 * 2**k for k in range(len(Ns))] and len(Ns) >= 2
    assert sol.info["cost_change"] < 1e-8
    assert abs(sol.cost - math.pi) / math.pi < 1e-7


# ------------------------------------------------------------------ the paper's examples converge
CASES = {
    "vertical disc": lambda: examples.vertical_disc(),
    "falling disc": lambda: examples.falling_disc(),
    "vertical disc dynamic": lambda: examples.vertical_disc(dynamic=True),
    "sphere": lambda: examples.rigid_body(),
    "asymmetric body": lambda: examples.rigid_body(inertia=(1, 2, 3)),
}


@pytest.fixture(scope="module")
def solved():
    out = {}
    for name, make in CASES.items():
        E = make()
        out[name] = (E, solve_direct(E, intervals=12), solve_direct(E, intervals=24))
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_examples_converge(solved, name):
    E, s12, s24 = solved[name]
    assert s12.converged and s24.converged
    assert math.isfinite(s24.cost) and s24.cost > 0
    assert abs(s24.cost - s12.cost) / s24.cost < 1e-4
    worst = max(abs(v) for r in s24.boundary_residuals.values() for v in r.values())
    assert worst < 1e-12


def _controls_fn(sol):
    lg = sol.info["lg"]
    mesh_t, W = lg["t"], lg["controls"]

    def w(t):
        return np.array([np.interp(t, mesh_t, row) for row in W])

    return w


def test_vertical_disc_trajectory_satisfies_kinematics(solved):
    # Integrate q̇ = X₁w¹ + X₂w² (the paper's control fields) with the direct controls.
    E, _, s = solved["vertical disc"]
    w = _controls_fn(s)

    def rhs(t, q):
        w3, w4 = w(t)
        return [math.cos(q[3]) * w3, math.sin(q[3]) * w3, w3, w4]

    out = solve_ivp(rhs, (0, E.T), s.x[:, 0], rtol=1e-10, atol=1e-12, max_step=1e-3)
    assert np.allclose(out.y[:, -1], [0, 1, 0, 0], atol=2e-3)


def test_vertical_disc_multipliers_constant(solved):
    # The paper's §4.3 and §5.2 equations have μ̇₁ = μ̇₂ = 0.
    for name in ("vertical disc", "vertical disc dynamic"):
        E, _, s = solved[name]
        for mu in E.basis.mu:
            vals = s.costates[mu]
            assert np.ptp(vals) < 1e-6 * (1 + np.max(np.abs(vals)))


def test_sphere_dynamics_hold(solved):
    # For the sphere (I = 1) Euler's equations (17) are ω̇ = M: the derivative of the collocation
    # polynomial of ω at the LG points must equal the torques there.
    E, _, s = solved["sphere"]
    lg = s.info["lg"]
    t, M = lg["t"], lg["controls"]
    h = 1e-6
    domega = (s.sol(t + h)[3:] - s.sol(t - h)[3:]) / (2 * h)
    assert np.allclose(domega, M, atol=1e-6 * (1 + np.max(np.abs(M))))


def test_system_inputs_give_the_same_optimum():
    from bhutils.optimal import dynamic_optimal_control

    from dataclasses import replace

    E = examples.falling_disc()
    S = kinematic_optimal_control(E.basis, E.cost)
    s_sys = solve_direct(S, E.T, E.start, E.end, parameters=E.values, intervals=16)
    # Without its recorded problem the system is read off its own equations (states q, controls u^I).
    s_eq = solve_direct(replace(S, problem=None), E.T, E.start, E.end, parameters=E.values, intervals=16)
    s_ex = solve_direct((E.basis, E.cost), E.T, E.start, E.end, parameters=E.values, intervals=16)
    assert s_sys.info["kind"] == "kinematic" and s_eq.info["kind"] == "system"
    assert s_ex.info["kind"] == "kinematic"
    assert s_sys.cost == pytest.approx(s_ex.cost, rel=1e-9)
    assert s_eq.cost == pytest.approx(s_ex.cost, rel=1e-9)

    D = examples.vertical_disc(dynamic=True)
    sysd = dynamic_optimal_control(D.basis, D.lagrangian, D.cost)
    s_sys = solve_direct(sysd, D.T, D.start, D.end, intervals=16)  # its recorded problem: controls Q_I
    s_eq = solve_direct(replace(sysd, problem=None), D.T, D.start, D.end, intervals=16)  # a^I, C(q, u, a)
    s_bl = solve_direct((D.basis, D.lagrangian, D.cost), D.T, D.start, D.end, intervals=16)  # controls Q_I
    assert sorted(s_eq.controls) == ["a_3", "a_4"]
    assert sorted(s_sys.controls) == sorted(s_bl.controls) == ["Q_3", "Q_4"]
    assert s_sys.cost == pytest.approx(s_bl.cost, rel=1e-9)
    assert s_eq.cost == pytest.approx(s_bl.cost, rel=1e-9)


def test_multistart_records_every_start():
    E = examples.falling_disc()
    sol = solve_direct(E, intervals=8, starts=3, seed=1)
    costs = sol.info["start_costs"]
    assert len(costs) == 3 + 1  # and start 0's mirror image
    good = [c for c in costs if c is not None]
    assert good and sol.cost == pytest.approx(min(good))
    assert sol.extremals[0]["cost"] == pytest.approx(sol.cost)
    assert all(e1["cost"] <= e2["cost"] for e1, e2 in zip(sol.extremals, sol.extremals[1:]))


def test_guess_from_a_solution_warm_starts():
    E = examples.vertical_disc()
    cold = solve_direct(E, intervals=12)
    warm = solve_direct(E, intervals=24, guess=cold)
    assert warm.converged and warm.info["iterations"] < cold.info["iterations"]


def test_a_state_dependent_mass_matrix_is_transcribed_with_the_accelerations_as_variables(monkeypatch):
    """Where M(q) depends on the state, M a = Q − h is a constraint at every LG point and the accelerations are
    NLP variables, instead of the expanded symbolic solve a = M⁻¹(Q − h) (the 6-link arm on 12 intervals took
    1176 IPOPT iterations and 18 s that way, 40 iterations and 0.25 s this way).  Both are the same NLP: on the
    2-link arm, which has one minimum, they reach the same cost, and the implicit one passes the re-integration
    of its controls through the explicit dynamics.  A constant M (the rigid body's) stays explicit."""
    from bhutils.direct import DirectProblem

    arm = examples.planar_arm(2)
    fs = direct_problem(arm).transcription_functions({})
    assert fs[2] is not None and fs[2].nz == 2
    body = examples.rigid_body(inertia=(1, 2, 3))
    assert direct_problem(body).transcription_functions({})[2] is None
    implicit = solve_direct(arm, intervals=12)
    assert implicit.converged
    monkeypatch.setattr(DirectProblem, "transcription_functions",
                        lambda self, values: (*self._build(self, values)[:2], None))
    explicit = solve_direct(examples.planar_arm(2), intervals=12)
    assert explicit.converged
    assert implicit.cost == pytest.approx(explicit.cost, rel=1e-7)


def test_ipopt_is_silent(capfd):
    solve_direct(examples.heisenberg(), intervals=6)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


# ------------------------------------------------------------------ bad inputs
@pytest.fixture(scope="module")
def heis():
    return examples.heisenberg()


@pytest.mark.parametrize("T", [0.0, -1.0, float("nan"), float("inf"), "x"])
def test_bad_horizon_raises(heis, T):
    with pytest.raises(ValueError):
        solve_direct(heis, T, heis.start, heis.end)


def test_missing_and_unknown_endpoint_symbols_raise(heis):
    x, y, z = heis.basis.q
    with pytest.raises(SymbolError, match="z"):
        solve_direct(heis, 1.0, {x: 0, y: 0}, heis.end)
    with pytest.raises(SymbolError, match="w"):
        solve_direct(heis, 1.0, heis.start, {**heis.end, sp.Symbol("w"): 1.0})
    D = examples.vertical_disc(dynamic=True)
    end = {k: v for k, v in D.end.items() if k != D.basis.u[3]}
    with pytest.raises(SymbolError, match="u_4"):
        solve_direct(D, D.T, D.start, end)


def test_missing_parameters_raise():
    E = examples.falling_disc()
    with pytest.raises(SymbolError, match="r"):
        solve_direct((E.basis, E.cost), E.T, E.start, E.end)


def test_bad_costs_raise(heis):
    B = heis.basis
    with pytest.raises(CostError, match="u_1"):
        direct_problem((B, B.u[0] ** 2 + B.u[1] ** 2))
    with pytest.raises(CostError, match="k"):
        direct_problem((B, sp.Symbol("k") * B.u[1] ** 2))


@pytest.mark.parametrize("kw", [{"intervals": 0}, {"degree": 0}, {"starts": 0}, {"intervals": 2.5}])
def test_bad_grid_raises(heis, kw):
    with pytest.raises(ValueError):
        solve_direct(heis, **kw)


@pytest.mark.parametrize("kw, why", [({"seed": -1}, "seed must be ≥ 0"), ({"seed": 1.5}, "seed must be an integer"),
                                     ({"tol": 0.0}, "tol must be positive"),
                                     ({"max_iter": 0}, "max_iter must be ≥ 1"),
                                     ({"verify_tol": float("nan")}, "verify_tol must be finite"),
                                     ({"perturbation": -0.1}, "perturbation must be ≥ 0"),
                                     ({"starts": 2.0}, "starts must be an integer"),
                                     ({"chart": "yes"}, "chart must be True or False"),
                                     ({"progress": 3}, "progress must be None or a callable")])
def test_bad_options_are_named_before_any_solve(heis, kw, why):
    """Every option of solve_direct is checked by the validation module that solve uses (a negative seed reached
    numpy's default_rng and came back as its bare "expected non-negative integer")."""
    with pytest.raises(BHError, match=why):
        solve_direct(heis, intervals=4, **kw)


def test_non_convergence(heis):
    with pytest.raises(ConvergenceError) as info:
        solve_direct(heis, intervals=8, max_iter=1)
    assert info.value.solution is not None and not info.value.solution.converged
    sol = solve_direct(heis, intervals=8, max_iter=1, raise_on_failure=False)
    assert not sol.converged and sol.reason
