"""The indirect two-point solver: analytic optimum, paper examples, bad inputs, verification."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import sympy as sp

from bhutils import examples as E
from bhutils import bvp as bvp_module
from bhutils.bvp import DEFAULT_STARTS, compile, solve, verify
from bhutils.errors import BHError, ConvergenceError, ShapeError, SingularError, SymbolError
from bhutils.optimal import dynamic_optimal_control, kinematic_optimal_control
from bhutils.solution import Solution
from bhutils.system import FirstOrderSystem


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def heis():
    ex = E.heisenberg()
    return ex, compile(kinematic_optimal_control(ex.basis, ex.cost))


@pytest.fixture
def refined(monkeypatch):
    """The labels of the seeds that the search takes through ``refine`` (Newton), in order."""
    from bhutils.bvp import search

    labels, real = [], search.refine

    def recording_refine(tp, seed, *a, **k):
        labels.append(seed.label)
        return real(tp, seed, *a, **k)

    monkeypatch.setattr(search, "refine", recording_refine)
    return labels


@pytest.fixture(scope="module")
def heis_solution(heis):
    ex, cp = heis
    return solve(cp, ex.T, ex.start, ex.end)


def _vertical_disc_dynamic_by_hand() -> FirstOrderSystem:
    """The 12 equations printed in §5.2 (they are correct), written out by hand."""
    x, y, th, ph, u3, u4, a3, a4, j3, j4, m1, m2 = sp.symbols("x y theta phi u_3 u_4 a_3 a_4 j_3 j_4 mu_1 mu_2")
    s = m1 * sp.sin(ph) - m2 * sp.cos(ph)
    rhs = [sp.cos(ph) * u3, sp.sin(ph) * u3, u3, u4, a3, a4, j3, j4,
           sp.Rational(4, 9) * s * u4, -16 * s * u3, 0, 0]
    # Q_3 = (3/2) a_3, Q_4 = (1/4) a_4; C = 9/8 a_3² + 1/32 a_4².
    return FirstOrderSystem(
        states=(x, y, th, ph, u3, u4, a3, a4, j3, j4, m1, m2), rhs=sp.Matrix(rhs),
        fixed_start=(x, y, th, ph, u3, u4), fixed_end=(x, y, th, ph, u3, u4),
        controls={"Q_3": sp.Rational(3, 2) * a3, "Q_4": sp.Rational(1, 4) * a4},
        cost=sp.Rational(9, 8) * a3**2 + sp.Rational(1, 32) * a4**2, coordinates=(x, y, th, ph),
        name="vertical disc, dynamic (paper §5.2 by hand)", multipliers=(m1, m2),
    )


def _assert_good(sol: Solution, tol=1e-9):
    assert sol.converged and sol.status == 0, sol.reason
    assert all(c.ok for c in sol.checks) and len(sol.checks) >= 5
    worst = max(abs(v) for r in sol.boundary_residuals.values() for v in r.values())
    assert worst <= tol
    assert "CVODES" in sol.verification["method"]
    assert np.all(sol.verification["deviation"] <= sol.verification["deviation_limit"])
    assert sol.verification["correction"] <= 1e-6
    # The cost of the independent re-integration agrees with the solver's.
    assert abs(sol.verification["cost"] - sol.cost) <= 1e-8 * (1 + abs(sol.cost))


# --------------------------------------------------------------------------- Heisenberg: analytic optimum
def test_heisenberg_analytic_structure():
    """Derive the optimum: μ̇ = 0, u̇ = 2μ J u, so |u| is constant and u turns at rate 2μ.

    Starting and ending at x = y = 0 needs whole loops: 2μT = 2πk.  The path is
    a circle of radius R = |u|/(2|μ|) traversed k times, and z gains 2·(area)
    per loop, |a| = 2πk R², so the cost ½|u|²T = ½(2πkR/T)²T = πk|a|/T;
    the minimum is k = 1: π|a|/T.
    """
    ex = E.heisenberg()
    S = kinematic_optimal_control(ex.basis, ex.cost)
    x, y, z, u2, u3, mu = S.states
    t, al = sp.symbols("t alpha", real=True)
    m, v = sp.symbols("mu_0 v", positive=True)  # μ < 0 is the mirror image
    U2 = v * sp.cos(2 * m * t + al)
    U3 = v * sp.sin(2 * m * t + al)
    X = v / (2 * m) * (sp.sin(2 * m * t + al) - sp.sin(al))
    Y = -v / (2 * m) * (sp.cos(2 * m * t + al) - sp.cos(al))
    s_ = sp.Symbol("s", positive=True)
    Z = sp.integrate(sp.expand(sp.expand_trig((Y * U2 - X * U3).subs(t, s_))), (s_, 0, t))
    sub = {x: X, y: Y, z: Z, u2: U2, u3: U3, mu: m}
    for state, expr in zip(S.states, [X, Y, Z, U2, U3, m]):
        assert sp.simplify(sp.diff(expr, t) - S[state].subs(sub)) == 0
    Tn = sp.Symbol("T", positive=True)
    k = sp.Symbol("k", integer=True, positive=True)
    one_loop = {m: sp.pi * k / Tn}
    assert sp.simplify(X.subs(one_loop).subs(t, Tn)) == 0
    assert sp.simplify(Y.subs(one_loop).subs(t, Tn)) == 0
    zT = sp.simplify(Z.subs(one_loop).subs(t, Tn))
    cost = v**2 * Tn / 2
    a = sp.Symbol("a", positive=True)
    vsol = sp.solve(sp.Eq(sp.Abs(zT), a), v)
    assert vsol
    assert sp.simplify(cost.subs(v, vsol[0]) - sp.pi * k * a / Tn) == 0


@pytest.mark.parametrize("a", [0.5, 1.0, 2.0])
@pytest.mark.parametrize("T", [1.0, 2.0])
def test_heisenberg_optimum_to_1e9(heis, a, T):
    ex, cp = heis
    x, y, z = ex.basis.q
    sol = solve(cp, T, {x: 0, y: 0, z: 0}, {x: 0, y: 0, z: a})
    _assert_good(sol)
    exact = math.pi * abs(a) / T
    assert abs(sol.cost - exact) <= 1e-9 * exact
    # |u| constant, μ = ±π/T: one loop of a circle.
    speed = np.hypot(sol["u_2"], sol["u_3"])
    assert np.ptp(speed) <= 1e-7 * speed.mean()
    assert np.allclose(np.abs(sol["mu_1"]), math.pi / T, rtol=1e-7)
    # No extremal found has a lower cost; the k = 2 double loop, if found, costs 2π|a|/T.
    for e in sol.extremals:
        assert e["cost"] >= exact * (1 - 1e-9)


def test_heisenberg_negative_a(heis):
    ex, cp = heis
    x, y, z = ex.basis.q
    sol = solve(cp, 1.0, {x: 0, y: 0, z: 0}, {x: 0, y: 0, z: -1.0})
    assert abs(sol.cost - math.pi) <= 1e-9 * math.pi
    assert np.all(sol["mu_1"] < 0) or np.all(sol["mu_1"] > 0)


# --------------------------------------------------------------------------- paper examples, default strategy
def test_vertical_disc_kinematic():
    ex = E.vertical_disc()
    sol = solve(kinematic_optimal_control(ex.basis, ex.cost), ex.T, ex.start, ex.end, parameters=ex.values)
    _assert_good(sol)
    assert set(sol.controls) == {"u_3", "u_4"}
    assert np.allclose(sol.controls["u_3"], sol["u_3"])
    # μ is constant (eq. 10 with μ̇ = 0).
    assert np.ptp(sol["mu_1"]) <= 1e-8 and np.ptp(sol["mu_2"]) <= 1e-8


def test_falling_disc_kinematic():
    ex = E.falling_disc()
    sol = solve(kinematic_optimal_control(ex.basis, ex.cost), ex.T, ex.start, ex.end, parameters=ex.values)
    _assert_good(sol)
    # The upright quarter-circle roll costs π²/4; the optimum leans and costs less.
    assert sol.cost < math.pi**2 / 4


def test_vertical_disc_dynamic_by_hand_matches_library():
    ex = E.vertical_disc(dynamic=True)
    hand = solve(_vertical_disc_dynamic_by_hand(), ex.T,
                 {str(k): v for k, v in ex.start.items()}, {str(k): v for k, v in ex.end.items()})
    _assert_good(hand)
    lib = solve(dynamic_optimal_control(ex.basis, ex.lagrangian, ex.cost), ex.T, ex.start, ex.end)
    _assert_good(lib)
    assert abs(hand.cost - lib.cost) <= 1e-9 * lib.cost
    assert np.allclose(hand.controls["Q_3"], 1.5 * hand["a_3"])


@pytest.mark.parametrize("inertia", [None, (1, 2, 3)], ids=["sphere", "asymmetric"])
def test_rigid_body(inertia):
    ex = E.rigid_body(inertia)
    S = dynamic_optimal_control(ex.basis, ex.lagrangian, ex.cost, parameters=list(ex.values))
    # The sphere by default (its representatives searched); the asymmetric body's default is
    # chapter 4's, checked there against the direct method on SO(3): here its chart point.
    sol = solve(S, ex.T, ex.start, ex.end, parameters=ex.values, representatives=inertia is None)
    _assert_good(sol)
    assert set(sol.controls) == {"Q_1", "Q_2", "Q_3"}


# --------------------------------------------------------------------------- Solution API
def test_solution_api(heis_solution):
    sol = heis_solution
    assert sol.x.shape == (6, len(sol.t))
    assert np.array_equal(sol["z"], sol[sol.states[2]])
    with pytest.raises(KeyError):
        sol["nope"]
    tt = np.linspace(0, 1, 7)
    dense = sol.sol(tt)
    assert dense.shape == (6, 7)
    # The dense output matches an independent integration between mesh points.
    assert np.max(np.abs(dense[:, -1] - sol.x[:, -1])) < 1e-9
    mid = 0.5 * (sol.t[3] + sol.t[4])
    v = sol.sol(mid)
    r = np.hypot(v[3], v[4])
    assert abs(r - np.hypot(sol["u_2"][0], sol["u_3"][0])) < 1e-8
    assert set(sol.costates) == {sol.states[5]}
    assert sol.info["seeds"] >= 1 and sol.info["mesh_nodes"] == len(sol.t)
    assert "method" in sol.info and sol.info["time"] > 0


def test_progress_and_multistart(heis):
    ex, cp = heis
    calls = []
    sol = solve(cp, ex.T, ex.start, ex.end, starts=3, progress=lambda i, k, c, m: calls.append((i, k, c)))
    # the three starts and start 0's mirror image (Heisenberg's chart has no edge: no probes)
    assert [c[:2] for c in calls] == [(0, 4), (1, 4), (2, 4), (3, 4)]
    assert sol.extremals and sol.extremals[0]["cost"] == pytest.approx(sol.cost, rel=1e-12)
    costs = [e["cost"] for e in sol.extremals]
    assert costs == sorted(costs)


def test_reuse_compiled(heis):
    ex, cp = heis
    s1 = solve(cp, ex.T, ex.start, ex.end, starts=1)
    s2 = solve(cp.system, ex.T, ex.start, ex.end, starts=1)
    assert compile(cp.system).model is cp.model
    assert s1.cost == pytest.approx(s2.cost, rel=1e-12)


def test_solve_bvp_reference_path(heis, heis_solution):
    ex, cp = heis
    ref = solve(cp, ex.T, ex.start, ex.end, guess=heis_solution, method="solve_bvp", tol=1e-6)
    assert ref.converged
    assert abs(ref.cost - math.pi) <= 1e-5


def test_guess_forms(heis, heis_solution):
    ex, cp = heis
    sol = heis_solution
    for g in (sol, sol.sol, (sol.t, sol.x), sol.x):
        again = solve(cp, ex.T, ex.start, ex.end, guess=g)
        assert again.converged and abs(again.cost - math.pi) < 1e-9


# --------------------------------------------------------------------------- bad inputs
@pytest.mark.parametrize("T, why", [(0.0, "T must be"), (-1.0, "T must be"), (float("inf"), "T must be"),
                                    (float("nan"), "T must be"), ("1", "T must be a real number"),
                                    (True, "T must be a real number"), (None, "T must be a real number"),
                                    (1j, "T must be a real number")])
def test_bad_T(heis, T, why):
    ex, cp = heis
    with pytest.raises(BHError, match=why):
        solve(cp, T, ex.start, ex.end)


@pytest.mark.parametrize("kw, why", [({"seed": -1}, "seed must be ≥ 0"), ({"seed": 1.5}, "seed must be an integer"),
                                     ({"seed": True}, "seed must be an integer"),
                                     ({"progress": 5}, "progress must be True, False, None or a callable")])
def test_bad_seed_and_progress_are_named(heis, kw, why):
    """A fractional seed was truncated silently and a negative one failed inside numpy; both are refused by name,
    for either method."""
    ex, cp = heis
    for method in ("indirect", "direct"):
        with pytest.raises(BHError, match=why):
            solve(cp, 1.0, ex.start, ex.end, method=method, **kw)


def test_bad_boundary_values(heis):
    ex, cp = heis
    x, y, z = ex.basis.q
    with pytest.raises(SymbolError, match="missing.*z"):
        solve(cp, 1.0, {x: 0, y: 0}, ex.end)
    with pytest.raises(SymbolError, match="free at that end.*u_2"):
        solve(cp, 1.0, dict(ex.start, u_2=0.0), ex.end)
    with pytest.raises(SymbolError, match="not states.*w"):
        solve(cp, 1.0, ex.start, dict(ex.end, w=1.0))
    with pytest.raises(BHError, match="must be finite"):
        solve(cp, 1.0, ex.start, {x: 0, y: 0, z: float("nan")})
    with pytest.raises(BHError, match="must be finite"):
        solve(cp, 1.0, {x: float("inf"), y: 0, z: 0}, ex.end)


def test_bad_guess_shape(heis):
    ex, cp = heis
    with pytest.raises(ShapeError):
        solve(cp, 1.0, ex.start, ex.end, guess=np.zeros((5, 10)))
    with pytest.raises(ShapeError):
        solve(cp, 1.0, ex.start, ex.end, guess=lambda t: np.zeros((6, 2)))
    # A function of t that ignores t: named as such, not as a grid of one time point.
    with pytest.raises(ShapeError, match=r"one column per time point.*got \(3,\)"):
        solve(cp, 1.0, ex.start, ex.end, guess=lambda t: [0.0, 0.0, 1.0])
    with pytest.raises(ShapeError, match=r"one column per time point.*got \(\)"):
        solve(cp, 1.0, ex.start, ex.end, guess=lambda t: 0.0)
    with pytest.raises(ShapeError):
        solve(cp, 1.0, ex.start, ex.end, guess=(np.linspace(0, 1, 4), np.zeros((6, 5))))


def test_missing_parameters():
    ex = E.falling_disc()
    S = kinematic_optimal_control(ex.basis, ex.cost)
    with pytest.raises(SymbolError, match=r"\['r'\]"):
        solve(S, ex.T, ex.start, ex.end)
    with pytest.raises(SymbolError, match="not parameters"):
        solve(S, ex.T, ex.start, ex.end, parameters={"r": 1.0, "q": 2.0})


def test_singular_start_detected(heis):
    """The straight-line guess (u ≡ 0, μ = 0) makes z(T) insensitive to every unknown.

    What is detected: the least-squares Newton step at the first iteration
    leaves more than 10⁻⁶ of the residual outside the range of the Jacobian.
    """
    ex, cp = heis
    straight = np.zeros((6, 11))
    straight[2] = np.linspace(0, 1, 11)
    with pytest.raises(SingularError, match="singular at the start"):
        solve(cp, 1.0, ex.start, ex.end, guess=straight, on_singular="raise")
    sol = solve(cp, 1.0, ex.start, ex.end, guess=straight)  # default: perturb
    assert sol.info["singular_starts"] == 1
    assert sol.converged and abs(sol.cost - math.pi) <= 1e-9 * math.pi


def test_not_converged(heis):
    """One Newton iteration from a random smooth seed cannot converge (a collocation seed with its costate
    estimates is now good enough for one iteration on Heisenberg)."""
    ex, cp = heis
    with pytest.raises(ConvergenceError) as err:
        solve(cp, 1.0, ex.start, ex.end, max_iter=1, starts=1, seeding="random")
    assert err.value.solution is not None and not err.value.solution.converged
    sol = solve(cp, 1.0, ex.start, ex.end, max_iter=1, starts=1, seeding="random", raise_on_failure=False)
    assert not sol.converged and sol.reason


def test_verify_catches_a_wrong_solution(heis_solution):
    sol = copy.copy(heis_solution)
    assert verify(sol).converged and sol.status == 0
    bad = copy.copy(heis_solution)
    bad.x = heis_solution.x.copy()
    bad.x[3, len(bad.t) // 2] += 1e-3  # corrupt u_2 at one mesh point: the interpolant is wrong there
    bad.sol = bvp_module.result.dense(heis_solution._compiled, bad.t, bad.x)
    verify(bad)
    assert not bad.converged and bad.status == 3 and "deviation" in bad.reason and np.isnan(bad.cost)
    worse = copy.copy(heis_solution)
    worse.x = heis_solution.x.copy()
    worse.x[5] *= 1.01  # a wrong multiplier everywhere: the independent residual asks for a large correction
    worse.sol = bvp_module.result.dense(heis_solution._compiled, worse.t, worse.x)
    verify(worse)
    assert not worse.converged and "correction" in worse.reason


# --------------------------------------------------------------------------- plotting
def test_plot(heis_solution):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = heis_solution.plot()
    labels = [a.get_ylabel() for a in fig.axes]
    assert "$x$" in labels and r"$\mu_{1}$" in labels and "$u_{2}$" in labels
    assert all(a.get_xlabel() in ("t [s]", "$x$") for a in fig.axes)
    assert any(a.get_xlabel() == "$x$" and a.get_ylabel() == "$y$" for a in fig.axes)  # the planar path
    plt.close(fig)
    fig, ax = plt.subplots()
    assert heis_solution.plot(ax=ax) is fig
    plt.close(fig)


def test_finer_collocation_seed_when_a_coarse_one_fails(heis, monkeypatch):
    """A collocation seed from which Newton fails escalates to its own 4× finer collocation."""
    from bhutils.bvp import seeding

    ex, cp = heis
    real = seeding.collocation_seeds
    calls = []

    def first_seed_is_useless(tp, count, **kw):
        seeds, note = real(tp, count, **kw)
        calls.append(kw["intervals"])
        s0 = seeds[0]
        finer = s0.refine

        def refine():
            calls.append("refine")
            return finer()

        seeds[0] = seeding.Seed(label=s0.label, kind="collocation", t=s0.t, X=np.full_like(s0.X, 1e6),
                                cost=s0.cost, index=0, refine=refine)
        return seeds, note

    monkeypatch.setattr(seeding, "collocation_seeds", first_seed_is_useless)
    # Two meshes (16, 32 segments) are enough to fail before escalating; each further one compiles kernels.
    sol = solve(cp, 1.0, ex.start, ex.end, starts=1, max_segments=32)
    assert calls == [3, "refine"]
    assert sol.converged and abs(sol.cost - math.pi) <= 1e-9 * math.pi
    assert sol.info["attempts"][0]["seed"] == "collocation 0 (4× finer)"
    assert sol.info["attempts"][0]["escalations"]


def _useless(seed, **kw):
    """The seed with its states replaced by nonsense (Newton cannot converge from it)."""
    from bhutils.bvp import seeding

    fields = dict(label=seed.label, kind="collocation", t=seed.t, X=np.full_like(seed.X, 1e6), cost=seed.cost,
                  index=seed.index, refine=seed.refine)
    fields.update(kw)
    return seeding.Seed(**fields)


def test_a_failed_seed_escalates_to_the_fine_collocation_before_random_continuation(heis, monkeypatch):
    """When the coarse and the 4× finer seeds both fail, the fine (32-interval) collocation of the same
    minimum is tried next, and the random-continuation fallback is not needed."""
    from bhutils.bvp import search, seeding

    ex, cp = heis
    real = seeding.collocation_seeds
    asked = []

    def both_coarse_seeds_useless(tp, count, **kw):
        seeds, note = real(tp, count, **kw)
        s0 = seeds[0]

        def refine(finer=None):
            asked.append(finer)
            out = s0.refine(finer)
            return out if finer is not None else _useless(out, refine=None)

        seeds[0] = _useless(s0, refine=refine)
        return seeds, note

    def no_random_fallback(*a, **k):
        raise AssertionError("random continuation was reached")

    monkeypatch.setattr(seeding, "collocation_seeds", both_coarse_seeds_useless)
    monkeypatch.setattr(search.seeding, "random_seed", no_random_fallback)
    sol = solve(cp, 1.0, ex.start, ex.end, starts=1, max_segments=32)
    assert asked == [None, seeding.FINE_INTERVALS]
    assert sol.converged and abs(sol.cost - math.pi) <= 1e-9 * math.pi
    assert sol.info["attempts"][0]["seed"] == f"collocation 0 ({seeding.FINE_INTERVALS} intervals)"


def test_a_twin_of_a_failed_seed_is_not_refined_again(heis, monkeypatch, refined):
    """Two starts that reach the same collocation minimum: when the first fails, the second would fail the
    same way, so it is recorded as its twin instead of being refined (and escalated) again."""
    from bhutils.bvp import seeding

    ex, cp = heis
    real = seeding.collocation_seeds

    def two_equal_useless_seeds(tp, count, **kw):
        seeds, note = real(tp, 1, **kw)
        s0 = _useless(seeds[0], refine=None)
        twin = _useless(seeds[0], refine=None, index=1, label="collocation 1")
        return [s0, twin], note

    monkeypatch.setattr(seeding, "collocation_seeds", two_equal_useless_seeds)
    sol = solve(cp, 1.0, ex.start, ex.end, starts=2, max_segments=16, raise_on_failure=False)
    assert "collocation 1" not in refined and "collocation 0" in refined
    twin = sol.info["attempts"][1]
    assert twin["strategy"].startswith("same collocation minimum as collocation 0") and not twin["ok"]


def test_two_seeds_whose_finer_collocations_agree_run_newton_once(heis, monkeypatch, refined):
    """Two coarse seeds fail and their 4× finer collocations are one minimum (the 6-link arm: 3 of its 7):
    the second finer seed stands for the first one's extremal and is not refined again.  It still counts
    as a second seed that reached the extremal (no not-confirmed-minimum)."""
    from dataclasses import replace

    from bhutils.bvp import search, seeding

    ex, cp = heis
    real = seeding.collocation_seeds

    def two_useless_seeds_one_finer_minimum(tp, count, **kw):
        seeds, note = real(tp, 1, **kw)
        finer = seeds[0].refine()
        out = []
        for i in (0, 1):
            def refine(n=None, i=i):
                return replace(finer, label=f"collocation {i} (4× finer)", index=i) if n is None else None

            out.append(_useless(seeds[0], refine=refine, index=i, label=f"collocation {i}",
                                X=np.full_like(seeds[0].X, 1e6 * (1 + i))))
        return out, note

    monkeypatch.setattr(seeding, "collocation_seeds", two_useless_seeds_one_finer_minimum)
    monkeypatch.setattr(seeding, "edge_probe_seeds", lambda tp, **kw: [])
    sol = solve(cp, 1.0, ex.start, ex.end, starts=2)
    assert sol.converged and abs(sol.cost - math.pi) <= 1e-8 * math.pi  # Newton's 1.6e-10 residual leaves 2.6e-9
    assert refined == ["collocation 0", "collocation 0 (4× finer)", "collocation 1"]
    twin = next(a for a in sol.info["attempts"] if a["seed"] == "collocation 1 (4× finer)")
    assert twin["strategy"] == "same collocation minimum as collocation 0 (4× finer)" and not twin["ok"]
    assert "not-confirmed-minimum" not in sol.flags
    # A later search of the same call (the widening repeats the first seeds) takes both from the memo, and
    # escalates neither: the twin stands for the extremal.
    from bhutils.bvp.model import TwoPoint
    from bhutils.bvp.options import SolveOptions

    tp = TwoPoint.build(cp, 1.0, ex.start, ex.end)
    opts = SolveOptions.from_call(None, method="indirect", starts=2)
    memo, escalated = {}, []
    monkeypatch.setattr(search.Search, "_escalate", lambda self, i: escalated.append(i))
    for _ in range(2):
        refined.clear()
        s_ = search.Search(tp, opts, memo)
        s_.refine_all(search.plan(tp, None, opts)[0])
    assert refined == [] and escalated == []
    assert [a.strategy for a in s_.attempts] == ["Newton from the seed",
                                                  "same collocation minimum as collocation 0 (4× finer)"]


def test_cheaper_seed_flag_judges_a_seed_by_its_finest_collocation(heis, monkeypatch):
    """A coarse collocation cost far below the extremal its finer collocation leads to is the coarse grid's
    error, not a cheaper minimum: no cheaper-seed-unresolved flag (before: judged by the coarse cost)."""
    from bhutils.bvp import seeding

    ex, cp = heis
    real = seeding.collocation_seeds

    def coarse_cost_far_too_low(tp, count, **kw):
        seeds, note = real(tp, 1, **kw)
        seeds[0] = _useless(seeds[0], cost=0.1 * seeds[0].cost)  # its 4× finer seed is the real one
        return seeds, note

    monkeypatch.setattr(seeding, "collocation_seeds", coarse_cost_far_too_low)
    sol = solve(cp, 1.0, ex.start, ex.end, starts=1, max_segments=32)
    assert sol.converged and abs(sol.cost - math.pi) <= 1e-9 * math.pi
    assert sol.info["attempts"][0]["seed"] == "collocation 0 (4× finer)"
    assert "cheaper-seed-unresolved" not in sol.flags and "cheaper_seeds" not in sol.info


def _with_an_edge_seed(real, finer_at_edge: bool, finer_cost_factor: float = 1.0):
    """collocation_seeds with a second seed pressed against the chart's edge (its coarse states useless);
    its 4× finer collocation is the real one, at the edge or not, with its cost scaled."""
    from dataclasses import replace

    def seeds_with_edge(tp, count, **kw):
        seeds, note = real(tp, 1, **kw)
        s0 = seeds[0]

        def refine(finer=None):
            out = s0.refine(finer)
            return replace(out, label="collocation 1 (4× finer)", index=1, boundary=finer_at_edge,
                           cost=finer_cost_factor * out.cost)

        edge = _useless(s0, label="collocation 1", index=1, refine=refine, boundary=True)
        return [s0, edge], note

    return seeds_with_edge


def test_an_edge_seed_whose_finer_collocation_leaves_the_edge_is_refined(heis, monkeypatch):
    """A coarse seed at the chart's edge whose 4× finer collocation is inside the chart is an interior seed."""
    from bhutils.bvp import seeding

    ex, cp = heis
    monkeypatch.setattr(seeding, "collocation_seeds", _with_an_edge_seed(seeding.collocation_seeds, False))
    sol = solve(cp, 1.0, ex.start, ex.end, starts=2, max_segments=32)
    second = sol.info["attempts"][1]
    assert second["seed"] == "collocation 1 (4× finer)" and second["ok"]
    # The same extremal to the search's confirmation tolerance (1e-7).  The attempt is not the one returned,
    # and is not verified: it stops at 8e-9 above π (its Newton run on 16 segments stalls at residual 5e-9
    # along the circles' rotation family, and 32 segments × 1 step is accepted at residual 1.6e-10).
    assert abs(second["cost"] - math.pi) <= 1e-7 * math.pi
    assert sol.converged and abs(sol.cost - math.pi) <= 1e-9 * math.pi
    assert "not-confirmed-minimum" not in sol.flags  # the second seed confirms the first


