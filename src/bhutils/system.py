"""One first-order system type shared by every formulation.

Mechanics (eqs. 5–6), Theorem 1 (eqs. 9–11), Theorem 2 (eqs. 13, 14, 24) and
the classical multiplier forms all produce a :class:`FirstOrderSystem`: a list
of state symbols x and sympy right-hand sides f(x) with ẋ = f(x).  It carries
what the solvers need (which states are fixed at the ends, the cost integrand,
how to recover the controls) and compiles itself to fast numerical code.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np
import sympy as sp

from .errors import ShapeError, SymbolError
from .validation import symbol_name

__all__ = ["FirstOrderSystem", "ControlProblem", "NumericSystem", "MassMatrixNumericSystem", "symbol_name"]

#: The kinds of optimal-control problem a system can be derived from (paper §4 and §5).
PROBLEM_KINDS = ("kinematic", "dynamic")


#: The kinds of optimal-control problem a system can be derived from (paper §4 and §5).
PROBLEM_KINDS = ("kinematic", "dynamic")


def symbol_name(x) -> str:
    """The name ``str(x)`` that a symbol (or a string standing for one) is matched by.

    For plain Symbols it reads ``.name`` instead of running SymPy's printer
    (about 20 µs): the solvers match endpoint and parameter dicts by name on
    every call.
    """
    if isinstance(x, str):
        return x
    if type(x) is sp.Symbol:
        return x.name
    return str(x)


@dataclass(frozen=True, eq=False)
class ControlProblem:
    """The optimal-control problem that a system of necessary conditions was derived from.

    The indirect solver needs only the equations; the direct cross-check
    (:mod:`bhutils.direct`) and the default seeding transcribe this original
    problem instead, so every builder of necessary conditions records it.

    Attributes
    ----------
    kind : str
        ``"kinematic"`` (§4: minimise ∫ C(q, u^I) dt subject to q̇ = Φ_I u^I) or
        ``"dynamic"`` (§5: minimise ∫ g(q, q̇, Q) dt subject to eq. 5).
    basis : QuasiBasis
        The quasi-basis, constraint rows first.
    cost : sympy.Expr
        The cost as the user gave it (before any rewriting).
    lagrangian : sympy.Expr or None
        The unconstrained L(q, q̇) of a dynamic problem.
    parameters : tuple of Symbol
        Constants of the Lagrangian or the cost beyond ``basis.parameters``.
    values : dict
        Parameters already replaced by numbers or expressions in the derived
        system (:meth:`FirstOrderSystem.subs`); a transcription applies them too.
    """

    kind: str
    basis: Any
    cost: Any
    lagrangian: Any = None
    parameters: tuple = ()
    values: Mapping = field(default_factory=dict)

    def __post_init__(self):
        if self.kind not in PROBLEM_KINDS:
            raise ValueError(f"kind must be one of {PROBLEM_KINDS}; got {self.kind!r}")
        object.__setattr__(self, "parameters", tuple(self.parameters))
        object.__setattr__(self, "values", dict(self.values))


@dataclass(frozen=True)
class FirstOrderSystem:
    """A first-order ODE system ẋ = f(x; p) with sympy right-hand sides.

    Attributes
    ----------
    states : tuple of Symbol
        The state vector x.
    rhs : sympy.Matrix
        f(x), one entry per state.
    parameters : tuple of Symbol
        Constants that must be given numbers before numerical use.
    inputs : tuple of Symbol
        Exogenous inputs (applied quasi-forces) that ``rhs`` may contain.
    name : str
        A short description, e.g. ``"Boltzmann-Hamel (eqs. 5-6)"``.
    fixed_start, fixed_end : tuple of Symbol
        States prescribed at t = 0 and t = T in a two-point problem.
    controls : dict
        Control name → expression in the states (u^I for kinematic problems,
        the forces Q_I of eq. 5 for dynamic ones).
    cost : sympy.Expr or None
        The running cost as a function of the states.
    coordinates : tuple of Symbol
        The configuration coordinates q among the states.
    formulation : str
        Which equations these are, e.g. ``"boltzmann-hamel"`` (eqs. 5–6),
        ``"kinematic-boltzmann-hamel"`` (Theorem 1), ``"dynamic-boltzmann-hamel"``
        (Theorem 2), ``"kinematic-pmp"``, ``"kinematic-lagrange-multipliers"``,
        ``"vakonomic"``, ``"lagrange-multipliers"``, ``"dynamic-euler-poisson"``.
    count_formula : str
        The paper's count of the equations, e.g. ``"2n"``, ``"4n-2m"``.
    basis : QuasiBasis or None
        The quasi-basis the equations were derived in.
    problem : ControlProblem or None
        The original optimal-control problem (None for mechanics and hand-made systems).
    multipliers : tuple of Symbol
        The states that are constraint multipliers μ_σ.
    costates : tuple of Symbol
        The states that are costates p of a minimum-principle form.
    hessian : sympy.Matrix or None
        ∂²C/∂u^I∂u^J (Theorem 1) or ∂²C/∂a^A∂a^B (Theorem 2): the matrix whose
        invertibility makes the equations explicit.
    kappa : tuple of sympy.Expr
        κ_J of eq. (12) in the states (Theorem 2).
    hamiltonian : sympy.Expr or None
        The minimum-principle Hamiltonian (Pontryagin forms).
    accelerations : tuple of Symbol
        The unknown accelerations of a mass-matrix form (q̈), as named in ``algebraic`` rows.
    mass : sympy.Matrix or None
        Mass-matrix (descriptor) form, as sympy's ``KanesMethod.mass_matrix_full``:
        ``mass · (ẋ, z) = rhs`` where z are ``algebraic`` unknowns (multipliers)
        eliminated pointwise.  ``None`` means explicit, ẋ = rhs.
    algebraic : tuple of Symbol
        The algebraic unknowns z of the mass-matrix form.
    start_conditions : tuple of sympy.Expr
        Expressions in the states (and parameters) that must vanish at t = 0 in
        a two-point problem, besides ``fixed_start``: the constraints
        a^σ_i(q) q̇^i of a multiplier form, whose equations carry only their
        time derivatives.
    """

    states: tuple
    rhs: sp.Matrix
    parameters: tuple = ()
    inputs: tuple = ()
    name: str = ""
    fixed_start: tuple = ()
    fixed_end: tuple = ()
    controls: Mapping = field(default_factory=dict)
    cost: Any = None
    coordinates: tuple = ()
    formulation: str = ""
    count_formula: str = ""
    basis: Any = None
    problem: ControlProblem | None = None
    multipliers: tuple = ()
    costates: tuple = ()
    hessian: Any = None
    kappa: tuple = ()
    hamiltonian: Any = None
    accelerations: tuple = ()
    mass: Any = None
    algebraic: tuple = ()
    start_conditions: tuple = ()

    def __post_init__(self):
        states = tuple(self.states)
        rhs = sp.Matrix(self.rhs)
        k = len(states) + len(tuple(self.algebraic))
        if rhs.shape != (k, 1):
            raise ShapeError(f"rhs must have one entry per state and algebraic unknown ({k}); got shape {rhs.shape}")
        if self.mass is not None:
            mass = sp.Matrix(self.mass)
            if mass.shape != (k, k):
                raise ShapeError(f"mass must be {k}×{k}; got {mass.shape}")
            object.__setattr__(self, "mass", mass)
        elif self.algebraic:
            raise ShapeError("algebraic unknowns need a mass matrix")
        object.__setattr__(self, "algebraic", tuple(self.algebraic))
        if len(set(states)) != len(states):
            raise SymbolError("states must be distinct symbols")
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "rhs", rhs)
        object.__setattr__(self, "parameters", tuple(self.parameters))
        object.__setattr__(self, "inputs", tuple(self.inputs))
        object.__setattr__(self, "fixed_start", tuple(self.fixed_start))
        object.__setattr__(self, "fixed_end", tuple(self.fixed_end))
        object.__setattr__(self, "coordinates", tuple(self.coordinates))
        object.__setattr__(self, "controls", dict(self.controls))
        for name in ("multipliers", "costates", "kappa", "accelerations"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        stray = [s for s in self.multipliers + self.costates if s not in states]
        if stray:
            raise SymbolError(f"multipliers and costates must be states; these are not: {sorted(map(str, stray))}")
        if self.problem is not None and not isinstance(self.problem, ControlProblem):
            raise TypeError(f"problem must be a ControlProblem or None; got {type(self.problem).__name__}")
        conditions = tuple(sp.sympify(c) for c in self.start_conditions)
        stray = set().union(*[c.free_symbols for c in conditions]) - set(states) - set(self.parameters)
        if stray:
            raise SymbolError(f"start_conditions mention symbols that are not states or parameters: "
                              f"{sorted(map(str, stray))}")
        object.__setattr__(self, "start_conditions", conditions)
        allowed = set(states) | set(self.parameters) | set(self.inputs)
        unknown = (rhs.free_symbols | (self.mass.free_symbols if self.mass is not None else set())) - allowed
        if unknown:
            raise SymbolError(
                f"right-hand side mentions symbols that are not states, parameters or inputs: "
                f"{sorted(map(str, unknown))}"
            )

    # ----------------------------------------------------------------- views
    @property
    def size(self) -> int:
        """The number of first-order differential equations (states)."""
        return len(self.states)

    @property
    def count(self) -> int:
        """Equations the formulation carries: differential plus algebraic (e.g. 2n + m)."""
        return len(self.states) + len(self.algebraic)

    def __len__(self) -> int:
        return self.size

    @property
    def n(self) -> int | None:
        """The number n of coordinates of the basis (None without a basis)."""
        return None if self.basis is None else self.basis.n

    @property
    def m(self) -> int | None:
        """The number m of constraints of the basis (None without a basis)."""
        return None if self.basis is None else self.basis.m

    @property
    def kind(self) -> str | None:
        """``"kinematic"`` or ``"dynamic"`` for optimal-control systems, None otherwise."""
        return None if self.problem is None else self.problem.kind

    def as_dict(self) -> dict:
        """{state: rhs} — convenient for comparing with printed equations."""
        return dict(zip(self.states, self.rhs))

    def __getitem__(self, state) -> sp.Expr:
        """The right-hand side of one state's equation."""
        try:
            return self.rhs[self.states.index(state)]
        except ValueError:
            raise KeyError(f"{state} is not a state of this system") from None

    def equations(self) -> list[sp.Eq]:
        """The equations as ``Eq(ẋ_k, f_k)`` with a dotted symbol on the left."""
        return [sp.Eq(sp.Symbol(r"\dot{" + sp.latex(x) + "}"), f) for x, f in zip(self.states, self.rhs)]

    def _repr_latex_(self) -> str:
        rows = r" \\ ".join(
            r"\dot{%s} &= %s" % (sp.latex(x), sp.latex(f)) for x, f in zip(self.states, self.rhs)
        )
        return r"$\begin{aligned}" + rows + r"\end{aligned}$"

    def __repr__(self) -> str:
        return f"FirstOrderSystem({self.name!r}, {self.size} states: {', '.join(map(str, self.states))})"

    # ----------------------------------------------------------- transforms
    def subs(self, values: Mapping) -> "FirstOrderSystem":
        """Substitute parameter values (or expressions) everywhere; returns a new system."""
        values = dict(values)
        bad = set(values) - set(self.parameters)
        if bad:
            raise SymbolError(f"subs() only replaces parameters; not parameters: {sorted(map(str, bad))}")
        params = tuple(p for p in self.parameters if p not in values)
        # Values may be expressions in new symbols (I_xx = I_yy = I_zz = I): those become parameters.
        introduced = set().union(*[sp.sympify(v).free_symbols for v in values.values()]) if values else set()
        params += tuple(sorted(introduced - set(params) - set(self.states) - set(self.inputs), key=str))
        return replace(
            self,
            rhs=self.rhs.subs(values),
            mass=None if self.mass is None else self.mass.subs(values),
            parameters=params,
            controls={k: sp.sympify(v).subs(values) for k, v in self.controls.items()},
            cost=None if self.cost is None else sp.sympify(self.cost).subs(values),
            start_conditions=tuple(c.subs(values) for c in self.start_conditions),
            hessian=None if self.hessian is None else self.hessian.subs(values),
            kappa=tuple(sp.sympify(k).subs(values) for k in self.kappa),
            hamiltonian=None if self.hamiltonian is None else sp.sympify(self.hamiltonian).subs(values),
            problem=None if self.problem is None else replace(
                self.problem, values={**self.problem.values, **values}),
        )

    def time_derivative(self, expr):
        """d/dt of an expression (or matrix) in the states along the flow: ∂expr/∂x · f(x)."""
        if self.mass is not None:
            raise ValueError("time_derivative() needs an explicit system; this one is in mass-matrix form")
        expr = sp.sympify(expr)
        if isinstance(expr, sp.MatrixBase):
            return expr.applyfunc(self.time_derivative)
        return sum((sp.diff(expr, x) * f for x, f in zip(self.states, self.rhs)), sp.Integer(0))

    def jacobian(self) -> sp.Matrix:
        """∂f/∂x, symbolically (explicit systems only)."""
        if self.mass is not None:
            raise ValueError("jacobian() needs an explicit system; this one is in mass-matrix form")
        return self.rhs.jacobian(self.states)

    def numeric(self, parameters: Mapping | None = None, inputs: Mapping | None = None) -> "NumericSystem":
        """Compile to vectorised numpy callables (common subexpressions eliminated).

        Parameters
        ----------
        parameters : mapping
            A number for every symbol in :attr:`parameters`.
        inputs : mapping
            Constant numbers for the inputs, if the system has any.
        """
        values = _numeric_values(self.parameters, parameters, "parameters")
        values.update(_numeric_values(self.inputs, inputs, "inputs"))
        rhs = self.rhs.subs(values)
        cost = None if self.cost is None else sp.sympify(self.cost).subs(values)
        controls = {k: sp.sympify(v).subs(values) for k, v in self.controls.items()}
        if self.mass is None:
            return NumericSystem(self, rhs, rhs.jacobian(self.states), cost, controls)
        return MassMatrixNumericSystem(self, self.mass.subs(values), rhs, cost, controls)


