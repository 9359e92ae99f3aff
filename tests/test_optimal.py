"""Tests of bhutils.optimal: Theorem 1 (eqs. 9–11) and Theorem 2 (eqs. 12–14, 24).

Every paper-printed expression is written here as printed; where the paper is
wrong the test asserts that the printed form is NOT what the theory gives and
that the corrected one is (each erratum is named in a comment).  Correctness is
established independently: Theorem 1 against Pontryagin's principle and
Lagrange multipliers in ordinary coordinates (tests/test_classical.py), the
rigid body's κ against a vector derivation done here from Euler's equations.
"""

from __future__ import annotations

import pytest
import sympy as sp

from bhutils import CostError, SingularError, SymbolError, examples
from bhutils.optimal import dynamic_optimal_control, kinematic_optimal_control

from test_basis import _dense_gamma_at, is_zero

half = sp.Rational(1, 2)
sin, cos, cot, csc = sp.sin, sp.cos, sp.cot, sp.csc


def along(S, expr):
    """d/dt expr along the system's own right-hand side."""
    return sum(sp.diff(expr, x) * f for x, f in zip(S.states, S.rhs))


# ------------------------------------------------------------------ Theorem 1
def test_heisenberg_printed_system():
    E = examples.heisenberg()
    B = E.basis
    x, y, z = B.q
    u2, u3 = B.u_free
    (mu,) = B.mu
    S = kinematic_optimal_control(B, E.cost)
    assert S.size == 2 * B.n == 6
    printed = {x: u2, y: u3, z: -u2 + y * u2 - x * u3, u2: -2 * mu * u3, u3: 2 * mu * u2, mu: 0}
    for k, v in printed.items():
        if k == z:
            # Erratum (§4.2, Heisenberg ż): printed "−u₂ + y u₂ − x u₃"; correct ż = y u₂ − x u₃.
            assert not is_zero(S[z] - v)
            assert is_zero(S[z] - (y * u2 - x * u3))
        else:
            assert is_zero(S[k] - v), k
    assert S.fixed_start == S.fixed_end == B.q


def test_vertical_disc_kinematic_printed_system():
    E = examples.vertical_disc()
    B = E.basis
    x, y, th, ph = B.q
    u3, u4 = B.u_free
    mu1, mu2 = B.mu
    S = kinematic_optimal_control(B, E.cost)
    printed = {
        u3: (mu2 * cos(ph) - mu1 * sin(ph)) * u4, u4: (mu1 * sin(ph) - mu2 * cos(ph)) * u3,
        mu1: 0, mu2: 0, x: cos(ph) * u3, y: sin(ph) * u3, th: u3, ph: u4,
    }
    assert set(printed) == set(S.states)
    for k, v in printed.items():
        assert is_zero(S[k] - v), k


def test_falling_disc_kinematic_printed_system():
    E = examples.falling_disc()
    B = E.basis
    ph, th, ps, x, y = B.q
    u1, u2, u3 = B.u_free
    mu4, mu5 = B.mu
    (r,) = B.parameters
    S = kinematic_optimal_control(B, E.cost)
    assert S.size == 10
    printed = {
        u1: u2 * u3 - u1 * u2 * cot(th) - r * (mu4 * sin(ph) - mu5 * cos(ph)) * csc(th) * u3,
        u2: u1**2 * cot(th) - u1 * u3,
        u3: r * (mu4 * sin(ph) - mu5 * cos(ph)) * csc(th) * u1,
        mu4: 0, mu5: 0,
        ph: csc(th) * u1, th: u2, ps: -cot(th) * u1 + u3,
        x: r * cos(ph) * cos(th) * u1 - r * cos(ph) * u3,
        y: r * sin(ph) * cot(th) * u1 - r * sin(ph) * u3,
    }
    assert set(printed) == set(S.states)
    for k, v in printed.items():
        if k == x:
            # Erratum (§4.4, falling disc ẋ): printed r cos φ cos θ u₁ − r cos φ u₃; correct cot θ.
            assert not is_zero(S[x] - v)
            assert is_zero(S[x] - (r * cos(ph) * cot(th) * u1 - r * cos(ph) * u3))
        else:
            assert is_zero(S[k] - v), k