def test_an_edge_seed_is_judged_by_its_finer_collocation(heis, monkeypatch):
    """A seed that stays at the chart's edge is not refined by Newton, but its 4× finer cost decides the flag."""
    from bhutils.bvp import seeding

    ex, cp = heis
    fake = _with_an_edge_seed(seeding.collocation_seeds, True, finer_cost_factor=0.5)
    monkeypatch.setattr(seeding, "collocation_seeds", fake)
    with pytest.warns(UserWarning, match="cheaper-at-singularity"):
        sol = solve(cp, 1.0, ex.start, ex.end, starts=2, max_segments=32)
    assert sol.converged and abs(sol.cost - math.pi) <= 1e-9 * math.pi
    assert "cheaper-at-singularity" in sol.flags
    (record,) = sol.info["cheaper_seeds"]
    assert record["seed"] == "collocation 1 (4× finer)" and abs(record["cost"] - 0.5 * sol.cost) < 1e-6
    assert sol.info["attempts"][1]["strategy"].startswith("not refined")


def test_an_edge_probe_that_stays_at_the_edge_is_never_a_newton_start(heis, monkeypatch, refined):
    """Even while no extremal is known (the multistart's seed failed first), a probe whose 4× finer
    collocation still presses against the chart's edge is kept as evidence, not refined by Newton."""
    from dataclasses import replace

    from bhutils.bvp import seeding

    ex, cp = heis
    real = seeding.collocation_seeds

    def one_useless_seed(tp, count, **kw):
        seeds, note = real(tp, 1, **kw)
        s0 = seeds[0]

        def refine(finer=None):  # useless 4× finer; the fine collocation after every seed is the real one
            out = s0.refine(finer)
            return out if finer is not None else _useless(out, refine=None)

        return [_useless(s0, refine=refine)], note

    def one_edge_probe(tp, **kw):
        s0 = real(tp, 1, intervals=kw["intervals"], tol=kw["tol"], seed=kw["seed"])[0][0]

        def refine(finer=None):
            return replace(s0.refine(finer), label="edge probe 0 (4× finer)", index=seeding.EDGE_PROBE_INDEX,
                           boundary=True, cost=0.5 * s0.cost)

        return [replace(s0, label="edge probe 0", index=seeding.EDGE_PROBE_INDEX, refine=refine, boundary=True)]

    monkeypatch.setattr(seeding, "collocation_seeds", one_useless_seed)
    monkeypatch.setattr(seeding, "edge_probe_seeds", one_edge_probe)
    with pytest.warns(UserWarning, match="cheaper-at-singularity"):
        sol = solve(cp, 1.0, ex.start, ex.end, starts=1, max_segments=32)
    assert sol.converged and abs(sol.cost - math.pi) <= 1e-9 * math.pi  # the multistart seed's escalation
    assert sol.info["attempts"][0]["seed"] == f"collocation 0 ({seeding.FINE_INTERVALS} intervals)"
    assert not any(label.startswith("edge probe") for label in refined)
    probe = [a for a in sol.info["attempts"] if a["seed"] == "edge probe 0"]
    assert probe and probe[0]["strategy"].startswith("not refined")
    assert sol.info["cheaper_seeds"] == [{"seed": "edge probe 0 (4× finer)", "cost": pytest.approx(0.5 * sol.cost,
                                                                                                 rel=1e-3),
                                          "where": "chart's edge"}]


