"""The natural way in: a quasi-basis from control vector fields, or from constraint one-forms.

Control systems are usually written as q̇ = Σ_I g_I(q) w^I (the kinematic car,
the plate–ball, Martinet), and nonholonomic mechanics as constraint one-forms
a^σ(q) q̇ = 0 (a knife edge, rolling without slipping).  The paper's
:class:`~bhutils.basis.QuasiBasis` wants a full invertible Ψ(q) whose first m
rows are the constraints.  These builders complete it:

* :func:`control_basis` (q̇ = G(q) w, G of full column rank k): the free
  quasi-velocities are exactly the w^I, with the user's names, because the
  last k columns of Φ = Ψ⁻¹ are the fields themselves (Φ = [C | G]).  The
  free rows of Ψ are the left inverse (GᵀG)⁻¹Gᵀ, the constraint rows m = n − k
  rows of the projector I − G(GᵀG)⁻¹Gᵀ onto the annihilator of span{g_I}
  (cleared of their common positive denominator), chosen independent.  Both
  are regular wherever the fields are independent, so the completion adds no
  singularity of its own (unlike a coordinate pivot, which would put 1/cos θ
  into the car's Ψ).
* :func:`constraint_basis` (rows a^σ): the admissible velocity fields are k
  columns of the projector I − aᵀ(aaᵀ)⁻¹a, which :func:`control_basis` then
  completes; name the free quasi-velocities with ``free=``.

Only the free columns of Φ (the fields) and the constraint distribution enter
the extremals of Theorems 1 and 2; the completion changes the multipliers'
normalisation, not the motions.

Examples
--------
The kinematic car, q = (x, y, θ, φ), ẋ = cos θ v, ẏ = sin θ v, θ̇ = tan φ v, φ̇ = w:

>>> import sympy as sp
>>> x, y, th, ph = sp.symbols("x y theta phi")
>>> B = control_basis([x, y, th, ph], [[sp.cos(th), 0], [sp.sin(th), 0], [sp.tan(ph), 0], [0, 1]],
...                   ["v", "w"])
>>> B.u_free, B.m
((v, w), 2)
>>> sp.simplify(B.Phi[:, 2:] - sp.Matrix([[sp.cos(th), 0], [sp.sin(th), 0], [sp.tan(ph), 0], [0, 1]]))
Matrix([
[0, 0],
[0, 0],
[0, 0],
[0, 0]])
"""

from __future__ import annotations

import random
from collections.abc import Sequence

import numpy as np
import sympy as sp

from .basis import QuasiBasis, simplify_expr
from .errors import ShapeError, SingularError, SymbolError

__all__ = ["control_basis", "constraint_basis"]


def _fields_matrix(fields, n: int) -> sp.Matrix:
    try:
        G = sp.Matrix(fields)
    except Exception as exc:  # sympy raises several types for ragged input
        raise ShapeError(f"the vector fields cannot be read as a matrix: {exc}") from exc
    if G.shape[0] != n and G.shape[1] == n:
        G = G.T  # given as a list of k fields, each with n components
    if G.shape[0] != n:
        raise ShapeError(f"the vector fields must have n = {n} components each; got a {G.shape} matrix")
    return G


def _numeric_rank(M: sp.Matrix, symbols, samples: int = 4, seed: int = 0) -> int:
    """The generic rank of M(q), judged at random points (the rank on an open dense set)."""
    rng = random.Random(seed)
    syms = sorted(symbols, key=str)
    best = 0
    for _ in range(samples):
        r = _rank_at_point(M, {s: rng.uniform(0.2, 1.1) for s in syms})
        if r is not None:
            best = max(best, r)
    return best


def _rank_at_point(M: sp.Matrix, point: dict) -> int | None:
    """The numerical rank of M at one point (None where it cannot be evaluated or is not finite)."""
    try:
        A = np.array(M.subs(point).evalf(), dtype=float)
    except (TypeError, ValueError):
        return None
    if not np.all(np.isfinite(A)):
        return None
    return int(np.linalg.matrix_rank(A, tol=1e-9 * max(1.0, np.abs(A).max())))