def test_kinematic_rewrites_cost_in_velocities():
    E = examples.vertical_disc()
    B = E.basis
    S1 = kinematic_optimal_control(B, E.cost)
    g = half * (B.qdot[2] ** 2 + B.qdot[3] ** 2)  # ½(θ̇² + φ̇²) = ½(u₃² + u₄²)
    S2 = kinematic_optimal_control(B, g)
    assert is_zero(S1.rhs - S2.rhs)


# ------------------------------------------------------------------ Theorem 2
@pytest.fixture(scope="module")
def vdisc_dynamic():
    E = examples.vertical_disc(dynamic=True)
    return E, dynamic_optimal_control(E.basis, E.lagrangian, E.cost)


def test_vertical_disc_dynamic_printed_system(vdisc_dynamic):
    E, S = vdisc_dynamic
    B = E.basis
    x, y, th, ph = B.q
    u3, u4 = B.u_free
    a3, a4 = B.a[2:]
    j3, j4 = B.jerk[2:]
    mu1, mu2 = B.mu
    assert S.size == 4 * B.n - 2 * B.m == 12
    assert S.count_formula == "4n-2m"
    printed = {
        x: cos(ph) * u3, y: sin(ph) * u3, th: u3, ph: u4,
        j3: sp.Rational(4, 9) * (mu1 * sin(ph) - mu2 * cos(ph)) * u4,
        j4: 16 * (-mu1 * sin(ph) + mu2 * cos(ph)) * u3,
        u3: a3, u4: a4, a3: j3, a4: j4, mu1: 0, mu2: 0,
    }
    assert set(printed) == set(S.states)
    for k, v in printed.items():
        assert is_zero(S[k] - v), k
    # C = 9/8 a₃² + 1/32 a₄² (§5.2); controls w₃ = 3/2 a₃, w₄ = 1/4 a₄
    # (erratum §5.2: printed "w₄ = ¼ φ̈ = ¼ ä₄", correct ¼ a₄ — the cost printed next uses a₄).
    assert is_zero(S.cost - (sp.Rational(9, 8) * a3**2 + sp.Rational(1, 32) * a4**2))
    assert is_zero(S.controls["Q_3"] - sp.Rational(3, 2) * a3)
    assert is_zero(S.controls["Q_4"] - sp.Rational(1, 4) * a4)
    assert S.fixed_start == S.fixed_end == B.q + (u3, u4)


def test_dynamic_cost_in_quasi_accelerations_directly(vdisc_dynamic):
    E, S = vdisc_dynamic
    B = E.basis
    a3, a4 = B.a[2:]
    S2 = dynamic_optimal_control(B, None, sp.Rational(9, 8) * a3**2 + sp.Rational(1, 32) * a4**2)
    assert is_zero(S.rhs - S2.rhs)
    assert S2.controls == {}


def test_vertical_disc_dynamic_symbolic_inertia():
    E = examples.vertical_disc(dynamic=True, symbolic=True)
    B = E.basis
    mass, I, J = B.parameters
    ph = B.q[3]
    u3, u4 = B.u_free
    mu1, mu2 = B.mu
    S = dynamic_optimal_control(B, E.lagrangian, E.cost)
    assert is_zero(S[B.jerk[2]] - (mu1 * sin(ph) - mu2 * cos(ph)) * u4 / (mass + I) ** 2)
    assert is_zero(S[B.jerk[3]] + (mu1 * sin(ph) - mu2 * cos(ph)) * u3 / J**2)


