"""Unit tests of bhutils.mechanics: the Boltzmann–Hamel equations (paper §3, eqs. 5–6).

The falling disc is checked against an independent Kane model built with
sympy.physics.mechanics (no bhutils code is used to form it).
"""

from __future__ import annotations

import random

import numpy as np
import pytest
import sympy as sp
from sympy.physics.mechanics import KanesMethod, Point, ReferenceFrame, RigidBody, dynamicsymbols, inertia

from bhutils import (
    QuasiBasis,
    ShapeError,
    SingularError,
    SymbolError,
    boltzmann_hamel,
    boltzmann_hamel_terms,
    constrained_lagrangian,
    quasi_forces,
    quasi_lagrangian,
)
from bhutils import examples

from test_basis import is_zero

half = sp.Rational(1, 2)
sin, cos = sp.sin, sp.cos


# ------------------------------------------------------------------ rigid body
@pytest.fixture(scope="module")
def rigid():
    E = examples.rigid_body()
    B = E.basis
    Mx, My, Mz = sp.symbols("M_x M_y M_z")
    S = boltzmann_hamel(B, E.lagrangian, quasi_forces=[Mx, My, Mz], inputs=[Mx, My, Mz])
    return E, (Mx, My, Mz), S


def test_rigid_body_lagrangian_in_quasi_velocities(rigid):
    E, _, _ = rigid
    B = E.basis
    Ixx, Iyy, Izz = B.parameters
    u1, u2, u3 = B.u
    # 𝓛(q, u) = ½(I_xx u₁² + I_yy u₂² + I_zz u₃²) (§5.3)
    assert is_zero(quasi_lagrangian(B, E.lagrangian) - half * (Ixx * u1**2 + Iyy * u2**2 + Izz * u3**2))


def test_rigid_body_euler_equations(rigid):
    """Eq. (17): I_xx u̇₁ + η₃₂ u₂u₃ = M_x, I_yy u̇₂ + η₁₃ u₁u₃ = M_y, I_zz u̇₃ + η₂₁ u₁u₂ = M_z."""
    E, (Mx, My, Mz), S = rigid
    B = E.basis
    Ixx, Iyy, Izz = B.parameters
    u1, u2, u3 = B.u
    eta32, eta13, eta21 = Izz - Iyy, Ixx - Izz, Iyy - Ixx
    assert S.size == 6 and S.states == tuple(B.q) + (u1, u2, u3)
    assert set(S.inputs) == {Mx, My, Mz}
    assert is_zero(Ixx * S[u1] + eta32 * u2 * u3 - Mx)
    assert is_zero(Iyy * S[u2] + eta13 * u1 * u3 - My)
    assert is_zero(Izz * S[u3] + eta21 * u1 * u2 - Mz)
    # eq. (5) read as an algebraic map gives the torques from the quasi-accelerations
    a1, a2, a3 = B.a
    Q = quasi_forces(B, E.lagrangian)
    assert is_zero(Q - sp.Matrix([Ixx * a1 + eta32 * u2 * u3, Iyy * a2 + eta13 * u1 * u3, Izz * a3 + eta21 * u1 * u2]))
    # kinematic part is Φ u
    assert is_zero(S.rhs[:3, 0] - B.Phi * sp.Matrix(B.u))


def test_rigid_body_ordinary_forces_give_same_system(rigid):
    """Q_i = Φ^j_i F_j, so the ordinary forces F = Ψᵀ M produce the quasi-forces M."""
    E, M, S = rigid
    B = E.basis
    F = B.Psi.T * sp.Matrix(M)
    S2 = boltzmann_hamel(B, E.lagrangian, forces=list(F), inputs=M)
    assert S2.states == S.states
    assert is_zero(S2.rhs - S.rhs)
    # and a different force does change the equations (the comparison can fail)
    S3 = boltzmann_hamel(B, E.lagrangian, forces=list(sp.Matrix(M)), inputs=M)
    assert not is_zero(S3.rhs[3] - S.rhs[3])


