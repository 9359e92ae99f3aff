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


def test_front_drive_field_is_cos_phi_times_the_cars():
    car = control_basis([x, y, th, ph], [[cos(th), 0], [sin(th), 0], [tan(ph), 0], [0, 1]], ["v", "w"])
    front = _front_drive()
    assert identically_zero(sp.simplify(front.Phi[2, 2] - cos(ph) * car.Phi[2, 2]))
    assert all(sp.simplify(front.Phi[i, 2] - cos(ph) * car.Phi[i, 2]) == 0 for i in range(4))


def test_chapter6_examples_build_with_proved_inverses():
    for make in (examples.car, examples.plate_ball, examples.chaplygin_sleigh, examples.martinet):
        B = make().basis
        assert all(identically_zero(e) for e in B.Psi * B.Phi - sp.eye(B.n)), make.__name__
