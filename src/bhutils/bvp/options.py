"""The options of :func:`bhutils.solve`, as one validated dataclass.

Every keyword ``solve`` accepts is a field of :class:`SolveOptions`; an unknown
keyword is refused with the list of valid ones, and an option that the chosen
method cannot use is refused with the method that can.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields, replace

from ..errors import BHError
from ..validation import (check_choice, check_flag, check_number, check_positive_int, check_progress, check_seed,
                          check_tolerance)

__all__ = ["SolveOptions", "DEFAULT_STARTS", "METHODS"]

#: Seeds tried when ``starts`` is not given and there is no guess.
DEFAULT_STARTS = 6
METHODS = ("indirect", "direct", "solve_bvp")
#: Aliases kept from earlier releases.
_ALIASES = {"direct_intervals": "collocation_intervals", "direct_tol": "collocation_tol"}


@dataclass(frozen=True)
class SolveOptions:
    """Options of :func:`bhutils.solve`.

    Attributes
    ----------
    method : {"indirect", "direct", "solve_bvp"}
        Indirect multiple shooting (default), LG direct collocation
        (:func:`bhutils.direct.solve_direct`), or scipy's ``solve_bvp``.
    starts : int or None
        Number of seeds (default :data:`DEFAULT_STARTS`, or 1 with a guess).
        Seed i is the same for every ``starts`` ≥ i + 1, and each seed gets
        the same budget, so more starts never give a costlier result.
    tol : float
        Max-norm residual of the boundary and continuity equations; the mesh
        is refined until the integration-error estimate is below tol/10.
    verify_tol : float
        Limit of the independent verification's relative deviations and corrections.
    segments, steps : int
        Shooting segments (16) and RK8 steps per segment (2; the global phase uses half).
    max_segments : int
        Largest number of segments escalation may use (128).
    max_nodes : int
        Largest mesh (RK steps + 1) the refinement may use.
    max_iter : int
        Newton iterations per phase.
    seeding : {"collocation", "random"}
        Where seeds come from (see :mod:`bhutils.bvp.seeding`); "direct" is an alias of "collocation".
    collocation_intervals, collocation_tol : int, float
        Grid and IPOPT tolerance of the seeding collocation (3, 1e-2).
    on_singular : {"perturb", "raise"}
        What to do at a start where the necessary conditions are singular.
    amplitude : float
        Size of the random perturbations relative to the motion.
    seed : int
        Seed of every random choice (results are deterministic given it).
    raise_on_failure : bool
        Raise :class:`~bhutils.errors.ConvergenceError` (carrying the best attempt) when
        no extremal is verified; otherwise return it with ``converged=False``.
    progress : bool or callable
        True prints one line per seed; a callable gets ``(i, k, cost or None, message)``:
        seed i of the k seeds of the search (the ``starts``, start 0's mirror image and
        any edge probes).
    verbose : bool
        Same as ``progress=True``.
    nodes : int
        Initial mesh of ``method="solve_bvp"``.
    intervals : int or None
        Grid of ``method="direct"`` (default 20).
    representatives : bool or None
        Search the representatives of the end configuration when the basis
        declares angles or chart equivalences (None: when declared; False: the
        end point as a chart point only; see :mod:`bhutils.bvp.representatives`).
    """

    method: str = "indirect"
    starts: int | None = None
    tol: float = 1e-9
    verify_tol: float = 1e-6
    segments: int = 16
    steps: int = 2
    max_segments: int = 128
    max_nodes: int = 20000
    max_iter: int = 30
    seeding: str = "collocation"
    collocation_intervals: int = 3
    collocation_tol: float = 1e-2
    on_singular: str = "perturb"
    amplitude: float = 0.3
    seed: int = 0
    raise_on_failure: bool = True
    progress: bool | Callable | None = None
    verbose: bool = False
    nodes: int = 41
    intervals: int | None = None
    representatives: bool | None = None

    def __post_init__(self):
        check_choice(self.method, "method", METHODS)
        if self.starts is not None:
            check_positive_int(self.starts, "starts")
        check_tolerance(self.tol, "tol")
        check_tolerance(self.verify_tol, "verify_tol")
        for name in ("segments", "steps", "max_segments", "max_iter", "collocation_intervals", "nodes"):
            check_positive_int(getattr(self, name), name)
        check_positive_int(self.max_nodes, "max_nodes", 3)
        if self.intervals is not None:
            check_positive_int(self.intervals, "intervals")
        seeding = "collocation" if self.seeding == "direct" else self.seeding
        object.__setattr__(self, "seeding", check_choice(seeding, "seeding", ("collocation", "random")))
        check_tolerance(self.collocation_tol, "collocation_tol")
        check_choice(self.on_singular, "on_singular", ("perturb", "raise"))
        if check_number(self.amplitude, "amplitude") < 0:
            raise BHError(f"amplitude must be ≥ 0; got {self.amplitude}")
        object.__setattr__(self, "seed", check_seed(self.seed))
        check_flag(self.raise_on_failure, "raise_on_failure")
        check_progress(self.progress)
        if self.segments * self.steps + 1 > self.max_nodes:
            raise BHError(f"segments × steps + 1 = {self.segments * self.steps + 1} exceeds max_nodes = "
                          f"{self.max_nodes}; lower segments or steps, or raise max_nodes")
        if self.representatives not in (None, True, False):
            raise BHError(f"representatives must be None, True or False; got {self.representatives!r}")
        if self.max_segments < self.segments:
            object.__setattr__(self, "max_segments", self.segments)

    @classmethod
    def from_call(cls, base: "SolveOptions | None" = None, **kwargs) -> "SolveOptions":
        """Options from keyword arguments (over ``base``); unknown keywords are refused."""
        valid = {f.name for f in fields(cls)}
        given = {}
        for k, v in kwargs.items():
            k = _ALIASES.get(k, k)
            if k not in valid:
                raise TypeError(f"solve() got an unknown option {k!r}; the options are {', '.join(sorted(valid))}")
            given[k] = v
        return replace(base or cls(), **given)

    def given(self) -> dict:
        """The options that differ from the defaults."""
        default = SolveOptions()
        return {f.name: getattr(self, f.name) for f in fields(self)
                if getattr(self, f.name) != getattr(default, f.name)}

    @property
    def report(self) -> Callable | None:
        """The progress callback, or None."""
        if callable(self.progress):
            return self.progress
        if self.progress is True or self.verbose:
            def show(i, k, cost, msg):
                print(f"seed {i + 1}/{k}: " + (f"cost {cost:.12g}" if cost is not None else msg), flush=True)
            return show
        return None
