"""bhutils.vector_fields: quasi-bases completed from control vector fields (chapter 6's systems).

The front-drive car is the regression of issue 12's first merge: its completion
went through sums of angles that sympy.simplify writes for products
(−sin θ sin φ cos φ = ¼(cos(2φ + θ) − cos(2φ − θ))), the product-to-sum forms
that followed were not a normal form, and the Ψ·Φ = 1 check of the given Φ
failed after a minute.
"""

from __future__ import annotations

import time

import sympy as sp

from bhutils import control_basis, examples
from bhutils.basis import _compound_trig, identically_zero, node_count

sin, cos, tan = sp.sin, sp.cos, sp.tan
x, y, th, ph = sp.symbols("x y theta phi")


def _front_drive():
    return control_basis([x, y, th, ph], [[cos(th) * cos(ph), 0], [sin(th) * cos(ph), 0], [sin(ph), 0], [0, 1]],
                         ["v_f", "w"])


def test_front_drive_car_basis_is_fast_exact_and_simple():
    tic = time.perf_counter()
    B = _front_drive()
    seconds = time.perf_counter() - tic
    assert seconds < 20, seconds  # 1.6 s on the shared 2-core machine; the regression took > 50 s and failed
    G = sp.Matrix([[cos(th) * cos(ph), 0], [sin(th) * cos(ph), 0], [sin(ph), 0], [0, 1]])
    assert B.u_free == (sp.Symbol("v_f"), sp.Symbol("w")) and B.m == 2
    assert B.Phi[:, 2:] == G  # the fields themselves, as given
    assert all(identically_zero(e) for e in B.Psi * B.Phi - sp.eye(4))
    assert all(identically_zero(e) for e in B.Phi * B.Psi - sp.eye(4))
    # simplified as far as it goes: no sums of angles the fields did not have, small entries
    assert not any(_compound_trig(e) for e in list(B.Psi) + list(B.Phi))
    assert max(node_count(e) for e in B.Phi) < 20
    assert identically_zero(B.det_Psi**2 - sp.simplify(B.Psi.det()) ** 2)


def test_the_completion_is_regular_at_the_origin_where_a_simpler_choice_is_not():
    """The rows of 1 − G·B that complete the front-drive car's fields: the simplest choice, with the row of x
    (1 − cos²φ cos²θ, …), vanishes at θ = φ = 0, so Ψ was singular at the origin (det Ψ = sin θ) and a solve
    from rest at the origin was refused.  Rows independent at the origin are preferred: det Ψ = ±cos θ.
    Solved from the origin, the default agrees with a seeded direct collocation."""
    from bhutils import kinematic_optimal_control, solve
    from bhutils.direct import solve_direct

    B = _front_drive()
    origin = {c: 0 for c in B.q}
    assert B.Psi.subs(origin).det() != 0
    assert identically_zero(sp.simplify(B.Psi.det()) ** 2 - cos(th) ** 2)
    v, w = B.u_free
    S = kinematic_optimal_control(B, (v**2 + w**2) / 2)
    end = dict(zip(B.q, (0.8, 0.3, 0.4, 0.1)))
    sol = solve(S, 1.0, origin, end)
    assert sol.converged
    check = solve_direct(S, 1.0, origin, end, intervals=48, guess=sol)
    assert check.converged and abs(check.cost - sol.cost) <= 1e-6 * sol.cost


def test_front_drive_field_is_cos_phi_times_the_cars():
    car = control_basis([x, y, th, ph], [[cos(th), 0], [sin(th), 0], [tan(ph), 0], [0, 1]], ["v", "w"])
    front = _front_drive()
    assert identically_zero(sp.simplify(front.Phi[2, 2] - cos(ph) * car.Phi[2, 2]))
    assert all(sp.simplify(front.Phi[i, 2] - cos(ph) * car.Phi[i, 2]) == 0 for i in range(4))


def test_chapter6_examples_build_with_proved_inverses():
    for make in (examples.car, examples.plate_ball, examples.chaplygin_sleigh, examples.martinet):
        B = make().basis
        assert all(identically_zero(e) for e in B.Psi * B.Phi - sp.eye(B.n)), make.__name__