def _names(controls, k: int, default: str) -> tuple:
    if controls is None:
        return tuple(sp.Symbol(f"{default}_{i + 1}") for i in range(k))
    names = tuple(sp.Symbol(c) if isinstance(c, str) else c for c in controls)
    if len(names) != k or not all(isinstance(c, sp.Symbol) for c in names) or len(set(names)) != k:
        raise SymbolError(f"give {k} distinct control names (one per vector field); got {controls!r}")
    return names


def _primitive(row: sp.Matrix) -> sp.Matrix:
    """The row divided by the common factor of its entries (a constraint row's scale is arbitrary)."""
    entries = [sp.factor(sp.expand_trig(sp.trigsimp(sp.cancel(sp.together(sp.expand_trig(e)))))) for e in row if e != 0]
    if not entries:
        return row
    common = entries[0]
    for e in entries[1:]:
        common = sp.gcd(common, e)
    num, den = sp.fraction(sp.together(common))
    # Divide out functions of q only; numbers and signs stay.
    factor = sp.Mul(*[f for f in sp.Mul.make_args(num) if not f.is_number]) / den
    return row.applyfunc(lambda e: sp.factor(sp.trigsimp(sp.cancel(sp.expand_trig(e) / factor)))) if factor != 1 else row


def _ops(expr) -> int:
    return int(sp.count_ops(expr))


def _constant(expr, symbols, samples: int = 3) -> bool:
    """True if ``expr`` takes the same value at random points (numerically)."""
    rng = random.Random(1)
    syms = sorted(symbols, key=str)
    vals = []
    for _ in range(samples):
        try:
            vals.append(complex(expr.subs({s: rng.uniform(0.2, 1.1) for s in syms}).evalf()))
        except (TypeError, ValueError):
            return False
    return all(abs(v - vals[0]) <= 1e-12 * max(1.0, abs(vals[0])) for v in vals) and abs(vals[0]) > 1e-12


def _small_inverse(M: sp.Matrix) -> sp.Matrix:
    """The inverse of a small symbolic matrix by its adjugate (no pivoting on symbolic entries)."""
    det = sp.cancel(M.det(method="berkowitz"))
    return M.adjugate(method="berkowitz").applyfunc(lambda e: sp.cancel(e / det))


def _left_inverse(G: sp.Matrix, symbols, simplify) -> tuple[sp.Matrix, list]:
    """A left inverse B of G (B·G = 1) that reads only some coordinates K, and K.

    (G_Kᵀ G_K)⁻¹ G_Kᵀ for the smallest subset K of rows with full rank and a
    constant Gram determinant: for the car K = (x, y, φ) (the θ row would make
    it 1 + tan²φ), so v = cos θ ẋ + sin θ ẏ; for the plate–ball K = (x, y).
    """
    from itertools import combinations

    n, k = G.shape
    cols = list(range(k))
    K = list(range(n))
    # The smallest set of coordinates whose fields have a constant Gram determinant (so the left inverse
    # is regular wherever the fields are independent); every coordinate if none is found quickly.
    tried = 0
    for size in range(k, n):
        for rows in combinations(range(n), size):
            tried += 1
            if tried > 200:
                break
            GK = G.extract(list(rows), cols)
            if _numeric_rank(GK, symbols) < k:
                continue
            if _constant(sp.cancel(sp.expand((GK.T * GK).det(method="berkowitz"))), symbols):
                K = list(rows)
                break
        if K != list(range(n)) or tried > 200:
            break
    GK = G.extract(K, cols)
    BK = (_small_inverse(GK.T * GK) * GK.T).applyfunc(lambda e: simplify(sp.cancel(e)))
    B = sp.zeros(k, n)
    for c, j in enumerate(K):
        B[:, j] = BK[:, c]
    return B, K