def test_an_edge_seed_more_than_ten_times_the_best_extremal_gets_no_finer_collocation(heis, monkeypatch):
    """Once an extremal is known, an edge seed far costlier than it gets no finer collocation: a probe at
    8 times the extremal's cost is refined (its finer collocation, at half of it, flags the extremal), one
    at 12 times is recorded without a finer collocation (search.EDGE_MARGIN)."""
    from dataclasses import replace

    from bhutils.bvp import search, seeding

    assert search.EDGE_MARGIN == 9.0
    ex, cp = heis
    real = seeding.collocation_seeds
    finer_made = []

    def two_edge_probes(tp, **kw):
        s0 = real(tp, 1, intervals=kw["intervals"], tol=kw["tol"], seed=kw["seed"])[0][0]
        probes = []
        for j, factor in enumerate((8.0, 12.0)):
            def refine(finer=None, j=j):
                finer_made.append(j)
                return replace(s0.refine(finer), label=f"edge probe {j} (4× finer)", boundary=True,
                               cost=0.5 * s0.cost, index=seeding.EDGE_PROBE_INDEX + j)

            probes.append(replace(s0, label=f"edge probe {j}", index=seeding.EDGE_PROBE_INDEX + j, refine=refine,
                                  boundary=True, cost=factor * s0.cost))
        return probes

    monkeypatch.setattr(seeding, "edge_probe_seeds", two_edge_probes)
    with pytest.warns(UserWarning, match="cheaper-at-singularity"):
        sol = solve(cp, 1.0, ex.start, ex.end, starts=1)
    assert sol.converged and abs(sol.cost - math.pi) <= 1e-9 * math.pi
    assert finer_made == [0]
    costly = [a for a in sol.info["attempts"] if a["seed"] == "edge probe 1"]
    assert costly and costly[0]["strategy"].startswith("not refined: its collocation minimum")
    assert "exceeds the best extremal" in costly[0]["strategy"]
    assert [c["seed"] for c in sol.info["cheaper_seeds"]] == ["edge probe 0 (4× finer)"]


