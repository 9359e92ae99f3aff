"""Unit tests of bhutils.basis: Ψ, Φ, the Hamel coefficients and the transpositional relations (paper §2).

The paper's printed values are typed in here as printed, with the paper's
1-based labels; every Hamel coefficient is also recomputed independently of the
library from the Lie bracket of the quasi-basis vector fields X_p = Φ^i_p ∂/∂q^i.
"""

from __future__ import annotations

import random

import numpy as np
import sympy as sp
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from bhutils import (
    QuasiBasis,
    ShapeError,
    SingularError,
    SymbolError,
    check_transpositional_relation,
    hamel_coefficients,
    transpositional_residual,
)
from bhutils import examples

sin, cos, tan, cot, sec, csc = sp.sin, sp.cos, sp.tan, sp.cot, sp.sec, sp.csc

# sympy is slow on trigonometric inverses and its cost is heavy-tailed (one random 3×3 Ψ once
# took minutes in the library's γ simplification), so the random-Ψ tests run a fixed
# pseudo-random sample (derandomize) of few examples; raise max_examples / drop derandomize
# locally to explore further.
PROPERTY = settings(
    max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)


# --------------------------------------------------------------------- helpers
def _half_angle(expr):
    """Rewrite sin, cos, tan, ... of plain symbols as rational functions of t = tan(c/2).

    This is an identity, so a rational result that cancels to 0 proves expr ≡ 0; it is far
    faster than ``sympy.simplify`` on the trigonometric rational functions met here.
    Returns None if some trigonometric argument is not a plain symbol."""
    e = sp.sympify(expr)
    e = e.replace(sp.tan, lambda a: sp.sin(a) / sp.cos(a)).replace(sp.cot, lambda a: sp.cos(a) / sp.sin(a))
    e = e.replace(sp.sec, lambda a: 1 / sp.cos(a)).replace(sp.csc, lambda a: 1 / sp.sin(a))
    e = sp.expand_trig(e)
    sub = {}
    for f in e.atoms(sp.sin, sp.cos):
        c = f.args[0]
        if not c.is_Symbol:
            return None
        t = sp.Dummy(f"t_{c}")
        sub[sp.sin(c)] = 2 * t / (1 + t**2)
        sub[sp.cos(c)] = (1 - t**2) / (1 + t**2)
    return e.xreplace(sub)


def is_zero(expr) -> bool:
    """True iff expr is identically 0 (matrices: every entry); cheap exact rewrites first."""
    if isinstance(expr, sp.MatrixBase):
        return all(is_zero(e) for e in expr)
    expr = sp.sympify(expr)
    if expr == 0 or sp.cancel(sp.expand(expr)) == 0:
        return True
    rat = _half_angle(expr)
    if rat is not None and sp.cancel(sp.together(rat)) == 0:
        return True
    return sp.simplify(expr) == 0


def bracket_gamma(basis: QuasiBasis) -> list:
    """γ^s_{pr} from the Lie bracket, independently of the library's formula.

    With dθ^s = Ψ^s_i dq^i and X_p = Φ^i_p ∂_i one has dθ^s(X_r) = δ^s_r, so
    dθ^s(X_p, X_r) = −dθ^s([X_p, X_r]); expanding dθ^s(X_p, X_r) gives
    (∂Ψ^s_j/∂q^i − ∂Ψ^s_i/∂q^j) Φ^i_p Φ^j_r = −γ^s_{pr} with the paper's definition (§2.3).
    Hence [X_p, X_r] = +γ^s_{pr} X_s, i.e. γ^s_{pr} = dθ^s([X_p, X_r]) = (Ψ [X_p, X_r])^s
    (with [X, Y]^i = X^j ∂_j Y^i − Y^j ∂_j X^i).
    """
    q = sp.Matrix(basis.q)
    Psi, Phi, n = basis.Psi, basis.Phi, basis.n
    X = [Phi[:, k] for k in range(n)]
    out = [[[None] * n for _ in range(n)] for _ in range(n)]
    for p in range(n):
        for r in range(n):
            br = X[r].jacobian(q) * X[p] - X[p].jacobian(q) * X[r]
            c = Psi * br
            for s in range(n):
                out[s][p][r] = c[s]
    return out


def paper_gamma_dict(basis: QuasiBasis, printed: dict) -> dict:
    """Map {(s, p, r) in the paper's 1-based labels: value} to 0-based bhutils indices."""
    idx = {lab: k for k, lab in enumerate(basis.labels)}
    return {(idx[s], idx[p], idx[r]): v for (s, p, r), v in printed.items()}


def assert_gamma_matches(basis: QuasiBasis, printed: dict) -> None:
    """Every γ equals the printed value (zero where the paper lists none), both from
    the library and from the Lie bracket."""
    expected = paper_gamma_dict(basis, printed)
    brk = bracket_gamma(basis)
    n = basis.n
    for s in range(n):
        for p in range(n):
            for r in range(n):
                want = expected.get((s, p, r), 0)
                got = basis.gamma[s, p, r]
                assert is_zero(got - want), (basis.labels[s], basis.labels[p], basis.labels[r], got, want)
                assert is_zero(brk[s][p][r] - want), (s, p, r, brk[s][p][r], want)


