"""The one result type of every solver: :class:`Solution`, with a status code and a table of messages.

A Solution holds an extremal (or, when a solve failed, the best attempt) of a
two-point problem: the mesh, the states on it, a dense interpolant, the
recovered controls, the cost, and the checks that were made on it.  The
indirect solver (:mod:`bhutils.bvp`) and the direct one (:mod:`bhutils.direct`)
both end in :func:`finalize`, so ``converged`` means the same for both:

    the solver reported success **and** every independent check passed.

``status`` says why not (see :data:`STATUS`, modelled on
``scipy.integrate.solve_bvp``'s status and message table).  A Solution whose
``converged`` is False is not a result: its ``cost`` is NaN, and the value of
the attempt's integral is kept apart in ``attempt_cost``.

``flags`` carries warnings that do not make a result wrong but limit what it
proves, e.g. ``"not-confirmed-minimum"`` (only one seed reached the returned
extremal) or ``"possibly-abnormal"`` (its multipliers are not determined).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import sympy as sp

__all__ = ["Solution", "Check", "STATUS", "finalize", "FLAGS"]

#: status code → message.  0 is the only success.
STATUS = {
    0: "converged: an extremal, verified independently",
    1: "the solver did not converge",
    2: "a boundary condition is not met to the tolerance",
    3: "the independent verification failed",
    4: "the extremal is too ill-conditioned to certify",
    5: "the necessary conditions are singular at every start",
    6: "the integration mesh would exceed max_nodes",
}

#: flag → explanation (warnings on a result, converged or not).
FLAGS = {
    "not-confirmed-minimum": "only one seed reached this extremal, so no second start confirms it is the "
                             "cheapest; pass starts=k (k > 1) for a wider search",
    "costlier-than-seed": "Newton converged to an extremal clearly costlier than the direct seed it started "
                          "from; a cheaper extremal may exist",
    "cheaper-seed-unresolved": "a direct (collocation) seed clearly cheaper than this extremal led Newton to no "
                               "extremal, so a cheaper one may exist (info['cheaper_seeds']); pass a larger "
                               "starts=, a guess, or compare with method='direct'",
    "cheaper-at-singularity": "the direct method finds cheaper motions that press against the chart's edge "
                              "(det Ψ = 0 or a pole of Ψ or Φ), where "
                              "these coordinates and the necessary conditions break down (info['cheaper_seeds']): "
                              "the infimum may not be attained inside the chart, and this is the cheapest "
                              "extremal found there; if that edge is only a chart artefact, solve in other "
                              "coordinates",
    "possibly-abnormal": "the multipliers are not determined by the necessary conditions (a kernel of the "
                         "Newton system leaves the path unchanged): the extremal may be abnormal",
    "non-isolated": "the extremal belongs to a continuous family of extremals with the same end points "
                    "(a kernel of the Newton system that moves the path)",
    "ill-conditioned-multipliers": "the multipliers are poorly determined (condition number of the Newton "
                                   "system above 1e10), although the path and cost are",
    "holonomic-constraint": "the constraints are not completely nonholonomic (Chow's condition fails): the motion "
                            "stays on a leaf and some multipliers are not determined; the path and cost are",
}


@dataclass
class Check:
    """One independent check of a solution: ``value`` against ``limit`` (passes if value ≤ limit)."""

    name: str
    value: float
    limit: float
    status: int
    note: str = ""

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.value) and self.value <= self.limit)

    def __repr__(self):
        return f"Check({self.name}: {self.value:.3g} ≤ {self.limit:.3g} {'ok' if self.ok else 'FAILED'})"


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
        Control name → values on the mesh (kinematic: u^I or the user's names; dynamic: the forces Q_I).
    cost : float
        ∫₀ᵀ C dt along the solution; NaN unless ``converged``.
    attempt_cost : float
        ∫₀ᵀ C dt of the returned trajectory whether or not it converged.
    converged : bool
        True only if the solver reported success and every check in ``checks`` passed.
    status : int
        0 on success, else the first failing reason's code in :data:`STATUS`.
    message : str
        ``STATUS[status]``.
    reason : str
        What failed, with numbers ("" if converged).
    checks : list of Check
        The checks that were made (boundary residuals, independent re-integration, conditioning).
    flags : list of str
        Warnings from :data:`FLAGS`.
    boundary_residuals : dict
        State symbol → {"start": residual, "end": residual} for every fixed state.
    verification : dict
        Details of the independent verification (which method, per-segment deviations, ...).
    costates : dict
        Multiplier/costate symbol → values on the mesh.
    info : dict
        What the solver did: method, iterations, mesh size, time, seeds, attempts.
    extremals : list of dict
        Distinct extremals found, cheapest first: ``cost``, ``seed`` and ``solution``.
    representative : dict or None
        For end configurations with several chart representatives: which one this is and
        what the others cost (see :mod:`bhutils.bvp`).
    """

    t: np.ndarray
    x: np.ndarray
    states: tuple
    sol: Callable | None = None
    controls: dict = field(default_factory=dict)
    cost: float = float("nan")
    attempt_cost: float = float("nan")
    converged: bool = False
    status: int = 1
    message: str = STATUS[1]
    reason: str = ""
    checks: list = field(default_factory=list)
    flags: list = field(default_factory=list)
    boundary_residuals: dict = field(default_factory=dict)
    verification: dict = field(default_factory=dict)
    costates: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    extremals: list = field(default_factory=list)
    representative: dict | None = None
    system: Any = None
    T: float = float("nan")
    start: dict = field(default_factory=dict)
    end: dict = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    tol: float = 1e-9
    solver_success: bool = False

    def index(self, key) -> int:
        """The row of a state in ``x``, by symbol or name."""
        for i, s in enumerate(self.states):
            if s == key or (isinstance(key, str) and str(s) == key):
                return i
        raise KeyError(f"{key} is not a state; states are {', '.join(map(str, self.states))}")

    def __getitem__(self, key) -> np.ndarray:
        """One state's values on the mesh, by symbol or name; a control by name otherwise."""
        try:
            return self.x[self.index(key)]
        except KeyError:
            name = key if isinstance(key, str) else str(key)
            if name in self.controls:
                return self.controls[name]
            raise

    def __contains__(self, key) -> bool:
        try:
            self.index(key)
            return True
        except KeyError:
            return False

    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def ok(self) -> bool:
        """Alias of ``converged``."""
        return self.converged

    def plot(self, **kwargs):
        """States, controls and (when there are x and y states) the planar path; returns the Figure."""
        from .plotting import plot_solution

        return plot_solution(self, **kwargs)

    def __repr__(self) -> str:
        name = getattr(self.system, "name", "")
        if self.converged:
            head = f"converged, cost={self.cost:.12g}"
        else:
            head = f"NOT a solution (status {self.status}: {self.reason or self.message})"
        flags = f", flags={self.flags}" if self.flags else ""
        return (f"Solution({name!r}: {head}, T={self.T:g}, {len(self.t)} mesh points, "
                f"method={self.info.get('method')}{flags})")

    def _repr_latex_(self) -> str:  # pragma: no cover - notebook display
        value = self.cost if self.converged else self.attempt_cost
        label = r"\text{cost}" if self.converged else r"\text{NOT converged, attempt cost}"
        rows = [r"%s &= %.12g" % (label, value)]
        rows += [r"%s(0) &= %.6g" % (sp.latex(s), v) for s, v in zip(self.states, self.x[:, 0])]
        return r"$\begin{aligned}" + r" \\ ".join(rows) + r"\end{aligned}$"


def finalize(solution: Solution, checks: list, *, solver_message: str = "") -> Solution:
    """Set ``converged``, ``status``, ``message``, ``reason`` and ``cost`` from the solver flag and the checks.

    The one place where a solution is judged: used by every method.
    """
    solution.checks = list(checks)
    reasons, status = [], 0
    if not solution.solver_success:
        reasons.append(solver_message or solution.reason or "the solver did not report success")
        status = 1
    for c in solution.checks:
        if not c.ok:
            reasons.append(f"{c.name} {c.value:.3g} > {c.limit:.3g}" + (f" ({c.note})" if c.note else ""))
            status = status or c.status
    if not np.all(np.isfinite(solution.x)):
        reasons.append("the solution contains non-finite states")
        status = status or 3
    solution.converged = not reasons
    solution.status = status
    solution.message = STATUS[status]
    solution.reason = "; ".join(reasons)
    if math.isnan(solution.attempt_cost) and not math.isnan(solution.cost):
        solution.attempt_cost = solution.cost
    solution.cost = solution.attempt_cost if solution.converged else float("nan")
    return solution
