"""The Whipple bicycle (bhutils.bicycle) against the benchmark of Meijaard et al. (2007).

The Boltzmann–Hamel model must reproduce the benchmark's published matrices M, C1, K0, K2
(14 decimals) and its weave and capsize speeds (6 decimals).  As an independent check the
bicycle is also built here from scratch with sympy.physics.mechanics' KanesMethod — its own
frames, points, inertia dyadics, configuration and velocity constraints, no bhutils code —
and linearised numerically (central differences in 40-digit arithmetic); its state matrix
must agree with the Boltzmann–Hamel one.
"""

from __future__ import annotations

import random

import mpmath
import numpy as np
import pytest
import sympy as sp
from sympy.physics.mechanics import KanesMethod, Point, ReferenceFrame, RigidBody, dynamicsymbols, inertia

from bhutils import BHError, SymbolError
from bhutils.bicycle import (
    BENCHMARK_PARAMETERS,
    BENCHMARK_PUBLISHED,
    ShapeFunction,
    _geometry,
    critical_speeds,
    linearised_benchmark,
    whipple_bicycle,
)


# One xdist group: the module's fixtures (the linearised benchmark, 16 s; the Kane model, 6 s)
# are then built once, not once per worker.
pytestmark = pytest.mark.xdist_group("bicycle")


@pytest.fixture(scope="module")
def lin():
    return linearised_benchmark()


@pytest.fixture(scope="module")
def bike(lin):
    return lin.bicycle


# ------------------------------------------------------------------ the published numbers
@pytest.mark.parametrize("name", ["M", "C1", "K0", "K2"])
def test_matrices_reproduce_the_benchmark(lin, name):
    """Meijaard et al. (2007), to the 14 decimals published (≈ 1e-12 relative)."""
    ours = getattr(lin, name)
    published = np.array(BENCHMARK_PUBLISHED[name])
    assert ours.shape == (2, 2)
    for i in range(2):
        for j in range(2):
            p = published[i, j]
            if p == 0:
                assert abs(ours[i, j]) < 1e-12, (name, i, j, ours[i, j])
            else:
                assert abs(ours[i, j] - p) <= 1e-12 * abs(p), (name, i, j, ours[i, j], p)


def test_weave_and_capsize_speeds(lin):
    """The benchmark's v_w ≈ 4.292382 m/s and v_c ≈ 6.024262 m/s (6 decimals)."""
    assert abs(lin.v_weave - BENCHMARK_PUBLISHED["v_weave"]) < 1e-6
    assert abs(lin.v_capsize - BENCHMARK_PUBLISHED["v_capsize"]) < 1e-6
    # Self-stable between them, unstable just outside.
    assert max(lin.eigenvalues(5.0).real) < 0
    assert max(lin.eigenvalues(lin.v_weave - 0.01).real) > 0
    assert max(lin.eigenvalues(lin.v_capsize + 0.01).real) > 0


def test_eigenvalues_at_five_metres_per_second(lin):
    """The benchmark's eigenvalues at v = 5 m/s: castor, weave pair and capsize."""
    ev = lin.eigenvalues(5.0)
    expected = sorted([-14.07838969279822, -0.77534188219585 + 4.46486771378823j,
                       -0.77534188219585 - 4.46486771378823j, -0.32286642900409], key=lambda z: -z.real)
    assert np.allclose(sorted(ev, key=lambda z: (-z.real, z.imag)),
                       sorted(expected, key=lambda z: (-z.real, z.imag)), rtol=1e-11, atol=1e-12)


def test_critical_speeds_of_the_published_matrices(lin):
    """The root finder applied to the published matrices gives the same speeds (to 1e-9)."""
    P = {k: np.array(BENCHMARK_PUBLISHED[k]) for k in ("M", "C1", "K0", "K2")}
    Minv = np.linalg.inv(P["M"])

    def eig(v):
        A = np.block([[np.zeros((2, 2)), np.eye(2)],
                      [-Minv @ (9.81 * P["K0"] + v * v * P["K2"]), -Minv @ (v * P["C1"])]])
        lam = np.linalg.eigvals(A)
        return lam[np.argsort(-lam.real)]

    speeds = critical_speeds(eig)
    assert abs(speeds["weave"] - lin.v_weave) < 1e-9
    assert abs(speeds["capsize"] - lin.v_capsize) < 1e-9


def test_reference_is_a_steady_decoupled_motion(lin):
    """Upright straight running solves the equations, and roll/steer decouple from the wheel."""
    assert lin.checks["steady"] < 1e-25
    assert lin.checks["coupling"] < 1e-25
    assert lin.checks["pitch"] < 1e-25
    assert lin.checks["symmetry"] < 1e-25