@pytest.mark.parametrize("name", ["heisenberg", "vertical_disc", "falling_disc"])
def test_minimal_and_classical_forms_give_the_same_cost(name):
    """Theorem 1 (2n), Pontryagin (2n) and Lagrange multipliers (2n + m, mass-matrix form) through `solve`.

    The multiplier form needs its constraints a(q)q̇ = 0 at t = 0 (its equations
    carry only their derivatives); `solve` takes them from the system's
    ``start_conditions``.
    """
    from bhutils.classical import kinematic_lagrange_multipliers, kinematic_pmp

    ex = getattr(E, name)()
    par = dict(ex.values) or None
    costs = {}
    for form in (kinematic_optimal_control, kinematic_pmp, kinematic_lagrange_multipliers):
        system = form(ex.basis, ex.cost)
        sol = solve(system, ex.T, ex.start, ex.end, parameters=par)
        assert sol.converged
        costs[form.__name__] = sol.cost
    S = kinematic_lagrange_multipliers(ex.basis, ex.cost)
    assert len(S.start_conditions) == ex.basis.m
    assert max(abs(v) for v in sol.verification["start_conditions"].values()) <= 1e-9
    ref = costs["kinematic_optimal_control"]
    for form, c in costs.items():
        assert abs(c - ref) <= 1e-9 * abs(ref), (form, c, ref)


def test_start_conditions_are_validated():
    x, y = sp.symbols("x y")
    with pytest.raises(SymbolError, match="start_conditions"):
        FirstOrderSystem(states=(x, y), rhs=[y, -x], start_conditions=[x + sp.Symbol("w")])
    S = FirstOrderSystem(states=(x, y), rhs=[y, -x], fixed_start=(x,), fixed_end=(x,), start_conditions=[y])
    with pytest.raises(BHError, match="1 start \\+ 1 start conditions \\+ 1 end conditions for 2 states"):
        solve(S, 1.0, {x: 0.0}, {x: 1.0})


def test_newton_stops_at_once_where_the_segments_blow_up():
    """x' = y, y' = c y on 4 segments from y = 1: with c = 120 a segment multiplies y by e^30, the residual is
    1e13 times the nodes and Newton stops before its first step (each step of such a run cost a dense
    least-squares solve: 1.2 s at 1536 unknowns); with c = 4 (e^1 per segment) it converges."""
    from bhutils.bvp.model import TwoPoint
    from bhutils.bvp.newton import BLOWUP, newton

    x, y = sp.symbols("x y")
    for c, blows_up in ((120, True), (4, False)):
        S = FirstOrderSystem(states=(x, y), rhs=[y, c * y], fixed_start=(x,), fixed_end=(x,))
        tp = TwoPoint.build(compile(S), 1.0, {x: 0.0}, {x: 1.0})
        res = newton(tp, 4, 16, np.ones((2, 4)), tol=1e-10, max_iter=20)
        if blows_up:
            assert res.residual > BLOWUP * 2 and res.iterations == 0 and res.nfev == 1
            assert res.reason.startswith("the integration of the segments blew up")
        else:
            assert res.reason == "" and res.residual < 1e-9


