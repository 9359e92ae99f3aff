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

import cmath
import functools
import random
from collections.abc import Iterable, Mapping, Sequence
from fractions import Fraction
from functools import cached_property
from typing import Callable

import numpy as np
import sympy as sp
from sympy.printing.conventions import split_super_sub
from sympy.simplify.fu import TR8, TR10

from .errors import ShapeError, SingularError, SymbolError

__all__ = [
    "QuasiBasis",
    "hamel_coefficients",
    "transpositional_residual",
    "check_transpositional_relation",
    "simplify_expr",
    "identically_singular",
    "tidy",
    "identically_zero",
    "node_count",
    "Derivatives",
    "Substitution",
    "replace",
]

Simplifier = Callable[[sp.Expr], sp.Expr]


_TRIG = (sp.sin, sp.cos, sp.tan, sp.cot, sp.sec, sp.csc)

# ---------------------------------------------------------------------------- how much to simplify
# The paper's examples are small, and the book prints and asserts their equations in
# simplified form.  A user's system may be large; there a blanket simplification costs
# minutes (sympy's simplify and trigsimp are superlinear in the expression) and buys
# nothing: the equations are compiled, never read.  So every expression is simplified
# according to its size and kind (see :func:`tidy`), and these thresholds say where.

#: Expressions containing functions (sin, cos, ...) get the full simplifier up to this
#: many nodes.  The largest the paper's examples simplify has 887 (the falling disc's
#: Boltzmann–Hamel equations with gravity).
SIMPLIFY_NODES = 1500
#: Function-free (rational) expressions are brought to canonical form by expansion and
#: cancellation up to this many nodes.
EXPAND_NODES = 6000
#: Inside simplify_expr, a trigonometric coefficient of at most this many nodes, whose
#: angles are single (φ, 2φ; no sums of different angles), gets sympy.simplify (the
#: paper's reach 124); others get a normal form (:func:`_normal_form`: Fourier for sums
#: of angles, sin² = 1 − cos² for single angles), which is linear in their size.
COEFFICIENT_NODES = 150
#: Ψ up to this size is inverted and Hamel coefficients computed densely, exactly as
#: the book prints them; larger Ψ goes through its block-triangular structure.
SMALL_BASIS = 8


def node_count(expr, limit: int | None = None) -> int:
    """The number of nodes of the expression tree (shared subtrees counted each time).

    With ``limit`` the count stops at ``limit + 1``: a cheap test "is this expression
    small?" that never walks a large tree to the end.
    """
    stack = [sp.sympify(expr)]
    count = 0
    while stack:
        e = stack.pop()
        count += 1
        if limit is not None and count > limit:
            return count
        stack.extend(e.args)
    return count


def _survey(expr, limit: int, expand_limit: int) -> tuple[int, bool, bool]:
    """(nodes, has functions, has trigonometric functions of sums of angles), in one walk.

    The walk stops as soon as the answer to "is it small enough to simplify?" is no:
    beyond ``expand_limit`` nodes, or beyond ``limit`` once a function was seen (the
    count returned is then only a lower bound).
    """
    stack = [expr]
    count, functions, compound = 0, False, False
    while stack:
        e = stack.pop()
        count += 1
        if isinstance(e, sp.Function):
            functions = True
            if isinstance(e, _TRIG) and _sum_of_angles(e.args[0]):
                compound = True
        if count > expand_limit or (functions and count > limit):
            break
        stack.extend(e.args)
    return count, functions, compound


def _sum_of_angles(arg: sp.Expr) -> bool:
    """True if ``arg`` is a sum of different angles (q₁ + q₂, 2φ − θ), not one angle (φ, 2φ, ωt, φ + 1)."""
    return arg.is_Add and sum(1 for t in arg.args if t.free_symbols) > 1 and len(arg.free_symbols) > 1


def _compound_trig(c: sp.Expr) -> bool:
    """True if some trigonometric function in c has a sum of different angles as its argument.

    Multiples of one angle (sin 2φ), products (sin ωt) and shifts (cos(φ + 1)) are
    plain: sympy.simplify handles them well.  Sums such as cos(q₁ + q₂) (a chain of
    links) are not: there the Fourier normal form (:func:`_fourier_form`) is used.
    """
    return any(_sum_of_angles(f.args[0]) for f in c.atoms(*_TRIG))


def _has_denominator(e: sp.Expr) -> bool:
    return any(p.exp.is_negative and not p.base.is_number for p in e.atoms(sp.Pow))


def _angle_form(arg: sp.Expr) -> dict | None:
    """The angle ``arg`` as {symbol: rational coefficient}, or None if it is not such a linear form."""
    out = {}
    for term, k in arg.as_coefficients_dict().items():
        if not (term.is_Symbol and k.is_Rational):
            return None
        out[term] = k
    return out


def _angle_forms(trig) -> tuple[dict, list, dict] | None:
    """For sines and cosines of linear angles: ({f: angle form}, the angles, {angle: denominator lcm}).

    None if some function is not a sine or cosine, or its argument not a rational linear form.
    """
    if any(not isinstance(f, (sp.sin, sp.cos)) for f in trig):
        return None
    forms = {}
    for f in trig:
        lin = _angle_form(f.args[0])
        if lin is None:
            return None
        forms[f] = lin
    angles = sorted(set().union(*forms.values()) if forms else set(), key=str)
    scale = {x: functools.reduce(sp.ilcm, [int(lin[x].q) for lin in forms.values() if x in lin], 1)
             for x in angles}
    return forms, angles, scale


def _exponential_form(c: sp.Expr):
    """c with every sine and cosine written through z_x = exp(i x / d_x): (expression, {z: (x, d)}).

    Each angle must be a linear form Σ k_x x with rational k_x (d_x clears the
    denominators); sin a = (Z − 1/Z)/(2i), cos a = (Z + 1/Z)/2 with Z = Π z_x^(k_x d_x).
    The z_x are algebraically independent of each other and of the other symbols,
    so an expression is identically zero iff its exponential form is (as a rational
    function).  None if some trigonometric function is not a sine or cosine of such an angle.
    """
    found = _angle_forms(c.atoms(*_TRIG))
    if found is None:
        return None
    forms, symbols, scale = found
    z = {x: sp.Dummy(f"z_{x}") for x in symbols}
    mapping = {}
    for f, lin in forms.items():
        Z = sp.Mul(*[z[x] ** int(k * scale[x]) for x, k in lin.items()])
        mapping[f] = (Z + 1 / Z) / 2 if isinstance(f, sp.cos) else (Z - 1 / Z) / (2 * sp.I)
    return c.xreplace(mapping), {z[x]: (x, scale[x]) for x in symbols}


