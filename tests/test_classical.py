"""Tests of the classical optimal-control forms in bhutils.classical.

Each classical system (ordinary coordinates, multipliers) is shown to have the
same extremals as the minimal Boltzmann–Hamel form: a BH state is mapped to a
classical state and the classical vector field, evaluated there, must equal
the push-forward of the BH vector field (symbolically, or at random points
for the large rigid-body expressions).
"""

from __future__ import annotations

import random

import numpy as np
import pytest
import sympy as sp

from bhutils import BHError, CostError, QuasiBasis, SingularError, SymbolError, examples, solve
from bhutils.classical import (
    dynamic_classical,
    dynamic_pmp,
    euler_poisson_map,
    kinematic_lagrange_multipliers,
    kinematic_pmp,
    kinematic_pmp_map,
    ordinary_boundary,
    pmp_theorem2_map,
    vakonomic,
)
from bhutils.mechanics import constrained_lagrangian
from bhutils.optimal import dynamic_optimal_control, kinematic_optimal_control

from test_basis import is_zero

half = sp.Rational(1, 2)


def along(S, expr):
    return sum(sp.diff(expr, x) * f for x, f in zip(S.states, S.rhs))


def sleigh():
    """A Chaplygin sleigh with its knife edge a distance b behind the reference point (not in the paper)."""
    x, y, th = sp.symbols("x y theta", real=True)
    b = sp.Symbol("b", positive=True)
    Psi = sp.Matrix([[-sp.sin(th), sp.cos(th), -b], [sp.cos(th), sp.sin(th), 0], [0, 0, 1]])
    B = QuasiBasis([x, y, th], Psi, 1, parameters=[b])
    u2, u3 = B.u_free
    return B, half * u2**2 + half * u3**2 + u2 * u3 / 3 + half * y**2 * u3  # a y-dependent cost


KINEMATIC = {
    "heisenberg": lambda: (examples.heisenberg().basis, examples.heisenberg().cost),
    "vertical disc": lambda: (examples.vertical_disc().basis, examples.vertical_disc().cost),
    "falling disc": lambda: (examples.falling_disc().basis, examples.falling_disc().cost),
}


def _lm_residual(B, cost, mu_shift=None, system=None):
    """Residual of the Lagrange-multiplier system at the image of the BH vector field."""
    S = kinematic_optimal_control(B, cost)
    K = system if system is not None else kinematic_lagrange_multipliers(B, cost)
    qd = list(B.kinematics)
    qdd = [along(S, e) for e in qd]
    mu_c = [B.mu[s] - (mu_shift[s] if mu_shift else 0) for s in range(B.m)]
    mud = [along(S, e) for e in mu_c]
    sub = dict(zip(B.qdot, qd))
    sub.update(zip(B.mu, mu_c))
    M = K.mass.subs(sub, simultaneous=True)
    r = K.rhs.subs(sub, simultaneous=True)
    return M * sp.Matrix(qd + qdd + mud) - r, K


@pytest.mark.parametrize("name", list(KINEMATIC))
def test_lagrange_multipliers_equal_theorem_1(name):
    B, cost = KINEMATIC[name]()
    res, K = _lm_residual(B, cost)
    assert K.count == 2 * B.n + B.m and K.size == 2 * B.n + B.m
    assert K.count_formula == "2n+m"
    assert K.fixed_start == K.fixed_end == B.q
    assert all(is_zero(e) for e in res)


def _pmp_residual(B, cost):
    S = kinematic_optimal_control(B, cost)
    P = kinematic_pmp(B, cost)
    C = S.cost
    Pq = sp.Matrix(list(B.mu) + [sp.diff(C, u) for u in B.u_free])
    p_of_x = B.Psi.T * Pq  # p = Ψᵀ(μ, ∂C/∂u)
    n = B.n
    sub = dict(zip(P.states[n:], p_of_x))
    res = [P.rhs[i].subs(sub) - S.rhs[i] for i in range(n)]  # q̇
    res += [P.rhs[n + i].subs(sub) - along(S, p_of_x[i]) for i in range(n)]  # ṗ
    res += [P.controls[str(u)].subs(sub) - u for u in B.u_free]  # w(q, p) = u
    return res, P