# ------------------------------------------------------------------ the model
def test_basis_structure(bike):
    B = bike.basis
    assert (B.n, B.m) == (8, 5)
    assert [str(c) for c in B.q] == ["x", "y", "psi", "phi", "theta_B", "delta", "theta_R", "theta_F"]
    # The free quasi-velocities are roll rate, steer rate and rear wheel rate.
    assert list(B.Psi[5:, :]) == list(sp.Matrix(3, 8, lambda i, j: int(j == (3, 5, 6)[i])))
    # Ψ Φ = 1 (Φ from sympy's inverse, simplified only by cos²ψ + sin²ψ = 1).
    assert (B.simplify(B.Psi * B.Phi) - sp.eye(8)).is_zero_matrix


def test_holonomic_row_has_no_hamel_coefficients(bike):
    """u³ = df is exact, so γ³_pr = 0; the rolling rows are not (their γ do not all vanish)."""
    gamma = bike.basis.gamma
    assert all(gamma[2, p, r] == 0 for p in range(8) for r in range(8))
    assert any(gamma[s, p, r] != 0 for s in (0, 1, 3, 4) for p in range(8) for r in range(8))


def test_contact_constraint_holds_upright_for_any_parameters():
    """Both wheels touch the ground in the reference configuration, whatever the geometry."""
    p = {name: sp.Symbol(name) for name in BENCHMARK_PARAMETERS}
    G = _geometry(p)
    _, _, _, phi, thB, delta, _, _ = G["q"]
    assert sp.simplify(G["f"].subs({phi: 0, thB: 0, delta: 0})) == 0


def test_vertical_slip_of_the_front_contact_is_df():
    """The front contact's vertical velocity is d/dt of its height f: the row u³ is df."""
    p = {name: sp.Symbol(name) for name in BENCHMARK_PARAMETERS}
    G = _geometry(p)
    q, qdot = G["q"], G["qdot"]
    df = sum(G["f"].diff(c) * cd for c, cd in zip(q, qdot))
    rng = random.Random(1)
    point = {s: sp.Rational(rng.randint(-40, 40), 97) for s in list(q) + list(qdot)}
    point.update({p[k]: sp.Rational(rng.randint(1, 60), 50) for k in p})
    assert abs(sp.N((G["front"][2] - df).xreplace(point), 30)) < 1e-25


def test_named_function_derivatives_match_their_definitions(bike):
    """mpmath's derivatives of the named functions equal sympy's of their definitions."""
    phi, thB, delta = bike.shape
    rng = random.Random(2)
    point = {phi: sp.Float(rng.uniform(-0.5, 0.5), 30), thB: sp.Float(rng.uniform(-0.2, 0.2), 30),
             delta: sp.Float(rng.uniform(-0.5, 0.5), 30)}
    numbers = {k: sp.N(v, 40) for k, v in bike.parameters.items()}
    for name, order in (("f", (1, 1, 1)), ("V", (2, 0, 0)), ("T_34", (0, 1, 0)), ("Y_delta", (0, 0, 1))):
        F = bike.functions[name](*bike.shape)
        d = F.diff(*[s for s, k in zip(bike.shape, order) for _ in range(k)])
        assert isinstance(d, ShapeFunction)
        exact = sp.diff(bike.definitions[name].xreplace(numbers), *[(s, k) for s, k in zip(bike.shape, order) if k])
        want = exact.xreplace(point)
        got = d.xreplace(point).evalf(30)
        assert abs(got - want) <= 1e-25 * (1 + abs(want)), (name, order, got, want)
    f = bike.functions["f"](*bike.shape)
    assert sp.simplify(bike.explicit(f.diff(phi, delta)) - sp.diff(bike.definitions["f"], phi, delta)) == 0


def test_lagrangian_written_out_is_the_kinetic_minus_potential_energy(bike, kane):
    """L with the definitions substituted equals KE − PE of the Kane model's bodies.

    Kane's model keeps the rear contact at rest, so (ẋ, ẏ) is set to rolling,
    −r_R (θ̇_B + θ̇_R)(cos ψ, sin ψ); every other coordinate and rate is random.
    """
    B = bike.basis
    q = dict(zip(map(str, B.q), B.q))
    qd = dict(zip(map(str, B.q), B.qdot))
    rng = random.Random(3)
    values = {s: sp.Rational(rng.randint(-30, 30), 67) for s in B.q + B.qdot}
    rolling = -bike.parameters[sp.Symbol("r_R")] * (values[qd["theta_B"]] + values[qd["theta_R"]])
    values[qd["x"]] = rolling * sp.cos(values[q["psi"]])
    values[qd["y"]] = rolling * sp.sin(values[q["psi"]])
    values[bike.gravity] = bike.parameters[bike.gravity]
    ours = bike.value(bike.lagrangian, values)
    at = kane["coordinates"](values[q["psi"]], values[q["phi"]], values[q["delta"]], values[q["theta_B"]])
    for name, coordinate in (("yaw", "psi"), ("roll", "phi"), ("pitch", "theta_B"), ("steer", "delta"),
                             ("R", "theta_R"), ("F", "theta_F")):
        at[kane["speeds"][name]] = values[qd[coordinate]]
    theirs = kane["lagrangian"].xreplace(at)
    assert abs(sp.N(ours - theirs, 30)) < 1e-20 * (1 + abs(sp.N(theirs)))