def test_dynamic_classical_form_gives_theorem_2s_cost():
    """The rigid body (m = 0) in the 4n + m Euler–Poisson form, through `solve`, against Theorem 2."""
    from bhutils.classical import dynamic_classical

    ex = E.rigid_body(inertia=(1, 2, 3))
    B = ex.basis
    D = dynamic_classical(B, ex.lagrangian, ex.cost)
    qdot = D.fixed_start[B.n:]

    def ordinary(values):  # (q, u) → (q, q̇ = Φ(q) u)
        q = {c: values[c] for c in B.q}
        Phi = B.Phi.subs(q)
        u = sp.Matrix([values.get(s, 0.0) for s in B.u])
        return {**q, **{v: float(e) for v, e in zip(qdot, Phi * u)}}

    # Both on the chart-literal end point (the representative search is tested elsewhere).
    classical = solve(D, ex.T, ordinary(ex.start), ordinary(ex.end), representatives=False)
    minimal = solve(dynamic_optimal_control(B, ex.lagrangian, ex.cost), ex.T, ex.start, ex.end,
                    representatives=False)
    assert classical.converged and minimal.converged
    assert abs(classical.cost - minimal.cost) <= 1e-9 * minimal.cost


def _heisenberg_loops(x, y, z, loops: int, k: int = 257):
    """Coordinates of a path tracing `loops` equal circles through the origin, enclosing z = 1 in all."""
    t = np.linspace(0.0, 1.0, k)
    r = 1.0 / math.sqrt(2 * math.pi * loops)  # z = ∫(y ẋ − x ẏ) dt = 2 · (area) for these clockwise loops
    th = 2 * math.pi * loops * t
    X, Y = r * (1 - np.cos(th)), r * np.sin(th)
    Z = np.concatenate([[0.0], np.cumsum(0.5 * (Y[1:] + Y[:-1]) * np.diff(X) - 0.5 * (X[1:] + X[:-1]) * np.diff(Y))])
    return {x: X, y: Y, z: Z * (1.0 / Z[-1])}


def test_the_cheapest_extremal_is_returned_not_the_first(heis):
    """Two guesses that reach extremals of clearly different cost (one loop π|a|/T, two loops 2π|a|/T):
    whichever comes first, the indirect solver returns the cheaper one and lists both.  The direct
    solver reaches π from either guess (the double loop is an extremal, not a local minimum of the
    discretised problem), in either order."""
    from bhutils.direct import solve_direct

    ex, cp = heis
    x, y, z = ex.basis.q
    one, two = (_heisenberg_loops(x, y, z, n) for n in (1, 2))
    start, end = {x: 0, y: 0, z: 0}, {x: 0, y: 0, z: 1}
    for guesses in ([two, one], [one, two]):
        sol = solve(cp, 1.0, start, end, guess=guesses)
        _assert_good(sol)
        assert abs(sol.cost - math.pi) <= 1e-9 * math.pi
        costs = sorted(e["cost"] for e in sol.extremals)
        assert costs[0] == pytest.approx(math.pi, rel=1e-9)
        assert any(c == pytest.approx(2 * math.pi, rel=1e-7) for c in costs)   # the double loop was found too
    tg = np.linspace(0.0, 1.0, 257)

    def path(g):  # the direct solver takes a guess of its states (x, y, z) as a function of t
        return lambda t: np.vstack([np.interp(np.atleast_1d(t), tg, g[c]) for c in (x, y, z)])

    for guesses in ([two, one], [one, two]):
        d = solve_direct(ex, 1.0, start, end, intervals=24, guess=[path(g) for g in guesses])
        assert d.converged and d.cost == pytest.approx(math.pi, rel=1e-4)


def test_an_extremal_that_no_second_seed_confirms_widens_the_default_search(monkeypatch):
    """The dynamic vertical disc to a random end point (from benchmarks/robustness.py): three seeds give one
    extremal at 139.09 that no other seed confirms.  With three default seeds (until 2026-12-25) the default
    then asked six, the first three being the same, and returned the minimum 109.5498 (the 12-start direct
    reference); the six default seeds of today reach it at once, and the widening doubles them in turn."""
    from bhutils.bvp import driver, search

    ex = E.vertical_disc(dynamic=True)
    S = dynamic_optimal_control(ex.basis, ex.lagrangian, ex.cost)
    x, y, th, ph = ex.basis.q
    end = {**ex.end, x: 0.7313616234063982, y: -0.8348692274916687, th: 1.0087697069254973,
           ph: -0.25790330816772}
    three = solve(S, ex.T, ex.start, end, starts=3)
    assert three.converged and "not-confirmed-minimum" in three.flags and three.cost > 139.0
    sol = solve(S, ex.T, ex.start, end)
    _assert_good(sol)
    assert sol.cost == pytest.approx(109.54980670598951, rel=1e-9)
    assert solve(S, ex.T, ex.start, end, starts=6).cost == pytest.approx(sol.cost, rel=1e-12)
    monkeypatch.setattr(driver, "DEFAULT_STARTS", 3)
    monkeypatch.setattr(search, "DEFAULT_STARTS", 3)
    widened = solve(S, ex.T, ex.start, end)
    assert widened.info["widened"]["starts"] == 6 and widened.info["widened"]["cost_before"] == pytest.approx(three.cost)
    assert widened.cost == pytest.approx(sol.cost, rel=1e-9)


def test_start_0s_mirror_image_finds_the_other_branch_of_a_nearly_symmetric_problem():
    """The dynamic vertical disc near the paper's sideways shift (end point 4 of benchmarks/solve_times.py):
    the default's three starts reach extremals of 349.43 (twice) and 954.1, and it used to return 349.43
    unflagged.  Start 0, the straight path with a small bump, picks one of two mirror-image branches; its
    mirror image, a seed of every solve, reaches the other, whose minimum is 179.5306.  An 8-start direct
    multistart on 48 intervals does no better, and the collocation on 64 intervals seeded with the
    extremal agrees to 1e-9."""
    from bhutils.direct import solve_direct

    ex = E.vertical_disc(dynamic=True)
    S = dynamic_optimal_control(ex.basis, ex.lagrangian, ex.cost)
    q = ex.basis.q
    start = {**ex.start, **dict(zip(q, (-0.014596139799103552, 0.00885953360776327, 0.001014172899029036,
                                        -0.007590324977641774)))}
    end = {**ex.end, **dict(zip(q, (-0.0005665856467284361, 1.01557951337396, 0.017361740638249985,
                                    -0.005688192131637191)))}
    sol = solve(S, ex.T, start, end)
    _assert_good(sol)
    assert sol.info["attempts"][0]["seed"] == "collocation 0, mirrored" and sol.cost < 180.0
    assert min(e["cost"] for e in sol.extremals) == pytest.approx(sol.cost, rel=1e-12)
    multistart = solve_direct(ex, ex.T, start, end, intervals=48, starts=8)
    assert multistart.converged and sol.cost <= multistart.cost * (1 + 1e-9)
    seeded = solve_direct(ex, ex.T, start, end, intervals=64, guess=sol)
    assert seeded.converged and seeded.cost == pytest.approx(sol.cost, rel=1e-9)


def test_a_seed_whose_newton_run_leaves_its_basin_is_refined_from_its_finer_collocation():
    """The kinematic car to draw 17 of benchmarks/robustness.py: the cheapest 3-interval collocation minimum
    (5.513, reached by three of the four starts) led Newton to an extremal of 6.060, and the default returned
    another of 5.5377 unflagged.  An extremal more than 5 % costlier than its own seed means that Newton left
    the seed's basin; the seed's 4× finer collocation then reaches the minimum 5.48222, which a 12-start
    direct multistart on 16 intervals does not beat and a 64-interval collocation seeded with it confirms.
    (That was with the multipliers recovered from the seeds' coordinates; with the collocations' estimates
    the default reaches 5.48222 from its first seed.)"""
    from bhutils.bvp import seeding
    from bhutils.direct import solve_direct

    car = E.car()
    S = kinematic_optimal_control(car.basis, car.cost)
    end = {**car.end, **dict(zip(car.basis.q, (-0.446206491997557, -0.500667847143712, -1.018716735900277,
                                              -0.03167399221543632)))}
    default = solve(S, car.T, car.start, end)  # the seeds' own multiplier estimates reach it directly
    assert default.converged and default.cost < 5.49
    # With recovered multipliers (the seeds of the forms other than Theorems 1 and 2) Newton leaves the basin.
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(seeding, "ESTIMATED", {})
        sol = solve(S, car.T, car.start, end)
    _assert_good(sol)
    assert sol.cost == pytest.approx(default.cost, rel=1e-9)
    assert sol.info["attempts"][0]["seed"] == "collocation 0, mirrored (4× finer)" and sol.cost < 5.49
    assert set(sol.flags) <= {"not-confirmed-minimum"}
    multistart = solve_direct(S, car.T, car.start, end, intervals=16, starts=12, seed=1, chart=True)
    assert multistart.converged and sol.cost <= multistart.cost * (1 + 1e-9)
    seeded = solve_direct(S, car.T, car.start, end, intervals=64, guess=sol, chart=True)
    assert seeded.converged and seeded.cost == pytest.approx(sol.cost, rel=1e-7)


