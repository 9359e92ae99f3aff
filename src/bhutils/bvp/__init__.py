"""Two-point boundary-value solver for the optimal-control necessary conditions.

The Boltzmann–Hamel optimal-control equations (Theorems 1 and 2) and the
classical multiplier forms are first-order systems ẋ = f(x) in which some
states are prescribed at t = 0 and t = T (the coordinates, and for dynamic
problems the free quasi-velocities); the others (quasi-velocities,
multipliers μ, costates) are unknown at both ends.  :func:`solve` finds such
extremals, the cheapest it can, and verifies them independently.

The solver is a short driver (:func:`solve`, in :mod:`.driver`) over stages,
each a module with one job:

========================  =====================================================
:mod:`.model`              the system as compiled kernels; one two-point problem
:mod:`.newton`             Newton's method on the multiple-shooting equations
:mod:`.globalise`          from a seed to a converged extremal: coarse and
                           accurate phases, endpoint continuation, mesh
                           refinement, escalation of the segments
:mod:`.seeding`            where Newton starts: collocation of the original
                           problem, random smooth paths, the user's guess
:mod:`.verification`       an independent integrator segment by segment,
                           with sensitivity-scaled limits
:mod:`.search`             the seed loop: escalate failures, keep the cheapest
:mod:`.result`             the one Solution factory
:mod:`.diagnosis`          checks before a solve, explanations after a failure
:mod:`.options`            :class:`SolveOptions`, every option validated
:mod:`.scipy_path`         the reference path through ``scipy.integrate.solve_bvp``
========================  =====================================================

The result is a :class:`~bhutils.solution.Solution` whose ``status`` and
``message`` follow the table :data:`bhutils.solution.STATUS`; ``converged``
means "an extremal, verified independently" for every method.
"""

from ..solution import STATUS, Solution
from .driver import SolutionWarning, solve
from .model import CompiledProblem, TwoPoint, compile
from .options import DEFAULT_STARTS, SolveOptions
from .result import build_solution
from .verification import VERIFY_TOL, verify

__all__ = ["solve", "compile", "verify", "build_solution", "CompiledProblem", "TwoPoint", "Solution",
           "SolveOptions", "SolutionWarning", "STATUS", "VERIFY_TOL", "DEFAULT_STARTS"]
