"""Independent reference models used to cross-check bhutils.

Nothing in this module uses the paper's method: no quasi-basis Ψ, no Hamel
coefficients, no Boltzmann–Hamel equations and no Lagrangian from
:mod:`bhutils.examples`.  The models are built from scratch with
:mod:`sympy.physics.mechanics` (Kane's method), so that agreement with
:func:`bhutils.boltzmann_hamel` is evidence rather than a tautology.  Only the
*symbols* of an :class:`~bhutils.examples.Example` (coordinates, quasi-velocity
names, parameters) are borrowed, so that results can be compared directly.
"""

from __future__ import annotations

import sympy as sp
from sympy.physics.mechanics import (
    KanesMethod,
    Point,
    ReferenceFrame,
    RigidBody,
    dynamicsymbols,
    inertia,
)

from .basis import simplify_expr

__all__ = ["falling_disc_kane"]


def falling_disc_kane(example) -> sp.Matrix:
    """The falling rolling disc's equations of motion by Kane's method.

    The disc has radius r, mass m, central moment of inertia A about any
    diameter and C about its axis, and rolls without slipping on the horizontal
    plane under gravity g.  The model is assembled independently of bhutils:

    * frames N → A (rotation φ about N.z) → B (θ about A.x) → D (ψ about B.z),
      D fixed in the disc, B.z its axis (θ = π/2 is upright);
    * the contact point P = (x, y, 0) and the centre C = P + r B.y;
    * the disc as a :class:`~sympy.physics.mechanics.RigidBody` with central
      inertia ``inertia(B, A, A, C)`` and the gravity force −m g N.z at C;
    * generalized speeds u₁ = φ̇ sin θ, u₂ = θ̇, u₃ = φ̇ cos θ + ψ̇
      (independent) and u₄ = ẋ + r ψ̇ cos φ, u₅ = ẏ + r ψ̇ sin φ (dependent),
      with the rolling constraints u₄ = u₅ = 0 as velocity constraints.

    Kane's equations are solved for the speed derivatives with an LU solve of
    the mass matrix (no symbolic inverse), then simplified entry by entry.

    Parameters
    ----------
    example : bhutils.examples.Example
        ``bhutils.examples.falling_disc(dynamic=True)``.  Only its symbols are
        used: the coordinates (φ, θ, ψ, x, y), the free quasi-velocity symbols
        (u₁, u₂, u₃) and the parameters (r, m, g, A, C), found by name.

    Returns
    -------
    sympy.Matrix
        The 3×1 column (u̇₁, u̇₂, u̇₃) on the constraint manifold, in the
        example's coordinate, quasi-velocity and parameter symbols.

    Examples
    --------
    >>> from bhutils import examples
    >>> ex = examples.falling_disc(dynamic=True)
    >>> udot = falling_disc_kane(ex)
    >>> udot.shape
    (3, 1)
    >>> udot[2]    # the spin rate: m r² u₁ u₂ / (C + m r²)
    m*r**2*u_1*u_2/(C + m*r**2)
    """
    basis = example.basis
    if len(basis.q) != 5 or basis.m != 2:
        raise ValueError("falling_disc_kane needs the falling disc example (5 coordinates, 2 constraints)")
    par = {str(p): p for p in basis.parameters}
    missing = {"r", "m", "g", "A", "C"} - set(par)
    if missing:
        raise ValueError(f"the example lacks the parameters {sorted(missing)}; use falling_disc(dynamic=True)")
    r, mass, g, A, C = (par[k] for k in ("r", "m", "g", "A", "C"))

    q = dynamicsymbols("phi theta psi x y")
    u = dynamicsymbols("u1:6")
    ph, th, ps, x, y = q
    qd = [qi.diff(dynamicsymbols._t) for qi in q]

    N = ReferenceFrame("N")
    Af = N.orientnew("A", "Axis", (ph, N.z))
    Bf = Af.orientnew("B", "Axis", (th, Af.x))
    Df = Bf.orientnew("D", "Axis", (ps, Bf.z))
    Df.set_ang_vel(N, qd[0] * N.z + qd[1] * Af.x + qd[2] * Bf.z)

    O = Point("O")
    O.set_vel(N, 0)
    contact = O.locatenew("P", x * N.x + y * N.y)
    centre = contact.locatenew("Cm", r * Bf.y)
    centre.set_vel(N, centre.pos_from(O).dt(N))

    kd = [
        u[0] - qd[0] * sp.sin(th),
        u[1] - qd[1],
        u[2] - (qd[0] * sp.cos(th) + qd[2]),
        u[3] - (qd[3] + r * qd[2] * sp.cos(ph)),
        u[4] - (qd[4] + r * qd[2] * sp.sin(ph)),
    ]
    disc = RigidBody("disc", centre, Df, mass, (inertia(Bf, A, A, C), centre))
    kane = KanesMethod(
        N, q_ind=q, u_ind=u[:3], u_dependent=u[3:], kd_eqs=kd, velocity_constraints=[u[3], u[4]]
    )
    kane.kanes_equations([disc], [(centre, -mass * g * N.z)])

    on_constraint = {u[3]: 0, u[4]: 0}
    udot = kane.mass_matrix.subs(on_constraint).LUsolve(kane.forcing.subs(on_constraint))
    names = dict(zip(q, basis.q))
    names.update(dict(zip(u[:3], basis.u[basis.m :])))
    return sp.Matrix([simplify_expr(sp.sympify(e).subs(names)) for e in udot[:3]])