def test_a_coarse_grid_that_misjudges_the_costs_is_replaced_by_a_finer_one():
    """The planar 3-link arm (Theorem 2) to a random rest configuration: the 3-interval collocation seeds cost
    214–370 for motions of 354–359 (a median gap of 30 %).  A coarse grid that misjudges the costs that much
    also misplaces the basins, so the default search is repeated on 12 intervals.  Until 2026-12-25 every
    coarse seed led to the extremal 359.41, and the reseeded search found the minimum 353.680.  Since the
    collocations of a state-dependent mass matrix carry the accelerations as variables, and the seeds recover
    their jerks and costates with more damping, a coarse seed reaches it in the first search; the draw of
    the widened-search test below needs the finer grid.  A 12-start direct multistart on 16 intervals finds
    the same motion, and a 48-interval collocation seeded with the extremal agrees."""
    from bhutils.direct import solve_direct

    arm = E.planar_arm(3)
    S = dynamic_optimal_control(arm.basis, arm.lagrangian, arm.cost)
    end = {**arm.end, **dict(zip(arm.basis.q, (-0.5697149487420619, -0.3805048982444088, -0.1138535845738573)))}
    sol = solve(S, arm.T, arm.start, end)
    _assert_good(sol)
    record = sol.info["reseeded"]
    assert record["collocation_intervals"] == 12 and record["seed_error"] > 0.2
    assert sol.cost < 353.7
    # The arm is stiff for a uniform grid: these collocations fail their re-integration check (deviation
    # 0.02 at N = 16), so their NLP costs are compared, to the grid's accuracy.
    multistart = solve_direct(arm, arm.T, arm.start, end, intervals=16, starts=12, seed=1, raise_on_failure=False)
    assert multistart.solver_success and multistart.attempt_cost == pytest.approx(sol.cost, rel=1e-3)
    seeded = solve_direct(arm, arm.T, arm.start, end, intervals=48, guess=sol, raise_on_failure=False)
    assert seeded.solver_success and seeded.attempt_cost == pytest.approx(sol.cost, rel=1e-5)


def test_after_a_reseeding_the_widened_search_draws_from_the_finer_grid(heis, monkeypatch):
    """Where the coarse seeds misjudged the costs (the reseeding condition) the search is first repeated on
    the 4× finer grid; if the extremal is then still not confirmed by a second seed, the widened search
    draws its extra seeds from that finer grid, under its rules (its bar, no random continuation).  A
    3-link arm's default reached 507.77 on the reseeded grid, and the widened search the minimum 418.94
    (below).  Where only the widening's condition holds, it runs on the default grid, as before."""
    from bhutils.bvp import driver

    ex, cp = heis
    searches = []
    real = driver._search_again

    def spy(tp, guess, sol, opts, memo, name, record, bar=None, stage=None):
        searches.append((name, stage or name, opts.collocation_intervals, opts.starts, bar is not None))
        return real(tp, guess, sol, opts, memo, name, record, bar, stage)

    monkeypatch.setattr(driver, "_search_again", spy)
    monkeypatch.setattr(driver, "_should_widen", lambda sol, guess, opts: sol.converged)
    monkeypatch.setattr(driver, "_should_reseed", lambda sol, guess, opts: sol.converged)
    sol = solve(cp, ex.T, ex.start, ex.end)
    assert searches == [("reseeded", "reseeded", 12, None, True), ("widened", "reseeded", 12, 12, True)]
    assert sol.info["reseeded"]["collocation_intervals"] == 12 and sol.info["widened"]["collocation_intervals"] == 12
    assert sol.converged and sol.cost == pytest.approx(math.pi, rel=1e-9)
    searches.clear()
    monkeypatch.setattr(driver, "_should_reseed", lambda sol, guess, opts: False)
    sol = solve(cp, ex.T, ex.start, ex.end)
    assert searches == [("widened", "widened", 3, 12, False)] and sol.info["widened"]["starts"] == 12


def test_a_widened_search_on_the_reseeded_grid_finds_the_minimum():
    """The 3-link arm to (−0.943, −0.704, 0.856) at rest: the 3-interval seeds misjudge the costs by 42 % and
    lead to 725.80; the reseeded search on 12 intervals reaches 507.77, found by one seed only; the widened
    search, 6 starts on 12 intervals, reaches 418.935 (that was with three default seeds; the six of today
    reach it in the first search).  A 12-start direct multistart on 16 intervals finds
    the same motion (418.86 on that grid, 5 of its 12 starts), and a 48-interval collocation seeded with the
    extremal agrees.  (Before the widening ran after a reseeding, the default returned 507.77, flagged
    not-confirmed-minimum only.)"""
    from bhutils.bvp import driver, search
    from bhutils.direct import solve_direct

    arm = E.planar_arm(3)
    S = dynamic_optimal_control(arm.basis, arm.lagrangian, arm.cost)
    end = {**arm.end, **dict(zip(arm.basis.q, (-0.9426219832561109, -0.7041478308450881, 0.856422045920739)))}
    sol = solve(S, arm.T, arm.start, end)  # six default seeds reach the minimum at once
    _assert_good(sol)
    assert sol.cost < 419.0
    with pytest.MonkeyPatch.context() as m:  # the three default seeds of that time
        m.setattr(driver, "DEFAULT_STARTS", 3)
        m.setattr(search, "DEFAULT_STARTS", 3)
        three = solve(S, arm.T, arm.start, end)
    assert three.info["reseeded"]["cost_before"] > 725 and three.info["widened"]["cost_before"] > 507
    assert three.cost == pytest.approx(sol.cost, rel=1e-9)
    multistart = solve_direct(arm, arm.T, arm.start, end, intervals=16, starts=12, seed=1, raise_on_failure=False)
    assert multistart.solver_success and multistart.attempt_cost == pytest.approx(sol.cost, rel=1e-3)
    seeded = solve_direct(arm, arm.T, arm.start, end, intervals=48, guess=sol, raise_on_failure=False)
    assert seeded.solver_success and seeded.attempt_cost == pytest.approx(sol.cost, rel=1e-5)


def test_a_reseeded_search_tries_no_random_seed_for_a_failed_collocation_start(heis, monkeypatch):
    """A failed start of the first search is replaced by the random seed of its index, with continuation; in a
    reseeded search it is not (the first search had its random seeds; the 6-link arm's reseeding spent 26 s on
    one and reached nothing), unless the finer grid gave no seed at all."""
    from bhutils.bvp import search as search_module
    from bhutils.bvp import seeding
    from bhutils.bvp.model import TwoPoint
    from bhutils.bvp.options import SolveOptions

    ex, cp = heis
    tp = TwoPoint.build(cp, ex.T, ex.start, ex.end)
    opts = SolveOptions()
    real = seeding.collocation_seeds
    all_failed = {"on": False}

    def start_1_fails(tp_, count, **kw):
        seeds, note = real(tp_, count, **kw)
        return ([None] * len(seeds) if all_failed["on"] else [None if i == 1 else s for i, s in enumerate(seeds)]), note

    monkeypatch.setattr(seeding, "collocation_seeds", start_1_fails)
    labels = [s.label for s, _ in search_module.plan(tp, None, opts)[0]]
    assert "random 1" in labels
    labels = [s.label for s, _ in search_module.plan(tp, None, opts, reseeded=True)[0]]
    assert not any(lab.startswith("random") for lab in labels) and "collocation 0" in labels
    all_failed["on"] = True
    labels = [s.label for s, _ in search_module.plan(tp, None, opts, reseeded=True)[0]]
    assert [lab for lab in labels if lab.startswith("random")] == [f"random {i}" for i in range(DEFAULT_STARTS)]


def test_a_search_that_will_be_reseeded_spends_no_escalation_on_its_failed_seeds(heis, monkeypatch):
    """When the converged seeds show that the coarse grid misjudges the costs by more than RESEED_ERROR, the
    driver repeats the search on a 4× finer grid; the first search then escalates no failed seed (the 6-link
    arm's escalations took 34 of its 59 s, on seeds costing 168–217 for motions of 949–959).  A search that
    is not followed by a reseeded one (``reseeds=False``), or whose seeds judge the costs well, escalates."""
    import numpy as np

    from bhutils.bvp import search as search_module
    from bhutils.bvp import seeding
    from bhutils.bvp.globalise import Attempt
    from bhutils.bvp.model import TwoPoint
    from bhutils.bvp.options import SolveOptions

    ex, cp = heis
    tp = TwoPoint.build(cp, ex.T, ex.start, ex.end)
    refined = []
    monkeypatch.setattr(search_module, "refine",
                        lambda tp_, seed, opts, rng, **kw: refined.append(seed.label) or Attempt(seed=seed, V=None,
                                                                                               M=0, K=0))

    def escalations(reseeds: bool, seed_cost: float) -> list:
        search = search_module.Search(tp, SolveOptions(), reseeds=reseeds)
        t, X = np.linspace(0, 1, 3), np.zeros((tp.n, 3))
        good = seeding.Seed(label="collocation 0", kind="collocation", t=t, X=X, cost=seed_cost)
        bad = seeding.Seed(label="collocation 1", kind="collocation", t=t, X=X, cost=seed_cost, index=1,
                           refine=lambda N=None: None)
        search.attempts = [Attempt(seed=good, V=None, M=16, K=2, ok=True, cost=math.pi),
                           Attempt(seed=bad, V=None, M=16, K=2, origin=bad)]
        search._rngs[1] = np.random.default_rng(0)
        refined.clear()
        search._escalate(1)
        return search.attempts[1].escalations

    misjudged = 0.5 * math.pi  # a 50 % seed error
    assert search_module.RESEED_ERROR < 0.5
    deferred = escalations(True, misjudged)
    assert refined == [] and any(e.startswith("escalation deferred") for e in deferred)
    escalations(False, misjudged)
    assert refined == ["random 1"]
    escalations(True, 0.99 * math.pi)
    assert refined == ["random 1"]