@pytest.mark.parametrize("name", list(KINEMATIC) + ["chaplygin sleigh"])
def test_pmp_equals_theorem_1(name):
    B, cost = sleigh() if name == "chaplygin sleigh" else KINEMATIC[name]()
    res, P = _pmp_residual(B, cost)
    assert P.size == 2 * B.n and P.count_formula == "2n"
    assert all(is_zero(e) for e in res)


def test_pmp_heisenberg_printed_control_field():
    E = examples.heisenberg()
    P = kinematic_pmp(E.basis, E.cost)
    x, y, z = E.basis.q
    w1, w2 = (P.controls[k] for k in ("u_2", "u_3"))
    # q̇ = X₁w¹ + X₂w², X₁ = (1, 0, y), X₂ = (0, 1, −x) (§4.2)
    assert is_zero(sp.Matrix(P.rhs[:3]) - (sp.Matrix([1, 0, y]) * w1 + sp.Matrix([0, 1, -x]) * w2))


def test_vakonomic_remark_vertical_disc():
    # §4.1: with C the constrained Lagrangian, Theorem 1 gives the vakonomic motion.  The
    # vakonomic equations use the unconstrained L, which differs off the constraint by terms
    # linear in u^σ, so μ_vak = μ_BH − ∂𝓛/∂u^σ|_{u^σ=0}.
    E = examples.vertical_disc(symbolic=True)
    B = E.basis
    C = constrained_lagrangian(B, E.lagrangian)
    Lq = B.to_quasi(E.lagrangian)
    alpha = [B.constrain(sp.diff(Lq, B.u[s])) for s in B.constrained]
    res, V = _lm_residual(B, C, mu_shift=alpha, system=vakonomic(B, E.lagrangian))
    assert V.count == 2 * B.n + B.m
    assert all(is_zero(e) for e in res)


def test_kinematic_classical_bad_costs():
    B = examples.vertical_disc().basis
    u1, u2, u3, u4 = B.u
    with pytest.raises(CostError, match="constrained quasi-velocities"):
        kinematic_pmp(B, u1 * u3 + u4**2)
    with pytest.raises(CostError, match="not strictly convex"):
        kinematic_pmp(B, half * (u3 + u4) ** 2)
    with pytest.raises(CostError, match="not strictly convex"):
        kinematic_lagrange_multipliers(B, half * (u3 + u4) ** 2)
    with pytest.raises(CostError, match="uniquely"):
        kinematic_pmp(B, u3**4 / 4 + u4**3 / 3)  # ∂C/∂w = p·X has several solutions in w