def test_rigid_body_numeric_inertia():
    E = examples.rigid_body(inertia=(1, 2, 3))
    B = E.basis
    S = boltzmann_hamel(B, E.lagrangian, quasi_forces=B.Q, inputs=B.Q)
    u1, u2, u3 = B.u
    Q1 = B.Q[0]
    assert S.parameters == ()
    assert is_zero(S[u1] - (Q1 - (3 - 2) * u2 * u3))


# --------------------------------------------------------------- vertical disc
@pytest.mark.parametrize("symbolic", [False, True])
def test_vertical_disc_dynamics(symbolic):
    """§5.2: (3/2)θ̈ = w₃, (1/4)φ̈ = w₄, ẋ = θ̇ cos φ, ẏ = θ̇ sin φ (m = 1, I = ½, J = ¼)."""
    E = examples.vertical_disc(dynamic=True, symbolic=symbolic)
    B = E.basis
    x, y, th, ph = B.q
    u3, u4 = B.u_free
    Q3, Q4 = B.Q[2:]
    S = boltzmann_hamel(B, E.lagrangian, quasi_forces=[Q3, Q4], inputs=[Q3, Q4])
    assert S.size == 2 * 4 - 2 == 6
    if symbolic:
        S = S.subs({p: sp.nsimplify(v) for p, v in E.values.items()})
    assert is_zero(sp.Rational(3, 2) * S[u3] - Q3)
    assert is_zero(sp.Rational(1, 4) * S[u4] - Q4)
    assert is_zero(S[x] - cos(ph) * u3) and is_zero(S[y] - sin(ph) * u3)
    assert S[th] == u3 and S[ph] == u4
    if symbolic:  # the general form: (m + I) u̇₃ = Q₃, J u̇₄ = Q₄
        m, I, J = B.parameters
        S = boltzmann_hamel(B, E.lagrangian, quasi_forces=[Q3, Q4], inputs=[Q3, Q4])
        assert is_zero((m + I) * S[u3] - Q3) and is_zero(J * S[u4] - Q4)


def test_vertical_disc_constrained_lagrangian_is_not_used():
    """The paper stresses (§3) that BH must start from the unconstrained Lagrangian; the
    constrained one differs here (it loses the ½m(ẋ²+ẏ²) structure only through u^σ = 0)."""
    E = examples.vertical_disc(dynamic=True)
    B = E.basis
    u1, u2, u3, u4 = B.u
    Lc = constrained_lagrangian(B, E.lagrangian)
    assert is_zero(Lc - (sp.Rational(3, 4) * u3**2 + sp.Rational(1, 8) * u4**2))
    Lq = quasi_lagrangian(B, E.lagrangian)
    assert Lq.has(u1) and Lq.has(u2)


# ------------------------------------------------------------ falling disc (Kane)
@pytest.fixture(scope="module")
def falling_bh():
    E = examples.falling_disc(dynamic=True)
    return E, boltzmann_hamel(E.basis, E.lagrangian)


@pytest.fixture(scope="module")
def kane():
    """An independent Kane model of the rolling disc with the paper's generalized speeds."""
    ph, th, ps, x, y = q = dynamicsymbols("phi theta psi x y")
    u = dynamicsymbols("u1:6")
    u1, u2, u3, u4, u5 = u
    r, m, g, A, C = sp.symbols("r m g A C", positive=True)
    t = dynamicsymbols._t
    N = ReferenceFrame("N")
    Af = N.orientnew("A", "Axis", [ph, N.z])
    Bf = Af.orientnew("B", "Axis", [th, Af.x])
    D = Bf.orientnew("D", "Axis", [ps, Bf.z])
    O = Point("O")
    O.set_vel(N, 0)
    P = O.locatenew("P", x * N.x + y * N.y)  # contact point on the ground
    Cm = P.locatenew("C", r * Bf.y)  # centre of the disc
    Cm.set_vel(N, Cm.pos_from(O).dt(N))
    disc = RigidBody("disc", Cm, D, m, (inertia(Bf, A, A, C), Cm))
    qd = [c.diff(t) for c in q]
    kd = [
        u1 - qd[0] * sp.sin(th),
        u2 - qd[1],
        u3 - qd[0] * sp.cos(th) - qd[2],
        u4 - qd[3] - r * qd[2] * sp.cos(ph),
        u5 - qd[4] - r * qd[2] * sp.sin(ph),
    ]
    KM = KanesMethod(
        N, q_ind=list(q), u_ind=[u1, u2, u3], u_dependent=[u4, u5], kd_eqs=kd, velocity_constraints=[u4, u5]
    )
    KM.kanes_equations([disc], [(Cm, -m * g * N.z)])
    # material point of the disc at the contact: v = v_C + ω × (−r B.y)
    v_contact = Cm.vel(N) + D.ang_vel_in(N).cross(-r * Bf.y)
    return {
        "q": q,
        "u": u,
        "KM": KM,
        "udot": KM.mass_matrix[:3, :3].LUsolve(KM.forcing[:3, :]),
        "kindiff": KM.kindiffdict(),
        "v_contact": [v_contact.dot(e) for e in (N.x, N.y, N.z)],
        "omega_body": [D.ang_vel_in(N).dot(e) for e in (Bf.y, Bf.x, Bf.z)],
        "qd": qd,
    }


