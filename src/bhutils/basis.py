"""Quasi-velocities, the quasi-basis and the Hamel coefficients (paper §2).

A :class:`QuasiBasis` is built from coordinates :math:`q^1,\\dots,q^n` and an
invertible matrix :math:`\\Psi(q)` whose first :math:`m` rows are the
constraint rows :math:`a^\\sigma_i` of eq. (1).  It defines the
quasi-velocities :math:`u = \\Psi\\dot q`, the inverse :math:`\\Phi =
\\Psi^{-1}`, the derivatives :math:`\\partial/\\partial\\theta^i =
\\Phi^j_i\\,\\partial/\\partial q^j` and the Hamel coefficients

.. math::

   \\gamma^s_{pr} = \\Big(\\frac{\\partial\\Psi^s_i}{\\partial q^j}
   - \\frac{\\partial\\Psi^s_j}{\\partial q^i}\\Big)\\Phi^i_p\\Phi^j_r

of the first transpositional relation, eq. (2).

Examples
--------
The Heisenberg system of §4.2:

>>> import sympy as sp
>>> x, y, z = sp.symbols("x y z")
>>> B = QuasiBasis([x, y, z], [[y, -x, -1], [1, 0, 0], [0, 1, 0]], 1)
>>> B.Phi
Matrix([
[ 0, 1,  0],
[ 0, 0,  1],
[-1, y, -x]])
>>> B.gamma[0, 1, 2], B.gamma[0, 2, 1]
(2, -2)
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from functools import cached_property
from typing import Callable

import sympy as sp
from sympy.printing.conventions import split_super_sub

from .errors import ShapeError, SingularError, SymbolError

__all__ = [
    "QuasiBasis",
    "hamel_coefficients",
    "transpositional_residual",
    "check_transpositional_relation",
    "simplify_expr",
    "identically_singular",
]

Simplifier = Callable[[sp.Expr], sp.Expr]


_TRIG = (sp.sin, sp.cos, sp.tan, sp.cot, sp.sec, sp.csc)


def _simplify_coefficient(c: sp.Expr) -> sp.Expr:
    if c.is_number or c.is_Symbol:
        return c
    if c.has(*_TRIG):
        return sp.simplify(c)
    return sp.factor_terms(sp.cancel(c))


def _simplify_polynomial(p: sp.Expr, gens: list) -> sp.Expr:
    if not gens:
        return _simplify_coefficient(p)
    poly = sp.Poly(sp.expand(p), *gens)
    return sp.Add(*[_simplify_coefficient(c) * sp.Mul(*[g**k for g, k in zip(gens, mon)])
                    for mon, c in poly.terms()])


def simplify_expr(expr: sp.Expr) -> sp.Expr:
    """Simplify one scalar expression, quickly.

    The equations of mechanics are polynomials in the velocities, multipliers
    and parameters whose coefficients are trigonometric in the coordinates.
    Calling ``sympy.simplify`` on the whole expression costs tens of seconds on
    the falling disc and still misses identities; simplifying numerator and
    denominator coefficient by coefficient (each a small function of q) is fast
    and reaches sin² + cos² = 1 reliably.  Correctness never depends on how far
    an expression is simplified: every comparison in the book simplifies a
    difference.
    """
    expr = sp.sympify(expr)
    if expr.is_number or expr.is_Symbol:
        return expr
    # Symbols that occur outside every function call are polynomial generators.
    inside = set().union(*[f.free_symbols for f in expr.atoms(sp.Function)]) if expr.atoms(sp.Function) else set()
    gens = sorted((s for s in expr.free_symbols if s not in inside), key=str)
    num, den = sp.fraction(sp.cancel(sp.together(expr)))
    try:
        num, den = _simplify_polynomial(num, gens), _simplify_polynomial(den, gens)
    except sp.PolynomialError:
        return sp.simplify(expr)
    out = sp.factor_terms(num) / sp.factor_terms(den)
    return sp.factor_terms(sp.cancel(out)) if not out.has(*_TRIG) else out


def identically_singular(M: sp.MatrixBase, samples: int = 3, seed: int = 0) -> bool:
    """True if det M vanishes identically, judged at random points before any symbolic work.

    A determinant that is nonzero at one random point is not identically zero, so the
    expensive symbolic determinant is only needed when every sample is (numerically) zero.
    """
    M = sp.Matrix(M)
    syms = sorted(M.free_symbols, key=str)
    if not syms:
        return sp.simplify(M.det()) == 0
    import random

    rng = random.Random(seed)
    for _ in range(samples):
        point = {s: sp.Float(rng.uniform(0.3, 1.3), 30) for s in syms}
        try:
            val = complex(M.subs(point).evalf(30).det())
        except (TypeError, ValueError, ZeroDivisionError, RecursionError):
            continue
        if abs(val) > 1e-12:
            return False
    return simplify_expr(M.det()) == 0


def _simplify_matrix(M: sp.MatrixBase, simplify: Simplifier) -> sp.Matrix:
    return sp.Matrix(M.shape[0], M.shape[1], [simplify(e) for e in M])


def _dot_name(sym: sp.Symbol) -> str:
    """'x' -> 'xdot', 'q_1' -> 'qdot_1', so that sympy typesets \\dot{q}_{1}."""
    base, sups, subs = split_super_sub(sym.name)
    name = base + "dot"
    if subs:
        name += "_" + "_".join(subs)
    if sups:
        name += "^" + "^".join(sups)
    return name


def _as_square_matrix(Psi, n: int) -> sp.Matrix:
    try:
        M = sp.Matrix(Psi)
    except Exception as exc:  # sympy raises several types for ragged input
        raise ShapeError(f"Psi cannot be read as a matrix: {exc}") from exc
    if M.shape != (n, n):
        raise ShapeError(
            f"Psi must be square n×n with n = {n} (the number of coordinates); got shape {M.shape}"
        )
    return M


def _check_coordinates(coordinates) -> tuple[sp.Symbol, ...]:
    if isinstance(coordinates, (sp.Symbol, str)) or not isinstance(coordinates, Iterable):
        raise SymbolError("coordinates must be a sequence of sympy Symbols")
    q = tuple(coordinates)
    if not q:
        raise SymbolError("coordinates must not be empty")
    bad = [c for c in q if not isinstance(c, sp.Symbol)]
    if bad:
        raise SymbolError(f"coordinates must be sympy Symbols; these are not: {bad}")
    seen: set = set()
    dup = [c for c in q if c in seen or seen.add(c)]
    if dup:
        raise SymbolError(f"coordinates must be distinct; repeated: {dup}")
    return q


def _check_free_symbols(what: str, expr, allowed: set) -> None:
    unknown = sp.sympify(expr).free_symbols - allowed
    if unknown:
        names = ", ".join(sorted(str(s) for s in unknown))
        raise SymbolError(
            f"{what} depends on symbols that are neither coordinates nor declared parameters: {names}. "
            "Declare constants with parameters=[...]."
        )


def _chart_declaration(q: tuple, periodic, equivalences) -> tuple[dict, tuple]:
    """Validate the declaration of angle coordinates and chart equivalences (see :class:`QuasiBasis`)."""
    if periodic is None:
        per = {}
    elif isinstance(periodic, Mapping):
        per = {c: sp.sympify(v) for c, v in periodic.items()}
    else:
        per = {c: 2 * sp.pi for c in periodic}
    bad = [c for c in per if c not in q]
    if bad:
        raise SymbolError(f"periodic names symbols that are not coordinates: {bad}")
    for c, v in per.items():
        if not (v.is_number and v.is_positive):
            raise ShapeError(f"the period of {c} must be a positive number; got {v}")
    eqs = []
    for e in equivalences:
        if not isinstance(e, Mapping):
            raise ShapeError("each equivalence must be a dict {coordinate: expression in the coordinates}")
        m = {c: sp.sympify(v) for c, v in e.items()}
        stray = set().union(*[v.free_symbols for v in m.values()]) - set(q) if m else set()
        if [c for c in m if c not in q] or stray:
            raise SymbolError(f"an equivalence must map coordinates to expressions in the coordinates; got {e}")
        eqs.append(m)
    return per, tuple(eqs)


def hamel_coefficients(
    Psi, coordinates: Sequence[sp.Symbol], Phi=None, simplify: Simplifier | None = simplify_expr
) -> sp.Array:
    """Hamel coefficients γ^s_{pr} of a quasi-basis (paper §2.3, eq. 2).

    Parameters
    ----------
    Psi : matrix-like, n×n
        The map from velocities to quasi-velocities, :math:`u^s = \\Psi^s_i \\dot q^i`.
    coordinates : sequence of Symbol
        The coordinates q that Ψ depends on.
    Phi : matrix-like, optional
        Ψ⁻¹ if already known (saves an inversion).
    simplify : callable or None
        Applied to every coefficient.

    Returns
    -------
    sympy.Array
        Shape (n, n, n) with ``gamma[s, p, r]`` = γ^s_{pr} (0-based indices).
    """
    q = _check_coordinates(coordinates)
    n = len(q)
    Psi = _as_square_matrix(Psi, n)
    Phi = Psi.inv() if Phi is None else sp.Matrix(Phi)
    simplify = simplify or (lambda e: e)
    data = []
    for s in range(n):
        # W_ij = ∂Ψ^s_i/∂q^j − ∂Ψ^s_j/∂q^i; then γ^s = Φᵀ W Φ contracts both slots at once.
        J = Psi[s, :].jacobian(q)
        W = J - J.T
        G = Phi.T * W * Phi
        data.append([[simplify(G[p, r]) for r in range(n)] for p in range(n)])
    return sp.Array(data)


class QuasiBasis:
    """A quasi-basis ∂/∂θ^j = Φ^i_j ∂/∂q^i adapted to m linear constraints (paper §2.1).

    Parameters
    ----------
    coordinates : sequence of Symbol
        Distinct coordinate symbols :math:`q^1..q^n`.
    Psi : matrix-like, n×n
        Invertible matrix in q.  Its first ``n_constraints`` rows are the
        constraint one-forms :math:`a^\\sigma_i` of eq. (1): the constraints
        read :math:`u^\\sigma = \\Psi^\\sigma_i\\dot q^i = 0`.
    n_constraints : int
        The number m of constraints, ``0 <= m <= n``.
    parameters : sequence of Symbol, optional
        Constant symbols (radii, inertias) that Ψ, Lagrangians and costs may use.
    quasi_velocities : sequence, optional
        Symbols (or names) for u¹..uⁿ instead of ``u_<label>``: a control system
        keeps its controls' own names, e.g. ``(u_1, u_2, v, w)`` for the car
        (see :func:`bhutils.vector_fields.control_basis`).
    labels : sequence, optional
        The subscripts used to name u, Q, a, ȷ and μ (default 1..n).  The paper
        numbers the falling disc's constraints 4 and 5; pass ``labels=(4, 5, 1, 2, 3)``
        to keep its names while the constraint rows come first.
    point : mapping, optional
        A point {q: value}; Ψ must be invertible there as well.
    Phi : matrix-like, optional
        Ψ⁻¹ when it is known in closed form (the builders of
        :mod:`bhutils.vector_fields` know it); it is checked, Ψ·Φ = 1, instead of
        inverting Ψ symbolically.
    simplify : callable, optional
        The simplifier applied to Φ and γ.
    periodic : mapping or sequence, optional
        Coordinates that are angles: {coordinate: period} or a sequence of
        coordinates (period 2π).  An end point then means a configuration, and
        :func:`bhutils.solve` searches its representatives (q + k·period).
    equivalences : sequence of mapping, optional
        Further maps of the chart that give the same configuration, each
        {coordinate: expression in the coordinates}; for type-I Euler angles
        ``{psi: psi + pi, theta: pi - theta, phi: phi + pi}``.

    Attributes
    ----------
    n, m : int
    coordinates, q : tuple of Symbol
    qdot, u, Q, a, jerk : tuple of Symbol
        Velocities, quasi-velocities, quasi-forces, quasi-accelerations and quasi-jerks.
    mu : tuple of Symbol
        Multipliers μ_σ of the m constraints (used by the optimal-control equations).
    Psi, Phi : sympy.Matrix
    """

    def __init__(
        self,
        coordinates: Sequence[sp.Symbol],
        Psi,
        n_constraints: int,
        *,
        parameters: Sequence[sp.Symbol] = (),
        labels: Sequence | None = None,
        quasi_velocities: Sequence | None = None,
        Phi=None,
        point: Mapping | None = None,
        simplify: Simplifier = simplify_expr,
        periodic: Mapping | Iterable | None = None,
        equivalences: Sequence[Mapping] = (),
    ):
        self.q = self.coordinates = _check_coordinates(coordinates)
        n = self.n = len(self.q)
        if isinstance(n_constraints, bool) or not isinstance(n_constraints, int):
            raise ShapeError(f"n_constraints must be an int in 0..{n}; got {n_constraints!r}")
        if not 0 <= n_constraints <= n:
            raise ShapeError(f"n_constraints must lie in 0..n = 0..{n}; got {n_constraints}")
        self.m = n_constraints
        self.parameters = tuple(parameters)
        bad = [p for p in self.parameters if not isinstance(p, sp.Symbol)]
        if bad:
            raise SymbolError(f"parameters must be sympy Symbols; these are not: {bad}")
        clash = set(self.parameters) & set(self.q)
        if clash:
            raise SymbolError(f"symbols declared both as coordinates and parameters: {sorted(map(str, clash))}")
        self._simplify = simplify
        self.periodic, self.equivalences = _chart_declaration(self.q, periodic, equivalences)

        self.Psi = _as_square_matrix(Psi, n)
        _check_free_symbols("Psi", self.Psi, set(self.q) | set(self.parameters))

        labels = tuple(range(1, n + 1)) if labels is None else tuple(labels)
        if len(labels) != n or len(set(map(str, labels))) != n:
            raise ShapeError(f"labels must be {n} distinct subscripts; got {labels!r}")
        self.labels = labels
        self.qdot = tuple(sp.Symbol(_dot_name(c)) for c in self.q)
        if quasi_velocities is None:
            self.u = tuple(sp.Symbol(f"u_{k}") for k in labels)
        else:
            names = tuple(sp.Symbol(v) if isinstance(v, str) else v for v in quasi_velocities)
            if len(names) != n or not all(isinstance(v, sp.Symbol) for v in names) or len(set(names)) != n:
                raise ShapeError(f"quasi_velocities must be {n} distinct symbols or names; got {quasi_velocities!r}")
            self.u = names
        self.Q = tuple(sp.Symbol(f"Q_{k}") for k in labels)
        self.a = tuple(sp.Symbol(f"a_{k}") for k in labels)
        self.jerk = tuple(sp.Symbol(f"\\jmath_{{{k}}}") for k in labels)
        self.mu = tuple(sp.Symbol(f"mu_{k}") for k in labels[: self.m])
        generated = set(self.qdot + self.u + self.Q + self.a + self.jerk + self.mu)
        clash = generated & (set(self.q) | set(self.parameters))
        if clash:
            raise SymbolError(
                f"coordinate or parameter names clash with bhutils' generated symbols: {sorted(map(str, clash))}"
            )

        if Phi is not None:
            Phi = _as_square_matrix(Phi, n)
            residue = (self.Psi * Phi - sp.eye(n)).applyfunc(lambda e: simplify(sp.expand(e)))
            if any(e != 0 for e in residue):
                raise SingularError("the given Phi is not the inverse of Psi: Psi·Phi − 1 does not simplify to 0")
            self.Phi = _simplify_matrix(Phi, simplify)
            self._det = None
        else:
            det = simplify(self.Psi.det())
            if det == 0:
                raise SingularError("Psi is singular: det(Psi) simplifies to 0, so no inverse Phi exists")
            self._det = det
        if point is not None:
            self.check_invertible_at(point)
        if Phi is None:
            self.Phi = _simplify_matrix(self.Psi.inv(), simplify)

    def numeric(self, expr, args: Sequence, values: Mapping | None = None):
        """A NumPy function of ``expr`` (an expression or matrix) with the parameters given numbers.

        ``args`` are the argument groups, e.g. ``[B.q, B.qdot]``; ``values`` gives
        every parameter a number.  For the maps the chapters evaluate along a
        solution: u = Ψ(q) q̇, q̇ = Φ u, the constraint residuals Ψ^σ(q) q̇.

        >>> import sympy as sp
        >>> x, y, z = sp.symbols("x y z")
        >>> B = QuasiBasis([x, y, z], [[y, -x, -1], [1, 0, 0], [0, 1, 0]], 1)
        >>> u = B.numeric(B.Psi * sp.Matrix(B.qdot), [B.q, B.qdot])
        >>> [float(v) for v in u([0.0, 1.0, 0.0], [1.0, 0.0, 1.0]).ravel()]
        [0.0, 1.0, 0.0]
        """
        values = dict(values or {})
        missing = [p for p in self.parameters if p not in values]
        if missing:
            raise SymbolError(f"numeric() needs numbers for the parameters {sorted(map(str, missing))}")
        e = expr.subs(values) if hasattr(expr, "subs") else sp.sympify(expr).subs(values)
        return sp.lambdify([list(g) for g in args], e, modules="numpy")

    @classmethod
    def from_vector_fields(cls, coordinates, fields, controls=None, **kwargs) -> "QuasiBasis":
        """The basis of a control system q̇ = Σ g_I(q) w^I; see :func:`bhutils.vector_fields.control_basis`."""
        from .vector_fields import control_basis

        return control_basis(coordinates, fields, controls, **kwargs)

    @classmethod
    def from_constraints(cls, coordinates, constraints, free=None, **kwargs) -> "QuasiBasis":
        """The basis of constraint one-forms a(q) q̇ = 0; see :func:`bhutils.vector_fields.constraint_basis`."""
        from .vector_fields import constraint_basis

        return constraint_basis(coordinates, constraints, free, **kwargs)

    # ------------------------------------------------------------------ views
    @property
    def det_Psi(self) -> sp.Expr:
        """det Ψ, simplified (computed on first use when Φ was given)."""
        if self._det is None:
            self._det = self._simplify(self.Psi.det())
        return self._det

    @property
    def free(self) -> range:
        """Indices I = m..n-1 of the free (unconstrained) quasi-velocities."""
        return range(self.m, self.n)

    @property
    def constrained(self) -> range:
        """Indices σ = 0..m-1 of the constrained quasi-velocities."""
        return range(self.m)

    @property
    def u_free(self) -> tuple[sp.Symbol, ...]:
        return self.u[self.m :]

    @property
    def u_constrained(self) -> tuple[sp.Symbol, ...]:
        return self.u[: self.m]

    @cached_property
    def gamma(self) -> sp.Array:
        """Hamel coefficients, ``gamma[s, p, r]`` = γ^s_{pr} (paper §2.3)."""
        return hamel_coefficients(self.Psi, self.q, Phi=self.Phi, simplify=self._simplify)

    @cached_property
    def kinematics(self) -> sp.Matrix:
        """q̇ = Φ^i_S u^S over the free quasi-velocities only (eqs. 6, 11, 24)."""
        # Explicit shapes: sp.Matrix([]) is 0×0, which would make the m = n case 0×0 instead of n×1.
        uf = sp.Matrix(len(self.u_free), 1, list(self.u_free))
        return sp.Matrix(self.n, 1, [self._simplify(e) for e in self.Phi[:, self.m :] * uf])

    # ------------------------------------------------------------ operations
    def check_invertible_at(self, point: Mapping) -> None:
        """Raise :class:`SingularError` if Ψ is singular at the given point."""
        missing = set(self.q) - set(point)
        if missing:
            raise SymbolError(f"point lacks values for coordinates {sorted(map(str, missing))}")
        val = sp.sympify(self.det_Psi).subs(dict(point))
        val = sp.nsimplify(val) if val.is_number else sp.simplify(val)
        if val == 0:
            raise SingularError(f"Psi is singular at the point {dict(point)}: det(Psi) = 0 there")

    def d_dtheta(self, expr) -> sp.Matrix:
        """The column (∂expr/∂θ^i)_i = (∂expr/∂q^j Φ^j_i)_i (paper §3), at fixed u."""
        expr = sp.sympify(expr)
        grad = sp.Matrix([[sp.diff(expr, c) for c in self.q]])
        return (grad * self.Phi).T

    def to_quasi(self, expr):
        """Rewrite an expression in q̇ as one in u, via q̇ = Φ u."""
        qd = self.Phi * sp.Matrix(self.u)
        return sp.sympify(expr).subs(dict(zip(self.qdot, qd)), simultaneous=True)

    def to_ordinary(self, expr):
        """Rewrite an expression in u as one in q̇, via u = Ψ q̇ (inverse of :meth:`to_quasi`)."""
        us = self.Psi * sp.Matrix(self.qdot)
        return sp.sympify(expr).subs(dict(zip(self.u, us)), simultaneous=True)

    def constrain(self, expr):
        """Apply the constraints u^σ = 0 (and a^σ = ȷ^σ = 0)."""
        zero = {s: 0 for s in self.u[: self.m] + self.a[: self.m] + self.jerk[: self.m]}
        return sp.sympify(expr).subs(zero)

    def simplify(self, expr):
        """The basis' simplifier, applied elementwise to matrices."""
        if isinstance(expr, sp.MatrixBase):
            return _simplify_matrix(expr, self._simplify)
        return self._simplify(expr)

    def allowed_symbols(self, *extra: Iterable[sp.Symbol]) -> set:
        out = set(self.q) | set(self.parameters)
        for group in extra:
            out |= set(group)
        return out

    def check_symbols(self, what: str, expr, *extra: Iterable[sp.Symbol]) -> None:
        """Raise :class:`SymbolError` if ``expr`` mentions symbols outside q, parameters and ``extra``."""
        _check_free_symbols(what, expr, self.allowed_symbols(*extra))

    def __repr__(self) -> str:
        return f"QuasiBasis(coordinates={list(self.q)}, n={self.n}, m={self.m})"