# ------------------------------------------------------------------ dynamic
def _dynamic_residual(E, points=2, seed=1):
    """Residuals of the Euler–Poisson system at the images of the Theorem 2 flow, at random points.

    Map: q̇, q̈, q⃛, q⁗ are time derivatives of q̇ = Φ_S u^S along the BH flow; the classical
    multiplier is μ_cl = μ_BH − α + β̇ with α_σ = ∂ĝ/∂u^σ, β_σ = ∂ĝ/∂a^σ on the constraint,
    ĝ(q, u, a) the classical integrand in all quasi-variables (ĝ − C = α u^σ + β a^σ + O(2),
    and β a^σ = d/dt(β u^σ) − β̇ u^σ).
    """
    B = E.basis
    S = dynamic_optimal_control(B, E.lagrangian, E.cost)
    D = dynamic_classical(B, E.lagrangian, E.cost)
    n, m = B.n, B.m
    assert D.count == 4 * n + m and D.count_formula == "4n+m"
    # Fixed: q and n − m independent velocities; the constraint and two derivatives at t = 0.
    assert D.fixed_start == D.fixed_end and D.fixed_start[:n] == B.q and len(D.fixed_start) == 2 * n - m
    assert len(D.start_conditions) == 3 * m
    assert len(D.fixed_start) + len(D.start_conditions) + len(D.fixed_end) == D.size
    qd = list(B.kinematics)
    qdd = [along(S, e) for e in qd]
    q3 = [along(S, e) for e in qdd]
    q4 = [along(S, e) for e in q3]
    Qdot = D.states[n:2 * n]
    Qdd = D.states[2 * n:3 * n]
    u_all, a_all = sp.Matrix(B.u), sp.Matrix(B.a)
    qd_all = B.Phi * u_all
    Phidot = sp.Matrix(n, n, lambda i, j: sum(sp.diff(B.Phi[i, j], c) * v for c, v in zip(B.q, qd_all)))
    qdd_all = B.Phi * a_all + Phidot * u_all
    ghat = D.cost.subs(dict(zip(Qdot + Qdd, list(qd_all) + list(qdd_all))), simultaneous=True)
    on = {s: 0 for s in B.u[:m] + B.a[:m]}
    alpha = [sp.diff(ghat, B.u[s]).subs(on) for s in range(m)]
    beta = [sp.diff(ghat, B.a[s]).subs(on) for s in range(m)]
    mu_c = [B.mu[s] - alpha[s] + along(S, beta[s]) for s in range(m)]
    mud = [along(S, e) for e in mu_c]
    rng = random.Random(seed)
    worst = 0.0
    for _ in range(points):
        x = {s: rng.uniform(-0.8, 0.8) for s in S.states}
        x.update({p: v for p, v in E.values.items()})
        ev = lambda e: sp.sympify(e).subs(x).evalf(20)
        y = [ev(e) for e in list(B.q) + qd + qdd + q3 + mu_c]
        v = [ev(e) for e in qd + qdd + q3 + q4 + mud]
        sub = dict(zip(D.states, y))
        sub.update({p: val for p, val in E.values.items()})
        M = D.mass.subs(sub).evalf(20)
        r = D.rhs.subs(sub).evalf(20)
        res = M * sp.Matrix(v) - r
        worst = max(worst, max(abs(float(e)) for e in res))
    return worst


def test_dynamic_classical_vertical_disc():
    assert _dynamic_residual(examples.vertical_disc(dynamic=True)) < 1e-12


def test_dynamic_classical_rigid_body():
    assert _dynamic_residual(examples.rigid_body(inertia=(1, 2, 3)), points=1) < 1e-10


def test_dynamic_classical_bad_input():
    E = examples.vertical_disc(dynamic=True)
    B = E.basis
    Q1, Q3, Q4 = B.Q[0], B.Q[2], B.Q[3]
    with pytest.raises(CostError, match="constrained quasi-forces"):
        dynamic_classical(B, E.lagrangian, Q1**2 + Q3**2)
    L_bad = half * (B.qdot[0] ** 2 + B.qdot[1] ** 2) + half * B.qdot[2] ** 2
    with pytest.raises(SingularError, match="forces cannot be solved for"):
        dynamic_classical(B, L_bad, Q3**2 + Q4**2)


def test_dynamic_classical_boundary_is_square_and_on_the_constraint():
    """(q, q̇_free) at both ends plus a q̇, d/dt(a q̇), d²/dt²(a q̇) = 0 at t = 0: 4n + m conditions."""
    E = examples.vertical_disc(dynamic=True)
    B = E.basis
    D = dynamic_classical(B, E.lagrangian, E.cost)
    xd, yd, thd, phd = B.qdot
    assert D.fixed_start == B.q + (thd, phd)  # ẋ, ẏ follow from the no-slip rows
    x, y, th, ph = B.q
    assert is_zero(D.start_conditions[0] - (xd - sp.cos(ph) * thd))
    end = ordinary_boundary(D, {**E.end, B.u[2]: 2.0, B.u[3]: -1.0})
    assert end == {x: 0.0, y: 1.0, th: 0.0, ph: 0.0, thd: 2.0, phd: -1.0}
    with pytest.raises(SymbolError, match="needs values"):
        ordinary_boundary(D, {x: 0.0})
    with pytest.raises(BHError, match="dynamic_classical"):
        ordinary_boundary(dynamic_optimal_control(B, E.lagrangian, E.cost), E.end)