def _to_bh(expr, kane, B):
    """Replace Kane's dynamicsymbols by bhutils' symbols (u_k ↔ the paper's label k)."""
    u = kane["u"]
    sub = {u[k - 1]: B.u[B.labels.index(k)] for k in (1, 2, 3, 4, 5)}
    sub.update(dict(zip(kane["qd"], B.qdot)))
    sub.update(dict(zip(kane["q"], B.q)))
    # derivatives first, then the functions themselves
    return sp.sympify(expr).subs(dict(zip(kane["qd"], B.qdot))).subs(sub)


def test_falling_disc_quasi_velocities_are_body_rates_and_rolling(kane, falling_bh):
    """u₁, u₂, u₃ are ω along (e_d, e_θ, e_ψ) and u₄, u₅ the ground velocity of the disc's
    contact point: the constraint rows of Ψ are no-slip rolling."""
    E, _ = falling_bh
    B = E.basis
    u_of_qdot = B.Psi * sp.Matrix(B.qdot)  # rows in bhutils' order (4, 5, 1, 2, 3)
    lab = {k: u_of_qdot[B.labels.index(k)] for k in (1, 2, 3, 4, 5)}
    for k, w in zip((1, 2, 3), kane["omega_body"]):
        assert is_zero(_to_bh(w, kane, B) - lab[k])
    vx, vy, vz = (_to_bh(v, kane, B) for v in kane["v_contact"])
    assert is_zero(vx - lab[4]) and is_zero(vy - lab[5]) and is_zero(vz)


def test_falling_disc_state_count(falling_bh):
    E, S = falling_bh
    B = E.basis
    assert S.size == 2 * 5 - 2 == 8
    assert S.states == tuple(B.q) + tuple(B.u_free)
    # no constrained quasi-velocity is a state or appears anywhere
    assert not (set(B.u_constrained) & set(S.states))
    assert not (S.rhs.free_symbols & set(B.u_constrained))


def test_falling_disc_kinematics_preserve_constraint(falling_bh, kane):
    E, S = falling_bh
    B = E.basis
    n = B.n
    qdot = S.rhs[:n, 0]
    assert is_zero(qdot - B.Phi[:, B.m :] * sp.Matrix(B.u_free))
    # along every BH motion ẋ + rψ̇ cos φ = ẏ + rψ̇ sin φ = 0, i.e. u₄ = u₅ = 0 is preserved
    assert is_zero(B.Psi[: B.m, :] * qdot)
    # Kane's kinematic differential equations with u₄ = u₅ = 0 agree
    u = kane["u"]
    for c, qd in zip(kane["q"], kane["qd"]):
        k = kane["kindiff"][qd].subs({u[3]: 0, u[4]: 0})
        assert is_zero(_to_bh(k, kane, B) - S[B.q[kane["q"].index(c)]])


