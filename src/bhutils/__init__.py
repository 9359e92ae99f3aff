"""bhutils: quasi-velocities, Hamel coefficients and the Boltzmann–Hamel equations.

A companion library to Maruskin & Bloch, *The Boltzmann–Hamel Equations for
Optimal Control*.  Data flows one way:

``QuasiBasis`` (Ψ, Φ, γ) → equations (``boltzmann_hamel``, the optimal-control
theorems, the classical forms) → ``FirstOrderSystem`` → ``solve`` → ``Solution``.
"""

from .basis import (
    QuasiBasis,
    check_transpositional_relation,
    hamel_coefficients,
    identically_singular,
    simplify_expr,
    transpositional_residual,
)
from .classical import dynamic_classical, kinematic_lagrange_multipliers, kinematic_pmp, lagrange_dalembert, vakonomic
from .classical import FormMap, dynamic_pmp, euler_poisson_map, kinematic_pmp_map, ordinary_boundary, pmp_theorem2_map
from .conjugate import ConjugateResult, conjugate_times
from .casadi_bridge import casadi_available, to_casadi
from .optimal import dynamic_cost, dynamic_optimal_control, kinematic_cost, kinematic_optimal_control
from .direct import DirectProblem, direct_converged_cost, direct_problem, solve_direct
from .solution import Solution
from .bvp import DEFAULT_STARTS, STATUS, VERIFY_TOL, CompiledProblem, SolutionWarning, SolveOptions, build_solution, solve, verify
from .bvp import compile as compile_problem
from .plotting import plot_solution
from .errors import BHError, ConvergenceError, CostError, ShapeError, SingularError, SymbolError
from .mechanics import (
    BHTerms,
    boltzmann_hamel,
    boltzmann_hamel_terms,
    constrained_lagrangian,
    quasi_forces,
    quasi_lagrangian,
)
from .vector_fields import constraint_basis, control_basis
from .report import Table, markdown_table
from .sweep import Branch, Family, sweep
from .system import ControlProblem, FirstOrderSystem, MassMatrixNumericSystem, NumericSystem

__all__ = [
    "QuasiBasis",
    "control_basis",
    "markdown_table",
    "sweep",
    "Family",
    "Branch",
    "Table",
    "constraint_basis",
    "hamel_coefficients",
    "transpositional_residual",
    "check_transpositional_relation",
    "simplify_expr",
    "identically_singular",
    "lagrange_dalembert",
    "kinematic_lagrange_multipliers",
    "kinematic_pmp",
    "kinematic_pmp_map",
    "vakonomic",
    "dynamic_classical",
    "dynamic_pmp",
    "pmp_theorem2_map",
    "euler_poisson_map",
    "FormMap",
    "ordinary_boundary",
    "conjugate_times",
    "ConjugateResult",
    "dynamic_cost",
    "dynamic_optimal_control",
    "solve_direct",
    "direct_converged_cost",
    "direct_problem",
    "DirectProblem",
    "kinematic_cost",
    "kinematic_optimal_control",
    "to_casadi",
    "solve",
    "compile_problem",
    "verify",
    "build_solution",
    "CompiledProblem",
    "SolveOptions",
    "SolutionWarning",
    "STATUS",
    "Solution",
    "plot_solution",
    "DEFAULT_STARTS",
    "VERIFY_TOL",
    "casadi_available",
    "boltzmann_hamel",
    "boltzmann_hamel_terms",
    "BHTerms",
    "quasi_forces",
    "quasi_lagrangian",
    "constrained_lagrangian",
    "FirstOrderSystem",
    "ControlProblem",
    "NumericSystem",
    "MassMatrixNumericSystem",
    "BHError",
    "ShapeError",
    "SymbolError",
    "SingularError",
    "CostError",
    "ConvergenceError",
]

__version__ = "0.1.0"
