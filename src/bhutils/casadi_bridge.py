"""Translate sympy expressions into CasADi symbolic functions.

CasADi builds compiled-quality expression graphs with exact derivatives, which
both the fast indirect solver and the direct collocation cross-check use.  The
translation reuses ``sympy.lambdify`` with CasADi's functions as the namespace,
so every sympy function the equations contain maps to its CasADi twin.
"""

from __future__ import annotations

from collections.abc import Sequence

import sympy as sp

__all__ = ["casadi_available", "to_casadi", "integrate_each"]


def casadi_available() -> bool:
    """True if the optional dependency ``casadi`` can be imported."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


def integrate_each(F, X0, P):
    """``F`` (a CasADi integrator with a grid of k outputs) from every column of X0 with that column of P.

    Returns the end states as an array (rows, columns, k).  One call per column rather than
    ``F.map``: a mapped integrator that fails prints the inputs of the failing call on the
    process's standard output before raising, and a failed re-integration is an expected
    outcome that the caller reports.  The first failure raises ``RuntimeError``.
    """
    import numpy as np

    cols = [np.array(F(x0=X0[:, j], p=P[:, j])["xf"]) for j in range(X0.shape[1])]
    return np.stack(cols, axis=1)


def _namespace():
    import casadi as ca

    return {
        "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "exp": ca.exp, "log": ca.log,
        "sqrt": ca.sqrt, "asin": ca.asin, "acos": ca.acos, "atan": ca.atan, "atan2": ca.atan2,
        "sinh": ca.sinh, "cosh": ca.cosh, "tanh": ca.tanh, "Abs": ca.fabs, "sign": ca.sign,
        "cot": lambda x: 1 / ca.tan(x), "sec": lambda x: 1 / ca.cos(x), "csc": lambda x: 1 / ca.sin(x),
        "pi": ca.pi, "ImmutableDenseMatrix": lambda rows: ca.vertcat(*[r[0] for r in rows]),
    }


def to_casadi(exprs: Sequence[sp.Expr], args: Sequence[Sequence[sp.Symbol]], name: str = "f"):
    """A ``casadi.Function`` evaluating ``exprs`` as a column, with one SX input per group in ``args``.

    The sympy expressions are translated node by node, each distinct
    subexpression once (a memoised walk of the expression graph), so a
    subexpression shared by many equations, e.g. a quasi-force Q_I(q, u, a) in
    every snap equation of Theorem 2, becomes one shared CasADi node.  The cost
    is linear in the number of distinct subexpressions; ``sympy.lambdify`` (used
    before, and still for node types without a direct CasADi counterpart) walks
    every occurrence and runs common-subexpression elimination on the result.

    Parameters
    ----------
    exprs : sequence of sympy expressions
    args : sequence of symbol groups, e.g. ``[states]`` or ``[states, parameters]``
    name : str

    Examples
    --------
    >>> import sympy as sp
    >>> x, y = sp.symbols("x y")
    >>> f = to_casadi([sp.sin(x) * y, x**2], [[x, y]])
    >>> [round(float(v), 6) for v in f([0.5, 2.0]).full().ravel()]
    [0.958851, 0.25]
    """
    import casadi as ca

    groups = [list(g) for g in args]
    syms = [ca.SX.sym(f"{name}_in{i}", len(g)) for i, g in enumerate(groups)]
    leaves = {s: syms[i][k] for i, g in enumerate(groups) for k, s in enumerate(g)}
    translate = _Translator(leaves)
    out = [translate(sp.sympify(e)) for e in exprs]
    col = ca.vertcat(*[o if isinstance(o, ca.SX) else ca.SX(o) for o in out]) if out else ca.SX(0, 1)
    return ca.Function(name, syms, [col])


class _Translator:
    """sympy expression graph → CasADi SX, memoised per distinct subexpression."""

    def __init__(self, leaves: dict):
        import casadi as ca

        self.ca = ca
        self.leaves = leaves
        self.ns = _namespace()
        self.memo: dict = {}

    def __call__(self, expr):
        memo = self.memo
        stack = [(expr, False)]
        while stack:  # post-order without recursion: deep expressions need no recursion limit
            e, ready = stack.pop()
            if e in memo:
                continue
            if ready or not e.args or not self._composite(e):
                memo[e] = self._node(e)
                continue
            stack.append((e, True))
            stack.extend((a, False) for a in e.args if a not in memo)
        return memo[expr]

    def _composite(self, e) -> bool:
        """True for the nodes translated from their translated arguments."""
        return e.is_Add or e.is_Mul or e.is_Pow or (isinstance(e, sp.Function) and type(e).__name__ in self.ns)

    def _node(self, e):
        memo = self.memo
        if e.is_Symbol:
            try:
                return self.leaves[e]
            except KeyError:
                raise NameError(f"to_casadi: the symbol {e} is not among the arguments") from None
        if e.is_number and not e.has(sp.I):
            return float(e)
        if e.is_Add:
            parts = [memo[a] for a in e.args]
            if len(parts) > 2:  # one call instead of one Python-level operator per term
                return self.ca.sum1(self.ca.vertcat(*parts))
            return parts[0] + parts[1]
        if e.is_Mul:
            parts = [memo[a] for a in e.args]
            out = parts[0]
            for p in parts[1:]:
                out = out * p
            return out
        if e.is_Pow:
            base, ex = memo[e.args[0]], e.args[1]
            if ex == sp.S.Half:
                return self.ns["sqrt"](base)
            if ex == -1:
                return 1 / base
            return base ** (float(ex) if ex.is_number else memo[ex])
        if isinstance(e, sp.Function) and type(e).__name__ in self.ns:
            return self.ns[type(e).__name__](*[memo[a] for a in e.args])
        # Anything else: lambdify this node with CasADi's functions, as the whole expression was before.
        free = sorted(e.free_symbols, key=str)
        fn = sp.lambdify(free, e, modules=[self.ns])
        return fn(*[self.leaves[s] for s in free])
