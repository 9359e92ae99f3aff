"""Stage 1 — the model: a system's equations as compiled numerical kernels.

A :class:`~bhutils.system.FirstOrderSystem` holds sympy expressions.  The
solver needs, for fixed parameter values, f(x) and ∂f/∂x at many states, one
Runge–Kutta step of every shooting segment with its transition matrix, and
the controls and the cost integrand on a mesh.  :class:`Model` translates the
system to CasADi once (cached per system object) and builds those kernels on
demand (:mod:`bhutils.shooting`, compiled to machine code by
:mod:`bhutils.native`).  :class:`CompiledProblem` binds parameter values.

:class:`TwoPoint` is one two-point problem: a compiled system, a horizon and
the validated end values, with the index sets every later stage uses.

The model cache and the lazily built kernels are guarded by locks, so
several threads may solve problems of the same system at once.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import sympy as sp

from ..errors import SymbolError
from ..shooting import PointKernels, SegmentKernels, start_library
from ..system import FirstOrderSystem
from ..validation import boundary_values, check_horizon, parameter_values

__all__ = ["Model", "CompiledProblem", "TwoPoint", "compile", "system_of", "model_for"]


class Model:
    """Parameter-independent CasADi functions of one system, and its kernels (built once each).

    Attributes
    ----------
    system : FirstOrderSystem
    n : int
        Number of states.
    Faug, FJ, FdF, out : casadi.Function
        [f; C], (f, ∂f/∂x), (f, (∂f/∂x) f), (controls, C) as functions of (x, p).
    start_conditions : casadi.Function or None
        (g(x), ∂g/∂x) of the system's start conditions.
    control_names : tuple of str
    deps : list of set
        For each state, the states its right-hand side depends on.
    """

    def __init__(self, system: FirstOrderSystem):
        import casadi as ca

        from ..casadi_bridge import to_casadi

        if system.inputs:
            raise SymbolError(
                f"the system has exogenous inputs {sorted(map(str, system.inputs))}; "
                "substitute them (FirstOrderSystem.subs or numeric values) or make them states "
                "before solving a two-point problem"
            )
        self.system = system
        self._lock = threading.RLock()
        states, params = list(system.states), list(system.parameters)
        n, npar = len(states), len(params)
        self.n = n
        args = [states, params]
        if system.mass is None:
            self.sym = ca.SX
            x = ca.SX.sym("x", n)
            p = ca.SX.sym("p", npar)
            f = to_casadi(list(system.rhs), args, "rhs")(x, p)
            z = ca.SX(0, 1)
            alg = []
            jac_f = None
        else:
            # The mass matrix is factorised numerically at every evaluation (a QR linear-solver node):
            # a symbolic solve of a large matrix makes expressions too big to compile.
            self.sym = ca.MX
            x = ca.MX.sym("x", n)
            p = ca.MX.sym("p", npar)
            k = system.mass.shape[0]
            xs, ps, ys = ca.SX.sym("x", n), ca.SX.sym("p", npar), ca.SX.sym("y", k)
            # The mass matrix with its zeros structural (sympy lists it row by row): the QR
            # factorisation then works on its nonzeros only (173 of 42² for the 6-link arm).
            Ms = ca.sparsify(ca.reshape(to_casadi(list(system.mass), args, "mass")(xs, ps), k, k).T)
            mass_fn = ca.Function("mass", [xs, ps], [Ms])
            r_fn = to_casadi(list(system.rhs), args, "r")
            Mm = mass_fn(x, p)
            y = ca.solve(Mm, r_fn(x, p), "qr")
            f, z = y[:n], y[n:]
            alg = list(system.algebraic)
            # ∂y/∂x from the implicit function theorem, M ∂y/∂x = ∂(r − M ŷ)/∂x at ŷ = y, with the
            # sparse Jacobian of the residual built in SX.  CasADi's own MX Jacobian of the solve
            # differentiates the mass and rhs functions in forward mode with n dense directions,
            # which for the 6-link arm is 8.6 MB of C (minutes of compilation) against 1.3 MB.
            dres = ca.Function("dres", [xs, ys, ps], [ca.jacobian(r_fn(xs, ps) - ca.mtimes(Ms, ys), xs)])
            jac_f = ca.solve(Mm, dres(x, y, p), "qr")[:n, :]
        cost = system.cost
        zero = self.sym.zeros(1, 1)
        c = (to_casadi([sp.sympify(cost)], [states + alg, params], "cost")(ca.vertcat(x, z), p)
             if cost is not None else zero)
        names = list(system.controls)
        if names:
            u = to_casadi([sp.sympify(e) for e in system.controls.values()], [states + alg, params],
                          "controls")(ca.vertcat(x, z), p)
        else:
            u = self.sym(0, 1)
        self.control_names = tuple(names)
        self.p = p
        self.Faug = ca.Function("Faug", [x, p], [ca.vertcat(f, c)])
        Jf = ca.jacobian(f, x) if jac_f is None else jac_f
        #: ([f; C], ∂f/∂x): what a Runge–Kutta stage with its variational equation needs.
        self.FaugJ = ca.Function("FaugJ", [x, p], [ca.vertcat(f, c), Jf])
        self.FJ = ca.Function("FJ", [x, p], [f, Jf])
        self.FdF = ca.Function("FdF", [x, p], [f, ca.mtimes(Jf, f)])
        self.out = ca.Function("out", [x, p], [u, c])
        if system.start_conditions:
            xs, ps = ca.SX.sym("x", n), ca.SX.sym("p", npar)
            g = to_casadi(list(system.start_conditions), args, "start")(xs, ps)
            # Evaluated once per Newton iteration only: CasADi's virtual machine is fast enough.
            self.start_conditions = ca.Function("start", [xs, ps], [g, ca.densify(ca.jacobian(g, xs))])
        else:
            self.start_conditions = None
        self._maps: dict = {}
        self.deps = self._dependencies()

    def _dependencies(self) -> list[set]:
        s = self.system
        index = {x: i for i, x in enumerate(s.states)}
        if s.mass is not None:
            # ẋ comes from a linear solve: every state may enter every equation.
            return [set(range(self.n)) for _ in range(self.n)]
        return [{index[v] for v in e.free_symbols if v in index} for e in s.rhs]

    def _cached(self, key, build):
        with self._lock:
            if key not in self._maps:
                self._maps[key] = build()
            return self._maps[key]

    def layers(self, known: frozenset) -> list[tuple[list[int], list[int]]]:
        """The order in which a guess recovers states from ``known`` ones (see :mod:`.seeding`).

        Each layer is (E, U): the known states E whose equations involve the
        still-unknown states U, which the layer fixes.
        """
        def build():
            plan, have = [], set(known)
            for _ in range(self.n):
                E = sorted(i for i in have if self.deps[i] - have)
                U = sorted(set().union(*(self.deps[i] - have for i in E))) if E else []
                if not U:
                    break
                plan.append((E, U))
                have |= set(U)
            return plan

        return self._cached(("layers", known), build)

    def kernels(self, M: int) -> SegmentKernels:
        """The compiled shooting kernels for M segments (built once per M)."""
        return self._cached(("segments", int(M)), lambda: SegmentKernels(self, int(M)))

    def start_library(self):
        """Begin compiling the kernels in a child process, once (:func:`~bhutils.shooting.start_library`).

        The driver starts it before its seeding collocations, which need no kernels, so that
        the compiler runs meanwhile; :attr:`library` waits for it.
        """
        return self._cached("library-build", lambda: start_library(self))

    @property
    def library(self) -> dict:
        """Every compiled kernel of the system, one native library (:meth:`start_library`'s, waited for once)."""
        def load():
            names, build = self.start_library()
            return dict(zip(names, build.functions()))

        return self._cached("library", load)

    def library_compiling(self) -> bool:
        """Whether the compiler started by :meth:`start_library` is still running."""
        with self._lock:
            if "library" in self._maps or "library-build" not in self._maps:
                return False
            return not self._maps["library-build"][1].done()

    @property
    def points(self) -> PointKernels:
        """The compiled point-wise kernels (built once)."""
        return self._cached("points", lambda: PointKernels(self))


_MODELS: dict[int, tuple] = {}
_MODELS_LOCK = threading.Lock()


def model_for(system: FirstOrderSystem) -> Model:
    """The (cached) :class:`Model` of a system object."""
    key = id(system)
    with _MODELS_LOCK:
        hit = _MODELS.get(key)
        if hit is not None and hit[0]() is system:
            return hit[1]
    model = Model(system)  # outside the lock: building takes a while and needs no shared state
    with _MODELS_LOCK:
        hit = _MODELS.get(key)
        if hit is not None and hit[0]() is system:
            return hit[1]
        _MODELS[key] = (weakref.ref(system), model)
        weakref.finalize(system, _MODELS.pop, key, None)
    return model


def system_of(problem) -> FirstOrderSystem:
    """The FirstOrderSystem of a problem (a system, a CompiledProblem or an object with ``.system``)."""
    if isinstance(problem, CompiledProblem):
        return problem.system
    if isinstance(problem, FirstOrderSystem):
        return problem
    sys_ = getattr(problem, "system", None)
    if isinstance(sys_, FirstOrderSystem):
        return sys_
    raise TypeError(
        f"expected a FirstOrderSystem (from kinematic_optimal_control, dynamic_optimal_control or a "
        f"classical form), a CompiledProblem, or an object with .system; got {type(problem).__name__}"
    )


class CompiledProblem:
    """A system translated to CasADi once, with its parameter values bound.

    Built by :func:`compile`; pass it to :func:`bhutils.solve` instead of the
    system to reuse the compiled functions (the translation is also cached per
    system object).
    """

    def __init__(self, system: FirstOrderSystem, parameters: Mapping | None = None, _model=None):
        self.system = system
        self.parameters = parameter_values(system.parameters, parameters)
        self.model = _model if _model is not None else model_for(system)
        self.p = np.array([self.parameters[s] for s in system.parameters], dtype=float)

    @property
    def states(self):
        return self.system.states

    @property
    def n(self):
        return len(self.system.states)

    def __repr__(self):
        return f"CompiledProblem({self.system!r}, parameters={ {str(k): v for k, v in self.parameters.items()} })"


def compile(problem, parameters: Mapping | None = None) -> CompiledProblem:  # noqa: A001 - the natural name
    """Translate ``problem`` to CasADi (once per system) and bind parameter values.

    The result can be passed to :func:`bhutils.solve` in place of the system.
    """
    if isinstance(problem, CompiledProblem):
        if parameters is None:
            return problem
        return CompiledProblem(problem.system, parameters, _model=problem.model)
    system = system_of(problem)
    parameter_values(system.parameters, parameters)  # a clear error before the translation
    return CompiledProblem(system, parameters)


@dataclass(frozen=True, eq=False)
class TwoPoint:
    """One two-point problem: a compiled system on [0, T] with validated end values.

    Attributes
    ----------
    cp : CompiledProblem
    T : float
    start, end : dict
        {state symbol: value} for exactly ``fixed_start`` / ``fixed_end``.
    S, E : ndarray of int
        Indices of the fixed start / end states.
    s_val, e_val : ndarray
        Their values.
    scale : float
        The largest coordinate change between the ends (at least 0.1): the size
        of the motion, which random guesses are scaled by.
    """

    cp: CompiledProblem
    T: float
    start: dict
    end: dict
    S: np.ndarray
    s_val: np.ndarray
    E: np.ndarray
    e_val: np.ndarray
    scale: float

    @property
    def n(self) -> int:
        return self.cp.n

    @property
    def system(self) -> FirstOrderSystem:
        return self.cp.system

    @property
    def model(self) -> Model:
        return self.cp.model

    @property
    def n_start_conditions(self) -> int:
        return len(self.cp.system.start_conditions)

    @classmethod
    def build(cls, cp: CompiledProblem, T, start, end) -> "TwoPoint":
        from ..errors import BHError

        system = cp.system
        T = check_horizon(T)
        start = boundary_values(system.states, start, system.fixed_start, "start")
        end = boundary_values(system.states, end, system.fixed_end, "end")
        idx = {s: i for i, s in enumerate(system.states)}
        S = np.array([idx[s] for s in system.fixed_start], dtype=int)
        E = np.array([idx[s] for s in system.fixed_end], dtype=int)
        nC = len(system.start_conditions)
        if len(S) + nC + len(E) != cp.n:
            extra = f" + {nC} start conditions" if nC else ""
            raise BHError(
                f"the two-point problem is not square: {len(S)} start{extra} + {len(E)} end conditions "
                f"for {cp.n} states; a system of necessary conditions fixes as many values as it has states"
            )
        coords = system.coordinates or system.fixed_start
        span = [abs(end.get(c, 0.0) - start.get(c, 0.0)) for c in coords if c in start or c in end]
        return cls(cp=cp, T=T, start=start, end=end, S=S, s_val=np.array([start[s] for s in system.fixed_start]),
                   E=E, e_val=np.array([end[s] for s in system.fixed_end]),
                   scale=max(max(span, default=0.0), 0.1))
