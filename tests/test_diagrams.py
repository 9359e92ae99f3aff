"""Tests of bhutils.diagrams: the drawn geometry is the examples' geometry."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bhutils import diagrams, examples  # noqa: E402
from bhutils.attitude import euler_matrix  # noqa: E402


def test_vertical_disc_points_roll_without_slipping():
    r, phi = 0.7, 0.6
    p = diagrams.vertical_disc_points(1.0, 0.8, 0.0, phi, r)
    assert np.allclose(p["marked"], p["contact"])          # θ = 0: at the contact
    assert np.isclose(p["rim"][2].min(), 0.0, atol=1e-12)  # touches the ground
    # the rim lies in the vertical plane of the heading, at distance r
    axle = np.array([-np.sin(phi), np.cos(phi), 0.0])
    assert np.allclose(axle @ (p["rim"] - p["centre"][:, None]), 0.0)
    assert np.allclose(np.linalg.norm(p["rim"] - p["centre"][:, None],
                                      axis=0), r)
    # rolling forward by dθ moves the marked point backward: rθ̇ cos φ = ẋ
    q = diagrams.vertical_disc_points(1.0, 0.8, 1e-6, phi, r)
    assert (q["marked"] - p["marked"]) @ p["heading"] < 0


def test_falling_disc_points_match_the_example_frame():
    F = examples.falling_disc()
    q = F.basis.q
    _, _, _, frame = examples.falling_disc_vectors(q, F.basis.qdot, 1)
    values = dict(zip(q, (0.7, 0.85, 1.0, 1.0, 0.8)))
    p = diagrams.falling_disc_points(*values.values(), r=1.0)
    for name, vec in zip(("By", "Ax", "Bz"), frame):
        want = np.array(vec.subs(values), dtype=float).ravel()
        assert np.allclose(p[name], want), name
    assert np.isclose(p["centre"][2], np.sin(0.85))  # height r sin θ
    assert np.isclose(p["rim"][2].min(), 0.0, atol=1e-12)
    assert np.allclose(p["rim"][:, np.argmin(p["rim"][2])], p["contact"],
                       atol=1e-3)


def test_diagrams_draw_their_coordinates():
    fig = plt.figure()
    axes = [fig.add_subplot(1, 3, k, projection="3d") for k in (1, 2, 3)]
    diagrams.vertical_disc_diagram(axes[0])
    diagrams.falling_disc_diagram(axes[1])
    ax = diagrams.rigid_body_diagram(axes[2], psi=0.6, theta=-0.35, phi=0.5)
    texts = [{t.get_text() for t in a.texts} for a in axes]
    assert {r"$\theta$", r"$\phi$", "$(x, y)$"} <= texts[0]
    assert {r"$\theta$", r"$\phi$", r"$\psi$", "$B_z$", "$A_x$"} <= texts[1]
    assert any("omega_x" in t for t in texts[2])
    # the body box's edges are along the columns of R_z(ψ) R_y(θ) R_x(φ)
    R = euler_matrix(0.6, -0.35, 0.5)
    edge = np.array([line.get_data_3d() for line in ax.lines[:1]])[0]
    d = edge[:, 1] - edge[:, 0]
    assert np.isclose(np.max(np.abs(R.T @ d)), np.linalg.norm(d))
    plt.close(fig)