@pytest.fixture(scope="module")
def rigid():
    E = examples.rigid_body()
    S = dynamic_optimal_control(E.basis, E.lagrangian, E.cost)
    B = E.basis
    Ixx, Iyy, Izz = B.parameters
    w = sp.Matrix(B.u)
    wd = sp.Matrix(B.a)
    wdd = sp.Matrix(B.jerk)
    II = sp.diag(Ixx, Iyy, Izz)
    return E, S, II, w, wd, wdd


def test_rigid_body_cost_and_controls(rigid):
    E, S, II, w, wd, wdd = rigid
    Ixx, Iyy, Izz = E.basis.parameters
    u1, u2, u3 = w
    a1, a2, a3 = wd
    e32, e13, e21 = Izz - Iyy, Ixx - Izz, Iyy - Ixx
    assert S.size == 12
    # Euler's equations (17)
    for k, expr in zip(("Q_1", "Q_2", "Q_3"), (Ixx * a1 + e32 * u2 * u3, Iyy * a2 + e13 * u1 * u3, Izz * a3 + e21 * u1 * u2)):
        assert is_zero(S.controls[k] - expr)
    printed = half * (Ixx**2 * a1**2 + Iyy * a2**2 + Izz * a3**2 + 2 * Ixx * e32 * a1 * u2 * u3
                      + 2 * Iyy * e13 * u1 * a2 * u3 + 2 * Izz * e21 * u1 * u2 * a3
                      + e32**2 * u2**2 * u3**2 + e13**2 * u1**2 * u3**2 + e21**2 * u1**2 * u2**2)
    corrected = printed + half * ((Iyy**2 - Iyy) * a2**2 + (Izz**2 - Izz) * a3**2)
    # Erratum (§5.3, cost C): printed I_yy a₂², I_zz a₃²; correct I_yy² a₂², I_zz² a₃².
    assert not is_zero(S.cost - printed)
    assert is_zero(S.cost - corrected)


def test_rigid_body_kappa_eqs_27_to_30(rigid):
    E, S, II, w, wd, wdd = rigid
    Ixx, Iyy, Izz = E.basis.parameters
    u1, u2, u3 = w
    a1, a2, a3 = wd
    j1, j2, j3 = wdd
    e32, e13, e21 = Izz - Iyy, Ixx - Izz, Iyy - Ixx
    kappa = sp.Matrix(S.kappa)
    printed = sp.Matrix([
        Iyy * e13 * a2 * u3 + Izz * e21 * u2 * a3 + e13**2 * u1 * u3**2 + e21**2 * u1 * u2**2
        - Ixx * j1 - Ixx * e32 * u2 * a3 - Ixx * e32 * a2 * u3,
        Ixx * e32 * a1 * u3 + Izz * e21 * u1 * a3 + e32**2 * u2 * u3**2 + e21**2 * u1**2 * u2
        - Iyy * j2 - e13 * Iyy * u1 * a3 - e13 * Iyy * a1 * u3,
        Ixx * e32 * a1 * u2 + Iyy * e13 * u1 * a2 + e32**2 * u2**2 * u3 + e13**2 * u1**2 * u3
        - Izz * j3 - e21 * Izz * u1 * a2 - e21 * Izz * a1 * u2,
    ])
    # Erratum (§5.3, eqs. 27–29): printed −I_xx ȷ₁ (−I_yy ȷ₂, −I_zz ȷ₃); correct −I_xx² ȷ₁ (etc.).
    corrected = printed - sp.Matrix([(Ixx**2 - Ixx) * j1, (Iyy**2 - Iyy) * j2, (Izz**2 - Izz) * j3])
    for k in range(3):
        assert not is_zero(kappa[k] - printed[k])
        assert is_zero(kappa[k] - corrected[k])
    # Independent vector derivation: M = Π̇ + ω×Π, C = ½|M|², κ = ∂C/∂ω − d/dt ∂C/∂ω̇
    # = Π×M + 𝕀(M×ω) − 𝕀Ṁ (no bhutils code involved).
    Pi, Pid, Pidd = II * w, II * wd, II * wdd
    M = Pid + w.cross(Pi)
    Mdot = Pidd + wd.cross(Pi) + w.cross(Pid)
    kappa_vec = Pi.cross(M) + II * M.cross(w) - II * Mdot
    assert is_zero(kappa - kappa_vec)
    # Eq. (30) as printed (−Π̈) and corrected (−𝕀·Π̈).
    rest = Pi.cross(Pid) + Pi.cross(w.cross(Pi)) - II * (2 * w.cross(Pid) + wd.cross(Pi) + w.cross(w.cross(Pi)))
    # Erratum (§5.3, eq. 30): printed "− Π̈"; correct "− 𝕀·Π̈".
    assert not is_zero(kappa - (rest - Pidd))
    assert is_zero(kappa - (rest - II * Pidd))