def test_falling_disc_matches_kane_numerically(falling_bh, kane):
    E, S = falling_bh
    B = E.basis
    u = kane["u"]
    kane_udot = [_to_bh(e.subs({u[3]: 0, u[4]: 0}), kane, B) for e in kane["udot"]]
    bh_udot = [S[B.u[B.labels.index(k)]] for k in (1, 2, 3)]
    r, m, g, A, C = B.parameters
    rng = random.Random(2024)
    syms = list(B.q) + list(B.u_free) + [r, m, g, A, C]
    fk = sp.lambdify(syms, kane_udot, "mpmath")
    fb = sp.lambdify(syms, bh_udot, "mpmath")
    import mpmath

    with mpmath.workdps(30):
        for _ in range(6):
            point = [mpmath.mpf(rng.uniform(0.3, 1.3)) for _ in syms]
            for vk, vb in zip(fk(*point), fb(*point)):
                assert abs(vk - vb) < 1e-25 * (1 + abs(vk))


def test_falling_disc_matches_kane_symbolically(falling_bh, kane):
    E, S = falling_bh
    B = E.basis
    u = kane["u"]
    for k in (1, 2, 3):
        ek = _to_bh(kane["udot"][k - 1].subs({u[3]: 0, u[4]: 0}), kane, B)
        assert is_zero(ek - S[B.u[B.labels.index(k)]]), k


def test_falling_disc_equations_by_hand(falling_bh):
    """The classical rolling-disc equations in these speeds (written out by hand)."""
    E, S = falling_bh
    B = E.basis
    ph, th = B.q[:2]
    u1, u2, u3 = B.u_free
    r, m, g, A, C = B.parameters
    cot = sp.cot
    assert is_zero(S[u1] - (u2 * u3 * C / A - u1 * u2 * cot(th)))
    assert is_zero(S[u2] - (A * u1**2 * cot(th) - (C + m * r**2) * u1 * u3 - m * g * r * sp.cos(th)) / (A + m * r**2))
    assert is_zero(S[u3] - m * r**2 * u1 * u2 / (C + m * r**2))


# ---------------------------------------------------------- equation counts
@pytest.mark.parametrize("n", [1, 2, 3])
def test_state_count_2n_minus_m(n):
    q = sp.symbols(f"q1:{n + 1}", real=True)
    for m in range(n + 1):
        Psi = sp.eye(n)
        if n >= 2:
            Psi[0, 1] = q[-1]
        B = QuasiBasis(q, Psi, m)
        L = half * sum(v**2 for v in B.qdot) - sum(c**2 for c in q)
        S = boltzmann_hamel(B, L)
        assert S.size == len(S.states) == len(S.rhs) == 2 * n - m
        assert S.n == n and S.m == m


def test_state_count_examples(falling_bh, rigid):
    assert len(falling_bh[1]) == 8
    assert len(rigid[2]) == 6
    E = examples.heisenberg()
    B = E.basis
    L = half * sum(v**2 for v in B.qdot)
    S = boltzmann_hamel(B, L)
    assert len(S) == 2 * 3 - 1
    # a free particle constrained to the Heisenberg distribution (the nonholonomic particle):
    # 𝓛 = ½(u₂² + u₃² + (−u₁ + y u₂ − x u₃)²); with u₁ = 0 the mass matrix is 1 + (y, −x)(y, −x)ᵀ
    x, y, z = B.q
    terms = boltzmann_hamel_terms(B, L)
    assert is_zero(terms.M - sp.Matrix([[1 + y**2, -x * y], [-x * y, 1 + x**2]]))
    E = examples.vertical_disc(dynamic=True)
    assert len(boltzmann_hamel(E.basis, E.lagrangian)) == 6


def test_holonomic_free_particle_is_newton():
    """m = 0 and Ψ = I: the BH equations are Lagrange's equations ẍ = −∂V/∂x + F."""
    x, y = sp.symbols("x y", real=True)
    k = sp.Symbol("k", positive=True)
    B = QuasiBasis([x, y], sp.eye(2), 0, parameters=[k])
    L = half * (B.qdot[0] ** 2 + B.qdot[1] ** 2) - half * k * (x**2 + y**2)
    F = sp.Symbol("F")
    S = boltzmann_hamel(B, L, forces=[F, 0], inputs=[F])
    assert S.rhs == sp.Matrix([B.u[0], B.u[1], -k * x + F, -k * y])


