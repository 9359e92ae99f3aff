"""Exceptions raised by :mod:`bhutils` for bad input or failed solves.

Every error is a :class:`ValueError` subclass, so ``except ValueError`` catches
all of them, while the subclasses let callers tell a singular matrix from an
unknown symbol or an unconverged boundary-value problem.
"""

from __future__ import annotations

__all__ = [
    "BHError",
    "ShapeError",
    "SymbolError",
    "SingularError",
    "CostError",
    "ConvergenceError",
]


class BHError(ValueError):
    """Base class of every error raised by bhutils for bad input."""


class ShapeError(BHError):
    """A matrix, vector or array has the wrong shape."""


class SymbolError(BHError):
    """An expression mentions symbols it may not depend on, or symbols clash."""


class SingularError(BHError):
    """A matrix that must be invertible (Ψ, a Hessian, a mass matrix) is singular."""


class CostError(BHError):
    """A cost integrand is not admissible (wrong dependence or not convex)."""


class ConvergenceError(BHError):
    """A numerical solve did not converge; carries the unconverged attempt."""

    def __init__(self, message: str, solution=None):
        super().__init__(message)
        self.solution = solution