def test_rigid_body_eqs_20_and_31(rigid):
    E, S, II, w, wd, wdd = rigid
    kappa = sp.Matrix(S.kappa)
    kdot = kappa.applyfunc(lambda e: along(S, e))
    # Eq. (20): κ̇ = κ × ω along the system's own flow.
    assert is_zero(kdot - kappa.cross(w))
    Pidd = II * wdd
    Piddd = II * sp.Matrix([S[j] for j in wdd])
    # λ = κ + 𝕀Π̈ depends on (ω, ω̇) only; printed λ = κ_printed + Π̈ is the same function,
    # since κ_printed = κ + (𝕀 − 1)Π̈.
    lam = kappa + II * Pidd
    assert not (lam.free_symbols & set(wdd))
    lam_dot = lam.applyfunc(lambda e: along(S, e))
    # Eq. (31) corrected: 𝕀·Π⃛ = λ̇ + (𝕀·Π̈)×ω − λ×ω — holds along the flow.
    assert is_zero(II * Piddd - (lam_dot + (II * Pidd).cross(w) - lam.cross(w)))
    # Eq. (31) as printed, Π⃛ = λ̇ + Π̈×ω − λ×ω, is an identity for λ := κ + Π̈ (it is eq. 20
    # rewritten), but that λ depends on the jerks, contradicting the printed λ(ω, ω̇).
    lam_p = kappa + Pidd
    assert lam_p.free_symbols & set(wdd)
    lam_p_dot = lam_p.applyfunc(lambda e: along(S, e))
    assert is_zero(Piddd - (lam_p_dot + Pidd.cross(w) - lam_p.cross(w)))
    # Erratum (§5.3, eqs. 30–31): with λ(ω, ω̇) = κ + 𝕀·Π̈ (the function of eq. 30) the printed
    # eq. (31) is false for a general body; the correct form is the 𝕀-weighted one above.
    assert not is_zero(Piddd - (lam_dot + Pidd.cross(w) - lam.cross(w)))


def test_rigid_sphere():
    E = examples.rigid_body(inertia=(2, 2, 2))
    B = E.basis
    S = dynamic_optimal_control(B, E.lagrangian, E.cost)
    w, wd, wdd = sp.Matrix(B.u), sp.Matrix(B.a), sp.Matrix(B.jerk)
    kappa = sp.Matrix(S.kappa)
    Pidd = 2 * wdd
    # §5.3 "κ = −Π̈ and λ = 0": with the corrected definitions κ = −𝕀·Π̈ and λ = κ + 𝕀·Π̈ = 0;
    # the printed κ = −Π̈ is false unless I = 1.
    assert is_zero(kappa + 2 * Pidd)
    assert not is_zero(kappa + Pidd)
    wddd = sp.Matrix([S[j] for j in B.jerk])
    # ω⃛ = ω̈ × ω
    assert is_zero(wddd - wdd.cross(w))
    # and its first integral: d/dt(ω̈ − ω̇×ω) = ω⃛ − ω̈×ω = 0, so ω̈ = c + ω̇×ω.
    first = wdd - wd.cross(w)
    assert is_zero(first.applyfunc(lambda e: along(S, e)))


