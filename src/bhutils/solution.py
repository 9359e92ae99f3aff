"""The result type shared by the indirect (``bhutils.bvp``) and direct solvers.

A :class:`Solution` is a converged (or, on request, an unconverged) extremal of
a two-point problem: the mesh, the states on it, a dense interpolant, the
recovered controls, the cost and the checks that were made on it.  Either
solver builds it with :func:`bhutils.bvp.build_solution`, which computes the
controls, the cost, the boundary residuals and the independent verification
in one place, so the two methods are judged by the same rules.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import sympy as sp

__all__ = ["Solution"]


@dataclass
class Solution:
    """An extremal of a two-point optimal-control problem.

    Attributes
    ----------
    t : ndarray, shape (k,)
        The mesh.
    x : ndarray, shape (n_states, k)
        The states on the mesh.
    states : tuple of Symbol
    sol : callable
        ``sol(t)`` → states at arbitrary times in [0, T], shape (n_states,) or (n_states, len(t)).
    controls : dict
        Control name → values on the mesh (kinematic: u^I; dynamic: the forces Q_I).
    cost : float
        ∫₀ᵀ C dt along the solution (integrated with the states by the solver's
        high-order quadrature; the verification integrates it again).
    boundary_residuals : dict
        State symbol → {"start": residual, "end": residual} for every fixed state.
    verification : dict
        The re-integration check (see :func:`bhutils.bvp.verify`).
    converged : bool
        True only if the solver reported success, every boundary residual is
        ≤ ``tol`` and the verification's terminal mismatch is ≤ its tolerance.
    reason : str
        Why ``converged`` is False ("" if it is True).
    costates : dict
        Multiplier/costate symbol → values on the mesh.
    message : str
    info : dict
        What the solver did: method, iterations, mesh size, nfev, time, starts.
    extremals : list of dict
        Distinct extremals found by a multistart, best first: each has
        ``cost``, ``start`` (index) and ``solution``.
    """

    t: np.ndarray
    x: np.ndarray
    states: tuple
    sol: Callable | None = None
    controls: dict = field(default_factory=dict)
    cost: float = float("nan")
    boundary_residuals: dict = field(default_factory=dict)
    verification: dict = field(default_factory=dict)
    converged: bool = False
    reason: str = ""
    costates: dict = field(default_factory=dict)
    message: str = ""
    info: dict = field(default_factory=dict)
    extremals: list = field(default_factory=list)
    system: Any = None
    T: float = float("nan")
    start: dict = field(default_factory=dict)
    end: dict = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    tol: float = 1e-9
    solver_success: bool = False

    def _index(self, key) -> int:
        for i, s in enumerate(self.states):
            if s == key or (isinstance(key, str) and str(s) == key):
                return i
        raise KeyError(f"{key} is not a state; states are {', '.join(map(str, self.states))}")

    def __getitem__(self, key) -> np.ndarray:
        """One state's values on the mesh, by symbol or name; a control by name otherwise."""
        try:
            return self.x[self._index(key)]
        except KeyError:
            if isinstance(key, str) and key in self.controls:
                return self.controls[key]
            raise

    def __contains__(self, key) -> bool:
        try:
            self._index(key)
            return True
        except KeyError:
            return False

    @property
    def n_states(self) -> int:
        return len(self.states)

    def plot(self, **kwargs):
        """States, controls and (when there are x and y states) the planar path; returns the Figure."""
        from .plotting import plot_solution

        return plot_solution(self, **kwargs)

    def __repr__(self) -> str:
        status = "converged" if self.converged else f"NOT converged ({self.reason})"
        name = getattr(self.system, "name", "")
        return (f"Solution({name!r}: {status}, cost={self.cost:.12g}, T={self.T:g}, "
                f"{len(self.t)} mesh points, method={self.info.get('method')})")

    def _repr_latex_(self) -> str:  # pragma: no cover - notebook display
        rows = [r"\text{cost} &= %.12g" % self.cost]
        rows += [r"%s(0) &= %.6g" % (sp.latex(s), v) for s, v in zip(self.states, self.x[:, 0])]
        return r"$\begin{aligned}" + r" \\ ".join(rows) + r"\end{aligned}$"