def _annihilator(G: sp.Matrix, B: sp.Matrix, K: list, symbols, simplify, coordinates=()) -> sp.Matrix:
    """m = n − k independent rows a with a·G = 0, from the rows of 1 − G·B (cleared of common factors).

    Rows of coordinates outside K have a 1 in their own column and 0 in the
    other columns outside K, so they are independent everywhere; the rest are
    picked among the K rows, simplest first.
    """
    n, k = G.shape
    m = n - k
    P = (sp.eye(n) - G * B).applyfunc(lambda e: sp.cancel(sp.expand_trig(e)))
    fixed = [P.row(j) for j in range(n) if j not in K]
    inside = sorted((_primitive(P.row(j)).applyfunc(simplify) for j in K), key=lambda r: sum(map(_ops, r)))
    # Rows of 1 − G·B can vanish where the fields do not degenerate: the front-wheel-drive car's row of x,
    # 1 − cos²φ cos²θ, vanishes at θ = φ = 0 with its other entries, so a Ψ built from it is singular at the
    # origin, a chart singularity of this construction only.  Rows that stay independent at the special
    # points (the origin, and each coordinate at 0 alone) are preferred; the generic test is the fallback.
    special = _special_points(G, symbols, coordinates)
    for pts in ([special] if special else []) + [None]:
        rows = list(fixed)
        for r in inside:
            if len(rows) == m:
                break
            if all(e == 0 for e in r):
                continue
            trial = sp.Matrix.vstack(*(rows + [r]))
            if _numeric_rank(trial, symbols) == len(rows) + 1 and \
                    (pts is None or _rank_at(trial, pts) == len(rows) + 1):
                rows.append(r)
        if len(rows) == m:
            break
    if len(rows) < m:  # pragma: no cover - 1 − G·B has rank m wherever G has full rank
        raise SingularError("could not find independent constraint rows annihilating the vector fields")
    return sp.Matrix.vstack(*[r.applyfunc(simplify) for r in rows]) if m else sp.zeros(0, n)


def _special_points(G: sp.Matrix, symbols, coordinates) -> list:
    """Points where a model's trigonometric structure is special: every coordinate 0, and each coordinate at 0
    with the others random (parameters random); only those where the fields G have full rank."""
    rng = random.Random(1)
    syms = sorted(symbols, key=str)
    coords = [s for s in syms if s in set(coordinates) and s in G.free_symbols]
    candidates = [{s: (0.0 if s in coords else rng.uniform(0.2, 1.1)) for s in syms}]
    for c in coords:
        candidates.append({s: (0.0 if s == c else rng.uniform(0.2, 1.1)) for s in syms})
    return [pt for pt in candidates if _rank_at(G, [pt]) == G.shape[1]]


def _rank_at(M: sp.Matrix, points) -> int:
    """The smallest rank of M at the given points (0 where it cannot be evaluated)."""
    ranks = [_rank_at_point(M, pt) for pt in points]
    return 0 if None in ranks else min(ranks, default=min(M.shape))