# ------------------------------------------------------------------ bad input
def test_kinematic_bad_costs():
    E = examples.vertical_disc()
    B = E.basis
    u1, u2, u3, u4 = B.u
    with pytest.raises(CostError, match="constrained quasi-velocities"):
        kinematic_optimal_control(B, u1**2 + u3**2)
    with pytest.raises(CostError, match="not strictly convex"):
        kinematic_optimal_control(B, half * (u3 + u4) ** 2)
    with pytest.raises(CostError, match="neither coordinates"):
        kinematic_optimal_control(B, sp.Symbol("k") * u3**2 + u4**2)
    # Non-convex but with an invertible Hessian: the explicit form exists (documented).
    S = kinematic_optimal_control(B, u3 * u4)
    assert S.size == 8


def test_dynamic_bad_costs(vdisc_dynamic):
    E, _ = vdisc_dynamic
    B = E.basis
    L = E.lagrangian
    Q1, Q2, Q3, Q4 = B.Q
    u1, a1, a3, a4 = B.u[0], B.a[0], B.a[2], B.a[3]
    with pytest.raises(CostError, match="constrained quasi-velocities"):
        dynamic_optimal_control(B, L, Q3**2 + Q4**2 + u1**2)
    with pytest.raises(CostError, match="quasi-accelerations"):
        dynamic_optimal_control(B, L, Q3**2 + Q4**2 + a1**2)
    with pytest.raises(CostError, match="constrained quasi-forces"):
        dynamic_optimal_control(B, L, Q3**2 + Q4**2 + Q1**2)
    with pytest.raises(CostError, match="not strictly convex in the quasi-accelerations"):
        dynamic_optimal_control(B, L, half * (Q3 + Q4) ** 2)
    with pytest.raises(CostError, match="Q_4"):
        dynamic_optimal_control(B, L, Q3**2 + sp.Symbol("Q_4x") ** 2 + Q4**2 * sp.Symbol("c"))
    with pytest.raises(CostError, match="a Lagrangian is needed"):
        dynamic_optimal_control(B, None, Q3**2 + Q4**2)
    with pytest.raises(SymbolError, match="k"):
        dynamic_optimal_control(B, L + sp.Symbol("k") * B.qdot[0] ** 2, Q3**2 + Q4**2)
    # The Lagrangian is not regular in the free quasi-velocities (no φ̇ term):
    # the forces cannot be solved for.
    L_bad = half * (B.qdot[0] ** 2 + B.qdot[1] ** 2) + half * B.qdot[2] ** 2
    with pytest.raises(SingularError, match="forces cannot be solved for"):
        dynamic_optimal_control(B, L_bad, Q3**2 + Q4**2)
    # Non-convex with invertible Hessian (C = Q₃Q₄ = 3/8 a₃a₄): accepted.
    assert dynamic_optimal_control(B, L, Q3 * Q4).size == 12


# ------------------------------------------------- forms and large systems (issue 12)
import random  # noqa: E402

import numpy as np  # noqa: E402

from bhutils.casadi_bridge import to_casadi  # noqa: E402


def _rates_at(S, point):
    """ẋ of a system at a point: its right-hand side, or the first block of mass⁻¹·rhs."""
    r = np.array([float(sp.sympify(e).xreplace(point)) for e in S.rhs])
    if S.mass is None:
        return r, np.zeros(0)
    M = np.array(S.mass.xreplace(point).evalf(), dtype=float)
    y = np.linalg.solve(M, r)
    return y[: S.size], y[S.size:]


def _random_point(S, seed, params=None):
    rng = random.Random(seed)
    point = {s: rng.uniform(-0.8, 0.8) for s in S.states}
    point.update(params or {})
    return point


def _falling_disc_torques():
    """The falling disc (gravity, two constraints) with a torque cost ½(Q₁² + Q₂² + Q₃²)."""
    E = examples.falling_disc(dynamic=True)
    return E, half * sum(Q**2 for Q in E.basis.Q[2:])