# ------------------------------------------------------------ paper examples
def test_heisenberg_psi_phi_gamma():
    B = examples.heisenberg().basis
    x, y, z = B.q
    assert B.n == 3 and B.m == 1
    assert B.Psi == sp.Matrix([[y, -x, -1], [1, 0, 0], [0, 1, 0]])
    Phi_paper = sp.Matrix([[0, 1, 0], [0, 0, 1], [-1, y, -x]])
    assert is_zero(B.Phi - Phi_paper)
    # "The nonzero Hamel coefficients are γ¹₂₃ = −γ¹₃₂ = 2" (§4.2)
    assert_gamma_matches(B, {(1, 2, 3): 2, (1, 3, 2): -2})


def test_heisenberg_kinematics_and_z_erratum():
    B = examples.heisenberg().basis
    x, y, z = B.q
    u1, u2, u3 = B.u
    assert is_zero(B.kinematics - sp.Matrix([u2, u3, y * u2 - x * u3]))
    # Erratum (§4.2): the paper prints ż = −u₂ + y u₂ − x u₃; the spurious −u₂ is wrong:
    # ż = Φ³_J u^J = y u₂ − x u₃ (third row of the printed Φ, u₁ = 0).
    printed_zdot = -u2 + y * u2 - x * u3
    assert not is_zero(B.kinematics[2] - printed_zdot)
    # and the constraint u¹ = yẋ − xẏ − ż vanishes along the kinematics
    assert is_zero((B.Psi[0, :] * B.kinematics)[0])