def test_a_seeding_start_past_the_iteration_limit_counts_as_failed(heis, monkeypatch):
    """The seeding grid's collocations stop at SEED_MAX_ITER IPOPT iterations (a start that needs more is
    wandering: one of the 6-link arm took 1170); with a limit no start meets, every start fails, and the
    default still solves Heisenberg from the random seeds that replace them."""
    from bhutils.bvp import seeding

    ex, cp = heis
    monkeypatch.setattr(seeding, "SEED_MAX_ITER", 2)
    sol = solve(cp, ex.T, ex.start, {**ex.end, ex.basis.q[0]: 0.3})
    assert sol.info["seeding"].startswith("collocation seeds") and ", 0 converged" in sol.info["seeding"]
    assert sol.converged and all(a["seed"].startswith("random") for a in sol.info["attempts"])


def test_a_reseeded_search_whose_cheaper_seeds_fail_flags_the_extremal(monkeypatch):
    """The chained form with 7 coordinates to a random end point (draw 1 of benchmarks/unseen_systems.py):
    two seeds reach 45.195, whose coarse seeds misjudged it by 32 %; the reseeded search on 12 intervals
    has a collocation minimum of 42.52, below that extremal's 45.12 on the same grid, and Newton fails from
    it (the 12-start direct reference is 42.572).  The extremal used to be returned as a plain success;
    it is now flagged cheaper-seed-unresolved, which warns.  (That was with the multipliers recovered from
    the seeds' coordinates; with the collocations' estimates the default reaches 42.572.)"""
    from bhutils.bvp import driver, seeding

    ex = E.chained_form(7)
    S = kinematic_optimal_control(ex.basis, ex.cost)
    end = dict(zip(ex.basis.q, (0.1435389516304424, -0.02803037842919287, -0.2989740125538314, 0.8666707237761015,
                                -0.27290682071345085, 0.5666015712304322, -0.1183370176793892)))
    default = solve(S, ex.T, ex.start, end)  # the seeds' own multiplier estimates reach the reference
    assert default.converged and default.cost == pytest.approx(42.572, rel=1e-4)
    # With recovered multipliers (by the light recovery step of that time), and without the rescue that now
    # follows such a flag:
    monkeypatch.setattr(seeding, "ESTIMATED", {})
    monkeypatch.setattr(seeding, "SEED_RECOVERY", {"iterations": 1, "reg": 1e-4})
    monkeypatch.setattr(driver, "RESCUE_CANDIDATES", 0)
    with pytest.warns(UserWarning, match="cheaper-seed-unresolved"):
        sol = solve(S, ex.T, ex.start, end)
    assert sol.converged and "cheaper-seed-unresolved" in sol.flags
    record = sol.info["reseeded"]
    assert not record["converged"] and min(record["unresolved_below_bar"]) < 0.99 * record["bar"] < sol.cost


def _chained_constant_control_end(n, v1=1.01, v2=0.52):
    """The chained form's end point that the constant controls (v1, v2) reach at T = 1 (cost ½(v1² + v2²), μ = 0)."""
    ex = E.chained_form(n)
    x = ex.basis.q
    end = {x[0]: v1, x[1]: v2, **{x[k - 1]: v2 * v1 ** (k - 2) / math.factorial(k - 1) for k in range(3, n + 1)}}
    return ex, kinematic_optimal_control(ex.basis, ex.cost), end, 0.5 * (v1**2 + v2**2)


def test_a_suspect_extremal_is_checked_against_the_direct_method_and_restarted():
    """The chained form with 9 coordinates: Newton first finds an extremal 3e-4 costlier whose multipliers
    are about 1e6 and not determined (flagged possibly-abnormal, so suspect).  A fine direct solution is
    cheaper; Newton restarted from it (its first mesh chosen from the guess's sensitivity) reaches the
    minimum.  Until the first mesh was chosen that way, the restart ended 2e-8 off and was refused."""
    ex, S, end, exact = _chained_constant_control_end(9)
    with pytest.warns(UserWarning, match="possibly-abnormal"):
        sol = solve(S, 1.0, ex.start, end)
    assert sol.converged and sol.cost == pytest.approx(exact, rel=1e-10)
    check = sol.info["direct_check"]
    assert check["verdict"] == "restarted from the direct solution"
    assert check["direct_cost"] == pytest.approx(exact, rel=1e-9) and check["cost_before"] > exact * (1 + 1e-5)


def test_a_suspect_extremal_is_refused_when_newton_cannot_reach_the_direct_cost(monkeypatch):
    """The same problem with the direct cross-check made 0.1 % cheaper than any motion: Newton restarted from
    it cannot reach that cost, so the suspect extremal is refused (status 4) instead of returned."""
    from bhutils.bvp import verification

    ex, S, end, exact = _chained_constant_control_end(9)
    real = verification.direct_cross_check

    def too_cheap(tp, *a, **k):
        ref = real(tp, *a, **k)
        ref.attempt_cost = ref.attempt_cost * (1 - 1e-3)
        return ref

    monkeypatch.setattr(verification, "direct_cross_check", too_cheap)
    with pytest.raises(ConvergenceError, match="cost against a fine direct solution") as err:
        solve(S, 1.0, ex.start, end)
    sol = err.value.solution
    assert not sol.converged and sol.status == 4 and math.isnan(sol.cost)
    assert sol.info["direct_check"]["verdict"] == "refused"
    assert sol.attempt_cost > sol.info["direct_check"]["direct_cost"] * (1 + 1e-5)


@pytest.mark.parametrize("n", [10, 12])
def test_the_chained_form_with_10_and_12_coordinates_is_solved_by_default(n):
    """n = 10 and 12 at the constant-control end point, to 1e-9 of the exact minimum ½(v₁² + v₂²) (issue 16's
    accuracy; the chained form's abnormal directions leave extremals 1e-10 apart in cost: n = 12 gave
    0.64525000006 from start 0's mirror image; since the seeds carry the direct multiplier estimates they
    all fail there, and the rescue's ladder reaches it to 3e-16, in about 30 s).  The random seeds
    fail; the mirror seed, or the rescue stage's Newton from a fine direct collocation, with its first
    mesh chosen from the guess's sensitivity, reaches it (n = 12 took about 60 s before, and both raised
    before the rescue stage existed).  Where the extremal was suspect, the direct cross-check agreed or
    restarted Newton (n = 10: the mirror seed's extremal is 2.4e-5 costlier, and the restart with the
    rescue's mesh cap reaches the minimum)."""
    ex, S, end, exact = _chained_constant_control_end(n)
    with pytest.warns(UserWarning, match="possibly-abnormal"):
        sol = solve(S, 1.0, ex.start, end)
    assert sol.converged and sol.cost == pytest.approx(exact, rel=1e-9)
    check = sol.info.get("direct_check")
    if check is not None:  # 32 LG3 intervals: within 1e-6 of the exact cost for these sizes
        assert check["verdict"] in ("agrees", "restarted from the direct solution")
        assert check["direct_cost"] == pytest.approx(exact, rel=1e-6)


def _chained_7_random_end():
    ex = E.chained_form(7)
    S = kinematic_optimal_control(ex.basis, ex.cost)
    end = dict(zip(ex.basis.q, (0.8217872392939818, 0.9978360528992649, -0.9229397224521734, 0.05245976909946082,
                                0.24740320490095313, -0.5976767528325548, 0.15568513946418228)))
    return ex, S, end


@pytest.fixture(scope="module")
def chained_7():
    """The chained form with 7 coordinates to a random end point, solved three ways: by default; by default
    with the multipliers recovered by differentiating the seeds' coordinates (as for the forms other than
    Theorems 1 and 2); and by the direct method on 256 intervals (a second method).  Two tests read them,
    in one xdist group, so each is computed once."""
    from types import SimpleNamespace

    from bhutils.bvp import seeding

    ex, S, end = _chained_7_random_end()
    default = solve(S, ex.T, ex.start, end)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(seeding, "ESTIMATED", {})
        recovered = solve(S, ex.T, ex.start, end)
    direct = solve(S, ex.T, ex.start, end, method="direct", intervals=256, starts=4)
    return SimpleNamespace(default=default, recovered=recovered, direct=direct)


@pytest.mark.xdist_group("chained-7")
def test_the_direct_estimates_of_the_multipliers_let_the_seeds_solve_what_recovered_ones_could_not(chained_7):
    """With the multipliers recovered by differentiating the seeds' coordinates every seed fails (μ₅ came out
    10⁵ times too large from a 64-interval minimum); with the collocations' own estimates of u^I and μ_σ the
    seeds solve it, with no rescue.  The cost is confirmed by the direct method on 256 intervals."""
    sol, direct, recovered = chained_7.default, chained_7.direct, chained_7.recovered
    assert sol.converged and "rescue" not in sol.info
    assert direct.converged and sol.cost == pytest.approx(direct.cost, rel=1e-8)
    assert all(not a["ok"] for a in recovered.info["rescue"]["failed_seeds"])
    assert recovered.cost == pytest.approx(sol.cost, rel=1e-9)