@pytest.mark.parametrize("make, params", [
    (lambda: (examples.vertical_disc(dynamic=True), None), {}),
    (lambda: (examples.rigid_body(inertia=(1, 2, 3)), None), {}),
    (_falling_disc_torques, None),
    (lambda: (examples.planar_arm(2), None), {}),
], ids=["vertical-disc", "rigid-body-123", "falling-disc", "arm-2"])
def test_theorem2_mass_matrix_form_equals_explicit(make, params):
    """The descriptor form (Q, Q̇, Q̈ algebraic) and the explicit form are the same equations."""
    E, cost = make()
    cost = E.cost if cost is None else cost
    B = E.basis
    Se = dynamic_optimal_control(B, E.lagrangian, cost, form="explicit")
    Sm = dynamic_optimal_control(B, E.lagrangian, cost, form="mass-matrix")
    assert Se.mass is None and Sm.mass is not None and Sm.states == Se.states
    k = B.n - B.m
    assert [str(z) for z in Sm.algebraic] == ([str(Q) for Q in B.Q[B.m:]] + [f"Qdot_{l}" for l in B.labels[B.m:]]
                                              + [f"Qddot_{l}" for l in B.labels[B.m:]])
    values = {p: v for p, v in E.values.items()} if params is None else params
    for seed in range(3):
        point = _random_point(Se, seed, values)
        fe, _ = _rates_at(Se, point)
        fm, z = _rates_at(Sm, point)
        assert np.allclose(fe, fm, rtol=1e-9, atol=1e-9 * (1 + np.abs(fe).max()))
        # the algebraic unknowns are the forces and their time derivative
        Q = [float(sp.sympify(Sm.controls[str(Qs)]).xreplace(point)) for Qs in B.Q[B.m:]]
        assert np.allclose(z[:k], Q, rtol=1e-9, atol=1e-9)
        Qdot = [float(Se.time_derivative(sp.sympify(Se.controls[str(Qs)])).xreplace(point)) for Qs in B.Q[B.m:]]
        assert np.allclose(z[k:2 * k], Qdot, rtol=1e-8, atol=1e-8)


def test_theorem2_non_quadratic_cost_substitutes_the_forces():
    """A cost not quadratic in Q: Q, Q̇ are substituted and only Q̈ stays algebraic."""
    E = examples.planar_arm(2)
    B = E.basis
    Q1, Q2 = B.Q
    cost = half * (Q1**2 + Q2**2) + Q1**4 / 4
    Se = dynamic_optimal_control(B, E.lagrangian, cost, form="explicit")
    Sm = dynamic_optimal_control(B, E.lagrangian, cost, form="mass-matrix")
    assert [str(z) for z in Sm.algebraic] == ["Qddot_1", "Qddot_2"]
    point = _random_point(Se, 4)
    assert np.allclose(_rates_at(Se, point)[0], _rates_at(Sm, point)[0], rtol=1e-9)


def test_theorem2_cost_without_forces_in_mass_matrix_form():
    """C(q, u, a) given directly: H ȷ̇ = b without algebraic unknowns."""
    E = examples.vertical_disc(dynamic=True)
    B = E.basis
    a3, a4 = B.a[2:]
    x, y, th, ph = B.q
    C = (1 + sp.cos(ph) ** 2) * a3**2 + a4**2 + a3 * a4 / 2
    Se = dynamic_optimal_control(B, None, C, form="explicit")
    Sm = dynamic_optimal_control(B, None, C, form="mass-matrix")
    assert Sm.algebraic == ()
    point = _random_point(Se, 1)
    assert np.allclose(_rates_at(Se, point)[0], _rates_at(Sm, point)[0], rtol=1e-9)