# ------------------------------------------------------------ dynamic Pontryagin
def test_dynamic_pmp_vertical_disc():
    """§5.2's disc as a minimum principle on (q, u³, u⁴).

    C = 9/8 a₃² + 1/32 a₄², so ∂H/∂a = 0 gives a = (4/9 p_u₃, 16 p_u₄).
    """
    E = examples.vertical_disc(dynamic=True)
    B = E.basis
    P = dynamic_pmp(B, E.lagrangian, E.cost)
    assert P.size == 4 * B.n - 2 * B.m == 12 and P.count_formula == "4n-2m"
    assert P.fixed_start == P.fixed_end == B.q + B.u_free
    assert P.kind == "dynamic" and P.formulation == "dynamic-pmp"
    p_x, p_y, p_th, p_ph, p_u3, p_u4 = P.costates
    u3, u4 = B.u_free
    x, y, th, ph = B.q
    assert P[u3] == sp.Rational(4, 9) * p_u3 and P[u4] == 16 * p_u4
    assert P[p_x] == 0 and P[p_y] == 0  # x, y are cyclic: their costates are the constant μ of §5.2
    assert is_zero(P[p_ph] - u3 * (p_x * sp.sin(ph) - p_y * sp.cos(ph)))
    assert is_zero(P.controls["Q_3"] - sp.Rational(3, 2) * P[u3])  # w₃ = (3/2) θ̈
    assert is_zero(P.controls["Q_4"] - sp.Rational(1, 4) * P[u4])  # w₄ = (1/4) φ̈
    assert is_zero(P.hamiltonian.diff(B.a[2]).subs(B.a[2], P[u3]))  # ∂H/∂a = 0 at the control


def _falling_disc_cost():
    """The falling disc with a cost C(q, u, a) that depends on the coordinates (no Lagrangian needed)."""
    E = examples.falling_disc(dynamic=True)
    B = E.basis
    a1, a2, a3 = B.a[2:]
    u1, u2, u3 = B.u_free
    theta = B.q[1]
    return B, None, half * (a1**2 + a2**2 + a3**2) + half * sp.cos(theta) ** 2 * u1**2 + u2 * a3 / 4, ()


MAP_CASES = {
    "vertical disc": lambda: (lambda E: (E.basis, E.lagrangian, E.cost, ()))(examples.vertical_disc(dynamic=True)),
    "vertical disc, symbolic m, I, J":
        lambda: (lambda E: (E.basis, E.lagrangian, E.cost, ()))(examples.vertical_disc(dynamic=True, symbolic=True)),
    "rigid body, symbolic inertia": lambda: (lambda E: (E.basis, E.lagrangian, E.cost, ()))(examples.rigid_body()),
    "falling disc, C(q, u, a)": _falling_disc_cost,
}