# ------------------------------------------------------------------ independent Kane model
def _kane_bicycle():
    """The benchmark bicycle by Kane's method, with nothing from bhutils.

    Frames: yaw about N.z, roll about Y.x, then the steer-axis frame S (pitch + λ about R.y)
    and the rear frame B (−λ about S.y), the steered frame Hs (steer about S.z) and the front
    frame H (−λ about Hs.y) — B and H have the benchmark's axes in the reference
    configuration, so its positions and inertias enter as printed in its Table 1.  The rear
    contact is at rest (rolling); the front contact's velocity, in the yaw frame, gives the
    three velocity constraints and its height the configuration constraint.
    """
    P = {k: sp.N(v if not isinstance(v, str) else sp.Rational(v), 40) for k, v in BENCHMARK_PARAMETERS.items()}
    lam = P["lambda"]
    yaw, roll, pitch, steer = dynamicsymbols("yaw roll pitch steer")
    names = ("yaw", "roll", "pitch", "steer", "R", "F")
    u = dict(zip(names, dynamicsymbols("u_yaw u_roll u_pitch u_steer u_R u_F")))
    N = ReferenceFrame("N")
    Yf = N.orientnew("Y", "Axis", (yaw, N.z))
    Rf = Yf.orientnew("R", "Axis", (roll, Yf.x))
    S = Rf.orientnew("S", "Axis", (pitch + lam, Rf.y))
    Bf = S.orientnew("B", "Axis", (-lam, S.y))
    Hs = S.orientnew("Hs", "Axis", (steer, S.z))
    Hf = Hs.orientnew("H", "Axis", (-lam, Hs.y))
    Yf.set_ang_vel(N, u["yaw"] * N.z)
    Rf.set_ang_vel(Yf, u["roll"] * Yf.x)
    S.set_ang_vel(Rf, u["pitch"] * Rf.y)
    Bf.set_ang_vel(S, 0)
    Hs.set_ang_vel(S, u["steer"] * S.z)
    Hf.set_ang_vel(Hs, 0)
    WR, WF = ReferenceFrame("WR"), ReferenceFrame("WF")
    WR.set_ang_vel(Bf, u["R"] * Bf.y)
    WF.set_ang_vel(Hf, u["F"] * Hf.y)

    contact_R = Point("P_R")
    contact_R.set_vel(N, 0)
    hub_R = contact_R.locatenew("C_R", -P["r_R"] * Rf.z)
    foot = hub_R.locatenew("A", (P["w"] + P["c"]) * Bf.x + P["r_R"] * Bf.z)   # steer axis on the ground
    hub_F = foot.locatenew("C_F", -P["c"] * Hf.x - P["r_F"] * Hf.z)
    G_B = hub_R.locatenew("G_B", P["x_B"] * Bf.x + (P["z_B"] + P["r_R"]) * Bf.z)
    G_H = foot.locatenew("G_H", (P["x_H"] - P["w"] - P["c"]) * Hf.x + P["z_H"] * Hf.z)
    in_plane = Yf.z - Hf.y.dot(Yf.z) * Hf.y
    contact_F = hub_F.locatenew("P_F", P["r_F"] * in_plane / in_plane.magnitude())
    hub_R.v2pt_theory(contact_R, N, WR)
    foot.v2pt_theory(hub_R, N, Bf)
    G_B.v2pt_theory(hub_R, N, Bf)
    hub_F.v2pt_theory(foot, N, Hf)
    G_H.v2pt_theory(foot, N, Hf)
    contact_F.v2pt_theory(hub_F, N, WF)

    bodies = [
        RigidBody("R", hub_R, WR, P["m_R"], (inertia(Bf, P["I_Rxx"], P["I_Ryy"], P["I_Rxx"]), hub_R)),
        RigidBody("B", G_B, Bf, P["m_B"], (inertia(Bf, P["I_Bxx"], P["I_Byy"], P["I_Bzz"], 0, 0, P["I_Bxz"]), G_B)),
        RigidBody("H", G_H, Hf, P["m_H"], (inertia(Hf, P["I_Hxx"], P["I_Hyy"], P["I_Hzz"], 0, 0, P["I_Hxz"]), G_H)),
        RigidBody("F", hub_F, WF, P["m_F"], (inertia(Hf, P["I_Fxx"], P["I_Fyy"], P["I_Fxx"]), hub_F)),
    ]
    gravity = [(b.masscenter, b.mass * P["g"] * N.z) for b in bodies]    # z points down
    height = contact_F.pos_from(contact_R).dot(N.z)
    slip = [contact_F.vel(N).dot(e) for e in (Yf.x, Yf.y, Yf.z)]
    q = [yaw, roll, steer, pitch]
    speeds = [u["roll"], u["steer"], u["R"], u["yaw"], u["pitch"], u["F"]]
    kd = [yaw.diff() - u["yaw"], roll.diff() - u["roll"], pitch.diff() - u["pitch"], steer.diff() - u["steer"]]
    km = KanesMethod(N, q_ind=q[:3], u_ind=speeds[:3], kd_eqs=kd, q_dependent=q[3:],
                     configuration_constraints=[height], u_dependent=speeds[3:],
                     velocity_constraints=slip, constraint_solver="CRAMER")
    km.kanes_equations(bodies, gravity)
    kinetic = sum(b.kinetic_energy(N) for b in bodies)
    potential = -sum(b.mass * P["g"] * b.masscenter.pos_from(contact_R).dot(N.z) for b in bodies)

    def coordinates(yaw_, roll_, steer_, pitch_):
        return {yaw: yaw_, roll: roll_, steer: steer_, pitch: pitch_}

    return {"km": km, "q": q, "u": speeds, "height": height, "slip": slip, "speeds": u,
            "coordinates": coordinates, "lagrangian": kinetic - potential, "r_R": P["r_R"]}