def test_polar_coordinates_centripetal():
    """Ψ = diag(1, ρ) (u₂ = ρ φ̇, non-holonomic basis, γ ≠ 0): a free particle in the plane."""
    rho, phi = sp.symbols("rho phi", positive=True)
    B = QuasiBasis([rho, phi], sp.diag(1, rho), 0)
    L = half * (B.qdot[0] ** 2 + rho**2 * B.qdot[1] ** 2)
    S = boltzmann_hamel(B, L)
    u1, u2 = B.u
    # ρ̈ − ρφ̇² = 0 → u̇₁ = u₂²/ρ; d(ρ²φ̇)/dt = 0 → u̇₂ = −u₁u₂/ρ
    assert is_zero(S[u1] - u2**2 / rho) and is_zero(S[u2] + u1 * u2 / rho)
    assert is_zero(S[phi] - u2 / rho)


# ------------------------------------------------------------------ bad input
@pytest.fixture
def plane():
    x, y = sp.symbols("x y", real=True)
    return QuasiBasis([x, y], sp.eye(2), 0)


def test_lagrangian_with_undeclared_symbol(plane):
    k = sp.Symbol("stiffness")
    L = half * sum(v**2 for v in plane.qdot) - k * plane.q[0] ** 2
    with pytest.raises(SymbolError, match="stiffness"):
        boltzmann_hamel(plane, L)
    S = boltzmann_hamel(plane, L, parameters=[k])  # declared: fine
    assert k in S.parameters


def test_lagrangian_in_quasi_velocities_is_rejected(plane):
    with pytest.raises(SymbolError, match="u_1"):
        boltzmann_hamel(plane, plane.u[0] ** 2)


def test_lagrangian_not_regular(plane):
    xd, yd = plane.qdot
    with pytest.raises(SingularError, match="not regular"):
        boltzmann_hamel(plane, half * xd**2)  # u₂ = ẏ does not enter L
    with pytest.raises(SingularError, match="not regular"):
        boltzmann_hamel(plane, half * (xd + yd) ** 2)  # rank-one kinetic energy


def test_lagrangian_regular_only_on_free_velocities():
    """With ẏ = 0 as the constraint, L = ½ẋ² is regular in the only free quasi-velocity."""
    x, y = sp.symbols("x y", real=True)
    B = QuasiBasis([x, y], [[0, 1], [1, 0]], 1)
    S = boltzmann_hamel(B, half * B.qdot[0] ** 2)
    assert len(S) == 3


def test_wrong_length_forces(plane):
    L = half * sum(v**2 for v in plane.qdot)
    with pytest.raises(ShapeError, match="forces must have n = 2"):
        boltzmann_hamel(plane, L, forces=[1, 2, 3])
    with pytest.raises(ShapeError, match="forces must have n = 2"):
        boltzmann_hamel(plane, L, forces=[1])
    with pytest.raises(ShapeError, match="quasi_forces"):
        boltzmann_hamel(plane, L, quasi_forces=[1, 2, 3])
    with pytest.raises(ValueError, match="either"):
        boltzmann_hamel(plane, L, forces=[1, 0], quasi_forces=[1, 0])


def test_forces_with_undeclared_symbol(plane):
    L = half * sum(v**2 for v in plane.qdot)
    F = sp.Symbol("Fpush")
    with pytest.raises(SymbolError, match="Fpush"):
        boltzmann_hamel(plane, L, forces=[F, 0])
    with pytest.raises(SymbolError, match="Fpush"):
        boltzmann_hamel(plane, L, quasi_forces=[F, 0])
    S = boltzmann_hamel(plane, L, forces=[F, 0], inputs=[F])
    assert S.inputs == (F,)


def test_numeric_missing_parameter(falling_bh):
    _, S = falling_bh
    with pytest.raises(SymbolError, match="needs values"):
        S.numeric(parameters={sp.Symbol("r", positive=True): 1.0})


def test_falling_disc_numeric_rhs(falling_bh):
    """The compiled right-hand side agrees with the symbolic one at a random state."""
    E, S = falling_bh
    N = S.numeric(parameters=E.values)
    rng = np.random.default_rng(5)
    x = rng.uniform(0.4, 1.2, size=8)
    pt = dict(zip(S.states, x))
    pt.update({k: v for k, v in E.values.items()})
    want = np.array([float(e.subs(pt)) for e in S.rhs])
    assert np.allclose(N.f(0.0, x), want, rtol=1e-12, atol=1e-12)


