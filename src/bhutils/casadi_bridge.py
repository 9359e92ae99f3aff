"""Translate sympy expressions into CasADi symbolic functions.

CasADi builds compiled-quality expression graphs with exact derivatives, which
both the fast indirect solver and the direct collocation cross-check use.  The
translation reuses ``sympy.lambdify`` with CasADi's functions as the namespace,
so every sympy function the equations contain maps to its CasADi twin.
"""

from __future__ import annotations

from collections.abc import Sequence

import sympy as sp

__all__ = ["casadi_available", "to_casadi"]


def casadi_available() -> bool:
    """True if the optional dependency ``casadi`` can be imported."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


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
    flat = [s for g in groups for s in g]
    syms = [ca.SX.sym(f"{name}_in{i}", len(g)) for i, g in enumerate(groups)]
    scalars = [syms[i][k] for i, g in enumerate(groups) for k in range(len(g))]
    fn = sp.lambdify(flat, list(exprs), modules=[_namespace()], cse=True)
    out = fn(*scalars)
    col = ca.vertcat(*[ca.SX(o) if not isinstance(o, ca.SX) else o for o in out]) if out else ca.SX(0, 1)
    return ca.Function(name, syms, [col])