def _numeric_values(symbols: Sequence, given: Mapping | None, what: str) -> dict:
    given = dict(given or {})
    missing = [s for s in symbols if s not in given]
    extra = [s for s in given if s not in symbols]
    if missing:
        raise SymbolError(f"numeric() needs values for the {what} {sorted(map(str, missing))}")
    if extra:
        raise SymbolError(f"numeric() got values for unknown {what} {sorted(map(str, extra))}")
    out = {}
    for k, v in given.items():
        fv = float(v)
        if not np.isfinite(fv):
            raise ValueError(f"value for {k} is not finite: {v}")
        out[k] = fv
    return out


def _lambdify_vector(args, exprs: Sequence[sp.Expr]) -> Callable:
    """Lambdify a list of expressions with CSE; the result broadcasts constants."""
    raw = sp.lambdify(args, list(exprs), modules="numpy", cse=True)

    def f(*vals):
        out = raw(*vals)
        shape = np.broadcast(*vals).shape if vals else ()
        return np.array([np.broadcast_to(np.asarray(o, dtype=float), shape) for o in out])

    return f


class NumericSystem:
    """Numerical callables of a :class:`FirstOrderSystem` with parameters fixed.

    ``f(t, x)`` and ``jac(t, x)`` accept x of shape (n,) for ``solve_ivp`` or
    (n, k) for ``solve_bvp`` and return arrays of shape (n,)/(n, k) and
    (n, n)/(n, n, k).
    """

    def __init__(self, system: FirstOrderSystem, rhs: sp.Matrix, jac: sp.Matrix, cost, controls: Mapping):
        self.system = system
        self.states = system.states
        self.n = len(system.states)
        self._f = _lambdify_vector(self.states, list(rhs))
        self._jac = _lambdify_vector(self.states, list(jac))
        self._cost = None if cost is None else _lambdify_vector(self.states, [cost])
        self.control_names = tuple(controls)
        self._controls = _lambdify_vector(self.states, list(controls.values())) if controls else None

    def f(self, t, x):
        x = np.asarray(x, dtype=float)
        return self._f(*x)

    def jac(self, t, x):
        x = np.asarray(x, dtype=float)
        J = self._jac(*x)
        return J.reshape((self.n, self.n) + x.shape[1:])

    def cost(self, x):
        """Running cost at states x (shape (n,) or (n, k))."""
        if self._cost is None:
            raise ValueError("this system has no cost integrand")
        return self._cost(*np.asarray(x, dtype=float))[0]

    def controls(self, x):
        """Controls at states x, shape (n_controls,) or (n_controls, k)."""
        if self._controls is None:
            return np.zeros((0,) + np.shape(x)[1:])
        return self._controls(*np.asarray(x, dtype=float))