@pytest.fixture(scope="module")
def kane():
    return _kane_bicycle()


def _kane_numeric(model):
    """Kane's mass matrix, forcing and constraints as mpmath functions (lambdified once)."""
    km, q, u = model["km"], model["q"], model["u"]
    return {
        "mass": sp.lambdify(q + u, km.mass_matrix, "mpmath", cse=True),
        "forcing": sp.lambdify(q + u, km.forcing, "mpmath", cse=True),
        "height": sp.lambdify(q, model["height"], "mpmath"),
        "constraint": sp.lambdify(q, sp.Matrix(model["slip"]).jacobian(u), "mpmath", cse=True),
    }


def _kane_state_matrix(model, numeric, v):
    """A(v) of the Kane model for x = (φ, δ, φ̇, δ̇), by central differences (40 digits)."""
    mass, forcing, height, constraint = (numeric[k] for k in ("mass", "forcing", "height", "constraint"))

    def rates(x):
        roll, steer, roll_rate, steer_rate = x
        pitch = mpmath.findroot(lambda p: height(0, roll, steer, p), 0)
        config = [0, roll, steer, pitch]
        A = constraint(*config)
        independent = mpmath.matrix([roll_rate, steer_rate, -v / model["r_R"]])
        dependent = mpmath.lu_solve(A[:, 3:], -(A[:, :3] * independent))
        udot = mpmath.lu_solve(mass(*config, *independent, *dependent), forcing(*config, *independent, *dependent))
        return udot[0], udot[1]

    with mpmath.workdps(40):
        A = np.zeros((4, 4))
        A[0, 2] = A[1, 3] = 1
        for j in range(4):
            for i in range(2):
                def component(e, j=j, i=i):
                    x = [0, 0, 0, 0]
                    x[j] = e
                    return rates(x)[i]
                A[2 + i, j] = float(mpmath.diff(component, 0))
    return A


def test_state_matrix_agrees_with_an_independent_kane_model(lin, kane):
    numeric = _kane_numeric(kane)
    for v in (0.0, 2.5, 5.0, 7.5):
        ours, theirs = lin.state_matrix(v), _kane_state_matrix(kane, numeric, v)
        assert np.allclose(ours, theirs, rtol=1e-12, atol=1e-12), (v, ours - theirs)


# ------------------------------------------------------------------ bad input
def test_unknown_parameter_is_named():
    with pytest.raises(SymbolError, match="wheelbase"):
        whipple_bicycle({"wheelbase": 1.0})


def test_parameter_must_be_a_number():
    with pytest.raises(SymbolError, match="r_R"):
        whipple_bicycle({"r_R": [0.3]})


def test_no_self_stable_speed_is_an_error():
    """A bicycle whose eigenvalues never all decay below v_max raises a clear error."""
    with pytest.raises(BHError, match="not self-stable"):
        critical_speeds(lambda v: np.array([1.0 + 0j, -1.0, -2.0, -3.0]))