def transpositional_residual(basis: QuasiBasis, continuous: bool = True) -> sp.Matrix:
    """Residual of the first transpositional relation for a basis (paper eqs. 2–3).

    The curve is a two-parameter family q(t, s) of sympy functions, so d = ∂/∂t and
    δ = ∂/∂s act on genuine functions and nothing is assumed but the definitions
    u = Ψ q̇ and δθ = Ψ δq.

    With ``continuous=True`` (mixed partials commute) the residual is that of eq. (3),
    δu^j − dδθ^j − γ^j_{ab} u^a δθ^b.  With ``continuous=False`` the velocity
    variation is δq̇ = dδq − ε for arbitrary ε^i, and the residual is that of eq. (2),
    ε^iΨ^j_i − (dδθ^j − δu^j) − γ^j_{ab}u^aδθ^b.

    Returns the simplified n-vector; it is zero exactly when the relation holds.
    """
    t, s = sp.symbols("t s", real=True)
    n = basis.n
    qf = [sp.Function(f"q{i}")(t, s) for i in range(n)]
    sub = dict(zip(basis.q, qf))
    Psi = basis.Psi.subs(sub)
    gamma = basis.gamma.subs(sub)
    qt = sp.Matrix([sp.diff(f, t) for f in qf])
    qs = sp.Matrix([sp.diff(f, s) for f in qf])
    if continuous:
        eps = sp.zeros(n, 1)
    else:
        eps = sp.Matrix([sp.Function(f"epsilon{i}")(t, s) for i in range(n)])
    # δu: differentiate u = Ψ q̇ in s, replacing δq̇ = ∂_s∂_t q by ∂_t∂_s q − ε.
    qts = sp.Matrix([sp.diff(f, t, s) for f in qf])
    dPsi_ds = Psi.diff(s)
    delta_u = dPsi_ds * qt + Psi * (qts - eps)
    u = Psi * qt
    dtheta = Psi * qs
    d_dtheta = dtheta.diff(t)
    res = []
    for j in range(n):
        g = sum(gamma[j, a, b] * u[a] * dtheta[b] for a in range(n) for b in range(n))
        if continuous:
            r = delta_u[j] - d_dtheta[j] - g
        else:
            r = (Psi * eps)[j] - (d_dtheta[j] - delta_u[j]) - g
        res.append(sp.simplify(sp.expand(r)))
    return sp.Matrix(res)


def check_transpositional_relation(basis: QuasiBasis, continuous: bool = True) -> bool:
    """True iff the first transpositional relation (eq. 3, or eq. 2 if not continuous) holds."""
    return all(r == 0 for r in transpositional_residual(basis, continuous))