class MassMatrixNumericSystem(NumericSystem):
    """Numerical callables of a mass-matrix system M(x)(ẋ, z) = r(x).

    ẋ is the first block of M⁻¹r, solved point by point; its Jacobian follows
    from ∂(M⁻¹r)/∂x_k = M⁻¹(∂r/∂x_k − ∂M/∂x_k · M⁻¹r).
    """

    def __init__(self, system: FirstOrderSystem, mass: sp.Matrix, rhs: sp.Matrix, cost, controls: Mapping):
        self.system = system
        self.states = system.states
        self.n = len(system.states)
        self.k = mass.shape[0]
        self._M = _lambdify_vector(self.states, list(mass))
        self._r = _lambdify_vector(self.states, list(rhs))
        self._dM = _lambdify_vector(self.states, list(sp.derive_by_array(sp.Array(mass), self.states).reshape(self.n * self.k * self.k)))
        self._dr = _lambdify_vector(self.states, list(rhs.jacobian(self.states)))
        self._cost = None if cost is None else _lambdify_vector(self.states, [cost])
        self.control_names = tuple(controls)
        self._controls = _lambdify_vector(self.states, list(controls.values())) if controls else None

    def _solve(self, x):
        x = np.asarray(x, dtype=float)
        batch = x.shape[1:]
        M = np.moveaxis(self._M(*x).reshape((self.k, self.k) + batch), (0, 1), (-2, -1))
        r = np.moveaxis(self._r(*x).reshape((self.k,) + batch), 0, -1)
        y = np.linalg.solve(M, r[..., None])[..., 0]
        return x, batch, M, y

    def f(self, t, x):
        _, _, _, y = self._solve(x)
        return np.moveaxis(y, -1, 0)[: self.n]

    def algebraic(self, x):
        """The algebraic unknowns z (e.g. the multipliers λ) at states x."""
        _, _, _, y = self._solve(x)
        return np.moveaxis(y, -1, 0)[self.n :]

    def jac(self, t, x):
        x, batch, M, y = self._solve(x)
        # dM[k_state] has shape (k, k); Array.diff puts the differentiation index first.
        dM = np.moveaxis(self._dM(*x).reshape((self.n, self.k, self.k) + batch), (0, 1, 2), (-3, -2, -1))
        dr = np.moveaxis(self._dr(*x).reshape((self.k, self.n) + batch), (0, 1), (-2, -1))
        rhs = dr - np.einsum("...sij,...j->...is", dM, y)
        dy = np.linalg.solve(M, rhs)
        return np.moveaxis(dy[..., : self.n, :], (-2, -1), (0, 1))