def _fourier_form(c: sp.Expr) -> sp.Expr | None:
    """The Fourier normal form of a polynomial in sines and cosines of sums of angles.

    Every product is turned into a sum (sin a sin b = ½(cos(a − b) − cos(a + b)) and
    its siblings) through the exponential form, and terms of equal frequency are
    collected: the result Σ_k (A_k cos(k·x) + B_k sin(k·x)) is unique, so equal
    polynomials have equal forms (sin q₁ sin(q₁ + q₂) + cos q₁ cos(q₁ + q₂) and
    cos q₂).  Its cost is linear in the size of the expanded products.  None if c is
    not such a polynomial (a trigonometric function in a denominator or inside
    another function, tan, or an angle that is not a linear form).
    """
    fast = _fourier_rational(c)
    if fast is not None:
        return fast
    ef = _exponential_form(c)
    if ef is None:
        return None
    e, zs = ef
    if not zs:
        return None
    zset = set(zs)
    acc: dict = {}
    for term in sp.Add.make_args(sp.expand(e)):
        key = dict.fromkeys(zs, 0)
        coeff = []
        for factor in sp.Mul.make_args(term):
            base, ex = factor.as_base_exp()
            if base in zset and ex.is_Integer:
                key[base] += int(ex)
            elif factor.free_symbols & zset:
                return None  # z inside a function or a fractional power
            else:
                coeff.append(factor)
        acc.setdefault(tuple(key[w] for w in zs), []).append(sp.Mul(*coeff))
    order = list(zs)
    out = []
    keys = {k if next((i for i in k if i), 0) >= 0 else tuple(-i for i in k) for k in acc}
    for k in sorted(keys):
        neg = tuple(-i for i in k)
        A = sp.Add(*acc.get(k, []))
        if not any(k):
            out.append(sp.expand(A))
            continue
        B = sp.Add(*acc.get(neg, []))
        angle = sp.Add(*[sp.Rational(i, zs[w][1]) * zs[w][0] for i, w in zip(k, order) if i])
        out.append(sp.expand(A + B) * sp.cos(angle) + sp.expand(sp.I * (A - B)) * sp.sin(angle))
    result = sp.Add(*out)
    return None if result.has(sp.I) else result


def _gmul(a: tuple, b: tuple) -> tuple:
    """Product of Gaussian rationals (re, im)."""
    return (a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0])


def _laurent_mul(p: dict, q: dict) -> dict:
    """Product of Laurent polynomials {exponents: Gaussian rational}."""
    out: dict = {}
    for k1, c1 in p.items():
        for k2, c2 in q.items():
            k = tuple(i + j for i, j in zip(k1, k2))
            c = _gmul(c1, c2)
            old = out.get(k)
            out[k] = c if old is None else (old[0] + c[0], old[1] + c[1])
    return {k: c for k, c in out.items() if c[0] or c[1]}


def _fourier_rational(c: sp.Expr) -> sp.Expr | None:
    """:func:`_fourier_form` by exact arithmetic on Laurent polynomials, for rational coefficients.

    c is read as a polynomial over QQ in its sines, cosines and other symbols; each
    sine and cosine is a two-term Laurent polynomial in the z_x, with Gaussian
    rational coefficients, and products are multiplied out in Python (no sympy
    expansion with i).  None if c is not such a polynomial (the general path applies).
    """
    trig = c.atoms(*_TRIG)
    found = _angle_forms(trig) if trig else None
    if found is None:
        return None
    forms, angles, scale = found
    atoms = sorted(trig, key=sp.default_sort_key)
    others = sorted(c.free_symbols - set().union(*[f.free_symbols for f in atoms]), key=str)
    try:
        poly = sp.Poly(c, *atoms, *others)
    except (sp.PolynomialError, sp.GeneratorsError):
        return None
    if poly.get_domain() not in (sp.ZZ, sp.QQ):
        return None
    half = Fraction(1, 2)
    base = {}
    for f in atoms:
        k = tuple(int(forms[f].get(x, 0) * scale[x]) for x in angles)
        nk = tuple(-i for i in k)
        # cos a = (Z + 1/Z)/2, sin a = (Z − 1/Z)/(2i) = −(i/2) Z + (i/2)/Z
        base[f] = {k: (half, 0), nk: (half, 0)} if isinstance(f, sp.cos) else {k: (0, -half), nk: (0, half)}
    powers: dict = {}

    def power(f, n):
        hit = powers.get((f, n))
        if hit is None:
            hit = base[f] if n == 1 else _laurent_mul(power(f, n - 1), base[f])
            powers[(f, n)] = hit
        return hit

    zero = tuple(0 for _ in angles)
    acc: dict = {}  # frequency -> {monomial in the other symbols: Gaussian rational}
    na = len(atoms)
    for monom, coeff in poly.terms():
        q = Fraction(int(coeff.numerator), int(coeff.denominator)) if poly.get_domain() == sp.QQ \
            else Fraction(int(coeff))
        d = {zero: (q, 0)}
        for f, e in zip(atoms, monom[:na]):
            if e:
                d = _laurent_mul(d, power(f, e))
        rest = monom[na:]
        for k, g in d.items():
            slot = acc.setdefault(k, {})
            old = slot.get(rest)
            slot[rest] = g if old is None else (old[0] + g[0], old[1] + g[1])
    out = []
    keys = {k if next((i for i in k if i), 0) >= 0 else tuple(-i for i in k) for k in acc}

    def monomial(rest):
        return sp.Mul(*[g**e for g, e in zip(others, rest) if e])

    for k in sorted(keys):
        pos, neg = acc.get(k, {}), acc.get(tuple(-i for i in k), {})
        if not any(k):
            for rest, g in pos.items():
                if g[1]:
                    return None
                if g[0]:
                    out.append(sp.Rational(g[0].numerator, g[0].denominator) * monomial(rest))
            continue
        angle = sp.Add(*[sp.Rational(i, scale[x]) * x for i, x in zip(k, angles) if i])
        for rest in set(pos) | set(neg):
            a, b = pos.get(rest, (0, 0)), neg.get(rest, (0, 0))
            cs = (a[0] + b[0], a[1] + b[1])           # cos coefficient c_k + c_{-k}
            sn = (-(a[1] - b[1]), a[0] - b[0])          # sin coefficient i (c_k − c_{-k})
            if cs[1] or sn[1]:
                return None  # not real
            m = monomial(rest)
            if cs[0]:
                out.append(sp.Rational(cs[0].numerator, cs[0].denominator) * m * sp.cos(angle))
            if sn[0]:
                out.append(sp.Rational(sn[0].numerator, sn[0].denominator) * m * sp.sin(angle))
    return sp.Add(*out)