def control_basis(coordinates: Sequence[sp.Symbol], fields, controls: Sequence | None = None, *,
                  constraints=None, parameters: Sequence[sp.Symbol] = (),
                  simplify=simplify_expr) -> QuasiBasis:
    """The quasi-basis of a control system q̇ = Σ_I g_I(q) w^I, with the w^I as free quasi-velocities.

    Parameters
    ----------
    coordinates : sequence of Symbol
        q¹..qⁿ.
    fields : matrix-like
        n × k (one column per field) or k × n (one row per field), independent
        at generic points.
    controls : sequence of Symbol or str, optional
        Names of the w^I (default ``w_1..w_k``); they name the free
        quasi-velocities, and hence the controls of Theorem 1, the quasi-forces
        ``Q_<name>`` of Theorem 2 and ``Solution.controls``.
    constraints : matrix-like, optional
        m × n constraint rows to use instead of the computed ones; they must
        annihilate the fields.
    parameters : sequence of Symbol
        Constants the fields may use.

    Returns
    -------
    QuasiBasis
        Constraint rows first (quasi-velocities ``u_1..u_m``, multipliers
        ``mu_1..mu_m``), then the controls.

    Raises
    ------
    ShapeError
        Fields of the wrong size, or more fields than coordinates.
    SingularError
        The fields are dependent (generically), or given constraints do not
        annihilate them.
    """
    q = tuple(coordinates)
    n = len(q)
    G = _fields_matrix(fields, n)
    k = G.shape[1]
    if k == 0 or k > n:
        raise ShapeError(f"a control system needs 1 ≤ k ≤ n = {n} vector fields; got {k}")
    m = n - k
    names = _names(controls, k, "w")
    free_symbols = set(q) | set(parameters)
    stray = G.free_symbols - free_symbols
    if stray:
        raise SymbolError(f"the vector fields mention symbols that are neither coordinates nor parameters: "
                          f"{sorted(map(str, stray))}; declare constants with parameters=[...]")
    if _numeric_rank(G, free_symbols) < k:
        raise SingularError(f"the {k} vector fields are dependent at generic points (rank < {k}); remove the "
                            "redundant ones")
    left, K = _left_inverse(G, free_symbols, simplify)
    if constraints is None:
        A = _annihilator(G, left, K, free_symbols, simplify, q)
    else:
        A = sp.Matrix(constraints)
        if A.shape != (m, n):
            raise ShapeError(f"constraints must be m × n = {m} × {n} for {k} fields; got {A.shape}")
        residue = (A * G).applyfunc(simplify)
        if any(e != 0 for e in residue):
            raise SingularError(f"the given constraint rows do not annihilate the vector fields: a·G = {residue}")
    # Φ = [C | G] with C = (1 − G·B) aᵀ (a aᵀ)⁻¹, so that a·C = 1 and B·C = 0: no symbolic inversion of Ψ.
    if m:
        C = ((sp.eye(n) - G * left) * A.T * _small_inverse(A * A.T)).applyfunc(lambda e: simplify(sp.cancel(e)))
        Phi = sp.Matrix.hstack(C, G)
    else:
        Phi = G
    Psi = sp.Matrix.vstack(A, left) if m else left
    labels = tuple(range(1, m + 1)) + tuple(str(c) for c in names)
    quasi = tuple(sp.Symbol(f"u_{i}") for i in range(1, m + 1)) + names
    return QuasiBasis(q, Psi, m, parameters=parameters, labels=labels, quasi_velocities=quasi, simplify=simplify,
                      Phi=Phi)


def constraint_basis(coordinates: Sequence[sp.Symbol], constraints, free: Sequence | None = None, *,
                     parameters: Sequence[sp.Symbol] = (), simplify=simplify_expr) -> QuasiBasis:
    """The quasi-basis of constraint one-forms a^σ(q) q̇ = 0, completed by admissible vector fields.

    The fields are k = n − m independent columns of the projector
    I − aᵀ(aaᵀ)⁻¹a onto the admissible velocities; ``free`` names their
    quasi-velocities (default ``u_<m+1>..u_n``).  To choose the free
    quasi-velocities yourself (e.g. a forward speed), pass the fields to
    :func:`control_basis` instead.
    """
    q = tuple(coordinates)
    n = len(q)
    A = sp.Matrix(constraints)
    if A.shape[1] != n:
        raise ShapeError(f"constraint rows must have n = {n} entries; got a {A.shape} matrix")
    m = A.shape[0]
    if _numeric_rank(A, set(q) | set(parameters)) < m:
        raise SingularError("the constraint rows are dependent at generic points; remove the redundant ones")
    P = (sp.eye(n) - A.T * _small_inverse(A * A.T) * A).applyfunc(simplify)
    cols = []
    for j in range(n):
        trial = sp.Matrix.hstack(*(cols + [P[:, j]]))
        if _numeric_rank(trial, set(q) | set(parameters)) == len(cols) + 1:
            cols.append(_primitive(P[:, j].T).T)
        if len(cols) == n - m:
            break
    names = free if free is not None else [f"u_{i}" for i in range(m + 1, n + 1)]
    return control_basis(q, sp.Matrix.hstack(*cols), names, constraints=A, parameters=parameters, simplify=simplify)
