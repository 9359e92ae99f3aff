"""Unit tests of bhutils.system.FirstOrderSystem and its numerical compilation."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings, strategies as st

from bhutils import FirstOrderSystem, ShapeError, SymbolError

x, y, z = sp.symbols("x y z", real=True)
p, w = sp.symbols("p w", positive=True)
F = sp.Symbol("F")


@pytest.fixture(scope="module")
def system():
    # a constant entry (ẋ = 1), a parameter, an input, and a state-independent Jacobian column
    rhs = [1, x * y**2 + p * sp.sin(x) + F, sp.exp(-z) * y - w * x]
    return FirstOrderSystem((x, y, z), rhs, parameters=(p, w), inputs=(F,), name="test", cost=x**2 + F * y)


@pytest.fixture(scope="module")
def numeric(system):
    return system.numeric(parameters={p: 0.7, w: 2}, inputs={F: -0.3})


def _f_exact(X):
    X = np.asarray(X, dtype=float)
    x_, y_, z_ = X
    return np.array([np.ones_like(x_), x_ * y_**2 + 0.7 * np.sin(x_) - 0.3, np.exp(-z_) * y_ - 2 * x_])


def test_views(system):
    assert system.size == len(system) == 3
    assert system[y] == x * y**2 + p * sp.sin(x) + F
    assert system.as_dict()[x] == 1
    assert len(system.equations()) == 3 and isinstance(system.equations()[0], sp.Eq)
    assert "test" in repr(system) and system._repr_latex_().startswith("$")
    with pytest.raises(KeyError, match="not a state"):
        system[p]


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=3, max_size=3))
def test_f_single_state(numeric, X):
    out = numeric.f(0.0, np.array(X))
    assert out.shape == (3,)
    assert np.allclose(out, _f_exact(X), rtol=1e-13, atol=1e-13)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=3, max_size=3))
def test_jacobian_against_finite_differences(numeric, X):
    X = np.array(X)
    J = numeric.jac(0.0, X)
    assert J.shape == (3, 3)
    h = 1e-6
    fd = np.column_stack([(_f_exact(X + h * e) - _f_exact(X - h * e)) / (2 * h) for e in np.eye(3)])
    assert np.allclose(J, fd, rtol=1e-6, atol=1e-6)


def test_jacobian_against_symbolic(system, numeric):
    Jsym = system.jacobian().subs({p: 0.7, w: 2, F: -0.3})
    assert Jsym[0, :] == sp.zeros(1, 3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        X = rng.uniform(-2, 2, 3)
        want = np.array(Jsym.subs(dict(zip((x, y, z), X))), dtype=float)
        assert np.allclose(numeric.jac(0.0, X), want, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("k", [1, 4])
def test_vectorised_shapes(numeric, k):
    rng = np.random.default_rng(k)
    X = rng.uniform(-2, 2, (3, k))
    f = numeric.f(0.0, X)
    assert f.shape == (3, k)
    assert np.allclose(f[0], 1.0)  # the constant entry is broadcast
    assert np.allclose(f, _f_exact(X))
    J = numeric.jac(0.0, X)
    assert J.shape == (3, 3, k)
    for j in range(k):
        assert np.allclose(J[:, :, j], numeric.jac(0.0, X[:, j]))
    assert np.allclose(J[0], 0.0) and np.allclose(J[2, 2], -np.exp(-X[2]) * X[1])
    c = numeric.cost(X)
    assert c.shape == (k,) and np.allclose(c, X[0] ** 2 - 0.3 * X[1])


def test_all_constant_system():
    S = FirstOrderSystem((x, y), [1, -2])
    N = S.numeric()
    assert np.allclose(N.f(0, np.zeros(2)), [1, -2])
    assert N.f(0, np.zeros((2, 5))).shape == (2, 5)
    assert N.jac(0, np.zeros((2, 5))).shape == (2, 2, 5)
    assert np.all(N.jac(0, np.zeros(2)) == 0)
    with pytest.raises(ValueError, match="no cost"):
        N.cost(np.zeros(2))
    assert N.controls(np.zeros((2, 3))).shape == (0, 3)


def test_controls():
    S = FirstOrderSystem((x, y), [y, -x], controls={"w": 2 * y, "v": sp.Integer(1)})
    N = S.numeric()
    assert N.control_names == ("w", "v")
    out = N.controls(np.array([[1.0, 2.0], [3.0, 4.0]]))
    assert out.shape == (2, 2) and np.allclose(out, [[6, 8], [1, 1]])


def test_numeric_bad_values(system):
    with pytest.raises(SymbolError, match="needs values.*w"):
        system.numeric(parameters={p: 1.0}, inputs={F: 0})
    with pytest.raises(SymbolError, match="needs values.*F"):
        system.numeric(parameters={p: 1.0, w: 1.0})
    with pytest.raises(SymbolError, match="unknown"):
        system.numeric(parameters={p: 1.0, w: 1.0, x: 2.0}, inputs={F: 0})
    with pytest.raises(ValueError, match="not finite"):
        system.numeric(parameters={p: float("nan"), w: 1.0}, inputs={F: 0})


def test_subs(system):
    S2 = system.subs({p: 2})
    assert S2.parameters == (w,)
    assert S2[y] == x * y**2 + 2 * sp.sin(x) + F
    assert S2.cost == system.cost
    with pytest.raises(SymbolError, match="only replaces parameters"):
        system.subs({x: 1})


def test_construction_errors():
    with pytest.raises(ShapeError, match="one entry per state"):
        FirstOrderSystem((x, y), [1])
    with pytest.raises(SymbolError, match="distinct"):
        FirstOrderSystem((x, x), [1, 2])
    with pytest.raises(SymbolError, match="not states, parameters or inputs.*p"):
        FirstOrderSystem((x,), [p * x])


def test_typed_fields_record_the_problem_and_the_multipliers():
    from dataclasses import replace

    from bhutils import ControlProblem, examples, kinematic_optimal_control

    E = examples.falling_disc()
    S = kinematic_optimal_control(E.basis, E.cost)
    assert S.kind == "kinematic" and S.problem.basis is E.basis and S.problem.cost == E.cost
    assert (S.n, S.m) == (5, 2) and S.multipliers == E.basis.mu and S.costates == ()
    # Substituting a parameter is recorded on the problem, so a transcription applies it too.
    r = E.basis.parameters[0]
    assert S.subs({r: 1}).problem.values == {r: 1} and r not in S.subs({r: 1}).parameters
    with pytest.raises(ValueError, match="kind"):
        ControlProblem("kinetic", E.basis, E.cost)
    with pytest.raises(SymbolError, match="multipliers and costates must be states"):
        replace(S, multipliers=(sp.Symbol("nu"),))
    with pytest.raises(TypeError, match="ControlProblem"):
        replace(S, problem={"kind": "kinematic"})