# ------------------------------------------------- large systems and forms (issue 12)
def _euler_lagrange(E):
    """M(q) and h(q, u) of the k-link arm from L(q, q̇) directly (Ψ = 1), without bhutils."""
    B = E.basis
    L = E.lagrangian.xreplace(dict(zip(B.qdot, B.u)))
    M = sp.hessian(L, B.u)
    h = [sum(sp.diff(L, ui, c) * v for c, v in zip(B.q, B.u)) - sp.diff(L, c_) for ui, c_ in zip(B.u, B.q)]
    return M, sp.Matrix(h)


def _at(expr, point):
    return np.array(sp.sympify(expr).xreplace(point).evalf(), dtype=float)


def test_arm_mechanics_mass_matrix_form():
    """k = 4: M is 4×4 and state-dependent, so eqs. (5)-(6) stay in mass-matrix form."""
    E = examples.planar_arm(4)
    B = E.basis
    S = boltzmann_hamel(B, E.lagrangian)
    assert S.mass is not None and S.mass[4:, 4:] == boltzmann_hamel_terms(B, E.lagrangian).M
    M, h = _euler_lagrange(E)
    rng = random.Random(2)
    for _ in range(2):
        point = {s: rng.uniform(-1, 1) for s in S.states}
        T = boltzmann_hamel_terms(B, E.lagrangian)
        assert np.allclose(_at(T.M, point), _at(M, point)) and np.allclose(_at(T.h, point), _at(h, point))
        rates = np.linalg.solve(_at(S.mass, point), _at(S.rhs, point)).ravel()
        assert np.allclose(rates[4:], np.linalg.solve(_at(M, point), -_at(h, point)).ravel())


@pytest.mark.parametrize("form", ["explicit", "mass-matrix"])
def test_mechanics_forms_agree(form):
    E = examples.planar_arm(2)
    S = boltzmann_hamel(E.basis, E.lagrangian, form=form)
    ref = boltzmann_hamel(E.basis, E.lagrangian, form="explicit")
    assert (S.mass is None) == (form == "explicit")
    point = {s: 0.1 * (i + 1) for i, s in enumerate(S.states)}
    rates = _at(S.rhs, point).ravel() if S.mass is None else np.linalg.solve(_at(S.mass, point), _at(S.rhs, point)).ravel()
    assert np.allclose(rates, _at(ref.rhs, point).ravel())
    with pytest.raises(ValueError, match="form must be one of"):
        boltzmann_hamel(E.basis, E.lagrangian, form="implicit")


def test_large_lagrangian_is_kept_unexpanded():
    """½Σ|v_i|² of a 6-link chain expands into thousands of terms: quasi_lagrangian keeps it as given."""
    k = 6
    B = examples.planar_arm(k).basis
    q, qd = B.q, B.qdot
    phi = [sum(q[: i + 1]) for i in range(k)]
    phid = [sum(qd[: i + 1]) for i in range(k)]
    vx = [sum(-sin(phi[i]) * phid[i] for i in range(l + 1)) for l in range(k)]
    vy = [sum(cos(phi[i]) * phid[i] for i in range(l + 1)) for l in range(k)]
    L = half * sum(vx[l] ** 2 + vy[l] ** 2 for l in range(k))
    Lq = quasi_lagrangian(B, L)
    assert Lq == L.xreplace(dict(zip(qd, B.u)))
    # ... and gives the same dynamics as the example's expanded form of the same energy
    T1, T2 = boltzmann_hamel_terms(B, L), boltzmann_hamel_terms(B, examples.planar_arm(k).lagrangian)
    point = {**{c: 0.2 * i for i, c in enumerate(q)}, **{u: 0.3 - 0.1 * i for i, u in enumerate(B.u)}}
    assert np.allclose(_at(T1.M, point), _at(T2.M, point)) and np.allclose(_at(T1.h, point), _at(T2.h, point))
