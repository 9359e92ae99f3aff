"""Input checks shared by every entry point (the indirect and direct solvers, the compilers).

Each check either returns the value in the form the numerics need or raises a
:mod:`bhutils.errors` exception whose message names the bad input and what to
pass instead.  Keeping them in one module means the solvers cannot drift apart
in what they accept: ``solve``, ``solve_direct``, :func:`bhutils.bvp.compile`
and ``FirstOrderSystem.numeric`` all call these.

Examples
--------
>>> check_horizon(2)
2.0
>>> check_horizon("1")
Traceback (most recent call last):
...
bhutils.errors.BHError: T must be a real number (int or float); got the str '1'
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping

import numpy as np

from .errors import BHError, ShapeError, SymbolError

__all__ = [
    "check_horizon",
    "check_number",
    "check_positive_int",
    "check_tolerance",
    "check_choice",
    "boundary_values",
    "parameter_values",
    "guess_array",
    "symbol_name",
]


def symbol_name(x) -> str:
    """The name a symbol (or a string standing for one) is matched by.

    Plain Symbols are read by ``.name`` instead of SymPy's printer (about 20 µs):
    the solvers match endpoint and parameter dicts by name on every call.
    """
    if isinstance(x, str):
        return x
    name = getattr(x, "name", None)
    if type(name) is str and type(x).__name__ == "Symbol":
        return name
    return str(x)


def check_number(value, what: str) -> float:
    """A real, finite number as float; bools, strings and complex numbers are refused."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.floating, np.integer)):
        # sympy numbers are numbers.Real? No: convert them explicitly, refuse symbolic ones.
        if hasattr(value, "is_number") and getattr(value, "is_real", False) and value.is_number:
            value = float(value)
        else:
            raise BHError(f"{what} must be a real number (int or float); got the "
                          f"{type(value).__name__} {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise BHError(f"{what} must be finite; got {value}")
    return out


def check_horizon(T) -> float:
    """The horizon T of a two-point problem as a float: a positive, finite real number."""
    Tf = check_number(T, "T")
    if Tf <= 0:
        raise BHError(f"T must be positive; got {T}")
    return Tf


def check_positive_int(value, what: str, minimum: int = 1) -> int:
    """An int ≥ ``minimum`` (bools refused)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, np.integer)):
        raise BHError(f"{what} must be an integer ≥ {minimum}; got the {type(value).__name__} {value!r}")
    if value < minimum:
        raise BHError(f"{what} must be ≥ {minimum}; got {value}")
    return int(value)


def check_flag(value, what: str) -> bool:
    """A switch: True or False (not 0, 1 or a string)."""
    if not isinstance(value, bool):
        raise BHError(f"{what} must be True or False; got {value!r}")
    return value


def check_seed(value, what: str = "seed") -> int:
    """A random seed: an int ≥ 0 (what ``numpy.random.default_rng`` takes), bools and fractions refused."""
    return check_positive_int(value, what, 0)


def check_progress(value, allow_bool: bool = True) -> None:
    """A progress option: None, a callable ``(i, k, cost, message)``, or (``allow_bool``) True or False."""
    if not (value is None or (allow_bool and isinstance(value, bool)) or callable(value)):
        what = "True, False, None" if allow_bool else "None"
        raise BHError(f"progress must be {what} or a callable (i, k, cost, message); "
                      f"got the {type(value).__name__} {value!r}")


def check_tolerance(value, what: str) -> float:
    """A positive finite tolerance."""
    v = check_number(value, what)
    if v <= 0:
        raise BHError(f"{what} must be positive; got {value}")
    return v


def check_choice(value, what: str, choices: Iterable) -> str:
    choices = tuple(choices)
    if value not in choices:
        raise BHError(f"{what} must be one of {', '.join(map(repr, choices))}; got {value!r}")
    return value


def boundary_values(states: tuple, values, fixed: tuple, which: str, *, allowed: tuple = ()) -> dict:
    """``{state symbol: float}`` for exactly the ``fixed`` states, matched by symbol or name.

    ``allowed`` lists further symbols that may be given and are ignored (e.g.
    the coordinates of a kinematic problem passed to a dynamic one are not).
    """
    if not isinstance(values, Mapping):
        raise BHError(f"{which} must be a dict {{state symbol or name: number}}; got {type(values).__name__}")
    byname = {symbol_name(s): s for s in states}
    state_set, fixed_set = set(states), set(fixed)
    out, unknown, extra = {}, [], []
    for k, v in values.items():
        sym = k if k in state_set else byname.get(symbol_name(k))
        if sym is None:
            if k not in allowed:
                unknown.append(symbol_name(k))
            continue
        if sym not in fixed_set:
            extra.append(symbol_name(sym))
            continue
        out[sym] = check_number(v, f"the {which} value of {sym}")
    if unknown:
        raise SymbolError(f"{which} names symbols that are not states of the system: {sorted(unknown)}; "
                          f"the states are {', '.join(map(symbol_name, states))}")
    if extra:
        raise SymbolError(
            f"{which} prescribes states that are free at that end: {sorted(extra)} "
            f"(the fixed ones are {', '.join(map(symbol_name, fixed))})"
        )
    missing = [symbol_name(s) for s in fixed if s not in out]
    if missing:
        raise SymbolError(f"{which} is missing values for the fixed states {missing}")
    return {s: out[s] for s in fixed}


def parameter_values(parameters: tuple, given: Mapping | None) -> dict:
    """``{parameter symbol: float}`` for every parameter, matched by symbol or name."""
    if given is not None and not isinstance(given, Mapping):
        raise BHError(f"parameters must be a dict {{symbol or name: number}}; got {type(given).__name__}")
    given = dict(given or {})
    byname = {symbol_name(s): s for s in parameters}
    values, unknown = {}, []
    for k, v in given.items():
        sym = k if k in parameters else byname.get(symbol_name(k))
        if sym is None:
            unknown.append(symbol_name(k))
            continue
        values[sym] = check_number(v, f"the value of the parameter {sym}")
    if unknown:
        raise SymbolError(f"values given for symbols that are not parameters of the system: {sorted(unknown)}"
                          + (f"; its parameters are {', '.join(map(symbol_name, parameters))}" if parameters
                             else "; it has none"))
    missing = [symbol_name(s) for s in parameters if s not in values]
    if missing:
        raise SymbolError(f"the system has parameters without values: {sorted(missing)}; "
                          "pass parameters={symbol: number, ...}")
    return {s: values[s] for s in parameters}


def guess_array(X, rows: int, what: str = "guess") -> np.ndarray:
    """A finite float array of shape (rows, k ≥ 2)."""
    try:
        A = np.asarray(X, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"the {what} cannot be read as a numeric array: {exc}") from None
    if A.ndim != 2 or A.shape[0] != rows or A.shape[1] < 2:
        raise ShapeError(f"the {what} must have shape ({rows}, k) with k ≥ 2 time points; got {A.shape}")
    if not np.all(np.isfinite(A)):
        bad = int(np.count_nonzero(~np.isfinite(A)))
        raise BHError(f"the {what} contains {bad} non-finite value(s) (NaN or inf); "
                      "a guess must be finite at every time point")
    return A
