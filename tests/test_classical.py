"""Tests of the classical optimal-control forms in bhutils.classical.

Each classical system (ordinary coordinates, multipliers) is shown to have the
same extremals as the minimal Boltzmann–Hamel form: a BH state is mapped to a
classical state and the classical vector field, evaluated there, must equal
the push-forward of the BH vector field (symbolically, or at random points
for the large rigid-body expressions).
"""

from __future__ import annotations

import random

import pytest
import sympy as sp

from bhutils import CostError, QuasiBasis, SingularError, examples
from bhutils.classical import dynamic_classical, kinematic_lagrange_multipliers, kinematic_pmp, vakonomic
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
    assert D.fixed_start == D.fixed_end == B.q + B.qdot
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
