"""The Whipple bicycle of the benchmark of Meijaard, Papadopoulos, Ruina and Schwab (2007).

Four rigid bodies — rear wheel R, rear frame with rider B, front frame H and
front wheel F — on level ground, both wheels rolling without slipping (the
benchmark's "Whipple" bicycle, Proc. R. Soc. A 463, 1955–1982).  The model is
built with a :class:`~bhutils.basis.QuasiBasis` and its equations come from
:func:`~bhutils.mechanics.boltzmann_hamel_terms` (paper eqs. 5–6); the
linearisation about upright straight running gives the benchmark's matrices
M, C1, K0 and K2 and its weave and capsize speeds.

Coordinates ``q = (x, y, ψ, φ, θ_B, δ, θ_R, θ_F)``: the rear contact point,
the yaw, roll and pitch of the rear frame (Euler angles z–x–y, the benchmark's
axes: x forward, y to the right, z down), the steer angle about the steer
axis, and the rotations of the rear and front wheels relative to their frames.
The pitch is zero in the benchmark's reference configuration.

Quasi-velocities, constraint rows first (m = 5):

* u₁, u₂ — slip of the rear wheel's contact point along and across its
  heading, ``cos ψ ẋ + sin ψ ẏ + r_R (θ̇_B + θ̇_R)`` and ``−sin ψ ẋ + cos ψ ẏ``;
* u₃ — the differential ``df = f_φ φ̇ + f_θ θ̇_B + f_δ δ̇`` of the holonomic
  constraint f(φ, θ_B, δ) = 0 (the height of the front contact point);
* u₄, u₅ — the front wheel's no-slip conditions, solved for the yaw rate and
  the front wheel rate: ``ψ̇ − Y_φ φ̇ − Y_δ δ̇ − Y_R θ̇_R`` and
  ``θ̇_F − F_φ φ̇ − F_δ δ̇ − F_R θ̇_R`` (the pitch rate eliminated with df = 0);
* u₆, u₇, u₈ = φ̇, δ̇, θ̇_R — the free quasi-velocities: roll rate, steer rate
  and rear wheel rate (the forward speed is v = −r_R θ̇_R).

*Keeping expressions small.*  Written out, the front contact's velocity has hundreds of operations and its
derivatives grow fast (a second derivative of the yaw coefficient Y_φ has
1.5·10⁵); substituting the geometry before differentiating is what makes the
bicycle's equations notorious.  Here the geometry enters through *named functions* of the shape
(φ, θ_B, δ): the constraint coefficients f, Y_φ, …, F_R, the entries T_ij of
the kinetic energy's matrix and the potential V.  Each is a
:class:`ShapeFunction` with a known definition (:attr:`Bicycle.definitions`);
sympy differentiates it by the chain rule into other named functions
(``f`` → ``f_phi`` …) and evaluates it numerically from its definition.  The
equations of motion are then exact and short, and the linearisation
substitutes numbers for the named functions at the reference point only —
"evaluate the derivatives at the reference point early".

Examples
--------
>>> bike = whipple_bicycle()
>>> bike.basis.n, bike.basis.m, [str(u) for u in bike.basis.u_free]
(8, 5, ['u_6', 'u_7', 'u_8'])
>>> bike.basis.Psi[2, :]          # the differential of the contact constraint f = 0
Matrix([[0, 0, 0, f_phi(phi, theta_B, delta), f_theta(phi, theta_B, delta), f_delta(phi, theta_B, delta), 0, 0]])
>>> round(float(bike.value(bike.functions["f"](0, 0, 0))), 15)   # both wheels touch upright
0.0
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import numpy as np
import sympy as sp

from .basis import QuasiBasis
from .errors import BHError, SymbolError
from .mechanics import boltzmann_hamel_terms

__all__ = [
    "BENCHMARK_PARAMETERS",
    "BENCHMARK_PUBLISHED",
    "Bicycle",
    "ShapeFunction",
    "LinearisedBicycle",
    "whipple_bicycle",
    "linearised_benchmark",
    "critical_speeds",
]

#: Table 1 of Meijaard et al. (2007), SI units; λ is the steer axis tilt from the vertical.
#: Inertias are about each body's centre of mass in the benchmark's axes (x forward, y right,
#: z down) in the reference configuration; (x_B, z_B) and (x_H, z_H) are the centres of mass of
#: the rear and front frames measured from the rear contact point.
BENCHMARK_PARAMETERS: dict[str, object] = {
    "w": "1.02", "c": "0.08", "lambda": sp.pi / 10, "g": "9.81",
    "r_R": "0.3", "m_R": "2", "I_Rxx": "0.0603", "I_Ryy": "0.12",
    "x_B": "0.3", "z_B": "-0.9", "m_B": "85",
    "I_Bxx": "9.2", "I_Byy": "11", "I_Bzz": "2.8", "I_Bxz": "2.4",
    "x_H": "0.9", "z_H": "-0.7", "m_H": "4",
    "I_Hxx": "0.05892", "I_Hyy": "0.06", "I_Hzz": "0.00708", "I_Hxz": "-0.00756",
    "r_F": "0.35", "m_F": "3", "I_Fxx": "0.1405", "I_Fyy": "0.28",
}

#: The benchmark's published results for those parameters, for comparison only (nothing in
#: bhutils uses them): the coefficient matrices of M q̈ + v C1 q̇ + (g K0 + v² K2) q = 0 for
#: q = (φ, δ), to 14 decimals, and the speeds at which the weave and capsize modes change
#: stability, to 6 decimals (Meijaard et al. 2007).
BENCHMARK_PUBLISHED: dict[str, object] = {
    "M": [[80.81722, 2.31941332208709], [2.31941332208709, 0.29784188199686]],
    "C1": [[0.0, 33.86641391492494], [-0.85035641456978, 1.68540397397560]],
    "K0": [[-80.95, -2.59951685249872], [-2.59951685249872, -0.80329488458618]],
    "K2": [[0.0, 76.59734589573222], [0.0, 2.65431523794604]],
    "v_weave": 4.292382,
    "v_capsize": 6.024262,
}

_EVAL_DIGITS = 30


# --------------------------------------------------------------- named functions
class ShapeFunction(sp.Function):
    """A named function of the bicycle's shape (φ, θ_B, δ) whose definition is known.

    A subclass is made for each named function of a :class:`Bicycle` and each of its
    derivatives.  ``fdiff`` returns the next derivative as another named function, so that
    sympy never forms ``Derivative`` objects (differentiating those again is slow), and
    evaluation at numbers (``evalf``) evaluates the derivative of the definition there.
    """

    nargs = 3
    _family: "_Family"
    _order: tuple = (0, 0, 0)

    def fdiff(self, argindex=1):
        order = list(self._order)
        order[argindex - 1] += 1
        return self._family.function(tuple(order))(*self.args)

    def _eval_evalf(self, prec):
        if not all(a.is_number for a in self.args):
            return None
        return self._family.evaluate(self._order, self.args, prec)

    @property
    def definition(self) -> sp.Expr:
        """This function (or derivative) written out in the shape and parameter symbols."""
        return self._family.derivative(self._order).xreplace(dict(zip(self._family.shape, self.args)))


_SHAPE_LABELS = ("phi", "theta", "delta")


class _Family:
    """One named function and all its derivatives, from one definition."""

    def __init__(self, name: str, definition: sp.Expr, shape, values: Mapping):
        self.name, self.definition, self.shape, self.values = name, definition, tuple(shape), values
        self._classes: dict = {}
        self._derivatives: dict = {(0, 0, 0): definition}
        self._numeric = None
        self._values: dict = {}

    def _name(self, order) -> str:
        parts = [label for label, k in zip(_SHAPE_LABELS, order) for _ in range(k)]
        if not parts:
            return self.name
        return self.name + ("," if "_" in self.name else "_") + ",".join(parts)

    def function(self, order=(0, 0, 0)) -> type:
        if order not in self._classes:
            self._classes[order] = type(self._name(order), (ShapeFunction,), {"_family": self, "_order": order})
        return self._classes[order]

    def derivative(self, order) -> sp.Expr:
        """The definition differentiated ``order`` times, each derivative from the previous one."""
        if order not in self._derivatives:
            k = next(i for i, n in enumerate(order) if n)
            lower = list(order)
            lower[k] -= 1
            self._derivatives[order] = sp.diff(self.derivative(tuple(lower)), self.shape[k])
        return self._derivatives[order]

    def evaluate(self, order, args, prec) -> sp.Float:
        """The derivative ``order`` at numeric ``args``, to ``prec`` bits.

        The definition is lambdified once (with the parameter values, exactly) and
        differentiated by ``mpmath.diff``: central differences at a step of 2^-(p+10) in
        (n+1)(p+20)-bit arithmetic, exact to the working precision for these analytic
        functions.  Differentiating the long definitions symbolically instead, and
        lambdifying every derivative, took twenty times longer.
        """
        import mpmath

        key = (order, tuple(args), prec)
        if key not in self._values:
            if self._numeric is None:
                self._numeric = sp.lambdify(self.shape, self.definition.xreplace(self.values), "mpmath", cse=True)
            with mpmath.workprec(prec + 20):
                x = [mpmath.mpmathify(sp.Float(a, precision=prec + 20)) for a in args]
                value = mpmath.diff(self._numeric, x, order) if any(order) else self._numeric(*x)
            self._values[key] = sp.Float(value, precision=prec)
        return self._values[key]


# --------------------------------------------------------------- geometry
def _exact(name: str, value):
    if isinstance(value, sp.Basic):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise SymbolError(f"bicycle parameter {name} must be a number; got {value!r}")
    try:
        return sp.Rational(repr(value) if isinstance(value, float) else value)
    except (TypeError, ValueError):
        return sp.sympify(value)


def _geometry(p: Mapping[str, sp.Symbol]):
    """The four bodies' kinematics in the symbols ``p`` (no numbers substituted).

    Returns the rear and front contact-point slip velocities, the kinetic energy's matrix
    over the velocities w = (v_x, v_y, ψ̇, φ̇, θ̇_B, δ̇, θ̇_R, θ̇_F) — (v_x, v_y) being the rear
    contact point's velocity in the yaw frame — the potential per unit g, the contact
    constraint f, and the coordinate symbols.
    """
    from sympy.physics.vector import Point, ReferenceFrame, dynamicsymbols

    names = ("x", "y", "psi", "phi", "theta_B", "delta", "theta_R", "theta_F")
    qt = dynamicsymbols(names)
    _, _, psi, phi, thB, delta, thR, thF = qt
    t = dynamicsymbols._t
    lam, rR, rF = p["lambda"], p["r_R"], p["r_F"]
    cl, sl = sp.cos(lam), sp.sin(lam)

    def steer_axes(px, pz):
        """Benchmark (x, z) components → components along the steer-axis frame S (x, z)."""
        return px * cl - pz * sl, px * sl + pz * cl

    def steer_inertia(Ixx, Iyy, Izz, Ixz):
        R = sp.Matrix([[cl, 0, -sl], [0, 1, 0], [sl, 0, cl]])  # rows: S axes in benchmark axes
        return R * sp.Matrix([[Ixx, 0, Ixz], [0, Iyy, 0], [Ixz, 0, Izz]]) * R.T

    # Frames: yaw, roll, then the steer-axis frame S (pitch θ_B + λ, so S.z is the steer axis
    # pointing down) — one angle per rotation keeps the expressions short.
    N = ReferenceFrame("N")
    Yf = N.orientnew("Y", "Axis", (psi, N.z))
    Rl = Yf.orientnew("Rl", "Axis", (phi, Yf.x))
    S = Rl.orientnew("S", "Axis", (thB + lam, Rl.y))
    H = S.orientnew("H", "Axis", (delta, S.z))
    wS, wH = S.ang_vel_in(N), H.ang_vel_in(N)
    wR = wS + thR.diff(t) * S.y
    wF = wH + thF.diff(t) * H.y

    # Points, from the benchmark's reference geometry: the steer axis meets the ground a trail
    # c ahead of the front contact; d1 is the rear hub's distance from the steer axis, d2 the
    # distance along it to the front hub's foot point, d3 the fork offset.
    d1 = (p["w"] + p["c"]) * cl - rR * sl
    d2 = p["w"] * sl + (rR - rF) * cl
    d3 = rF * sl - p["c"] * cl
    bx, bz = steer_axes(p["x_B"], p["z_B"] + rR)
    hx, hz = steer_axes(p["x_H"] - p["w"], p["z_H"] + rF)
    vx, vy = sp.symbols("v_x v_y")
    O = Point("O")
    CR = O.locatenew("C_R", -rR * Rl.z)               # rear hub, above the rear contact (origin)
    CR.set_vel(N, vx * Yf.x + vy * Yf.y + (-rR * Rl.z).dt(N))
    A = CR.locatenew("A", d1 * S.x)
    CF = A.locatenew("C_F", d3 * H.x + d2 * H.z)
    GB = CR.locatenew("G_B", bx * S.x + bz * S.z)
    GH = CF.locatenew("G_H", hx * H.x + hz * H.z)
    A.v2pt_theory(CR, N, S)
    CF.v2pt_theory(A, N, H)
    GB.v2pt_theory(CR, N, S)
    GH.v2pt_theory(CF, N, H)
    # Y.z is N.z (the yaw is about it); writing it in Y keeps ψ out of every component.
    k = H.y.dot(Yf.z)
    down = (Yf.z - k * H.y) / sp.sqrt(1 - k**2)       # in the front wheel's plane, towards the ground

    slip_R = CR.vel(N) + wR.cross(rR * Rl.z)
    slip_F = CF.vel(N) + wF.cross(rF * down)
    rolling_R = {vx: -rR * (thB.diff(t) + thR.diff(t)), vy: 0}

    # No assumptions on the symbols: sympy's assumption queries (is_even, is_positive, ...)
    # during differentiation cost more than the differentiation itself on these expressions.
    qs = sp.symbols(names)
    qds = sp.symbols([n + "dot" for n in names])
    plain = {q.diff(t): qd for q, qd in zip(qt, qds)}
    plain.update(zip(qt, qs))

    def P(e):
        return sp.sympify(e).xreplace(plain)

    w = [vx, vy] + [qd for qd in qds[2:]]
    wp = [vx, vy] + [q.diff(t) for q in qt[2:]]
    bodies = [  # (point, mass, angular velocity, frame, inertia matrix in that frame)
        (CR, p["m_R"], wR, S, sp.diag(p["I_Rxx"], p["I_Ryy"], p["I_Rxx"])),
        (GB, p["m_B"], wS, S, steer_inertia(p["I_Bxx"], p["I_Byy"], p["I_Bzz"], p["I_Bxz"])),
        (GH, p["m_H"], wH, H, steer_inertia(p["I_Hxx"], p["I_Hyy"], p["I_Hzz"], p["I_Hxz"])),
        (CF, p["m_F"], wF, H, sp.diag(p["I_Fxx"], p["I_Fyy"], p["I_Fxx"])),
    ]
    T = sp.zeros(8, 8)
    for point, mass, omega, frame, inertia in bodies:
        # Partial velocities: the kinetic energy is ½ wᵀ T w with T = Σ m VᵢVⱼ + ΩᵢᵀIΩⱼ.
        v = point.vel(N)
        V = [v.diff(s, N, var_in_dcm=False) for s in wp]
        W = [sp.Matrix([omega.diff(s, N, var_in_dcm=False).dot(e) for e in (frame.x, frame.y, frame.z)])
             for s in wp]
        for i in range(8):
            for j in range(i, 8):
                term = mass * V[i].dot(V[j]) + (W[i].T * inertia * W[j])[0]
                T[i, j] += term
    T = sp.Matrix(8, 8, lambda i, j: P(T[min(i, j), max(i, j)]))
    potential = -sum(mass * point.pos_from(O).dot(Yf.z) for point, mass, *_ in bodies)
    f = P(CF.pos_from(O).dot(Yf.z)) + rF * sp.sqrt(1 - P(k) ** 2)
    rear = [P(slip_R.dot(e)) for e in (Yf.x, Yf.y)]
    front = [P(slip_F.dot(e).subs(rolling_R)) for e in (Yf.x, Yf.y, Yf.z)]
    return dict(q=qs, qdot=qds, w=w, vxy=(vx, vy), T=T, V=P(potential), f=f, rear=rear, front=front)


# --------------------------------------------------------------- the bicycle
@dataclass(frozen=True)
class Bicycle:
    """The Whipple bicycle as a quasi-basis and an unconstrained Lagrangian.

    Attributes
    ----------
    basis : QuasiBasis
        n = 8 coordinates, m = 5 constraints (module docstring); declared parameter g.
    lagrangian : sympy.Expr
        L = ½ wᵀ T(φ, θ_B, δ) w − g V(φ, θ_B, δ), kinetic minus potential energy of the
        four bodies, with w = (v_x, v_y, ψ̇, φ̇, θ̇_B, δ̇, θ̇_R, θ̇_F) and
        (v_x, v_y) = (cos ψ ẋ + sin ψ ẏ, −sin ψ ẋ + cos ψ ẏ).
    kinetic_matrix : sympy.Matrix
        T, 8×8: named functions where an entry depends on the shape, numbers otherwise.
    velocities : sympy.Matrix
        w in ``basis.qdot``.
    potential : sympy.Expr
        V, the sum of mass times height [kg m] (a named function).
    gravity : Symbol
        g.
    parameters : dict
        Symbol → exact value for every benchmark parameter (``BENCHMARK_PARAMETERS`` names),
        g included.  The numbers in ``basis`` and ``lagrangian`` are these values.
    definitions : dict
        Name → definition of each named function, in ``shape`` and the parameter symbols.
    functions : dict
        Name → :class:`ShapeFunction` class (call it on ``shape`` to get the function).
    shape : tuple of Symbol
        (φ, θ_B, δ), the arguments of every named function.
    seconds : float
        Time taken to build the model.
    """

    basis: QuasiBasis
    lagrangian: sp.Expr
    kinetic_matrix: sp.Matrix
    velocities: sp.Matrix
    potential: sp.Expr
    gravity: sp.Symbol
    parameters: dict
    definitions: dict
    functions: dict
    shape: tuple
    seconds: float = field(default=0.0, compare=False)

    @property
    def upright(self) -> dict:
        """The reference configuration: φ = θ_B = δ = 0 (and ψ = 0; the other coordinates are cyclic)."""
        q = dict(zip(map(str, self.basis.q), self.basis.q))
        return {q["psi"]: 0, q["phi"]: 0, q["theta_B"]: 0, q["delta"]: 0}

    def value(self, expr, point: Mapping | None = None, digits: int = _EVAL_DIGITS):
        """``expr`` with the named functions evaluated at ``point`` (default: upright).

        Symbols not in ``point`` (speeds, g, ...) stay symbolic; every named function's
        arguments must be numbers at the point.
        """
        point = {k: sp.sympify(x) for k, x in (self.upright if point is None else point).items()}
        expr = sp.sympify(expr)
        atoms = {}
        for a in expr.atoms(ShapeFunction):
            args = [sp.sympify(x).xreplace(point) for x in a.args]
            if not all(x.is_number for x in args):
                missing = sorted({str(s) for x in args for s in x.free_symbols})
                raise SymbolError(f"{a.func.__name__} needs numbers for {missing} in the point")
            atoms[a] = a.func(*args).evalf(digits)
        return expr.xreplace(atoms).xreplace(point)

    def explicit(self, expr):
        """``expr`` with every named function replaced by its definition (long!)."""
        return sp.sympify(expr).replace(lambda e: isinstance(e, ShapeFunction), lambda e: e.definition)


class _BicycleBasis(QuasiBasis):
    """The bicycle's quasi-basis: a :class:`QuasiBasis` whose ``constrain`` is one traversal.

    ``QuasiBasis.constrain`` substitutes u^σ = a^σ = ȷ^σ = 0 with ``subs``, which walks the
    expression once per symbol (3m = 15 walks here) and rebuilds it each time; on the
    bicycle's Boltzmann–Hamel terms (~10⁴ operations each) that was 60 % of the derivation.
    Replacing symbols by zero needs no pattern matching, so ``xreplace`` gives the same
    result in one walk (86 times faster on a 9,300-operation term, measured side by side).
    """

    def constrain(self, expr):
        zero = {s: 0 for s in self.u[: self.m] + self.a[: self.m] + self.jerk[: self.m]}
        return sp.sympify(expr).xreplace(zero)


def _yaw_simplifier(psi: sp.Symbol) -> Callable[[sp.Expr], sp.Expr]:
    """A cheap simplifier for the bicycle's basis: only cos²ψ + sin²ψ = 1.

    The Lagrangian sees (ẋ, ẏ) through the yaw frame, so 𝓛(q, u) = L(q, Φu) contains
    cos²ψ + sin²ψ factors; collapsing them keeps ψ out of 𝓛, of γ and of the equations.
    Expressions without ψ are returned untouched, so the large ones cost nothing.
    """
    s, c = sp.sin(psi), sp.cos(psi)

    def is_sine_power(e):
        return e.is_Pow and e.base == s and e.exp.is_Integer and e.exp > 1

    def reduce(e):  # sinⁿψ = sinⁿ⁻²ᵏψ (1 − cos²ψ)ᵏ
        n = int(e.exp)
        return s ** (n % 2) * (1 - c**2) ** (n // 2)

    def simplify(expr):
        expr = sp.sympify(expr)
        if not expr.has(psi):
            return expr
        return sp.expand(sp.expand(expr).replace(is_sine_power, reduce))

    return simplify


def whipple_bicycle(parameters: Mapping | None = None) -> Bicycle:
    """The benchmark bicycle of Meijaard et al. (2007) as a quasi-basis and a Lagrangian.

    Parameters
    ----------
    parameters : mapping, optional
        Values overriding ``BENCHMARK_PARAMETERS`` (same names: ``"w"``, ``"c"``,
        ``"lambda"``, ``"r_R"``, ...).  Decimal strings and floats are read exactly
        (``0.3`` is 3/10).

    Returns
    -------
    Bicycle
        Its ``basis`` has the constraint rows of the module docstring (rolling without
        slipping of both wheels and the differential of the front contact's height), its
        ``lagrangian`` is the four bodies' kinetic minus potential energy; the geometry
        enters through named functions of (φ, θ_B, δ) defined in ``definitions``.
    """
    tic = time.perf_counter()
    given = dict(parameters or {})
    unknown = sorted(set(given) - set(BENCHMARK_PARAMETERS))
    if unknown:
        raise SymbolError(f"unknown bicycle parameters {unknown}; the names are those of "
                          f"BENCHMARK_PARAMETERS: {sorted(BENCHMARK_PARAMETERS)}")
    p = {name: sp.Symbol(name) for name in BENCHMARK_PARAMETERS}
    values = {p[name]: _exact(name, given.get(name, default)) for name, default in BENCHMARK_PARAMETERS.items()}
    G = _geometry(p)
    x, y, psi, phi, thB, delta, thR, thF = G["q"]
    xd, yd, psid, phid, thBd, deltad, thRd, thFd = G["qdot"]
    shape = (phi, thB, delta)
    families: dict[str, _Family] = {}

    def named(name, definition):
        """A named function of the shape if ``definition`` depends on it, else its value."""
        definition = sp.sympify(definition)
        stray = definition.free_symbols - set(shape) - set(values)
        if stray:  # a geometry bug: a named function may depend on the shape only
            raise BHError(f"the definition of {name} depends on {sorted(map(str, stray))}")
        if not definition.free_symbols & set(shape):
            return definition.xreplace(values)
        families[name] = _Family(name, definition, shape, values)
        return families[name].function()(*shape)

    f = named("f", G["f"])
    # The front wheel's no-slip conditions (rear wheel rolling), with θ̇_B from df = 0,
    # solved for the yaw and front-wheel rates by Cramer's rule.
    pitch_rate = -(sp.diff(G["f"], phi) * phid + sp.diff(G["f"], delta) * deltad) / sp.diff(G["f"], thB)
    sx, sy = (s.subs(thBd, pitch_rate) for s in G["front"][:2])
    a, b, c_, d = sx.diff(psid), sx.diff(thFd), sy.diff(psid), sy.diff(thFd)
    det = a * d - b * c_
    rows_YF = {"Y": [], "F": []}
    for rate, label in ((phid, "phi"), (deltad, "delta"), (thRd, "R")):
        ex, ey = sx.diff(rate), sy.diff(rate)
        rows_YF["Y"].append(named(f"Y_{label}", -(d * ex - b * ey) / det))   # ψ̇ per unit rate
        rows_YF["F"].append(named(f"F_{label}", -(a * ey - c_ * ex) / det))  # θ̇_F per unit rate

    q = list(G["q"])
    rear = [sp.expand(r.xreplace(values)) for r in G["rear"]]
    vx, vy = G["vxy"]
    rear = [r.subs({vx: sp.cos(psi) * xd + sp.sin(psi) * yd, vy: -sp.sin(psi) * xd + sp.cos(psi) * yd})
            for r in rear]
    Psi = sp.zeros(8, 8)
    for i, r in enumerate(rear):
        Psi[i, :] = sp.Matrix([[sp.expand(r).coeff(qd) for qd in G["qdot"]]])
    Psi[2, :] = sp.Matrix([[sp.diff(f, c) for c in q]])
    for i, (own, label) in ((3, (psi, "Y")), (4, (thF, "F"))):
        Psi[i, q.index(own)] = 1
        for c, coefficient in zip((phi, delta, thR), rows_YF[label]):
            Psi[i, q.index(c)] = -coefficient
    for i, c in zip((5, 6, 7), (phi, delta, thR)):
        Psi[i, q.index(c)] = 1

    g = p["g"]
    basis = _BicycleBasis(q, Psi, 5, parameters=[g], simplify=_yaw_simplifier(psi))
    qdot = dict(zip(G["qdot"], basis.qdot))
    T = sp.Matrix(8, 8, lambda i, j: named(f"T_{min(i, j) + 1}{max(i, j) + 1}", G["T"][i, j]))
    V = named("V", G["V"])
    X, Yd = qdot[xd], qdot[yd]
    w = sp.Matrix([sp.cos(psi) * X + sp.sin(psi) * Yd, -sp.sin(psi) * X + sp.cos(psi) * Yd]
                  + [qdot[s] for s in G["w"][2:]])
    L = (w.T * T * w)[0] / 2 - g * V
    return Bicycle(
        basis=basis, lagrangian=L, kinetic_matrix=T, velocities=w, potential=V, gravity=g,
        parameters=values, definitions={k: fam.definition for k, fam in families.items()},
        functions={k: fam.function() for k, fam in families.items()}, shape=shape,
        seconds=time.perf_counter() - tic,
    )


# --------------------------------------------------------------- linearisation
@dataclass(frozen=True)
class LinearisedBicycle:
    """M q̈ + v C1 q̇ + (g K0 + v² K2) q = 0 for q = (φ, δ), about upright straight running.

    Attributes
    ----------
    M, C1, K0, K2 : numpy.ndarray
        2×2, rows and columns (roll, steer), as in Meijaard et al. (2007).
    g : float
        Gravity used by :meth:`eigenvalues`.
    seconds : dict
        Wall-clock seconds: ``"model"`` (building the bicycle), ``"equations"``
        (``boltzmann_hamel_terms``) and ``"linearisation"``.
    checks : dict
        Numbers that vanish for a correct model: ``"steady"``, the largest magnitude of h_I
        of the three equations at the reference (upright straight running is a steady
        motion); ``"coupling"``, the largest magnitude of M_IR and ∂h_I/∂u_R, I = roll, steer,
        there (so the (φ, δ) equations decouple from the rear wheel's); ``"pitch"``, that of
        dθ_B/dφ and dθ_B/dδ (the pitch does not change to first order); ``"symmetry"``,
        the asymmetry of M.
    terms : BHTerms
        The Boltzmann–Hamel equations ``M a + h = Q`` (free quasi-velocities u₆, u₇, u₈).
    bicycle : Bicycle
    speeds, v_weave, v_capsize
        The weave and capsize speeds (:func:`critical_speeds`), computed when first asked for.
    """

    M: np.ndarray
    C1: np.ndarray
    K0: np.ndarray
    K2: np.ndarray
    g: float
    seconds: dict
    checks: dict
    terms: object = field(repr=False, compare=False)
    bicycle: Bicycle = field(repr=False, compare=False)

    def state_matrix(self, v: float) -> np.ndarray:
        """A(v) of ẋ = A x for x = (φ, δ, φ̇, δ̇)."""
        Minv = np.linalg.inv(self.M)
        K = self.g * self.K0 + v * v * self.K2
        return np.block([[np.zeros((2, 2)), np.eye(2)], [-Minv @ K, -Minv @ (v * self.C1)]])

    def eigenvalues(self, v):
        """The four eigenvalues at forward speed v [m/s], sorted by real part (largest first).

        ``v`` may be an array of speeds; the result then has one row per speed.
        """
        if np.ndim(v):
            return np.array([self.eigenvalues(float(s)) for s in np.ravel(v)])
        lam = np.linalg.eigvals(self.state_matrix(float(v)))
        return lam[np.argsort(-lam.real, kind="stable")]

    @cached_property
    def speeds(self) -> dict:
        """``{"weave": v_w, "capsize": v_c}`` by :func:`critical_speeds`."""
        return critical_speeds(self.eigenvalues)

    @property
    def v_weave(self) -> float:
        """The speed above which the weave mode is stable."""
        return self.speeds["weave"]

    @property
    def v_capsize(self) -> float:
        """The speed above which the capsize mode is unstable."""
        return self.speeds["capsize"]


def critical_speeds(eigenvalues: Callable[[float], np.ndarray], v_max: float = 10.0,
                    step: float = 0.01) -> dict:
    """The weave and capsize speeds: where the largest real part of an eigenvalue changes sign.

    Scans (0, v_max] in steps of ``step`` and refines each sign change with
    ``scipy.optimize.brentq``.  The weave speed is a change from growth to decay at which
    the critical eigenvalues are an oscillatory pair; the capsize speed one from decay to
    growth through a real eigenvalue.

    Parameters
    ----------
    eigenvalues : callable
        v ↦ the eigenvalues at speed v, sorted by real part, largest first.

    Raises
    ------
    BHError
        If either speed is missing: the bicycle is then not self-stable below ``v_max``.
    """
    from scipy.optimize import brentq

    def growth(v):
        return float(np.max(eigenvalues(v).real))

    grid = np.arange(step, v_max + step / 2, step)
    rates = np.array([growth(v) for v in grid])
    found: dict = {}
    for k in np.flatnonzero(np.sign(rates[:-1]) != np.sign(rates[1:])):
        v = brentq(growth, grid[k], grid[k + 1], xtol=1e-14, rtol=4 * np.finfo(float).eps)
        oscillatory = abs(eigenvalues(v)[0].imag) > 1e-6
        if rates[k] > 0 > rates[k + 1] and oscillatory:
            found.setdefault("weave", v)
        elif rates[k] < 0 < rates[k + 1] and not oscillatory:
            found.setdefault("capsize", v)
    missing = sorted({"weave", "capsize"} - set(found))
    if missing:
        raise BHError(f"no {' or '.join(missing)} speed in (0, {v_max}] m/s: the bicycle is not "
                      "self-stable in that range; raise v_max or check the parameters")
    return found


def linearised_benchmark(bicycle: Bicycle | None = None) -> LinearisedBicycle:
    """Linearise the bicycle's Boltzmann–Hamel equations about upright straight running.

    The equations M(q) a + h(q, u) = 0 of the free quasi-velocities (roll rate u₆,
    steer rate u₇, rear wheel rate u₈) come from :func:`~bhutils.mechanics.boltzmann_hamel_terms`
    (paper eq. 5).  At the reference φ = δ = θ_B = 0, u₆ = u₇ = 0, u₈ = −v/r_R the roll and
    steer equations are differentiated:

    * M = ∂²𝓛/∂u^I∂u^J there (I, J = roll, steer);
    * v C1 = ∂h/∂(u₆, u₇);
    * g K0 + v² K2 = ∂h/∂(φ, δ) + ∂h/∂θ_B · ∂θ_B/∂(φ, δ), the pitch following the contact
      constraint f = 0 (∂θ_B/∂φ = −f_φ/f_θ);

    only then are the named functions evaluated, with 30 significant digits, at the
    reference; v and g stay symbols, which separates C1, K0 and K2 exactly.

    Parameters
    ----------
    bicycle : Bicycle, optional
        Default ``whipple_bicycle()`` (the benchmark's parameters).
    """
    bike = whipple_bicycle() if bicycle is None else bicycle
    B = bike.basis
    tic = time.perf_counter()
    terms = boltzmann_hamel_terms(B, bike.lagrangian)
    t_equations = time.perf_counter() - tic

    tic = time.perf_counter()
    q = dict(zip(map(str, B.q), B.q))
    phi, thB, delta = q["phi"], q["theta_B"], q["delta"]
    u_phi, u_delta, u_R = B.u_free
    g, v = bike.gravity, sp.Symbol("v")
    allowed = set(bike.shape) | set(B.u_free) | {g}
    stray = (terms.h.free_symbols | terms.M.free_symbols) - allowed
    if stray:
        raise BHError(f"the bicycle's equations depend on {sorted(map(str, stray))}; they may depend on "
                      "the shape, the free quasi-velocities and g only")
    r_R = bike.parameters[sp.Symbol("r_R")]
    point = dict(bike.upright)
    point.update({u_phi: 0, u_delta: 0, u_R: -v / r_R})

    def at(expr):
        return sp.expand(bike.value(expr, point))

    f = bike.functions["f"](*bike.shape)
    pitch = [at(-f.diff(s) / f.diff(thB)) for s in (phi, delta)]
    h = terms.h
    M0 = terms.M.applyfunc(at)
    C, K = sp.zeros(2, 2), sp.zeros(2, 2)
    rates = (u_phi, u_delta)
    for i in range(2):
        # Set what is zero at the reference before differentiating: h is quadratic in the
        # rates, so ∂h/∂q needs h at zero roll and steer rates only, and ∂h/∂u₆ h at u₇ = 0.
        h_q = h[i].xreplace({u: 0 for u in rates})
        dh_pitch = at(h_q.diff(thB))
        for j, (s, u) in enumerate(zip((phi, delta), rates)):
            other = rates[1 - j]
            C[i, j] = at(h[i].xreplace({other: 0}).diff(u))
            K[i, j] = sp.expand(at(h_q.diff(s)) + dh_pitch * pitch[j])

    def coefficient(expr, monomial, others):
        poly = sp.Poly(expr, v, g)
        for mono in others:
            if abs(poly.coeff_monomial(mono)) > 1e-20 * (1 + abs(poly.coeff_monomial(monomial))):
                raise BHError(f"unexpected {mono} term in the linearised equations: {expr}")
        return float(poly.coeff_monomial(monomial))

    C1 = np.array([[coefficient(C[i, j], v, [1, v**2, g]) for j in range(2)] for i in range(2)])
    K0 = np.array([[coefficient(K[i, j], g, [1, v]) for j in range(2)] for i in range(2)])
    K2 = np.array([[coefficient(K[i, j], v**2, [1, v]) for j in range(2)] for i in range(2)])
    Mnum = np.array([[float(M0[i, j]) for j in range(2)] for i in range(2)])
    steady = [at(e) for e in h]
    coupling = [M0[0, 2], M0[1, 2]] + [at(h[i].diff(u_R)) for i in range(2)]
    checks = {
        "steady": max(abs(float(e.subs({v: 5, g: 9.81}))) for e in steady),
        "coupling": max(abs(float(sp.sympify(e).subs({v: 5, g: 9.81}))) for e in coupling),
        "pitch": max(abs(float(e)) for e in pitch),
        "symmetry": float(abs(M0[0, 1] - M0[1, 0])),
    }
    return LinearisedBicycle(
        M=Mnum, C1=C1, K0=K0, K2=K2, g=float(bike.parameters[g]),
        seconds={"model": bike.seconds, "equations": t_equations,
                 "linearisation": time.perf_counter() - tic},
        checks=checks, terms=terms, bicycle=bike,
    )