def test_vertical_disc_psi_phi_gamma():
    B = examples.vertical_disc().basis
    x, y, th, ph = B.q
    assert B.n == 4 and B.m == 2
    Psi_paper = sp.Matrix([[1, 0, -cos(ph), 0], [0, 1, -sin(ph), 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    Phi_paper = sp.Matrix([[1, 0, cos(ph), 0], [0, 1, sin(ph), 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    assert B.Psi == Psi_paper
    assert is_zero(B.Phi - Phi_paper)
    # "γ¹₃₄ = sin φ = −γ¹₄₃ and γ²₃₄ = −cos φ = −γ²₄₃" (§4.3)
    assert_gamma_matches(
        B, {(1, 3, 4): sin(ph), (1, 4, 3): -sin(ph), (2, 3, 4): -cos(ph), (2, 4, 3): cos(ph)}
    )
    u3, u4 = B.u_free
    assert is_zero(B.kinematics - sp.Matrix([cos(ph) * u3, sin(ph) * u3, u3, u4]))


@pytest.fixture(scope="module")
def falling():
    return examples.falling_disc()


def test_falling_disc_labels(falling):
    B = falling.basis
    assert B.labels == (4, 5, 1, 2, 3)
    assert B.n == 5 and B.m == 2
    assert [str(u) for u in B.u] == ["u_4", "u_5", "u_1", "u_2", "u_3"]
    assert [str(u) for u in B.u_free] == ["u_1", "u_2", "u_3"]


def test_falling_disc_psi_phi(falling):
    B = falling.basis
    ph, th, ps, x, y = B.q
    r = B.parameters[0]
    # Ψ and Φ as printed in §4.4, rows/columns in the paper's order u₁..u₅.
    Psi_paper = sp.Matrix(
        [
            [sin(th), 0, 0, 0, 0],
            [0, 1, 0, 0, 0],
            [cos(th), 0, 1, 0, 0],
            [0, 0, r * cos(ph), 1, 0],
            [0, 0, r * sin(ph), 0, 1],
        ]
    )
    Phi_paper = sp.Matrix(
        [
            [csc(th), 0, 0, 0, 0],
            [0, 1, 0, 0, 0],
            [-cot(th), 0, 1, 0, 0],
            [r * cos(ph) * cot(th), 0, -r * cos(ph), 1, 0],
            [r * sin(ph) * cot(th), 0, -r * sin(ph), 0, 1],
        ]
    )
    order = [lab - 1 for lab in B.labels]  # bhutils row k is the paper's row labels[k]
    assert B.Psi == Psi_paper.extract(order, list(range(5)))
    # Ψ's rows are reordered, so Φ = Ψ⁻¹ has its COLUMNS reordered.
    assert is_zero(B.Phi - Phi_paper.extract(list(range(5)), order))
    assert is_zero(Psi_paper * Phi_paper - sp.eye(5))


def test_falling_disc_gamma(falling):
    B = falling.basis
    ph, th = B.q[:2]
    r = B.parameters[0]
    # "γ¹₂₁ = −cot θ = −γ¹₁₂, γ³₂₁ = 1 = −γ³₁₂, γ⁴₁₃ = r sin φ csc θ = −γ⁴₃₁,
    #  γ⁵₁₃ = −r cos φ csc θ = −γ⁵₃₁" (§4.4), in the paper's labels.
    printed = {
        (1, 2, 1): -cot(th),
        (1, 1, 2): cot(th),
        (3, 2, 1): 1,
        (3, 1, 2): -1,
        (4, 1, 3): r * sin(ph) * csc(th),
        (4, 3, 1): -r * sin(ph) * csc(th),
        (5, 1, 3): -r * cos(ph) * csc(th),
        (5, 3, 1): r * cos(ph) * csc(th),
    }
    assert_gamma_matches(B, printed)


def test_falling_disc_kinematics_and_xdot_erratum(falling):
    B = falling.basis
    ph, th, ps, x, y = B.q
    r = B.parameters[0]
    u1, u2, u3 = B.u_free
    # §4.4 kinematic equations, as printed except ẋ (see below).
    paper = sp.Matrix(
        [
            csc(th) * u1,
            u2,
            -cot(th) * u1 + u3,
            r * cos(ph) * cot(th) * u1 - r * cos(ph) * u3,
            r * sin(ph) * cot(th) * u1 - r * sin(ph) * u3,
        ]
    )
    assert is_zero(B.kinematics - paper)
    # Erratum (§4.4): the paper prints ẋ = r cos φ cos θ u₁ − r cos φ u₃; its own Φ
    # (row 4: r cos φ cot θ, 0, −r cos φ, 1, 0) gives cot θ, not cos θ.
    printed_xdot = r * cos(ph) * cos(th) * u1 - r * cos(ph) * u3
    assert not is_zero(B.kinematics[3] - printed_xdot)
    # The rolling constraints ẋ + rψ̇ cos φ = ẏ + rψ̇ sin φ = 0 hold along the kinematics.
    assert is_zero(B.Psi[: B.m, :] * B.kinematics)


def test_rigid_body_psi_phi_gamma():
    B = examples.rigid_body().basis
    ps, th, ph = B.q
    assert B.n == 3 and B.m == 0
    Psi_paper = sp.Matrix(
        [[-sin(th), 0, 1], [cos(th) * sin(ph), cos(ph), 0], [cos(th) * cos(ph), -sin(ph), 0]]
    )
    Phi_paper = sp.Matrix(
        [
            [0, sec(th) * sin(ph), sec(th) * cos(ph)],
            [0, cos(ph), -sin(ph)],
            [1, tan(th) * sin(ph), tan(th) * cos(ph)],
        ]
    )
    assert B.Psi == Psi_paper
    assert is_zero(B.Phi - Phi_paper)
    # "γ¹₂₃ = 1, γ²₁₃ = −1, γ³₁₂ = 1, γ¹₃₂ = −1, γ²₃₁ = 1, γ³₂₁ = −1" (§5.3), i.e. γ^i_{jk} = ε_ijk.
    printed = {(1, 2, 3): 1, (2, 1, 3): -1, (3, 1, 2): 1, (1, 3, 2): -1, (2, 3, 1): 1, (3, 2, 1): -1}
    assert_gamma_matches(B, printed)
    for i in range(3):
        for j in range(3):
            for k in range(3):
                assert B.gamma[i, j, k] == sp.LeviCivita(i, j, k)
    # kinematic relations eqs. (23)–(25)
    u1, u2, u3 = B.u
    eq23_25 = sp.Matrix(
        [
            sec(th) * sin(ph) * u2 + sec(th) * cos(ph) * u3,
            cos(ph) * u2 - sin(ph) * u3,
            u1 + tan(th) * sin(ph) * u2 + tan(th) * cos(ph) * u3,
        ]
    )
    assert is_zero(B.kinematics - eq23_25)


def test_rigid_body_quasi_velocities_are_body_angular_velocity():
    """u = Ψq̇ are the body components of the angular velocity ω (the paper's §5.3 says
    'angular momentum'; it is the angular velocity).  Check against R = R_z(ψ)R_y(θ)R_x(φ),
    [ω]_× = Rᵀ Ṙ, at random numerical states."""
    import random

    B = examples.rigid_body().basis
    q, qd = B.q, B.qdot
    R = sp.rot_axis3(-q[0]) * sp.rot_axis2(-q[1]) * sp.rot_axis1(-q[2])  # active rotations
    Rdot = sum((R.diff(c) * v for c, v in zip(q, qd)), sp.zeros(3, 3))
    W = R.T * Rdot
    omega = sp.Matrix([W[2, 1], W[0, 2], W[1, 0]])
    u = B.Psi * sp.Matrix(qd)
    rng = random.Random(7)
    for _ in range(5):
        point = {s: rng.uniform(-1.2, 1.2) for s in q + qd}
        assert abs(W.subs(point) + W.T.subs(point)).norm() < 1e-12  # skew
        assert (omega - u).subs(point).norm() < 1e-12


@pytest.mark.parametrize("make", [examples.heisenberg, examples.vertical_disc, examples.rigid_body])
def test_transpositional_relation_examples(make):
    B = make().basis
    assert check_transpositional_relation(B)
    assert check_transpositional_relation(B, continuous=False)


def test_transpositional_relation_can_fail():
    """A negative control: with the wrong sign of γ the relation must not hold."""
    B = examples.heisenberg().basis
    B.__dict__["gamma"] = -B.gamma  # override the cached property on this instance only
    assert not check_transpositional_relation(B)
    res = transpositional_residual(B)
    assert res[0] != 0 and res[1] == 0 and res[2] == 0


def test_hamel_coefficients_function_matches_basis():
    B = examples.vertical_disc().basis
    G = hamel_coefficients(B.Psi, B.q)
    assert G.shape == (4, 4, 4)
    assert all(is_zero(a - b) for a, b in zip(sp.flatten(G), sp.flatten(B.gamma)))


# ---------------------------------------------------------- property tests
X, Y, Z = sp.symbols("x y z", real=True)
COORDS = (X, Y, Z)


def _terms(q):
    """Small functions of q that vanish at q = 0."""
    out = []
    for c in q:
        out += [c, sin(c), 1 - cos(c), c**2]
    out += [a * b for i, a in enumerate(q) for b in q[i + 1 :]]
    return out


@st.composite
def random_basis(draw):
    n = draw(st.sampled_from([2, 3]))
    q = COORDS[:n]
    terms = _terms(q)
    # Entries vanish at q = 0 apart from a non-zero diagonal shift, so det Ψ(0) ≠ 0 and Ψ is
    # (symbolically) invertible.  Keep it sparse (each row: its diagonal entry, perhaps plus a
    # term, and at most one off-diagonal term): sympy is slow on dense trigonometric inverses.
    rows = []
    for i in range(n):
        row = [sp.Integer(0)] * n
        row[i] = sp.Integer(draw(st.sampled_from([1, -1, 2, 3])))
        if draw(st.booleans()):
            row[i] += draw(st.integers(-2, 2)) * draw(st.sampled_from(terms))
        j = draw(st.integers(0, n - 1))
        if j != i:
            row[j] += draw(st.integers(-2, 2)) * draw(st.sampled_from(terms))
        rows.append(row)
    m = draw(st.integers(0, n))
    return QuasiBasis(q, rows, m)


@PROPERTY
@given(random_basis())
def test_random_psi_phi_inverse(B):
    assert is_zero(B.Psi * B.Phi - sp.eye(B.n))
    assert is_zero(B.Phi * B.Psi - sp.eye(B.n))


@PROPERTY
@given(random_basis())
def test_random_gamma_antisymmetric_and_bracket(B):
    brk = bracket_gamma(B)
    n = B.n
    for s in range(n):
        for p in range(n):
            assert B.gamma[s, p, p] == 0
            for r in range(n):
                assert is_zero(B.gamma[s, p, r] + B.gamma[s, r, p])
                assert is_zero(B.gamma[s, p, r] - brk[s][p][r])


@settings(PROPERTY, max_examples=6)  # the residual is simplified with sympy.simplify: slowest
@given(random_basis())
def test_random_first_transpositional_relation(B):
    assert check_transpositional_relation(B)


@settings(max_examples=10, deadline=None)
@given(
    st.lists(st.integers(-2, 2), min_size=2, max_size=2),
    st.sampled_from([sp.sin, sp.exp, lambda v: v**3]),
)
def test_holonomic_basis_has_no_hamel_coefficients(coeffs, fun):
    """Ψ = ∂(new coordinates)/∂q is the Jacobian of a coordinate change: dθ^j are exact, γ ≡ 0."""
    a, b = coeffs
    new = sp.Matrix([X + a * fun(Y), Y + b * X**2])
    Psi = new.jacobian([X, Y])
    if sp.simplify(Psi.det()) == 0:
        return
    B = QuasiBasis([X, Y], Psi, 1)
    assert all(is_zero(g) for g in sp.flatten(B.gamma))


# -------------------------------------------------------- d/dθ, to_quasi, to_ordinary
def test_d_dtheta_heisenberg_by_hand():
    B = examples.heisenberg().basis
    x, y, z = B.q
    f = x * z + y**2
    # ∂/∂θ¹ = −∂_z, ∂/∂θ² = ∂_x + y ∂_z, ∂/∂θ³ = ∂_y − x ∂_z (columns of Φ).
    hand = sp.Matrix([-x, z + y * x, 2 * y - x * x])
    assert is_zero(B.d_dtheta(f) - hand)


def _random_poly(draw, vars_, coeff_funcs):
    expr = sp.Integer(0)
    for v in vars_:
        for w in vars_:
            if draw(st.booleans()):
                expr += draw(st.integers(-3, 3)) * draw(st.sampled_from(coeff_funcs)) * v * w
        if draw(st.booleans()):
            expr += draw(st.integers(-3, 3)) * v
    return expr + draw(st.sampled_from(coeff_funcs))


_BASES: dict = {}


def _basis(which):
    if which not in _BASES:
        make = {"rigid": examples.rigid_body, "falling": examples.falling_disc, "heisenberg": examples.heisenberg}
        _BASES[which] = make[which]().basis
    return _BASES[which]


@settings(max_examples=6, deadline=None)
@given(st.data(), st.sampled_from(["rigid", "falling", "heisenberg"]))
def test_to_quasi_to_ordinary_round_trip(data, which):
    B = _basis(which)
    coeffs = [sp.Integer(1), sin(B.q[1]), cos(B.q[0]), B.q[-1]]
    e_q = _random_poly(data.draw, B.qdot, coeffs)
    assert is_zero(B.to_ordinary(B.to_quasi(e_q)) - e_q)
    assert not (B.to_quasi(e_q).free_symbols & set(B.qdot))
    e_u = _random_poly(data.draw, B.u, coeffs)
    assert is_zero(B.to_quasi(B.to_ordinary(e_u)) - e_u)
    assert not (B.to_ordinary(e_u).free_symbols & set(B.u))


def test_to_quasi_by_hand():
    B = examples.heisenberg().basis
    x, y, z = B.q
    xd, yd, zd = B.qdot
    u1, u2, u3 = B.u
    # q̇ = Φu: ẋ = u₂, ẏ = u₃, ż = −u₁ + y u₂ − x u₃
    assert sp.expand(B.to_quasi(zd) - (-u1 + y * u2 - x * u3)) == 0
    assert sp.expand(B.to_ordinary(u1) - (y * xd - x * yd - zd)) == 0
    assert B.constrain(u1 + u2 + B.a[0] + B.jerk[0] + B.a[1]) == u2 + B.a[1]


# ------------------------------------------------------------------ bad input
x_, y_ = sp.symbols("x_ y_")


def test_nonsquare_psi():
    with pytest.raises(ShapeError, match="square"):
        QuasiBasis([x_, y_], [[1, 0, 0], [0, 1, 0]], 0)
    with pytest.raises(ShapeError, match="square"):
        QuasiBasis([x_, y_], [[1, 0, 0], [0, 1, 0], [0, 0, 1]], 0)


def test_singular_psi_symbolically():
    # second row = x × first row: dependent rows, det ≡ 0
    with pytest.raises(SingularError, match="singular"):
        QuasiBasis([x_, y_], [[1, y_], [x_, x_ * y_]], 1)
    with pytest.raises(SingularError, match="singular"):
        QuasiBasis([x_, y_], [[sin(x_) ** 2, 1], [1 - cos(x_) ** 2, 1]], 0)


def test_singular_psi_at_point():
    Psi = [[sin(x_), 0], [0, 1]]
    QuasiBasis([x_, y_], Psi, 0, point={x_: 1, y_: 0})  # fine away from x = 0
    with pytest.raises(SingularError, match="singular at the point"):
        QuasiBasis([x_, y_], Psi, 0, point={x_: 0, y_: 0})
    with pytest.raises(SingularError, match="singular at the point"):
        QuasiBasis([x_, y_], Psi, 0, point={x_: sp.pi, y_: 0})
    with pytest.raises(SymbolError, match="lacks values"):
        QuasiBasis([x_, y_], Psi, 0, point={x_: 1})


@pytest.mark.parametrize("m", [-1, 3, 1.0, 1.5, "1", True, None])
def test_bad_number_of_constraints(m):
    with pytest.raises(ShapeError, match="n_constraints"):
        QuasiBasis([x_, y_], sp.eye(2), m)


@pytest.mark.parametrize("m", [0, 1, 2])
def test_good_number_of_constraints(m):
    B = QuasiBasis([x_, y_], sp.eye(2), m)
    assert B.m == m and len(B.u_free) == 2 - m and len(B.mu) == m
    assert list(B.free) == list(range(m, 2)) and list(B.constrained) == list(range(m))


@pytest.mark.parametrize(
    "coords, match",
    [
        ([x_, x_], "distinct"),
        (["x", y_], "Symbols"),
        ([x_, 3], "Symbols"),
        ([x_ + y_, y_], "Symbols"),
        ("xy", "sequence"),
        (x_, "sequence"),
        ([], "empty"),
    ],
)
def test_bad_coordinates(coords, match):
    with pytest.raises(SymbolError, match=match):
        QuasiBasis(coords, sp.eye(2), 0)


def test_psi_with_undeclared_symbol():
    kappa = sp.Symbol("kappa")
    with pytest.raises(SymbolError, match="kappa"):
        QuasiBasis([x_, y_], [[1, kappa], [0, 1]], 0)
    # declared as a parameter it is fine
    B = QuasiBasis([x_, y_], [[1, kappa], [0, 1]], 0, parameters=[kappa])
    assert B.parameters == (kappa,)


def test_parameter_clashes():
    with pytest.raises(SymbolError, match="both"):
        QuasiBasis([x_, y_], sp.eye(2), 0, parameters=[x_])
    with pytest.raises(SymbolError, match="Symbols"):
        QuasiBasis([x_, y_], sp.eye(2), 0, parameters=["r"])
    with pytest.raises(SymbolError, match="clash"):
        QuasiBasis([sp.Symbol("u_1"), y_], sp.eye(2), 0)


def test_bad_labels():
    with pytest.raises(ShapeError, match="labels"):
        QuasiBasis([x_, y_], sp.eye(2), 0, labels=(1, 1))
    with pytest.raises(ShapeError, match="labels"):
        QuasiBasis([x_, y_], sp.eye(2), 0, labels=(1, 2, 3))


# ------------------------------------------------- large bases (issue 12): sparse structure
from sympy.combinatorics import Permutation  # noqa: E402

from bhutils.basis import (  # noqa: E402
    SMALL_BASIS,
    Derivatives,
    Substitution,
    identically_singular,
    node_count,
    simplify_expr,
    tidy,
)

QN = sp.symbols("x0:10", real=True)


def _block_psi():
    """A 9×9 Ψ with two 2×2 diagonal blocks, off-diagonal coupling and trigonometric entries."""
    x = QN[:9]
    Psi = sp.eye(9)
    Psi[0, 1], Psi[1, 0], Psi[1, 1] = sin(x[2]), x[3], 2 + cos(x[4])
    Psi[3, 5], Psi[6, 7], Psi[7, 6], Psi[7, 7] = x[0] * x[1], sp.exp(x[8]), 1, x[5]
    Psi[8, 0], Psi[2, 8] = cos(x[6]), x[7] ** 2
    return x, Psi


def _dense_gamma_at(B, point):
    """γ^s_{pr} = Σ_ij (∂_jΨ^s_i − ∂_iΨ^s_j) Φ^i_p Φ^j_r at a point, in floating point (the defining formula)."""
    n = B.n
    Phi = np.array(B.Psi.subs(point).evalf(), dtype=float)
    Phi = np.linalg.inv(Phi)
    G = np.zeros((n, n, n))
    for s in range(n):
        J = np.array(B.Psi[s, :].jacobian(B.q).subs(point).evalf(), dtype=float)
        G[s] = Phi.T @ (J - J.T) @ Phi
    return G


@pytest.mark.parametrize("build", [
    lambda: examples.generalised_heisenberg(4).basis,
    lambda: examples.chained_form(10).basis,
    lambda: QuasiBasis(*_block_psi()[:2], 3),
], ids=["heisenberg-9", "chained-10", "blocks-9"])
def test_large_basis_phi_det_gamma(build):
    """n > SMALL_BASIS: Φ by block back substitution and sparse γ agree with the dense definitions."""
    B = build()
    assert B.n > SMALL_BASIS and B._structure is not None
    assert is_zero(B.Phi * B.Psi - sp.eye(B.n))
    assert is_zero(B.det_Psi - B.Psi.det())
    rng = random.Random(3)
    point = {c: rng.uniform(-0.9, 0.9) for c in B.q}
    G = _dense_gamma_at(B, point)
    got = np.zeros_like(G)
    for (s, p, r), v in B.gamma_nonzero.items():
        got[s, p, r] = float(v.subs(point))
    assert np.abs(G - got).max() < 1e-10 * (1 + np.abs(G).max())
    # the sparse array reads the same coefficients, zeros included
    assert isinstance(B.gamma, sp.ImmutableSparseNDimArray) and B.gamma.shape == (B.n,) * 3
    s, p, r = next(iter(B.gamma_nonzero))
    assert B.gamma[s, p, r] == B.gamma_nonzero[(s, p, r)] and B.gamma[s, p, p] == 0
    assert len(B._structure.blocks) >= 2


def test_generalised_heisenberg_gamma_by_hand():
    """ż = Σ(y_i ẋ_i − x_i ẏ_i): γ¹_{x_i y_i} = 2 = −γ¹_{y_i x_i}, nothing else (cf. §4.2, k = 1)."""
    k = 6
    B = examples.generalised_heisenberg(k).basis
    want = {}
    for i in range(k):
        want[(0, 1 + i, 1 + k + i)] = 2
        want[(0, 1 + k + i, 1 + i)] = -2
    assert B.gamma_nonzero == want
    assert hamel_coefficients(B.Psi, B.q) == B.gamma


def test_large_basis_determinant_sign_of_permutation():
    """det Ψ of a row-permuted diagonal matrix carries the permutation's sign."""
    x = QN[:9]
    for perm in ([8, 7, 6, 5, 4, 3, 2, 1, 0], [1, 0, 2, 3, 4, 5, 6, 7, 8], [1, 2, 0, 4, 3, 5, 6, 8, 7]):
        Psi = sp.zeros(9, 9)
        for i, j in enumerate(perm):
            Psi[i, j] = 1 + x[j] ** 2
        B = QuasiBasis(x, Psi, 0)
        sign = Permutation(perm).signature()
        assert sp.expand(B.det_Psi - sign * sp.Mul(*[1 + c**2 for c in x])) == 0
        assert (B.Phi * Psi).applyfunc(sp.cancel) == sp.eye(9)


def test_large_basis_singular():
    x = QN[:9]
    Psi = sp.eye(9)
    Psi[4, 4] = 0
    Psi[3, 4] = 0  # column 4 now empty: no perfect matching
    with pytest.raises(SingularError, match="perfect matching"):
        QuasiBasis(x, Psi, 0)
    Psi = sp.eye(9)
    Psi[2, 2] = sin(x[0]) ** 2 + cos(x[0]) ** 2 - 1  # a 1×1 block that simplifies to 0
    Psi[2, 3] = 1
    with pytest.raises(SingularError, match="simplifies to 0"):
        QuasiBasis(x, Psi, 0)
    Psi = sp.eye(9)
    Psi[5, 5], Psi[5, 6], Psi[6, 5], Psi[6, 6] = x[0], x[1], x[0] * x[2], x[1] * x[2]  # rank-1 2×2 block
    with pytest.raises(SingularError, match="vanishes identically"):
        QuasiBasis(x, Psi, 0)


def test_large_basis_singular_at_point():
    x, Psi = _block_psi()
    B = QuasiBasis(x, Psi, 0)
    B.check_invertible_at({c: 0.3 for c in x})
    bad = {c: 0.3 for c in x}
    bad[x[5]] = 0  # the block [[e^{x8}, ...]] on rows 6, 7: det = x5 e^{x8} − 1·... vanishes?
    blocks = {tuple(b): B._structure.block_matrix(b) for b in B._structure.blocks}
    B67 = blocks[(6, 7)]
    root = sp.solve(B67.det().subs(x[8], 0), x[5])[0]
    point = {**{c: 0.3 for c in x}, x[8]: 0, x[5]: root}
    with pytest.raises(SingularError, match="singular at the point"):
        B.check_invertible_at(point)
    with pytest.raises(SingularError, match="singular at the point"):
        QuasiBasis(x, Psi, 0, point=point)


def test_large_theta_derivatives_and_kinematics():
    B = examples.chained_form(10).basis
    f = B.q[0] * B.q[4] + sp.sin(B.q[9])
    dense = (sp.Matrix([[sp.diff(f, c) for c in B.q]]) * B.Phi).T
    assert is_zero(B.d_dtheta(f) - dense)
    assert is_zero(B.kinematics - B.Phi[:, B.m:] * sp.Matrix(B.u_free))
    assert is_zero(B.to_ordinary(B.to_quasi(B.qdot[5])) - B.qdot[5])


# --------------------------------------------------------------- derivatives, tidy
def _random_expression(rng, syms, depth):
    if depth == 0:
        return rng.choice(list(syms) + [sp.Integer(rng.randint(1, 3))])
    a, b = _random_expression(rng, syms, depth - 1), _random_expression(rng, syms, depth - 1)
    op = rng.randrange(6)
    return [a + b, a * b, sp.sin(a) * b, sp.cos(a + b), a**2 - b, sp.exp(a / 3) + b**3][op]


def test_derivatives_match_sympy_on_random_expressions():
    q, u, a = sp.symbols("q0:3"), sp.symbols("u0:3"), sp.symbols("a0:3")
    rates = {**dict(zip(q, u)), **dict(zip(u, a))}
    rng = random.Random(5)
    for _ in range(8):
        e = _random_expression(rng, q + u, 4)
        D = Derivatives(rates)
        by_sympy = sum(sp.diff(e, x) * r for x, r in rates.items())
        assert sp.expand(D.dt(e) - by_sympy) == 0
        for x in q + u:
            assert sp.expand(D.partial(e, x) - sp.diff(e, x)) == 0


def test_derivatives_keep_shared_subexpressions_shared():
    """d/dt of a deeply shared expression graph costs one step per distinct node."""
    q = sp.symbols("q0:4")
    u = sp.symbols("u0:4")
    e = q[0]
    for k in range(40):  # a graph whose tree has about 2^40 nodes
        e = sp.sin(e) * (e + q[k % 4])
    D = Derivatives(dict(zip(q, u)))
    d = D.dt(e)
    assert len(D._dt) < 500
    point = {**{c: 0.1 * (i + 1) for i, c in enumerate(q)}, **{c: 0.2 for c in u}}
    # compare with a finite difference along q(t) = q + t·u
    f = lambda t: float(Substitution({c: point[c] + t * point[v] for c, v in zip(q, u)})(e))  # noqa: E731
    h = 1e-6
    assert abs(float(Substitution(point)(d)) - (f(h) - f(-h)) / (2 * h)) < 1e-6
    assert node_count(d, 10**4) > 10**4  # the tree is huge; only its distinct nodes were built


def test_tidy_by_size_and_kind():
    x, y = sp.symbols("x y")
    small = sin(x) ** 2 * y + cos(x) ** 2 * y
    assert tidy(small) == y
    big = sum(sin(x + k) ** 2 * y**k for k in range(200))
    assert tidy(big) is big  # larger than the limit: left as derived
    assert tidy((x + 1) ** 2, canonical=True) == x**2 + 2 * x + 1
    poly = sum((k + 1) * x**k * y for k in range(40))  # a large polynomial: expanded, not factored
    assert tidy(poly) == sp.expand(poly)


def test_simplify_expr_sums_of_angles():
    q1, q2, q3, u = sp.symbols("q1 q2 q3 u")
    e = u**2 * (sin(q1) * sin(q1 + q2) + cos(q1) * cos(q1 + q2)) + u * (sin(q1 + q2 + q3) ** 2 + cos(q1 + q2 + q3) ** 2)
    assert simplify_expr(e) == u**2 * cos(q2) + u


def test_substitution_matches_xreplace():
    x, y, z = sp.symbols("x y z")
    e = sp.sin(x * y) + (x + y) ** 2 / (1 + z)
    m = {x: y + 1, y: z**2, z: x}
    assert Substitution(m)(e) == e.xreplace(m)


def test_identically_singular_large_matrices():
    x = sp.symbols("x0:10")
    M = sp.Matrix(10, 10, lambda i, j: sin(x[i]) ** (j % 3) + (1 if i == j else 0) * x[j])
    assert not identically_singular(M)
    R = M.copy()
    R[9, :] = M[0, :] + x[3] * M[1, :]
    assert identically_singular(R)
    T = sp.Matrix(10, 10, lambda i, j: x[i] * x[j] if j > i else (0 if i == j == 4 else (1 if i == j else 0)))
    assert identically_singular(T)
    assert not identically_singular(sp.eye(12))


# ------------------------------------- simplification: normal forms and proofs of zero (issue 12)
from bhutils.basis import _compound_trig, _fourier_form, _plain_form, identically_zero  # noqa: E402


def test_multiples_of_one_angle_are_plain_sums_of_angles_are_not():
    q1, q2, t, w = sp.symbols("q1 q2 t omega")
    assert not _compound_trig(sin(2 * q1) + cos(q1 / 2) + sin(w * t) + cos(q1 + 1))
    assert _compound_trig(cos(q1 + q2)) and _compound_trig(sin(2 * q1 - q2))


def test_simplify_expr_does_not_introduce_sums_of_angles():
    th, ph = sp.symbols("theta phi")
    e = -sin(th) * sin(ph) * cos(ph)  # sympy.simplify writes ¼(cos(2φ + θ) − cos(2φ − θ))
    out = simplify_expr(e)
    assert not _compound_trig(out) and sp.expand(sp.expand_trig(out - e)) == 0


def test_normal_forms_are_canonical():
    q1, q2, u = sp.symbols("q1 q2 u")
    a = sin(q1) * sin(q1 + q2) * u + cos(q1) * cos(q1 + q2) * u + sin(2 * q1 + q2) ** 2
    b = cos(q2) * u + (1 - cos(4 * q1 + 2 * q2)) / 2
    assert _fourier_form(a) == _fourier_form(b)
    assert _fourier_form(cos(q1 + q2) - cos(q1) * cos(q2) + sin(q1) * sin(q2)) == 0
    assert _plain_form(sin(2 * q1) ** 2) == _plain_form(4 * sin(q1) ** 2 - 4 * sin(q1) ** 4)
    # a large coefficient: through the normal form, not sympy.simplify, and still to its simplest
    big = sp.expand((sin(q1) ** 2 + cos(q1) ** 2) ** 6 * (1 + sin(q2)) ** 3)
    assert node_count(big) > 150
    out = simplify_expr(big)
    assert not out.has(q1) and identically_zero(out - (1 + sin(q2)) ** 3)
    assert node_count(out) <= node_count(sp.expand((1 + sin(q2)) ** 3))


def test_fractions_cancel_modulo_pythagoras():
    th = sp.Symbol("theta")
    assert simplify_expr(-2 * sin(th) ** 2 / (cos(2 * th) - 1)) == 1
    assert simplify_expr(-sin(2 * th) / (2 * sin(th) ** 2)) == -cos(th) / sin(th)


def test_identically_zero_proves_and_refutes():
    a, b, c = sp.symbols("a b c")
    assert identically_zero(cos(2 * a - b) + cos(2 * a + b) - 2 * cos(2 * a) * cos(b))
    assert identically_zero(sin(a + b + c) - sp.expand_trig(sin(a + b + c)))
    assert identically_zero((1 - cos(a) ** 2) / sin(a) - sin(a))
    assert not identically_zero(sin(a) ** 2 - cos(a) ** 2)
    assert not identically_zero(cos(a + b) - cos(a) * cos(b) + sin(a) * sin(b) + 1e-7 * sin(a))
    # tan and non-linear angles fall back to the simplifier, which still proves these
    assert identically_zero(tan(a) - sin(a) / cos(a))
    assert identically_zero(sin(a * b) ** 2 + cos(a * b) ** 2 - 1)


def test_given_phi_is_proved_not_trusted():
    q = sp.symbols("q1 q2")
    Psi = sp.Matrix([[1, 0], [cos(q[0] + q[1]), 1]])
    good = sp.Matrix([[1, 0], [-cos(q[0]) * cos(q[1]) + sin(q[0]) * sin(q[1]), 1]])  # −cos(q1 + q2), expanded
    assert QuasiBasis(q, Psi, 0, Phi=good).Phi[1, 0] in (-cos(q[0] + q[1]), good[1, 0])
    bad = sp.Matrix([[1, 0], [-cos(q[0]) * cos(q[1]), 1]])
    with pytest.raises(SingularError, match="not the inverse"):
        QuasiBasis(q, Psi, 0, Phi=bad)
    almost = sp.Matrix([[1, 0], [-cos(q[0] + q[1]) + sp.Rational(1, 10**12) * sin(q[0]), 1]])
    with pytest.raises(SingularError, match="not the inverse"):
        QuasiBasis(q, Psi, 0, Phi=almost)


def test_own_simplifier_is_applied_whatever_the_size():
    x, y = sp.symbols("x y")
    calls = []

    def own(e):
        calls.append(e)
        return sp.expand(e).subs(sp.sin(x) ** 2, 1 - sp.cos(x) ** 2)

    big = sum(sin(x) ** 2 * y**k + cos(x) ** 2 * y**k for k in range(200))
    assert node_count(big) > 1500
    assert tidy(big) is big  # simplify_expr's size limit
    out = tidy(big, own)
    assert calls and not out.has(sin(x))