def _reduce_powers(e: sp.Expr, f=sp.sin) -> sp.Expr:
    """fⁿx → f^(n mod 2)x (1 − g²x)^⌊n/2⌋ for f, g = sin, cos or cos, sin: Pythagoras as a rewriting rule."""
    g = sp.cos if f is sp.sin else sp.sin

    def hit(p):
        return p.is_Pow and isinstance(p.base, f) and p.exp.is_Integer and p.exp > 1

    def rewrite(p):
        n = int(p.exp)
        return p.base ** (n % 2) * (1 - g(p.base.args[0]) ** 2) ** (n // 2)

    return sp.expand(e.replace(hit, rewrite)) if e.has(f) else e


def _plain_form(c: sp.Expr, f=sp.sin) -> sp.Expr:
    """A normal form of a polynomial in sines and cosines of single angles: sin²x = 1 − cos²x.

    Multiple angles are expanded (sin 2φ = 2 sin φ cos φ), products multiplied out and
    every sinⁿx reduced to sin^(n mod 2) x (1 − cos²x)^⌊n/2⌋ (``f=sp.cos``: the other
    way round), so that equal polynomials have equal forms (each sine appears at most
    linearly).  Linear in the size of the expanded polynomial, where sympy.simplify can
    take seconds on one coefficient.
    """
    return _reduce_powers(sp.expand(sp.expand_trig(c)), f)


def _normal_form(c: sp.Expr, f=sp.sin) -> sp.Expr:
    """The Fourier form (sums of angles) or the plain form (single angles) of a trigonometric polynomial."""
    if _compound_trig(c):
        out = _fourier_form(c)
        if out is not None:
            return out
        return sp.expand(TR8(c))
    return _plain_form(c, f)


def _simplify_coefficient(c: sp.Expr) -> sp.Expr:
    """One coefficient (a function of q) of a polynomial in the velocities, simplified.

    A small one whose angles are single (the paper's) goes to sympy.simplify, as it
    always did; should that write a product as a sum of different angles that is
    no shorter (−sin θ sin φ cos φ as ¼(cos(2φ + θ) − cos(2φ − θ))), the sums are
    expanded again (−sin 2φ sin θ / 2), so that such sums do not spread from there
    into every later expression.  A coefficient with sums of angles, or a large one,
    gets a normal form instead (:func:`_normal_form`; for single angles the shorter
    of the two reductions sin² → 1 − cos², cos² → 1 − sin²), kept if it is not much
    larger than the coefficient.
    """
    if c.is_number or c.is_Symbol:
        return c
    if not c.has(*_TRIG):
        return sp.factor_terms(sp.cancel(c))
    compound = _compound_trig(c)
    size = node_count(c, COEFFICIENT_NODES)
    if not compound and size <= COEFFICIENT_NODES:
        out = sp.simplify(c)
        if _compound_trig(out):
            plain = [e for e in (sp.expand(TR10(out)), sp.factor_terms(c)) if not _compound_trig(e)]
            best = min(plain, key=sp.count_ops)
            if sp.count_ops(best) <= sp.count_ops(out):
                out = best
        return out
    out = _normal_form(c)
    if not compound:  # either reduction is canonical, and so is the shorter of the two
        other = _normal_form(c, sp.cos)
        if node_count(other) < node_count(out):
            out = other
    if node_count(out, 2 * node_count(c) + 50) > 2 * node_count(c) + 50:
        return sp.factor_terms(c)
    return out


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
    and reaches sin² + cos² = 1 reliably.  A coefficient whose trigonometric
    arguments are sums of different angles (a chain of links: the Fourier normal
    form, products turned into sums), or a large one (sin²x = 1 − cos²x), is put
    in a normal form instead of calling ``sympy.simplify`` on it; multiples of
    one angle (sin 2φ) count as single angles.  A fraction with sines and cosines
    in its denominator is first cancelled in normal form, which finds common
    factors modulo sin² + cos² = 1.  Correctness never depends on how far an
    expression is simplified: every comparison in the book simplifies a
    difference, and :func:`identically_zero` proves zeros.

    Examples
    --------
    >>> import sympy as sp
    >>> a, b, u = sp.symbols("a b u")
    >>> simplify_expr(u**2 * (sp.sin(a)**2 + sp.cos(a)**2))
    u**2
    >>> simplify_expr(u * (sp.sin(a) * sp.sin(a + b) + sp.cos(a) * sp.cos(a + b)))
    u*cos(b)
    """
    expr = sp.sympify(expr)
    if expr.is_number or expr.is_Symbol:
        return expr
    # Symbols that occur outside every function call are polynomial generators.
    inside = set().union(*[f.free_symbols for f in expr.atoms(sp.Function)]) if expr.atoms(sp.Function) else set()
    gens = sorted((s for s in expr.free_symbols if s not in inside), key=str)
    if not _has_denominator(expr) and (_compound_trig(expr) or node_count(expr, GROWTH_NODES) > GROWTH_NODES):
        # A large polynomial, or a chain's (sums of angles): coefficient by coefficient,
        # without the rational normalisation (cancel, factor_terms) that costs most of the time.
        try:
            return _simplify_polynomial(expr, gens)
        except sp.PolynomialError:
            pass
    num, den = sp.fraction(sp.cancel(sp.together(expr)))
    try:
        return _simplify_fraction(num, den, gens, reduce=True)
    except sp.PolynomialError:
        return sp.simplify(expr)


def _simplify_fraction(num: sp.Expr, den: sp.Expr, gens: list, reduce: bool) -> sp.Expr:
    """num/den simplified coefficient by coefficient; with ``reduce``, common trigonometric factors cancelled first.

    ``cancel`` treats sin θ and cos θ as independent, so it misses a common factor that
    is one only modulo sin² + cos² = 1 (−2 sin²θ / (cos 2θ − 1) is 1).  Numerator and
    denominator in normal form (:func:`_normal_form`) do not: there such factors are
    common polynomial factors, which cancel finds exactly.  Where it finds one, the
    reduced fraction (much smaller: the front-drive car's Φ) is what gets simplified;
    elsewhere (the paper's examples) nothing changes.
    """
    if reduce and den.has(*_TRIG) and not (num.has(*_TRIG[2:]) or den.has(*_TRIG[2:])):  # sines and cosines only
        best = None
        # Either reduction (sin² → 1 − cos² or cos² → 1 − sin²) keeps some factors intact:
        # −sin 2θ / (2 sin²θ) = −cos θ / sin θ needs the second, cos²θ / (1 − sin²θ) the first.
        for f in (sp.sin, sp.cos):
            N, D = (_normal_form(e, f) if e.has(*_TRIG) else e for e in (num, den))
            if N == 0:
                return sp.S.Zero
            if sp.gcd(N, D).has(*_TRIG):  # a common trigonometric factor: simplify the reduced fraction
                num2, den2 = sp.fraction(sp.cancel(N / D))
                alt = _simplify_fraction(num2, den2, gens, reduce=False)
                if best is None or node_count(alt) < node_count(best):
                    best = alt
            if _compound_trig(D):
                break  # the Fourier form does not depend on f
        if best is not None:
            return best
    n, d = _simplify_polynomial(num, gens), _simplify_polynomial(den, gens)
    out = sp.factor_terms(n) / sp.factor_terms(d)
    return sp.factor_terms(sp.cancel(out)) if not out.has(*_TRIG) else out


def _numerically_nonzero(expr: sp.Expr, samples: int = 2, seed: int = 7) -> bool:
    """True if expr is clearly nonzero at a random point (double precision, far above rounding)."""
    syms = sorted(expr.free_symbols, key=str)
    rng = random.Random(seed)
    terms = sp.Add.make_args(expr)
    for _ in range(samples):
        point = _numeric_point(syms, rng)
        memo: dict = {}
        try:
            vals = [_evaluate(t, point, memo) for t in terms]
        except (TypeError, ValueError, ZeroDivisionError, OverflowError, RecursionError, KeyError):
            continue
        total, scale = sum(vals), sum(abs(v) for v in vals)
        if not (cmath.isfinite(total) and np.isfinite(scale)):
            continue
        if abs(total) > 1e-8 * (1 + scale):
            return True
    return False


def identically_zero(expr, simplify: Simplifier | None = simplify_expr) -> bool:
    """True only if ``expr`` is proved to vanish identically; False if it is not (or not proved).

    A value far from zero at a random point (in double precision) refutes at once.
    The proof writes every sine and cosine of a linear form in the symbols through
    z_x = exp(i x / d_x) (:func:`_exponential_form`): the z_x are algebraically
    independent, so expr vanishes identically iff the numerator of its exponential
    form, brought over one denominator and expanded, is the zero polynomial (other
    functions are treated as independent unknowns, which can only make the test
    stricter).  Only where that form does not apply (tan, angles that are not linear
    forms) is ``simplify`` (and then sympy.simplify) asked for a literal 0.

    Examples
    --------
    >>> import sympy as sp
    >>> a, b = sp.symbols("a b")
    >>> identically_zero(sp.cos(2*a - b) + sp.cos(2*a + b) - 2*sp.cos(2*a)*sp.cos(b))
    True
    >>> identically_zero(sp.sin(a)**2 - sp.cos(a)**2)
    False
    """
    expr = sp.sympify(expr)
    if expr == 0:
        return True
    if expr.is_number:
        return sp.simplify(expr) == 0
    if _numerically_nonzero(expr):
        return False
    ef = _exponential_form(expr)
    if ef is not None and not expr.has(sp.tan, sp.cot, sp.sec, sp.csc):
        num = sp.expand(sp.fraction(sp.together(ef[0]))[0])
        if num == 0:
            return True
        exact = not (num.atoms(sp.Function) or num.atoms(sp.Float)
                     or any(not p.exp.is_Integer for p in num.atoms(sp.Pow)))
        if exact:
            return False  # a nonzero polynomial in the z_x and symbols, with exact coefficients: nonzero
    if simplify is not None and simplify(expr) == 0:
        return True
    return sp.simplify(expr) == 0


def _canonical_rational(expr: sp.Expr) -> sp.Expr:
    """A function-free expression in canonical form: expanded, or num/den cancelled."""
    expanded = sp.expand(expr)
    if not _has_denominator(expanded):
        return expanded  # a polynomial: the expanded form is canonical
    num, den = sp.fraction(sp.cancel(expr))
    return sp.expand(num) / sp.factor(den)


#: A function-free polynomial larger than this is expanded rather than simplified (see tidy);
#: the paper's reach 16 nodes.
RATIONAL_NODES = 60
#: A simplified form with more nodes than this and than its input is discarded (see tidy).
GROWTH_NODES = 400
#: Expressions with trigonometric functions of sums of angles (chains of links; none in
#: the paper) are simplified only up to this size: their normal forms grow quickly.
COMPOUND_NODES = 200


def tidy(expr, simplify: Simplifier | None = simplify_expr, *, limit: int = SIMPLIFY_NODES,
         expand_limit: int = EXPAND_NODES, canonical: bool = False) -> sp.Expr:
    """Simplify an expression as far as its size and kind make affordable.

    * Numbers and symbols are returned as they are.
    * A function-free expression goes to ``simplify`` like any other, or with
      ``canonical=True`` (or if it is a polynomial of more than
      :data:`RATIONAL_NODES` nodes) is expanded (a polynomial) or cancelled (a
      rational function) up to ``expand_limit`` nodes: exact, canonical and fast.
    * An expression with functions of at most ``limit`` nodes (at most
      :data:`COMPOUND_NODES` if some trigonometric argument is a sum of angles) goes
      to ``simplify`` (by default :func:`simplify_expr`); its result is kept unless
      it is larger than both the input and :data:`GROWTH_NODES` nodes.
    * Anything larger is returned unchanged: expanding or simplifying it would
      cost more than it saves, and shared subexpressions stay shared.
    * These size limits are those of :func:`simplify_expr`, whose cost grows
      faster than the expression.  Any other ``simplify`` (a basis' own, such as
      the bicycle's, which must cancel cos²ψ + sin²ψ wherever it occurs) is
      applied to every expression with functions, whatever its size.

    The paper's examples lie well below both thresholds, so their equations keep
    the exact simplified forms the book prints.

    Examples
    --------
    >>> import sympy as sp
    >>> x, y = sp.symbols("x y")
    >>> tidy((x + y)**2 - y**2)
    x*(x + 2*y)
    >>> tidy((x + y)**2 - y**2, canonical=True)
    x**2 + 2*x*y
    >>> big = sp.Mul(*[x + k for k in range(12)])      # 12 linear factors
    >>> tidy(big, canonical=True, expand_limit=20) == big   # left alone: too large to expand
    True
    """
    expr = sp.sympify(expr)
    if expr.is_number or expr.is_Symbol:
        return expr
    size, functions, compound = _survey(expr, limit, expand_limit)
    if not functions and (canonical or (size > RATIONAL_NODES and not _has_denominator(expr))):
        # Rational: canonical by expansion.  A polynomial beyond RATIONAL_NODES gets that even
        # without ``canonical``: simplify_expr's cancellation over many generators is slow.
        return _canonical_rational(expr) if size <= expand_limit else expr
    if simplify is None:
        return expr
    if simplify is not simplify_expr:
        # A simplifier of the caller's own (the bicycle's: only cos²ψ + sin²ψ = 1) is part of
        # the model: it is applied whatever the size, and its result kept.
        return simplify(expr)
    if compound:
        limit = min(limit, COMPOUND_NODES)
    if size > limit:
        return expr
    out = simplify(expr)
    # Simplifiers expand; a simplified form much larger than the input is no simplification.
    if node_count(out, GROWTH_NODES) > GROWTH_NODES and node_count(out) > node_count(expr):
        return expr
    return out


class Substitution:
    """Simultaneous substitution of symbols (as ``xreplace``), memoised over shared subexpressions.

    ``xreplace`` walks a shared subexpression once per occurrence; here every
    distinct node is rebuilt once per Substitution, across all the expressions it
    is applied to, so shared subexpressions stay shared.
    """

    def __init__(self, mapping: Mapping):
        self.mapping = {k: sp.sympify(v) for k, v in mapping.items()}
        self.memo: dict = {}

    def __call__(self, expr):
        if isinstance(expr, sp.MatrixBase):
            return expr.applyfunc(self)
        expr = sp.sympify(expr)
        if not self.mapping:
            return expr
        return self._walk(expr)

    def _walk(self, e):
        hit = self.memo.get(e)
        if hit is not None:
            return hit
        out = self.mapping.get(e)
        if out is None:
            if not e.args:
                out = e
            else:
                args = tuple(self._walk(a) for a in e.args)
                out = e.func(*args) if any(x is not y for x, y in zip(args, e.args)) else e
        self.memo[e] = out
        return out


def replace(expr, mapping: Mapping):
    """``expr.xreplace(mapping)`` for symbols, memoised (see :class:`Substitution`)."""
    return Substitution(mapping)(expr)


class Derivatives:
    """Partial and total time derivatives of expressions, memoised over shared subexpressions.

    ``rates`` maps each symbol to its time derivative (symbols not in it are
    constant): for the optimal-control theorems q ↦ Φ_S u^S, u ↦ a, a ↦ ȷ.
    :meth:`dt` is the total derivative d/dt = Σ_x rate(x) ∂/∂x.

    Each node is differentiated once with the chain rule, each distinct
    subexpression once (memoised): d/dt cos(q₁ + q₂) is −sin(q₁ + q₂)·(u₁ + u₂)
    with both factors shared, instead of one term per coordinate as in
    Σ_x rate(x)·sympy.diff(e, x).  The cost is linear in the number of distinct
    subexpressions and the result shares them, so common subexpressions stay
    shared.  (On the paper's examples the simplified results are identical to
    those of sympy.diff.)

    Examples
    --------
    >>> import sympy as sp
    >>> q, u, a = sp.symbols("q u a")
    >>> D = Derivatives({q: u, u: a})
    >>> D.dt(sp.sin(q) * u)
    a*sin(q) + u**2*cos(q)
    >>> D.partial(sp.sin(q) * u, q)
    u*cos(q)
    """

    def __init__(self, rates: Mapping):
        self.rates = {k: sp.sympify(v) for k, v in rates.items() if v != 0}
        self._dt: dict = {}
        self._pd: dict = {}
        self._fs: dict = {}

    def free_symbols(self, e) -> frozenset:
        """e.free_symbols, memoised over shared subexpressions (sympy walks them once per occurrence)."""
        hit = self._fs.get(e)
        if hit is None:
            if e.is_Symbol:
                hit = frozenset((e,))
            elif not e.args:
                hit = frozenset()
            else:
                hit = frozenset().union(*[self.free_symbols(a) for a in e.args])
            self._fs[e] = hit
        return hit

    # -- total derivative
    def dt(self, expr) -> sp.Expr:
        """d/dt of ``expr`` along the rates."""
        return self._total(sp.sympify(expr))

    def _total(self, e):
        hit = self._dt.get(e)
        if hit is not None:
            return hit
        if e.is_Symbol:
            out = self.rates.get(e, sp.S.Zero)
        elif e.is_number or not (self.free_symbols(e) & self.rates.keys()):
            out = sp.S.Zero
        else:
            out = self._chain(e, self._total)
        self._dt[e] = out
        return out

    # -- partial derivative
    def partial(self, expr, x: sp.Symbol) -> sp.Expr:
        """∂expr/∂x."""
        return self._partial(sp.sympify(expr), x)

    def _partial(self, e, x):
        key = (e, x)
        hit = self._pd.get(key)
        if hit is not None:
            return hit
        if e.is_Symbol:
            out = sp.S.One if e == x else sp.S.Zero
        elif e.is_number or x not in self.free_symbols(e):
            out = sp.S.Zero
        else:
            out = self._chain(e, lambda s: self._partial(s, x), x)
        self._pd[key] = out
        return out

    @staticmethod
    def _chain(e, d, x=None):
        """The derivative of one node, given the derivation ``d`` of its arguments."""
        if e.is_Add:
            return sp.Add(*[d(a) for a in e.args])
        if e.is_Mul:
            terms = []
            for i, a in enumerate(e.args):
                da = d(a)
                if da != 0:
                    terms.append(sp.Mul(*(e.args[:i] + (da,) + e.args[i + 1:])))
            return sp.Add(*terms)
        if e.is_Pow:
            base, ex = e.args
            db = d(base)
            if ex.is_number:
                return ex * base ** (ex - 1) * db if db != 0 else sp.S.Zero
            return e * (d(ex) * sp.log(base) + ex * db / base)
        if isinstance(e, sp.Function):
            return sp.Add(*[e.fdiff(i + 1) * da for i, a in enumerate(e.args) if (da := d(a)) != 0])
        # Anything else (Piecewise, Derivative, ...): sympy knows how.
        if x is not None:
            return sp.diff(e, x)
        raise TypeError(f"cannot take the time derivative of {type(e).__name__} nodes")


def _numeric_point(symbols, rng) -> dict:
    return {s: rng.uniform(0.3, 1.3) for s in symbols}


_CMATH = {sp.sin: cmath.sin, sp.cos: cmath.cos, sp.tan: cmath.tan, sp.exp: cmath.exp, sp.log: cmath.log,
          sp.sinh: cmath.sinh, sp.cosh: cmath.cosh, sp.tanh: cmath.tanh, sp.asin: cmath.asin,
          sp.acos: cmath.acos, sp.atan: cmath.atan}


def _evaluate(e, point: Mapping, memo: dict) -> complex:
    """The value of e at a point, in complex double precision, each distinct subexpression once."""
    hit = memo.get(e)
    if hit is not None:
        return hit
    if e.is_Symbol:
        out = complex(point[e])
    elif e.is_number:
        out = complex(e)
    elif e.is_Add:
        out = sum(_evaluate(a, point, memo) for a in e.args)
    elif e.is_Mul:
        out = 1
        for a in e.args:
            out *= _evaluate(a, point, memo)
    elif e.is_Pow:
        out = _evaluate(e.args[0], point, memo) ** _evaluate(e.args[1], point, memo)
    elif type(e) in _CMATH:
        out = _CMATH[type(e)](_evaluate(e.args[0], point, memo))
    else:
        out = complex(e.xreplace({s: sp.Float(v) for s, v in point.items()}).evalf())
    memo[e] = out
    return out


def _float_matrix(M: sp.MatrixBase, point: Mapping) -> np.ndarray | None:
    """M at a point as a float array (None if an entry does not evaluate to a finite real)."""
    out = np.zeros(M.shape)
    memo: dict = {}
    for (i, j), e in M.todok().items():
        try:
            v = _evaluate(sp.sympify(e), point, memo)
        except (TypeError, ValueError, ZeroDivisionError, OverflowError, RecursionError, KeyError):
            return None
        if not np.isfinite(v) or abs(v.imag) > 1e-9 * (1 + abs(v.real)):
            return None
        out[i, j] = v.real
    return out


def identically_singular(M: sp.MatrixBase, samples: int = 3, seed: int = 0) -> bool:
    """True if det M vanishes identically, judged at random points before any symbolic work.

    A determinant that is nonzero at one random point is not identically zero, so the
    expensive symbolic determinant is only needed when every sample is (numerically) zero.
    A diagonal or triangular M is singular exactly when a diagonal entry is.  A large
    matrix (more than :data:`SMALL_BASIS` rows) is sampled in double precision (its
    rank from the singular values) and, if singular at every sample, declared
    singular without a symbolic determinant.
    """
    M = sp.Matrix(M)
    k = M.shape[0]
    if k > 1 and (M.is_upper or M.is_lower):
        return any(identically_singular(sp.Matrix([[M[i, i]]]), samples, seed) for i in range(k))
    syms = sorted(M.free_symbols, key=str)
    if not syms:
        if k > SMALL_BASIS:
            A = _float_matrix(M, {})
            if A is not None and np.linalg.matrix_rank(A) == k:
                return False
        return sp.simplify(M.det()) == 0
    rng = random.Random(seed)
    if k > SMALL_BASIS:
        for _ in range(samples):
            A = _float_matrix(M, _numeric_point(syms, rng))
            if A is not None and np.linalg.matrix_rank(A) == k:
                return False
        return True
    for _ in range(samples):
        point = {s: sp.Float(v, 30) for s, v in _numeric_point(syms, rng).items()}
        try:
            val = complex(M.subs(point).evalf(30).det())
        except (TypeError, ValueError, ZeroDivisionError, RecursionError):
            continue
        if abs(val) > 1e-12:
            return False
    return simplify_expr(M.det()) == 0


def _simplify_matrix(M: sp.MatrixBase, simplify: Simplifier) -> sp.Matrix:
    return sp.Matrix(M.shape[0], M.shape[1], [simplify(e) for e in M])


def _rows(M: sp.MatrixBase) -> dict:
    """The nonzero entries of M row by row: {i: {j: M[i, j]}}."""
    out: dict = {}
    for (i, j), e in M.todok().items():
        if e != 0:
            out.setdefault(i, {})[j] = e
    return out


class _BlockTriangular:
    """Ψ permuted to block upper-triangular form, found from its nonzero pattern alone.

    A maximum bipartite matching of rows to columns puts nonzeros on the diagonal
    (no perfect matching: Ψ is singular for every q); the strongly connected
    components of the resulting directed graph are the diagonal blocks
    (Dulmage–Mendelsohn).  det Ψ is then ± the product of the blocks'
    determinants, and Ψ⁻¹ follows by block back substitution, touching only
    nonzeros: O(n²) at worst for sparse Ψ instead of a dense symbolic inverse.
    """

    def __init__(self, M: sp.Matrix):
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import connected_components, maximum_bipartite_matching

        n = M.shape[0]
        self.n = n
        self.rows = _rows(M)
        ij = [(i, j) for i, r in self.rows.items() for j in r]
        pattern = csr_matrix((np.ones(len(ij)), ([i for i, _ in ij], [j for _, j in ij])), shape=(n, n))
        match = maximum_bipartite_matching(pattern, perm_type="column")  # row i ↦ column match[i]
        if (match < 0).any():
            raise SingularError(
                "Psi is singular for every q: its nonzero pattern admits no perfect matching of rows to "
                "columns (some set of rows has nonzeros in fewer columns than rows)"
            )
        self.col_of = [int(c) for c in match]
        row_of = {c: i for i, c in enumerate(self.col_of)}
        src = [i for i, j in ij if row_of[j] != i]
        dst = [row_of[j] for i, j in ij if row_of[j] != i]
        graph = csr_matrix((np.ones(len(src)), (src, dst)), shape=(n, n))
        ncomp, label = connected_components(graph, directed=True, connection="strong")
        members: list[list[int]] = [[] for _ in range(ncomp)]
        for i, c in enumerate(label):
            members[c].append(i)
        succ = [set() for _ in range(ncomp)]
        for a, b in zip(src, dst):
            if label[a] != label[b]:
                succ[label[a]].add(int(label[b]))
        # Blocks sinks first: a block's rows involve only its own and later-solved unknowns.
        order, state = [], [0] * ncomp
        for root in range(ncomp):
            stack = [(root, iter(succ[root]))]
            if state[root]:
                continue
            state[root] = 1
            while stack:
                node, it = stack[-1]
                nxt = next(it, None)
                if nxt is None:
                    stack.pop()
                    order.append(node)
                elif not state[nxt]:
                    state[nxt] = 1
                    stack.append((nxt, iter(succ[nxt])))
        self.blocks = [sorted(members[c]) for c in order]  # each a list of rows, sinks first

    def block_matrix(self, rows: list[int]) -> sp.Matrix:
        cols = [self.col_of[i] for i in rows]
        return sp.Matrix(len(rows), len(cols), lambda a, b: self.rows.get(rows[a], {}).get(cols[b], 0))

    def sign(self) -> int:
        """The sign of the column permutation that puts the matched entries on the diagonal."""
        perm, seen, sign = self.col_of, [False] * self.n, 1
        for i in range(self.n):
            length, j = 0, i
            while not seen[j]:
                seen[j] = True
                j = perm[j]
                length += 1
            if length and length % 2 == 0:
                sign = -sign
        return sign

    def inverse_rows(self, block_inverse: Callable, simplify: Simplifier) -> dict:
        """Ψ⁻¹ as {column index of Ψ (= row of Φ): {j: Φ[row, j]}}, nonzeros only."""
        X: dict = {}
        for rows in self.blocks:
            cols = [self.col_of[i] for i in rows]
            inside = set(cols)
            # R_i = e_i − Σ_{col outside the block} Ψ[i, col] X[col]  for the block's rows i
            R = []
            for i in rows:
                acc: dict = {i: [sp.S.One]}
                for col, e in self.rows.get(i, {}).items():
                    if col in inside:
                        continue
                    for j, v in X.get(col, {}).items():
                        acc.setdefault(j, []).append(-e * v)
                R.append(acc)
            Binv = block_inverse(rows)
            for a, col in enumerate(cols):
                out: dict = {}
                for b, acc in enumerate(R):
                    w = Binv[a, b]
                    if w == 0:
                        continue
                    for j, terms in acc.items():
                        out.setdefault(j, []).extend(w * t for t in terms)
                entries = {j: simplify(sp.Add(*terms)) for j, terms in out.items()}
                X[col] = {j: v for j, v in entries.items() if v != 0}
        return X


def _dot_name(sym: sp.Symbol, mark: str = "dot") -> str:
    """'x' -> 'xdot', 'q_1' -> 'qdot_1', so that sympy typesets \\dot{q}_{1} (``mark="ddot"``: \\ddot)."""
    base, sups, subs = split_super_sub(sym.name)
    name = base + mark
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


def _hamel_nonzero(psi_rows: dict, phi_rows: dict, q: Sequence[sp.Symbol], simplify: Simplifier) -> dict:
    """The nonzero γ^s_{pr} as {(s, p, r): value}, looping over nonzeros only.

    With W^s_{ij} = ∂Ψ^s_i/∂q^j − ∂Ψ^s_j/∂q^i, γ^s_{pr} = Σ_{i<j} W^s_{ij}(Φ^i_pΦ^j_r − Φ^j_pΦ^i_r).
    Only entries of Ψ that depend on q contribute to W, and only nonzero Φ^i_p, Φ^j_r
    to the sum: for sparse Ψ the work is proportional to the nonzeros met, not to n³.
    """
    index = {c: j for j, c in enumerate(q)}
    out: dict = {}
    for s, row in psi_rows.items():
        W: dict = {}
        for i, e in row.items():
            for c in e.free_symbols & index.keys():
                j = index[c]
                d = sp.diff(e, c)  # ∂Ψ^s_i/∂q^j enters W_ij with + and W_ji with −
                if d != 0:
                    a, b, sgn = (i, j, 1) if i < j else (j, i, -1)
                    if a != b:
                        W.setdefault((a, b), []).append(sgn * d)
        acc: dict = {}
        for (i, j), parts in W.items():
            w = sp.Add(*parts)
            for p_, fp in phi_rows.get(i, {}).items():
                for r_, fr in phi_rows.get(j, {}).items():
                    if p_ != r_:
                        acc.setdefault((p_, r_), []).append(w * fp * fr)
                        acc.setdefault((r_, p_), []).append(-w * fp * fr)
        for (p_, r_), terms in acc.items():
            if p_ < r_:  # γ is antisymmetric in (p, r): simplify one of each pair
                v = simplify(sp.Add(*terms))
                if v != 0:
                    out[(s, p_, r_)] = v
                    out[(s, r_, p_)] = -v
    return out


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
        Shape (n, n, n) with ``gamma[s, p, r]`` = γ^s_{pr} (0-based indices); for
        n > :data:`SMALL_BASIS` a sparse array (``ImmutableSparseNDimArray``) that
        stores the nonzero coefficients only, computed by looping over the
        nonzeros of Ψ and Φ.
    """
    q = _check_coordinates(coordinates)
    n = len(q)
    Psi = _as_square_matrix(Psi, n)
    simplify = simplify or (lambda e: e)
    if n > SMALL_BASIS:
        Phi = QuasiBasis(q, Psi, 0, simplify=simplify).Phi if Phi is None else sp.Matrix(Phi)
        return sp.ImmutableSparseNDimArray(_hamel_nonzero(_rows(Psi), _rows(Phi), q, simplify), (n, n, n))
    Phi = Psi.inv() if Phi is None else sp.Matrix(Phi)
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
    det_Psi : sympy.Expr
        det Ψ, simplified.

    Notes
    -----
    Up to n = :data:`SMALL_BASIS` (every example of the paper) Φ = Ψ⁻¹ and det Ψ
    are computed densely and simplified entry by entry, and γ is a dense array.
    A larger Ψ is permuted to block-triangular form from its nonzero pattern
    (:class:`_BlockTriangular`): det Ψ is ± the product of the diagonal blocks'
    determinants, each tested for vanishing identically (symbolically for small
    blocks, at random points in double precision for large ones), Φ follows by
    sparse block back substitution, and γ is stored sparse (its nonzeros only,
    :attr:`gamma_nonzero`).  The work then grows with the nonzeros met, about n²
    for a dense row or column, instead of n³ (or worse) symbolically.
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

        self._structure = None
        self._block_dets = None
        if Phi is not None:
            Phi = _as_square_matrix(Phi, n)
            # A proof, entry by entry (identically_zero): a given Φ is never accepted on trust.
            residue = self.Psi * Phi - sp.eye(n)
            bad = [(i, j) for (i, j), e in residue.todok().items() if not identically_zero(e, simplify)]
            if bad:
                raise SingularError("the given Phi is not the inverse of Psi: Psi·Phi − 1 is not identically 0 "
                                    f"(entries {bad[:4]}{' …' if len(bad) > 4 else ''})")
            self.Phi = _simplify_matrix(Phi, simplify)
            self._phi_rows = _rows(self.Phi)
            self._det = None
            if point is not None:
                self.check_invertible_at(point)
        elif n <= SMALL_BASIS:
            det = simplify(self.Psi.det())
            if det == 0:
                raise SingularError("Psi is singular: det(Psi) simplifies to 0, so no inverse Phi exists")
            self._det = det
            if point is not None:
                self.check_invertible_at(point)
            self.Phi = _simplify_matrix(self.Psi.inv(), simplify)
            self._phi_rows = _rows(self.Phi)
        else:
            self._init_large(simplify, point)
        self._psi_rows = _rows(self.Psi)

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
        >>> import numpy as np
        >>> u(np.zeros((3, 5)), np.ones((3, 5))).shape   # along a solution
        (3, 1, 5)
        """
        values = dict(values or {})
        missing = [p for p in self.parameters if p not in values]
        if missing:
            raise SymbolError(f"numeric() needs numbers for the parameters {sorted(map(str, missing))}")
        e = expr.subs(values) if hasattr(expr, "subs") else sp.sympify(expr).subs(values)
        groups = [list(g) for g in args]
        if not isinstance(e, sp.MatrixBase):
            return sp.lambdify(groups, e, modules="numpy")
        # Entry by entry, so that constant entries broadcast against the
        # arguments: at points along a solution (args of shape (n, k)) the
        # result has shape (rows, cols, k), even where every entry is constant.
        shape, flat = e.shape, sp.lambdify(groups, list(e), modules="numpy")

        def matrix(*values):
            out = flat(*values)
            inputs = [np.shape(a) for group in values for a in group]
            common = np.broadcast_shapes(*inputs, *(np.shape(v) for v in out))
            return np.array([np.broadcast_to(v, common) for v in out]).reshape(shape + common)

        return matrix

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

    def _init_large(self, simplify: Simplifier, point: Mapping | None) -> None:
        """Φ and det Ψ through the block-triangular structure of Ψ (n > SMALL_BASIS)."""
        structure = _BlockTriangular(self.Psi)
        inverses, dets = {}, []
        for k, rows in enumerate(structure.blocks):
            B = structure.block_matrix(rows)
            if B.shape == (1, 1):
                d = tidy(B[0, 0], simplify)
                if d == 0:
                    raise SingularError(f"Psi is singular: its entry {B[0, 0]} on a diagonal block simplifies to 0")
                inverses[k] = sp.Matrix([[1 / d]])
            else:
                if identically_singular(B):
                    raise SingularError(
                        f"Psi is singular: its diagonal block on rows {rows} has a determinant that vanishes "
                        "identically"
                    )
                d = tidy(B.det(), simplify) if B.shape[0] <= SMALL_BASIS else None
                inverses[k] = B.inv() if B.shape[0] <= SMALL_BASIS else B.inv(method="LU")
            dets.append(d)
        self._structure = structure
        self._block_dets = dets
        self._det = None
        index = {tuple(rows): k for k, rows in enumerate(structure.blocks)}
        X = structure.inverse_rows(lambda rows: inverses[index[tuple(rows)]], lambda e: tidy(e, simplify))
        self.Phi = sp.Matrix(sp.SparseMatrix(self.n, self.n, {(i, j): v for i, r in X.items() for j, v in r.items()}))
        self._phi_rows = {i: dict(r) for i, r in X.items() if r}
        if point is not None:
            self.check_invertible_at(point)

    @property
    def det_Psi(self) -> sp.Expr:
        """det Ψ, simplified (for a large basis formed on first use: ± the blocks' determinants multiplied)."""
        if self._det is None and self._structure is None:  # Φ was given: det Ψ only on demand
            self._det = self._simplify(self.Psi.det())
        if self._det is None:
            dets = [d if d is not None else tidy(self._structure.block_matrix(rows).det(), self._simplify)
                    for d, rows in zip(self._block_dets, self._structure.blocks)]
            self._det = self._structure.sign() * sp.Mul(*dets)  # kept factored: expanding it helps nobody
        return self._det

    # ------------------------------------------------------------------ views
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
        """Hamel coefficients, ``gamma[s, p, r]`` = γ^s_{pr} (paper §2.3); sparse for large n."""
        if self.n <= SMALL_BASIS:
            return hamel_coefficients(self.Psi, self.q, Phi=self.Phi, simplify=self._simplify)
        return sp.ImmutableSparseNDimArray(dict(self.gamma_nonzero), (self.n,) * 3)  # sympy rewrites the dict

    @cached_property
    def gamma_nonzero(self) -> dict:
        """The nonzero Hamel coefficients, {(s, p, r): γ^s_{pr}} (0-based)."""
        if self.n <= SMALL_BASIS:
            g = self.gamma
            return {(s, p, r): g[s, p, r] for s in range(self.n) for p in range(self.n) for r in range(self.n)
                    if g[s, p, r] != 0}
        return _hamel_nonzero(self._psi_rows, self._phi_rows, self.q, lambda e: tidy(e, self._simplify))

    @cached_property
    def gamma_by_last(self) -> dict:
        """The nonzero γ^s_{pr} grouped by their last index: {r: [(s, p, γ^s_{pr}), ...]}."""
        out: dict = {}
        for (s, p, r), v in self.gamma_nonzero.items():
            out.setdefault(r, []).append((s, p, v))
        return out

    @cached_property
    def kinematics(self) -> sp.Matrix:
        """q̇ = Φ^i_S u^S over the free quasi-velocities only (eqs. 6, 11, 24)."""
        rows = []
        for i in range(self.n):
            row = self._phi_rows.get(i, {})
            rows.append(self.tidy(sp.Add(*[v * self.u[j] for j, v in row.items() if j >= self.m])))
        return sp.Matrix(self.n, 1, rows)

    # ------------------------------------------------------------ operations
    def check_invertible_at(self, point: Mapping) -> None:
        """Raise :class:`SingularError` if Ψ is singular at the given point."""
        missing = set(self.q) - set(point)
        if missing:
            raise SymbolError(f"point lacks values for coordinates {sorted(map(str, missing))}")
        if self._structure is not None:
            # Block by block: det Ψ vanishes at the point iff one block's determinant does.
            for rows in self._structure.blocks:
                B = self._structure.block_matrix(rows).subs(dict(point))
                val = sp.simplify(B.det())
                if val == 0:
                    raise SingularError(f"Psi is singular at the point {dict(point)}: the determinant of "
                                        f"its diagonal block on rows {rows} is 0 there")
            return
        val = sp.sympify(self.det_Psi).subs(dict(point))
        val = sp.nsimplify(val) if val.is_number else sp.simplify(val)
        if val == 0:
            raise SingularError(f"Psi is singular at the point {dict(point)}: det(Psi) = 0 there")

    def d_dtheta(self, expr) -> sp.Matrix:
        """The column (∂expr/∂θ^i)_i = (∂expr/∂q^j Φ^j_i)_i (paper §3), at fixed u."""
        expr = sp.sympify(expr)
        grad = {j: sp.diff(expr, c) for j, c in enumerate(self.q) if c in expr.free_symbols}
        return self.theta_gradient(grad)

    def theta_gradient(self, grad: Mapping) -> sp.Matrix:
        """(g_j Φ^j_i)_i for a gradient given as {j: ∂/∂q^j} (missing entries are zero)."""
        acc: dict = {}
        for j, g in grad.items():
            if g == 0:
                continue
            for i, v in self._phi_rows.get(j, {}).items():
                acc.setdefault(i, []).append(g * v)
        return sp.Matrix(self.n, 1, [sp.Add(*acc.get(i, [])) for i in range(self.n)])

    def to_quasi(self, expr):
        """Rewrite an expression in q̇ as one in u, via q̇ = Φ u."""
        qd = [sp.Add(*[v * self.u[j] for j, v in self._phi_rows.get(i, {}).items()]) for i in range(self.n)]
        return replace(expr, dict(zip(self.qdot, qd)))

    def to_ordinary(self, expr):
        """Rewrite an expression in u as one in q̇, via u = Ψ q̇ (inverse of :meth:`to_quasi`)."""
        us = [sp.Add(*[v * self.qdot[j] for j, v in self._psi_rows.get(i, {}).items()]) for i in range(self.n)]
        return replace(expr, dict(zip(self.u, us)))

    def constrain(self, expr):
        """Apply the constraints u^σ = 0 (and a^σ = ȷ^σ = 0)."""
        zero = {s: 0 for s in self.u[: self.m] + self.a[: self.m] + self.jerk[: self.m]}
        if not zero:
            return sp.sympify(expr)
        return replace(expr, zero)

    def simplify(self, expr):
        """The basis' simplifier, applied elementwise to matrices."""
        if isinstance(expr, sp.MatrixBase):
            return _simplify_matrix(expr, self._simplify)
        return self._simplify(expr)

    @property
    def own_simplifier(self) -> bool:
        """True if the basis was given a simplifier of its own (not :func:`simplify_expr`).

        Such a simplifier is part of the model (the bicycle's cancels cos²ψ + sin²ψ, which
        keeps ψ out of its equations), so it is applied to every expression, whatever its
        size; the size limits of :func:`tidy` are those of the default simplifier.
        """
        return self._simplify is not simplify_expr

    def tidy(self, expr, limit: int = SIMPLIFY_NODES, canonical: bool = False):
        """:func:`tidy` with the basis' simplifier: simplified when affordable, else unchanged."""
        if isinstance(expr, sp.MatrixBase):
            return expr.applyfunc(lambda e: tidy(e, self._simplify, limit=limit, canonical=canonical))
        return tidy(expr, self._simplify, limit=limit, canonical=canonical)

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