def test_when_every_seed_fails_the_rescue_seeds_newton_from_a_direct_multistart():
    """The chained form with 9 coordinates to a random end point: every seed fails; Newton from the rescue's
    direct minima (a 12-start multistart on 16 intervals, refined to 32) reaches an extremal, confirmed by a
    128-interval collocation started from it (a second method)."""
    from bhutils.direct import solve_direct

    ex = E.chained_form(9)
    S = kinematic_optimal_control(ex.basis, ex.cost)
    end = dict(zip(ex.basis.q, (-0.623599244607342, -0.04445487797008507, -0.7195288716390278, 0.407133135632477,
                                0.42339036843394906, 0.40584075886362614, -0.1764472568399158, 0.23204504756933697,
                                0.6563894706154156)))
    sol = solve(S, ex.T, ex.start, end)
    rescue = sol.info["rescue"]
    assert rescue["verdict"] == "seeded from a fine direct collocation after every seed failed"
    assert all(not a["ok"] for a in rescue["failed_seeds"]) and "not-confirmed-minimum" in sol.flags
    assert sol.cost <= min(rescue["grids"][0]["direct_costs"]) * (1 + 1e-3)
    seeded = solve_direct(S, ex.T, ex.start, end, intervals=128, guess=sol, chart=True)
    assert seeded.converged and sol.cost == pytest.approx(seeded.cost, rel=1e-7)


@pytest.mark.xdist_group("chained-7")
def test_the_rescue_climbs_a_ladder_of_direct_grids(chained_7):
    """With recovered multipliers Newton fails from the chained form's 32-interval direct minimum (its basin
    is narrower than that grid's error); from the same minimum refined to 64 intervals it converges.
    Confirmed by the direct method on 256 intervals."""
    sol, direct = chained_7.recovered, chained_7.direct
    rescue = sol.info["rescue"]
    assert rescue["verdict"] == "seeded from a fine direct collocation after every seed failed"
    assert max(g["intervals"] for g in rescue["grids"]) > 32
    assert direct.converged and sol.converged and sol.cost == pytest.approx(direct.cost, rel=1e-8)


def test_a_cheaper_direct_minimum_that_newton_cannot_reach_flags_the_extremal(monkeypatch):
    """The same problem with the rescue's ladder cut to 32 intervals: the cheapest direct minimum (49.84) leads
    to no extremal, a costlier one (66.50) does.  It is returned, flagged and with a warning, never as a plain
    success."""
    from bhutils.bvp import driver, seeding

    monkeypatch.setattr(seeding, "ESTIMATED", {})
    monkeypatch.setattr(driver, "RESCUE_INTERVALS", (32,))
    ex, S, end = _chained_7_random_end()
    with pytest.warns(UserWarning, match="cheaper-seed-unresolved"):
        sol = solve(S, ex.T, ex.start, end)
    unresolved = sol.info["rescue"]["unresolved_direct_costs"]
    assert sol.converged and unresolved and max(unresolved) < sol.cost * (1 - 0.01)
    assert "cheaper-seed-unresolved" in sol.flags


def test_when_newton_fails_even_from_the_fine_direct_collocation_the_error_says_use_the_direct_method(monkeypatch):
    """The same problem with the rescue's ladder cut to one candidate on 32 intervals: nothing is verified.
    The error's next step is then the direct method on a finer grid, not the direct guess it already tried;
    that solves it."""
    from bhutils.bvp import driver, seeding

    monkeypatch.setattr(seeding, "ESTIMATED", {})
    monkeypatch.setattr(driver, "RESCUE_INTERVALS", (32,))
    monkeypatch.setattr(driver, "RESCUE_CANDIDATES", 1)
    ex, S, end = _chained_7_random_end()
    with pytest.raises(ConvergenceError) as err:
        solve(S, ex.T, ex.start, end)
    sol = err.value.solution
    assert sol.info["rescue"]["verdict"] == "Newton from the fine direct solutions failed"
    assert "Tried already: Newton from fine direct collocation minima" in str(err.value)
    assert "method='direct', intervals=64" in str(err.value)
    direct = solve(S, ex.T, ex.start, end, method="direct", intervals=64, starts=4)
    assert direct.converged
    assert direct.cost == pytest.approx(min(sol.info["rescue"]["grids"][0]["direct_costs"]), rel=1e-4)


def test_a_solution_that_replaces_another_keeps_the_records_of_the_earlier_stages():
    """The widening's record stayed with the Solution it replaced when the reseeding then found a cheaper
    extremal (a dynamic sleigh's draw): the returned Solution must say every stage that ran."""
    from types import SimpleNamespace

    from bhutils.bvp.driver import _carry_records

    widened = SimpleNamespace(info={"widened": {"starts": 6}, "seeds": 7})
    reseeded = SimpleNamespace(info={"reseeded": {"collocation_intervals": 12}})
    _carry_records(reseeded, widened)
    assert reseeded.info == {"reseeded": {"collocation_intervals": 12}, "widened": {"starts": 6}}
    _carry_records(reseeded, SimpleNamespace(info={"reseeded": {"stale": True}}))
    assert reseeded.info["reseeded"] == {"collocation_intervals": 12}  # its own record is never replaced


def test_when_every_seed_fails_newton_is_seeded_from_a_fine_direct_collocation(heis, monkeypatch):
    """Every seed and every fallback useless: before raising, the default seeds Newton from a fine direct
    collocation of its own, reaches the minimum, and says how it was found and that no second seed
    confirms it."""
    from bhutils.bvp import search, seeding

    ex, cp = heis
    real_seeds, real_random = seeding.collocation_seeds, seeding.random_seed

    def useless_seeds(tp, count, **kw):
        seeds, note = real_seeds(tp, count, **kw)
        return [_useless(s, refine=None) for s in seeds], note

    def useless_random(tp, i, **kw):
        s = real_random(tp, i, **kw)
        return seeding.Seed(label=s.label, kind=s.kind, t=s.t, X=np.full_like(s.X, 1e6), index=s.index)

    monkeypatch.setattr(seeding, "collocation_seeds", useless_seeds)
    monkeypatch.setattr(search.seeding, "random_seed", useless_random)
    sol = solve(cp, 1.0, ex.start, ex.end, max_segments=32)
    assert sol.converged and abs(sol.cost - math.pi) <= 1e-9 * math.pi
    assert sol.info["rescue"]["verdict"].startswith("seeded from a fine direct collocation")
    assert all(not a["ok"] for a in sol.info["rescue"]["failed_seeds"])
    assert "not-confirmed-minimum" in sol.flags


def test_more_starts_never_return_a_costlier_extremal():
    """starts=k+1 runs the seeds of starts=k and more, so its cost is never higher (issue 11).
    On the dynamic vertical disc's end point above, k = 1 … 6 reach 139.09 and then 109.5498.
    (The falling disc with the end tilt θ = 0.02, where starts=2 used to fail, now converges for
    k = 1 … 5, but took 4–130 s per k on the shared machine: too slow for the suite.)"""
    ex = E.vertical_disc(dynamic=True)
    S = dynamic_optimal_control(ex.basis, ex.lagrangian, ex.cost)
    x, y, th, ph = ex.basis.q
    end = {**ex.end, x: 0.7313616234063982, y: -0.8348692274916687, th: 1.0087697069254973,
           ph: -0.25790330816772}
    costs = [solve(S, ex.T, ex.start, end, starts=k).cost for k in range(1, 7)]
    assert all(b <= a * (1 + 1e-9) for a, b in zip(costs, costs[1:])), costs
    assert costs[-1] == pytest.approx(109.54980670598951, rel=1e-9) and costs[0] > costs[-1] * 1.2


def test_a_later_search_on_the_same_grid_solves_only_the_starts_it_has_not_seen(heis, monkeypatch):
    """The call's memo keeps each collocation start: the widening's first starts are not solved again."""
    from bhutils import direct
    from bhutils.bvp import seeding
    from bhutils.bvp.model import TwoPoint

    ex, cp = heis
    tp = TwoPoint.build(cp, 1.0, ex.start, {**ex.end, **{c: 0.3 + v for c, v in ex.end.items()}})
    real, firsts = direct.collocation_starts, []

    def counted(*a, **kw):
        firsts.append((kw["first"], kw["starts"], kw["mirror"]))
        return real(*a, **kw)

    monkeypatch.setattr(direct, "collocation_starts", counted)
    kw = dict(intervals=3, tol=1e-2, seed=0, mirror=True, details=True, max_iter=seeding.SEED_MAX_ITER)
    memo: dict = {}
    few = seeding.collocate(tp, starts=2, memo=memo, **kw)
    more = seeding.collocate(tp, starts=4, memo=memo, **kw)
    assert firsts == [(0, 2, True), (2, 4, False)]  # starts 2 and 3 only; the mirror image was kept too
    assert more[:2] == few[:2] and more[-1] is few[-1] and len(more) == 5
    fresh = seeding.collocate(tp, starts=4, **kw)  # no memo: every start again, to the same minima
    assert [None if s is None else s.attempt_cost for s in fresh] == \
        [None if s is None else s.attempt_cost for s in more]