def _arm_theorem2_by_hand(k):
    """The k-link arm's eqs. (12)-(13) from the expanded cost, written independently of bhutils.

    Q_i = d/dt ∂L/∂q̇_i − ∂L/∂q_i with L from the example, C = ½ΣQ², κ = ∂C/∂u − d/dt ∂C/∂a and
    b = d/dt κ − ∂C/∂q (Ψ = 1: θ = q, γ = 0), H = ∂²C/∂a²; then ȷ̇ = H⁻¹ b.
    """
    E = examples.planar_arm(k)
    B = E.basis
    q, u, a, j = B.q, B.u, B.a, B.jerk
    L = E.lagrangian.xreplace(dict(zip(B.qdot, u)))
    Q = [sp.expand(sum(sp.diff(L, u[i], c) * v for c, v in zip(q + u, u + a)) - sp.diff(L, q[i])) for i in range(k)]
    C = sp.expand(half * sum(e**2 for e in Q))

    def ddt(e):
        return sum(sp.diff(e, c) * v for c, v in zip(q + u + a, u + a + j))

    kappa = [sp.diff(C, u[i]) - ddt(sp.diff(C, a[i])) for i in range(k)]
    b = [ddt(kappa[i]) - sp.diff(C, q[i]) for i in range(k)]
    H = sp.hessian(C, a)
    return E, b, H


def test_arm_theorem2_matches_hand_derivation():
    k = 2
    E, b, H = _arm_theorem2_by_hand(k)
    S = dynamic_optimal_control(E.basis, E.lagrangian, E.cost, form="mass-matrix")
    for seed in range(2):
        point = _random_point(S, seed)
        snap = np.linalg.solve(np.array(H.xreplace(point).evalf(), dtype=float),
                               np.array([float(e.xreplace(point)) for e in b]))
        f, _ = _rates_at(S, point)
        assert np.allclose(f[3 * k:], snap, rtol=1e-8, atol=1e-8 * np.abs(snap).max())
        assert np.allclose(np.array(S.hessian.xreplace(point).evalf(), dtype=float),
                           np.array(H.xreplace(point).evalf(), dtype=float))


def test_arm_auto_form():
    """Explicit while H is constant or at most 3×3, mass-matrix beyond (issue 12)."""
    for k, form in ((1, None), (3, None), (4, "mass")):
        E = examples.planar_arm(k)
        S = dynamic_optimal_control(E.basis, E.lagrangian, E.cost)
        assert (S.mass is not None) == (form == "mass"), k
        assert S.size == 4 * k
    assert len(S.algebraic) == 3 * 4


def test_arm_descriptor_system_compiles_to_the_same_numbers():
    """The CasADi translation of the shared expression graph evaluates as sympy does."""
    E = examples.planar_arm(4)
    S = dynamic_optimal_control(E.basis, E.lagrangian, E.cost)
    f = to_casadi(list(S.rhs) + list(S.mass), [S.states], "f")
    point = _random_point(S, 2)
    got = np.array(f([point[s] for s in S.states])).ravel()
    want = [float(sp.sympify(e).xreplace(point)) for e in list(S.rhs) + list(S.mass)]
    assert np.allclose(got, want, rtol=1e-10, atol=1e-10)


def test_theorem1_mass_matrix_form_equals_explicit():
    E = examples.heisenberg()
    B = E.basis
    x, y, z = B.q
    u2, u3 = B.u_free
    C = half * (1 + x**2) * u2**2 + half * (2 + sp.sin(y)) * u3**2 + u2 * u3 / 3
    Se = kinematic_optimal_control(B, C, form="explicit")
    Sm = kinematic_optimal_control(B, C, form="mass-matrix")
    assert Sm.mass is not None and Sm.mass[B.n:B.n + 2, B.n:B.n + 2] == Se.hessian
    for seed in range(3):
        point = _random_point(Se, seed)
        assert np.allclose(_rates_at(Se, point)[0], _rates_at(Sm, point)[0], rtol=1e-9)


