"""The paper's example systems, defined once for the chapters, tests and benchmarks.

Each function returns an :class:`Example`: the quasi-basis exactly as printed
in the paper (constraint rows first, the paper's subscripts kept through
``labels``), the unconstrained Lagrangian where the example has dynamics, the
cost integrand, default numbers for the parameters, and a default two-point
problem (time and endpoints) used across the book.

Nothing here is an equation to be checked: these are the paper's *inputs*.
Everything the paper derives from them is computed by the rest of bhutils.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import sympy as sp

from .basis import QuasiBasis

__all__ = [
    "Example",
    "heisenberg",
    "vertical_disc",
    "falling_disc",
    "rigid_body",
    "falling_disc_vectors",
    "car",
    "plate_ball",
    "chaplygin_sleigh",
    "martinet",
]

half = sp.Rational(1, 2)


@dataclass(frozen=True)
class Example:
    """One of the paper's systems.

    Attributes
    ----------
    name : str
    section : str
        Where it appears in the paper.
    basis : QuasiBasis
    lagrangian : sympy.Expr or None
        Unconstrained L(q, q̇), for dynamic problems and mechanics.
    cost : sympy.Expr or None
        Kinematic: C(q, u^I) in the free quasi-velocities (the controls).
        Dynamic: g(q, q̇, Q) in the free quasi-forces ``basis.Q[m:]``.
    values : dict
        Default numbers for ``basis.parameters``.
    T : float
        Default horizon.
    start, end : dict
        Default boundary values (symbols of ``basis.q`` and, for dynamic
        problems, ``basis.u[m:]``).
    """

    name: str
    section: str
    basis: QuasiBasis
    lagrangian: Any = None
    cost: Any = None
    values: Mapping = field(default_factory=dict)
    T: float = 1.0
    start: Mapping = field(default_factory=dict)
    end: Mapping = field(default_factory=dict)


def heisenberg(a: float = 1.0, T: float = 1.0) -> Example:
    """Brockett's Heisenberg system (§4.2): ż = yẋ − xẏ, cost ½(w₁² + w₂²).

    Quasi-velocities u₁ = yẋ − xẏ − ż (the constraint), u₂ = ẋ, u₃ = ẏ.
    Default problem: (0, 0, 0) → (0, 0, a) in time T.
    """
    x, y, z = sp.symbols("x y z", real=True)
    Psi = sp.Matrix([[y, -x, -1], [1, 0, 0], [0, 1, 0]])
    B = QuasiBasis([x, y, z], Psi, 1)
    u2, u3 = B.u[1:]
    return Example(
        name="Heisenberg system",
        section="§4.2",
        basis=B,
        cost=half * (u2**2 + u3**2),
        T=T,
        start={x: 0.0, y: 0.0, z: 0.0},
        end={x: 0.0, y: 0.0, z: float(a)},
    )


def vertical_disc(dynamic: bool = False, symbolic: bool = False) -> Example:
    """The vertical rolling disc (§4.3 kinematic, §5.2 dynamic).

    q = (x, y, θ, φ); constraints ẋ − cos φ θ̇ = 0, ẏ − sin φ θ̇ = 0; u₃ = θ̇, u₄ = φ̇.
    The Lagrangian ½m(ẋ² + ẏ²) + ½Iθ̇² + ½Jφ̇² with the paper's numbers
    m = 1, I = ½, J = ¼ gives its equations (3/2)θ̈ = w₃, (1/4)φ̈ = w₄.
    With ``symbolic=True`` m, I, J stay symbols (defaults in ``values``).

    Kinematic cost ½(u₃² + u₄²); dynamic cost ½(Q₃² + Q₄²) in the torques.
    Default problem: a sideways "parallel parking" shift (0, 0, 0, 0) → (0, 1, 0, 0)
    in T = 1, at rest at both ends for the dynamic problem.
    """
    x, y, th, ph = sp.symbols("x y theta phi", real=True)
    Psi = sp.Matrix(
        [[1, 0, -sp.cos(ph), 0], [0, 1, -sp.sin(ph), 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    )
    if symbolic:
        mass, I, J = sp.symbols("m I J", positive=True)
        params, values = [mass, I, J], {mass: 1.0, I: 0.5, J: 0.25}
    else:
        mass, I, J = 1, half, sp.Rational(1, 4)
        params, values = [], {}
    B = QuasiBasis([x, y, th, ph], Psi, 2, parameters=params, periodic=(th, ph))  # rolling angle, heading
    xd, yd, thd, phd = B.qdot
    L = half * mass * (xd**2 + yd**2) + half * I * thd**2 + half * J * phd**2
    start = {x: 0.0, y: 0.0, th: 0.0, ph: 0.0}
    end = {x: 0.0, y: 1.0, th: 0.0, ph: 0.0}
    if dynamic:
        Q3, Q4 = B.Q[2:]
        cost = half * (Q3**2 + Q4**2)
        start.update({B.u[2]: 0.0, B.u[3]: 0.0})
        end.update({B.u[2]: 0.0, B.u[3]: 0.0})
    else:
        cost = half * (B.u[2] ** 2 + B.u[3] ** 2)
    return Example(
        name="vertical rolling disc" + (" (torque controls)" if dynamic else ""),
        section="§5.2" if dynamic else "§4.3",
        basis=B,
        lagrangian=L,
        cost=cost,
        values=values,
        T=1.0,
        start=start,
        end=end,
    )


def falling_disc_vectors(q, qdot, r):
    """Kinematics of the falling disc in the paper's Euler angles (φ, θ, ψ, x, y).

    φ turns about the vertical, θ about the line of nodes A_x, ψ about the disc's
    axis B_z, which makes the angle θ with the vertical (θ = π/2 is upright).
    Returns (angular velocity ω, centre velocity v_C, contact-point velocity of
    the disc's material point, the body axes (B_y, A_x, B_z)) as 3-vectors in the
    ground frame.  The body-axis components of ω are the paper's
    (ω_d, θ̇, Ω) = (φ̇ sin θ, θ̇, φ̇ cos θ + ψ̇), and the no-slip condition is the
    paper's ẋ + rψ̇ cos φ = 0, ẏ + rψ̇ sin φ = 0.
    """
    ph, th, ps, x, y = q
    Nz = sp.Matrix([0, 0, 1])
    Ax = sp.Matrix([sp.cos(ph), sp.sin(ph), 0])
    Ay = sp.Matrix([-sp.sin(ph), sp.cos(ph), 0])
    By = sp.cos(th) * Ay + sp.sin(th) * Nz
    Bz = -sp.sin(th) * Ay + sp.cos(th) * Nz
    phd, thd, psd, xd, yd = qdot
    omega = phd * Nz + thd * Ax + psd * Bz
    centre = sp.Matrix([x, y, 0]) + r * By
    v_centre = centre.jacobian(list(q)) * sp.Matrix(list(qdot))
    v_contact = v_centre + omega.cross(-r * By)
    return omega, v_centre, v_contact, (By, Ax, Bz)


def falling_disc(dynamic: bool = False) -> Example:
    """The falling rolling disc (§4.4), coordinates ordered (φ, θ, ψ, x, y) as in the paper.

    Quasi-velocities u₁ = φ̇ sin θ, u₂ = θ̇, u₃ = φ̇ cos θ + ψ̇ and the constraints
    u₄ = ẋ + rψ̇ cos φ, u₅ = ẏ + rψ̇ sin φ.  The paper numbers the constraints 4, 5
    and lists them last; bhutils wants constraint rows first, so the rows are
    reordered to (4, 5, 1, 2, 3) and ``labels`` keeps the paper's names.

    Lagrangian: ½m|v_C|² + ½A(u₁² + u₂²) + ½C u₃² − m g r sin θ (A diametral,
    C axial moment of inertia), in ordinary velocities.  Kinematic cost
    ½(u₁² + u₂² + u₃²).  Default problem (r = 1): from upright at the origin,
    (φ, θ, ψ, x, y) = (0, π/2, 0, 0, 0), to (π/2, π/2, −π/2, 1, 1) in T = 1: a
    quarter turn of heading while rolling a quarter revolution (arc length rπ/2),
    which an upright disc achieves by rolling along a quarter circle of radius 1
    centred at (0, 1).
    """
    ph, th, ps, x, y = sp.symbols("phi theta psi x y", real=True)
    r, mass, g, A, C = sp.symbols("r m g A C", positive=True)
    rows = sp.Matrix(
        [
            [sp.sin(th), 0, 0, 0, 0],
            [0, 1, 0, 0, 0],
            [sp.cos(th), 0, 1, 0, 0],
            [0, 0, r * sp.cos(ph), 1, 0],
            [0, 0, r * sp.sin(ph), 0, 1],
        ]
    )
    Psi = rows.extract([3, 4, 0, 1, 2], list(range(5)))
    params = [r, mass, g, A, C] if dynamic else [r]
    # Heading and rolling angle are periodic; the tilt θ ∈ (0, π) is not (θ → −θ would put the centre
    # below the ground), so the chart has no further equivalence.
    B = QuasiBasis([ph, th, ps, x, y], Psi, 2, parameters=params, labels=(4, 5, 1, 2, 3), periodic=(ph, ps))
    u1, u2, u3 = B.u[2:]
    L = None
    if dynamic:
        omega, v_c, _, axes = falling_disc_vectors(B.q, B.qdot, r)
        w = [sp.expand(omega.dot(e)) for e in axes]
        L = half * mass * v_c.dot(v_c) + half * (A * w[0] ** 2 + A * w[1] ** 2 + C * w[2] ** 2)
        L = sp.expand(L - mass * g * r * sp.sin(th))
    values = {r: 1.0}
    if dynamic:
        # A uniform disc of unit mass and radius: A = mr²/4, C = mr²/2.
        values.update({mass: 1.0, g: 9.81, A: 0.25, C: 0.5})
    pi = float(sp.pi)
    return Example(
        name="falling rolling disc",
        section="§4.4",
        basis=B,
        lagrangian=L,
        cost=half * (u1**2 + u2**2 + u3**2),
        values=values,
        T=1.0,
        start={ph: 0.0, th: pi / 2, ps: 0.0, x: 0.0, y: 0.0},
        end={ph: pi / 2, th: pi / 2, ps: -pi / 2, x: 1.0, y: 1.0},
    )


def rigid_body(inertia=None) -> Example:
    """The free rigid body in Type-I Euler angles (ψ, θ, φ) with torque controls (§5.3).

    u = (ω_x, ω_y, ω_z), the body angular velocity; L = ½(I_xx u₁² + I_yy u₂² + I_zz u₃²);
    cost ½(M_x² + M_y² + M_z²) with the body torques M = (Q₁, Q₂, Q₃).

    ``inertia=None`` keeps I_xx, I_yy, I_zz symbolic (defaults (1, 1, 1), the
    sphere); a triple of numbers fixes them.  Default problem: the paper's
    reorientation q(0) = 0, ω(0) = 0 → q(1) = (π, −π/4, π/5), ω(1) = 0.

    The basis declares the angles periodic and the chart's equivalence
    (ψ, θ, φ) ~ (ψ + π, π − θ, φ + π), so ``solve`` treats the end point as an
    attitude and searches its representatives (pass ``representatives=False``
    for the chart point itself).
    """
    ps, th, ph = sp.symbols("psi theta phi", real=True)
    Psi = sp.Matrix(
        [
            [-sp.sin(th), 0, 1],
            [sp.cos(th) * sp.sin(ph), sp.cos(ph), 0],
            [sp.cos(th) * sp.cos(ph), -sp.sin(ph), 0],
        ]
    )
    if inertia is None:
        Ixx, Iyy, Izz = sp.symbols("I_xx I_yy I_zz", positive=True)
        params, values = [Ixx, Iyy, Izz], {Ixx: 1.0, Iyy: 1.0, Izz: 1.0}
    else:
        Ixx, Iyy, Izz = (sp.nsimplify(v) for v in inertia)
        params, values = [], {}
    # Every angle is periodic, and the type-I chart has one more equivalence (a half turn about the
    # intermediate axes): R_z(ψ + π) R_y(π − θ) R_x(φ + π) = R_z(ψ) R_y(θ) R_x(φ).
    B = QuasiBasis([ps, th, ph], Psi, 0, parameters=params, periodic=(ps, th, ph),
                   equivalences=[{ps: ps + sp.pi, th: sp.pi - th, ph: ph + sp.pi}])
    u = sp.Matrix(B.u)
    L = B.to_ordinary(half * (Ixx * u[0] ** 2 + Iyy * u[1] ** 2 + Izz * u[2] ** 2))
    L = sp.expand(L)
    Mx, My, Mz = B.Q
    pi = float(sp.pi)
    return Example(
        name="free rigid body",
        section="§5.3",
        basis=B,
        lagrangian=L,
        cost=half * (Mx**2 + My**2 + Mz**2),
        values=values,
        T=1.0,
        start={ps: 0.0, th: 0.0, ph: 0.0, B.u[0]: 0.0, B.u[1]: 0.0, B.u[2]: 0.0},
        end={ps: pi, th: -pi / 4, ph: pi / 5, B.u[0]: 0.0, B.u[1]: 0.0, B.u[2]: 0.0},
    )


# --------------------------------------------------------------------------- beyond the paper
# Systems the paper does not treat, written the way control and mechanics texts write them: as control
# vector fields (bhutils.vector_fields.control_basis completes Ψ) or as constraint one-forms.


def car(end=(1.0, 0.4, 0.5, 0.0), T: float = 1.0) -> Example:
    """The kinematic car: q = (x, y, θ, φ), ẋ = cos θ v, ẏ = sin θ v, θ̇ = tan φ v, φ̇ = w; cost ½(v² + w²).

    (x, y) is the rear axle's midpoint, θ the heading, φ the steering angle
    (unit wheelbase).  Default problem: from rest at the origin to ``end`` in T.
    """
    from .vector_fields import control_basis

    x, y, th, ph = sp.symbols("x y theta phi", real=True)
    B = control_basis([x, y, th, ph], [[sp.cos(th), 0], [sp.sin(th), 0], [sp.tan(ph), 0], [0, 1]], ["v", "w"])
    v, w = B.u_free
    return Example(name="kinematic car", section="beyond the paper", basis=B, cost=half * (v**2 + w**2), T=T,
                   start=dict.fromkeys(B.q, 0.0), end=dict(zip(B.q, map(float, end))))


def plate_ball(end=(0.0, 0.0, 0.5, 0.0, 0.0), T: float = 1.0) -> Example:
    """The plate–ball system: a unit ball rolls without slipping or spinning on the plane.

    q = (x, y, ψ, θ, φ), the contact point and the attitude R = R_z(ψ) R_y(θ) R_x(φ).
    The spatial angular velocity (Ṙ Rᵀ)^∨ = ψ̇ e_z + θ̇ R_z(ψ) e_y + φ̇ R_z(ψ) R_y(θ) e_x
    must be (−ẏ, ẋ, 0): rolling with the centre moving at (ẋ, ẏ), and no spin
    about the vertical.  The controls are the rolling velocities v_x = ẋ, v_y = ẏ
    (the top plate moves at twice that), cost ½(v_x² + v_y²).  Default problem:
    turning in place, a pure yaw of 0.5, in T = 1.
    """
    from .vector_fields import control_basis

    x, y, ps, th, ph = sp.symbols("x y psi theta phi", real=True)
    c, s = sp.cos, sp.sin
    # (ψ̇, θ̇, φ̇) = W⁻¹ ω with W = [e_z, R_z e_y, R_z R_y e_x]: the fields of ω = (0, 1, 0) and (−1, 0, 0).
    Wm = sp.Matrix.hstack(sp.Matrix([0, 0, 1]), sp.Matrix([-s(ps), c(ps), 0]),
                          sp.Matrix([c(ps) * c(th), s(ps) * c(th), -s(th)]))
    Winv = Wm.adjugate() / sp.simplify(Wm.det())
    gx = sp.Matrix([1, 0] + list((Winv * sp.Matrix([0, 1, 0])).applyfunc(sp.simplify)))
    gy = sp.Matrix([0, 1] + list((Winv * sp.Matrix([-1, 0, 0])).applyfunc(sp.simplify)))
    B = control_basis([x, y, ps, th, ph], sp.Matrix.hstack(gx, gy), ["v_x", "v_y"])
    vx, vy = B.u_free
    return Example(name="plate–ball", section="beyond the paper", basis=B, cost=half * (vx**2 + vy**2), T=T,
                   start=dict.fromkeys(B.q, 0.0), end=dict(zip(B.q, map(float, end))))


def chaplygin_sleigh(end=(1.0, 0.5, 0.5), T: float = 1.0, symbolic: bool = False) -> Example:
    """The Chaplygin sleigh with thrust and torque (dynamic, Theorem 2).

    q = (x, y, θ), (x, y) the knife edge's contact point; the centre of mass lies
    a ahead along (cos θ, sin θ); mass m, inertia I about the centre of mass.
    No slip across the blade: −sin θ ẋ + cos θ ẏ = 0.  The free quasi-velocities
    are the forward speed v = cos θ ẋ + sin θ ẏ and ω = θ̇; their quasi-forces
    Q_v (thrust at the contact point) and Q_omega (torque about it) are the
    controls, cost ½(Q_v² + Q_omega²).  Default (m, I, a) = (1, 1, ½), rest to
    rest from the origin to ``end``.
    """
    from .vector_fields import control_basis

    x, y, th = sp.symbols("x y theta", real=True)
    if symbolic:
        mass, I, a = sp.symbols("m I a", positive=True)
        params, values = [mass, I, a], {mass: 1.0, I: 1.0, a: 0.5}
    else:
        mass, I, a = 1, 1, half
        params, values = [], {}
    B = control_basis([x, y, th], [[sp.cos(th), 0], [sp.sin(th), 0], [0, 1]], ["v", "omega"], parameters=params)
    xd, yd, thd = B.qdot
    L = half * mass * ((xd - a * sp.sin(th) * thd) ** 2 + (yd + a * sp.cos(th) * thd) ** 2) + half * I * thd**2
    Qv, Qw = B.Q[1:]
    v, w = B.u_free
    return Example(name="Chaplygin sleigh (thrust and torque)", section="beyond the paper", basis=B,
                   lagrangian=sp.expand(L), cost=half * (Qv**2 + Qw**2), values=values, T=T,
                   start={**dict.fromkeys(B.q, 0.0), v: 0.0, w: 0.0},
                   end={**dict(zip(B.q, map(float, end))), v: 0.0, w: 0.0})


def martinet(alpha: float = 0.0, end=(1.0, 0.5, 0.2), T: float = 1.0) -> Example:
    """The Martinet distribution: q = (x, y, z), ż = ½ y² ẋ; cost ½((1 + α y)² ẋ² + ẏ²).

    The controls are v_x = ẋ and v_y = ẏ.  On the plane y = 0 the distribution
    is tangent to its bracket: the lines y = 0, z = const are abnormal curves,
    and for α ≠ 0 the straight segment from (0, 0, 0) to (1, 0, 0) is a strictly
    abnormal minimiser (Liu and Sussmann's example).
    """
    from .vector_fields import control_basis

    x, y, z = sp.symbols("x y z", real=True)
    B = control_basis([x, y, z], [[1, 0], [0, 1], [y**2 / 2, 0]], ["v_x", "v_y"])
    vx, vy = B.u_free
    al = sp.nsimplify(alpha)
    return Example(name=f"Martinet (α = {alpha:g})", section="beyond the paper", basis=B,
                   cost=half * ((1 + al * y) ** 2 * vx**2 + vy**2), T=T,
                   start=dict.fromkeys(B.q, 0.0), end=dict(zip(B.q, map(float, end))))


# =============================================================================
# Families of growing size (issue 12): the scaling benchmarks and tests use them.
# Unlike the paper's four systems above they are not in the paper; each builder
# takes the size as its argument.
# =============================================================================

__all__ += ["planar_arm", "generalised_heisenberg", "chained_form"]


def planar_arm(k: int, T: float = 1.0) -> Example:
    """A planar k-link arm with revolute joints, as a dynamic problem of Theorem 2 (§5).

    Links of unit length, massless, with a unit point mass at the far end of each
    link; no gravity.  The coordinates are the joint angles q_i (q_1 the angle of
    the first link from the x-axis, q_i that of link i relative to link i − 1), so
    the absolute angle of link j is φ_j = q_1 + … + q_j and the kinetic energy is

        L = ½ Σ_{j,l} (k + 1 − max(j, l)) cos(φ_j − φ_l) φ̇_j φ̇_l .

    Ψ is the identity (m = 0: u = q̇, a = q̈, Q are the joint torques) and the
    cost is ½ Σ Q_i².  Default problem: from the bent arm q = (0, 0.3, …, 0.3)
    at rest to q + 0.05 (every joint turned by 0.05 rad) at rest, in time T.

    Without gravity the problem is scale-free in time (T only rescales the
    solution), but it is far from convex: turning the base of a long arm is
    expensive, and the optimal motions whip the outer links.  Measured with
    LG collocation from 8 random starts (``solve_direct(..., starts=8)``), the
    default problem has one minimum for k ≤ 3, two for k = 4 and several
    within 2 % of each other for k = 6; from the straight arm (q = 0) even
    small motions have several.
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"planar_arm needs k ≥ 1 links; got {k!r}")
    q = sp.symbols(f"q_1:{k + 1}", real=True)
    B = QuasiBasis(q, sp.eye(k), 0)
    qd = B.qdot
    phi = [sum(q[: j + 1]) for j in range(k)]
    phid = [sum(qd[: j + 1]) for j in range(k)]
    L = sp.Integer(0)
    for j in range(k):
        for l in range(k):
            c = k - max(j, l)  # the masses beyond both joints: k + 1 − max(j, l) with 1-based j, l
            L += half * c * sp.cos(phi[j] - phi[l]) * phid[j] * phid[l]
    L = sp.expand(L)
    bent = [0.0] + [0.3] * (k - 1)
    start = {**dict(zip(q, bent)), **{u: 0.0 for u in B.u}}
    end = {**{c: v + 0.05 for c, v in zip(q, bent)}, **{u: 0.0 for u in B.u}}
    return Example(
        name=f"planar {k}-link arm",
        section="issue 12 (not in the paper)",
        basis=B,
        lagrangian=L,
        cost=half * sum(Qi**2 for Qi in B.Q),
        T=T,
        start=start,
        end=end,
    )


def generalised_heisenberg(k: int, a: float = 1.0, T: float = 1.0) -> Example:
    """The Heisenberg system of §4.2 in 2k + 1 coordinates, a kinematic problem of Theorem 1.

    Coordinates (x_1..x_k, y_1..y_k, z), one constraint ż = Σ (y_i ẋ_i − x_i ẏ_i),
    i.e. u_1 = Σ (y_i ẋ_i − x_i ẏ_i) − ż = 0, and the controls u = (ẋ_i, ẏ_i).
    Cost ½ Σ (ẋ_i² + ẏ_i²).  k = 1 is :func:`heisenberg` exactly.
    Default problem: from the origin to x_i = 1/i, y_i = 0, z = a in time T (a
    nonzero horizontal displacement, so that the minimiser is unique).
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"generalised_heisenberg needs k ≥ 1; got {k!r}")
    xs = sp.symbols(f"x_1:{k + 1}", real=True) if k > 1 else (sp.Symbol("x", real=True),)
    ys = sp.symbols(f"y_1:{k + 1}", real=True) if k > 1 else (sp.Symbol("y", real=True),)
    z = sp.Symbol("z", real=True)
    n = 2 * k + 1
    Psi = sp.zeros(n, n)
    for i in range(k):
        Psi[0, i], Psi[0, k + i] = ys[i], -xs[i]
        Psi[1 + i, i] = 1
        Psi[1 + k + i, k + i] = 1
    Psi[0, n - 1] = -1
    B = QuasiBasis(list(xs) + list(ys) + [z], Psi, 1)
    start = {c: 0.0 for c in B.q}
    end = {**{x: 1.0 / (i + 1) for i, x in enumerate(xs)}, **{y: 0.0 for y in ys}, z: float(a)}
    if k == 1:
        end = {xs[0]: 0.0, ys[0]: 0.0, z: float(a)}  # the paper's problem (§4.2)
    return Example(
        name=f"generalised Heisenberg system, {n} coordinates",
        section="§4.2 generalised (issue 12)",
        basis=B,
        cost=half * sum(u**2 for u in B.u_free),
        T=T,
        start=start,
        end=end,
    )


def chained_form(n: int, T: float = 1.0) -> Example:
    """The chained form in n ≥ 3 coordinates, a kinematic problem of Theorem 1.

    ẋ_1 = v_1, ẋ_2 = v_2, ẋ_{j+1} = x_j v_1 (j = 2..n−1): the n − 2 constraint rows
    u_{j-1} = ẋ_{j+1} − x_j ẋ_1 = 0 come first, then u_{n−1} = ẋ_1 = v_1, u_n = ẋ_2 = v_2.
    Cost ½(v_1² + v_2²).  Default problem: from the origin to x_1 = 1, x_2 = 0 and
    x_j = 0.1 for j ≥ 3, in time T.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 3:
        raise ValueError(f"chained_form needs n ≥ 3 coordinates; got {n!r}")
    x = sp.symbols(f"x_1:{n + 1}", real=True)
    Psi = sp.zeros(n, n)
    for row, j in enumerate(range(2, n)):  # the constraint ẋ_{j+1} − x_j ẋ_1 (1-based j)
        Psi[row, j] = 1
        Psi[row, 0] = -x[j - 1]
    Psi[n - 2, 0] = 1
    Psi[n - 1, 1] = 1
    B = QuasiBasis(x, Psi, n - 2)
    end = {x[0]: 1.0, x[1]: 0.0, **{c: 0.1 for c in x[2:]}}
    return Example(
        name=f"chained form, {n} coordinates",
        section="issue 12 (not in the paper)",
        basis=B,
        cost=half * (B.u[n - 2] ** 2 + B.u[n - 1] ** 2),
        T=T,
        start={c: 0.0 for c in x},
        end=end,
    )