@pytest.mark.parametrize("name", list(MAP_CASES))
def test_dynamic_pmp_is_theorem_2(name):
    """Theorem 2 is the minimum principle on (q, u^I): p_u = ∂C/∂a, p_q = Ψᵀ(μ, κ), and the flows agree.

    The map φ is built from the two systems' own fields (Theorem 2's μ and κ,
    the Pontryagin a(q, u, p_u)); the proof is that φ and its inverse compose to
    the identity and that φ carries Theorem 2's vector field onto Pontryagin's,
    both as simplified differences equal to zero.
    """
    B, L, cost, params = MAP_CASES[name]()
    S = dynamic_optimal_control(B, L, cost, parameters=params)
    phi = pmp_theorem2_map(S)
    P = phi.target
    n, m = B.n, B.m
    p_q, p_u = P.costates[:n], P.costates[n:]
    assert P.size == S.size == 4 * n - 2 * m
    for p, a in zip(p_u, B.a[m:]):
        assert is_zero(phi.forward[p] - sp.diff(S.cost, a))  # p_u = ∂C/∂a
    contracted = B.Phi.T * sp.Matrix([phi.forward[p] for p in p_q])
    assert is_zero(contracted - sp.Matrix(list(B.mu) + list(S.kappa)))  # p_q·Φ_σ = μ_σ, p_q·Φ_I = κ_I
    for mu, s in zip(B.mu, range(m)):
        assert is_zero(phi.backward[mu] - (B.Phi[:, s].T * sp.Matrix(p_q))[0])
    for j, u in zip(B.jerk[m:], B.u_free):  # ȷ is the derivative of a(q, u, p_u) along the flow
        assert is_zero(phi.backward[j] - P.time_derivative(P[u]))
    assert all(is_zero(e) for e in phi.inverse_residual())
    assert all(is_zero(e) for e in phi.vector_field_residual())


def test_pmp_map_detects_a_wrong_vector_field():
    """The residual is not vacuous: a Theorem 2 system with one μ̇ perturbed fails it."""
    E = examples.vertical_disc(dynamic=True)
    S = dynamic_optimal_control(E.basis, E.lagrangian, E.cost)
    mu1 = E.basis.mu[0]
    rhs = sp.Matrix([f + (E.basis.u[2] if s == mu1 else 0) for s, f in zip(S.states, S.rhs)])
    from dataclasses import replace

    bad = replace(S, rhs=rhs)
    res = pmp_theorem2_map(bad, dynamic_pmp(E.basis, E.lagrangian, E.cost)).vector_field_residual()
    assert any(not is_zero(e) for e in res)


@pytest.mark.parametrize("make", [examples.heisenberg, examples.vertical_disc, examples.falling_disc],
                         ids=["Heisenberg", "vertical disc", "falling disc"])
def test_kinematic_pmp_is_theorem_1(make):
    """Theorem 1 is Pontryagin on q: p = Ψᵀ(μ, ∂C/∂u), and the map carries one flow onto the other."""
    E = make()
    B = E.basis
    S = kinematic_optimal_control(B, E.cost)
    phi = kinematic_pmp_map(S)
    p = phi.target.costates
    contracted = B.Phi.T * sp.Matrix([phi.forward[c] for c in p])
    assert is_zero(contracted - sp.Matrix(list(B.mu) + [sp.diff(S.cost, u) for u in B.u_free]))
    assert all(is_zero(e) for e in phi.inverse_residual())
    assert all(is_zero(e) for e in phi.vector_field_residual())
    # numerically: a solution's states map to costates and back
    sol = solve(S, E.T, E.start, E.end, parameters=E.values or None)
    back = phi.apply_inverse(phi.apply(sol.x, E.values), E.values)
    assert np.allclose(back, sol.x, atol=1e-10)
    with pytest.raises(BHError, match="kinematic_optimal_control"):
        kinematic_pmp_map(phi.target)


def test_dynamic_pmp_bad_input():
    E = examples.vertical_disc(dynamic=True)
    B = E.basis
    Q1, Q3, Q4 = B.Q[0], B.Q[2], B.Q[3]
    with pytest.raises(CostError, match="constrained quasi-forces"):
        dynamic_pmp(B, E.lagrangian, Q1**2 + Q3**2)
    with pytest.raises(CostError, match="not strictly convex"):
        dynamic_pmp(B, E.lagrangian, (Q3 + Q4) ** 2)
    with pytest.raises(CostError, match="uniquely"):
        dynamic_pmp(B, None, B.a[2] ** 4 / 4 + B.a[3] ** 3 / 3)
    with pytest.raises(BHError, match="dynamic_optimal_control"):
        pmp_theorem2_map(dynamic_pmp(B, E.lagrangian, E.cost))
    other = examples.vertical_disc(dynamic=True)
    with pytest.raises(BHError, match="same basis"):
        pmp_theorem2_map(dynamic_optimal_control(B, E.lagrangian, E.cost),
                         dynamic_pmp(other.basis, other.lagrangian, other.cost))