def test_generalised_heisenberg_theorem1():
    """2k + 1 coordinates: ẋ_i = u_{x_i}, ẏ_i = u_{y_i}, ż = Σ(y_i u_{x_i} − x_i u_{y_i}),
    u̇_{x_i} = −2μu_{y_i}, u̇_{y_i} = 2μu_{x_i}, μ̇ = 0 (§4.2 for each plane)."""
    k = 6
    E = examples.generalised_heisenberg(k)
    B = E.basis
    S = kinematic_optimal_control(B, E.cost)
    assert S.mass is None and S.size == 2 * B.n
    xs, ys, z = B.q[:k], B.q[k:2 * k], B.q[-1]
    ux, uy = B.u[1:k + 1], B.u[k + 1:]
    (mu,) = B.mu
    printed = {**{xs[i]: ux[i] for i in range(k)}, **{ys[i]: uy[i] for i in range(k)},
               z: sum(ys[i] * ux[i] - xs[i] * uy[i] for i in range(k)),
               **{ux[i]: -2 * mu * uy[i] for i in range(k)}, **{uy[i]: 2 * mu * ux[i] for i in range(k)}, mu: 0}
    assert set(printed) == set(S.states)
    for s, v in printed.items():
        assert sp.expand(S[s] - v) == 0, s
    # k = 1 is the paper's system exactly
    one = kinematic_optimal_control(examples.generalised_heisenberg(1).basis, examples.heisenberg().cost)
    assert one.rhs == kinematic_optimal_control(examples.heisenberg().basis, examples.heisenberg().cost).rhs


def test_chained_form_theorem1_matches_the_defining_formula():
    """n = 10 (sparse path): eqs. (9)-(11) recomputed here densely from Ψ at random points."""
    E = examples.chained_form(10)
    B = E.basis
    S = kinematic_optimal_control(B, E.cost)
    n, m = B.n, B.m
    for seed in range(2):
        point = _random_point(S, seed)
        G = _dense_gamma_at(B, point)
        Phi = np.linalg.inv(np.array(B.Psi.xreplace(point).evalf(), dtype=float))
        u = np.array([0.0] * m + [point[v] for v in B.u_free])
        mu = np.array([point[v] for v in B.mu])
        p = u.copy()  # ∂C/∂u^J = u^J for C = ½(u_{n−1}² + u_n²); C does not depend on q
        want_u = [sum(p[J] * G[J, S_, I] * u[S_] for J in range(m, n) for S_ in range(m, n))
                  + sum(mu[t] * G[t, S_, I] * u[S_] for t in range(m) for S_ in range(m, n)) for I in range(m, n)]
        want_mu = [sum(p[J] * G[J, S_, s] * u[S_] for J in range(m, n) for S_ in range(m, n))
                   + sum(mu[t] * G[t, S_, s] * u[S_] for t in range(m) for S_ in range(m, n)) for s in range(m)]
        f = np.array([float(e.xreplace(point)) for e in S.rhs])
        assert np.allclose(f[:n], Phi[:, m:] @ u[m:])
        assert np.allclose(f[n:n + n - m], want_u, atol=1e-12)
        assert np.allclose(f[2 * n - m:], want_mu, atol=1e-12)


def test_bad_form():
    E = examples.heisenberg()
    with pytest.raises(ValueError, match="form must be one of"):
        kinematic_optimal_control(E.basis, E.cost, form="implicit")
    E = examples.vertical_disc(dynamic=True)
    with pytest.raises(ValueError, match="form must be one of"):
        dynamic_optimal_control(E.basis, E.lagrangian, E.cost, form="descriptor")


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_family_builders_reject_bad_sizes(bad):
    for make in (examples.planar_arm, examples.generalised_heisenberg):
        with pytest.raises(ValueError, match="needs"):
            make(bad)
    with pytest.raises(ValueError, match="needs n ≥ 3"):
        examples.chained_form(2 if bad == 0 else bad)
