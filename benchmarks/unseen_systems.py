"""The robustness check of ``robustness.py`` on systems that are in neither the paper nor its sweep.

Each system is built as a user would (``control_basis``, the examples' builders with other
parameters, other costs), its end points drawn at random (seeded; the ranges of the sweep's
nearest system, every coordinate in (−1, 1) for the families), and the default ``solve`` is
compared with ``robustness.reference`` (the 12-start fine direct multistart and the edge-probe
starts, refined).  The table has the columns of ``robustness.py``.

Usage: python benchmarks/unseen_systems.py [--draws 8] [--systems "arm 3; chained form 7"] [--markdown FILE] [--json FILE]
"""

from __future__ import annotations

import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import robustness as R  # noqa: E402  (puts src/ on the path through _common)

import sympy as sp  # noqa: E402

PI = math.pi
half = sp.Rational(1, 2)


def front_drive_car(X):
    from bhutils.examples import Example
    from bhutils.vector_fields import control_basis

    x, y, th, ph = sp.symbols("x y theta phi", real=True)
    B = control_basis([x, y, th, ph], [[sp.cos(th) * sp.cos(ph), 0], [sp.sin(th) * sp.cos(ph), 0],
                                       [sp.sin(ph), 0], [0, 1]], ["v", "w"])
    v, w = B.u_free
    return Example(name="front-drive car", section="unseen", basis=B, cost=half * (v**2 + w**2), T=1.0,
                   start=dict.fromkeys(B.q, 0.0), end=dict(zip(B.q, (1.0, 0.3, 0.2, 0.0))))


def disc_other_inertias(X):
    from bhutils.examples import Example

    E = X.vertical_disc(dynamic=True, symbolic=True)
    m, I, J = E.basis.parameters
    return Example(name="disc, other inertias", section="unseen", basis=E.basis, lagrangian=E.lagrangian,
                   cost=E.cost, values={m: 2.0, I: 0.3, J: 0.8}, T=1.0, start=E.start, end=E.end)


def weighted_unicycle(X):
    from bhutils.examples import Example
    from bhutils.vector_fields import control_basis

    x, y, th = sp.symbols("x y theta", real=True)
    B = control_basis([x, y, th], [[sp.cos(th), 0], [sp.sin(th), 0], [0, 1]], ["v", "w"])
    v, w = B.u_free
    return Example(name="unicycle, weighted", section="unseen", basis=B, cost=half * (v**2 + 4 * w**2 + v * w),
                   T=1.0, start=dict.fromkeys(B.q, 0.0), end=dict(zip(B.q, (1.0, 0.3, 0.2))))


#: name → (Example builder, {coordinate: (low, high)} or None for every coordinate in (−1, 1)).
SYSTEMS = {
    "front-drive car": (front_drive_car, {"x": (-1, 1), "y": (-1, 1), "theta": (-PI / 2, PI / 2), "phi": (-0.5, 0.5)}),
    "disc, other inertias": (disc_other_inertias, {"x": (-1, 1), "y": (-1, 1), "theta": (-PI / 2, PI / 2),
                                                   "phi": (-PI / 2, PI / 2)}),
    "unicycle, weighted": (weighted_unicycle, {"x": (-1, 1), "y": (-1, 1), "theta": (-PI, PI)}),
    "generalised Heisenberg 5": (lambda X: X.generalised_heisenberg(2), None),
    "generalised Heisenberg 9": (lambda X: X.generalised_heisenberg(4), None),
    "chained form 5": (lambda X: X.chained_form(5), None),
    "chained form 7": (lambda X: X.chained_form(7), None),
    "sleigh, symbolic": (lambda X: X.chaplygin_sleigh(symbolic=True), {"x": (-1, 1), "y": (-1, 1),
                                                                       "theta": (-PI / 2, PI / 2)}),
    "rigid body (1, 3, 5)": (lambda X: X.rigid_body(inertia=(1, 3, 5)), {"psi": (-PI, PI), "theta": (-1.2, 1.2),
                                                                         "phi": (-PI, PI)}),
    "arm 2": (lambda X: X.planar_arm(2), None),
    "arm 3": (lambda X: X.planar_arm(3), None),
}


def main(argv=None):
    R.main(argv, systems=SYSTEMS, draws=8, description=__doc__,
           heading=R.HEADING.replace("### Robustness:", "### Robustness on systems beyond the sweep:", 1))


if __name__ == "__main__":
    main()