def test_euler_poisson_map_vertical_disc():
    """The Euler–Poisson form is Theorem 2 in ordinary variables (q̇ = Φu, ..., μ_cl = μ − α + β̇)."""
    E = examples.vertical_disc(dynamic=True)
    S = dynamic_optimal_control(E.basis, E.lagrangian, E.cost)
    phi = euler_poisson_map(S)
    assert phi.target.formulation == "dynamic-euler-poisson"
    assert all(is_zero(e) for e in phi.inverse_residual())
    assert all(is_zero(e) for e in phi.vector_field_residual())
    rng = random.Random(3)
    point = {s: rng.uniform(-0.8, 0.8) for s in S.states}
    assert np.max(np.abs(phi.residual_at(point))) < 1e-12  # the pointwise check, for large systems
    # A guess for the classical form from Theorem 2 states: q̇ = Φu on the constraint.
    X = np.array([[point[s]] for s in S.states])
    Y = phi.apply(X)
    assert np.allclose(phi.apply_inverse(Y), X)


# ------------------------------------------------------------ the three dynamic forms, solved
THREE_FORMS = {
    "vertical disc": lambda: examples.vertical_disc(dynamic=True),
    "rigid sphere": lambda: examples.rigid_body(inertia=(1, 1, 1)),
    "rigid body (1, 2, 3)": lambda: examples.rigid_body(inertia=(1, 2, 3)),
}


@pytest.mark.parametrize("name", list(THREE_FORMS))
def test_dynamic_problem_in_three_forms(name):
    """Theorem 2 (4n − 2m), Pontryagin on (q, u^I) (4n − 2m) and Euler–Poisson (4n + m) through `solve`.

    Same cost to 1e-8 and the same motion.  The Euler–Poisson form of the disc
    does not converge from `solve`'s default seeding (its Newton iteration
    stalls: "continuation stalled at λ = 0"); it is started from Theorem 2's
    extremal carried over by :func:`euler_poisson_map`, and converges to it.
    """
    E = THREE_FORMS[name]()
    B = E.basis
    S = dynamic_optimal_control(B, E.lagrangian, E.cost)
    P = dynamic_pmp(B, E.lagrangian, E.cost)
    D = dynamic_classical(B, E.lagrangian, E.cost)
    # The chart-literal problem in every form: the three are compared on the same end point.  The
    # disc's shift has two mirror-image minima of equal cost; three seeds each (no widening of the
    # search) reach the same one in both forms, so the motions can be compared point by point.
    minimal = solve(S, E.T, E.start, E.end, representatives=False, starts=3)
    pmp = solve(P, E.T, E.start, E.end, representatives=False, starts=3)
    guess = euler_poisson_map(S, D).guess(minimal) if B.m else None
    classical = solve(D, E.T, ordinary_boundary(D, E.start), ordinary_boundary(D, E.end), guess=guess,
                      representatives=False)
    assert minimal.converged and pmp.converged and classical.converged
    assert abs(pmp.cost - minimal.cost) <= 1e-8 * minimal.cost
    assert abs(classical.cost - minimal.cost) <= 1e-8 * minimal.cost
    t = np.linspace(0.0, E.T, 101)
    q = minimal.sol(t)[: B.n]
    assert np.max(np.abs(pmp.sol(t)[: B.n] - q)) < 1e-6
    assert np.max(np.abs(classical.sol(t)[: B.n] - q)) < 1e-6
    # The costates are Theorem 2's variables: p_u = ∂C/∂a along the solution.
    back = pmp_theorem2_map(S, P).apply_inverse(pmp.sol(t))
    ia = [S.states.index(a) for a in B.a[B.m:]]
    assert np.max(np.abs(back[ia] - minimal.sol(t)[ia])) < 1e-5 * (1 + np.max(np.abs(minimal.sol(t)[ia])))
