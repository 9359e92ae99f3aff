"""Diagrams of the examples' geometry, drawn with matplotlib (no image files).

Each function draws one system in a 3-D Axes, with the coordinates of the
paper's examples marked on it, and returns the Axes:

- :func:`vertical_disc_diagram`: the vertical rolling disc of §4.3, contact
  point (x, y), rolling angle θ and heading φ (Bloch 2003, §1.4);
- :func:`falling_disc_diagram`: the falling rolling disc of §4.4, Euler
  angles (φ, θ, ψ) — heading, tilt from the ground (θ = π/2 upright), spin —
  and contact point (x, y), with the frame (A_x, B_y, B_z) of
  :func:`bhutils.examples.falling_disc_vectors`;
- :func:`rigid_body_diagram`: the free rigid body of §5.3, the space frame and
  the body frame R = R_z(ψ) R_y(θ) R_x(φ) of type-I Euler angles
  (:func:`bhutils.attitude.euler_matrix`), whose axes carry ω = (u₁, u₂, u₃).

The points a diagram is built from are returned by :func:`vertical_disc_points`
and :func:`falling_disc_points`, so that the geometry can be tested.
"""

from __future__ import annotations

import numpy as np

from .attitude import euler_matrix

__all__ = ["vertical_disc_points", "falling_disc_points", "vertical_disc_diagram",
           "falling_disc_diagram", "rigid_body_diagram"]

_E = np.eye(3)


def _axes3d(ax, figsize=(4.6, 4.2)):
    if ax is not None:
        return ax
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=figsize)
    return fig.add_subplot(projection="3d")


def _arc(centre, a, b, radius, start, stop, k=40):
    """Points centre + radius (cos s a + sin s b), s from start to stop."""
    s = np.linspace(start, stop, k)
    return centre[:, None] + radius * (np.outer(a, np.cos(s)) + np.outer(b, np.sin(s)))


def _arrow(ax, origin, vector, label=None, color="k", **kw):
    ax.quiver(*origin, *vector, color=color, arrow_length_ratio=0.15, lw=1.2, **kw)
    if label:
        tip = np.asarray(origin) + 1.12 * np.asarray(vector)
        ax.text(*tip, label, color=color, fontsize=10, ha="center", va="center")


def _ground(ax, extent):
    (x0, x1), (y0, y1) = extent
    for xv in np.linspace(x0, x1, 5):
        ax.plot([xv, xv], [y0, y1], [0, 0], color="0.85", lw=0.6)
    for yv in np.linspace(y0, y1, 5):
        ax.plot([x0, x1], [yv, yv], [0, 0], color="0.85", lw=0.6)


def _finish(ax, extent, zmax, title, view=(22, -25)):
    (x0, x1), (y0, y1) = extent
    ax.view_init(*view)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.pane.fill = False
        axis.pane.set_edgecolor("0.9")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_zlim(0, zmax)
    ax.set_box_aspect((x1 - x0, y1 - y0, zmax))
    ax.set_xlabel("$x$")
    ax.set_ylabel("$y$")
    ax.set_zticks([])
    ax.grid(False)
    if title:
        ax.set_title(title, fontsize=10)


def vertical_disc_points(x, y, theta, phi, r=1.0, k=121):
    """The vertical disc's contact point, centre, rim, heading and marked point.

    The disc stands upright on the plane z = 0 with its contact point at
    (x, y), heading h = (cos φ, sin φ, 0) and centre (x, y, r).  The marked
    point of the rim was at the contact point when θ = 0; rolling forward by θ
    (ẋ = r cos φ θ̇) carries it back and up to centre − r(cos θ e_z + sin θ h).
    """
    contact = np.array([x, y, 0.0])
    h = np.array([np.cos(phi), np.sin(phi), 0.0])
    centre = contact + r * _E[2]
    rim = _arc(centre, h, _E[2], r, 0, 2 * np.pi, k)
    marked = centre - r * (np.cos(theta) * _E[2] + np.sin(theta) * h)
    return dict(contact=contact, centre=centre, rim=rim, heading=h, marked=marked)


def falling_disc_points(phi, theta, psi, x, y, r=1.0, k=121):
    """The falling disc's frame (A_x, B_y, B_z), contact point, centre, rim and marked point.

    As in :func:`bhutils.examples.falling_disc_vectors`: A_x = (cos φ, sin φ, 0)
    is the horizontal diameter, B_y = cos θ A_y + sin θ e_z points from the
    contact point to the centre, B_z = −sin θ A_y + cos θ e_z is the disc's
    axis; the centre is (x, y, 0) + r B_y, the rim centre + r(cos s B_y + sin s A_x),
    and the marked point is the rim point turned by ψ about B_z from the
    contact point.
    """
    Ax = np.array([np.cos(phi), np.sin(phi), 0.0])
    Ay = np.array([-np.sin(phi), np.cos(phi), 0.0])
    By = np.cos(theta) * Ay + np.sin(theta) * _E[2]
    Bz = -np.sin(theta) * Ay + np.cos(theta) * _E[2]
    contact = np.array([x, y, 0.0])
    centre = contact + r * By
    rim = _arc(centre, By, Ax, r, 0, 2 * np.pi, k)
    marked = centre - r * (np.cos(psi) * By + np.sin(psi) * Ax)
    return dict(contact=contact, centre=centre, rim=rim, Ax=Ax, Ay=Ay, By=By, Bz=Bz, marked=marked)


def vertical_disc_diagram(ax=None, *, x=1.0, y=0.8, theta=0.9, phi=0.6, r=0.7, title=None):
    """Draw the vertical rolling disc (paper §4.3) and its coordinates (x, y, θ, φ).

    The contact point (x, y) on the plane, the heading φ measured from the
    x-axis, the rolling angle θ of a marked rim point about the axle (see
    :func:`vertical_disc_points`).  Returns the 3-D Axes.
    """
    ax = _axes3d(ax)
    p = vertical_disc_points(x, y, theta, phi, r)
    P, C, h = p["contact"], p["centre"], p["heading"]
    extent = ((0, x + 1.2 * r), (0, y + 1.2 * r))
    _ground(ax, extent)
    ax.plot(*p["rim"], color="C3", lw=2)
    ax.plot(*np.c_[C, P], color="0.5", lw=0.8, ls=":")
    ax.plot(*np.c_[C, p["marked"]], color="C3", lw=1.2)
    ax.plot(*p["marked"], "o", color="C3", ms=4)
    ax.plot(*P, "ko", ms=4)
    ax.text(*(P + np.array([0.05, -0.2, 0])), "$(x, y)$", fontsize=10)
    ax.plot([0, x, x], [0, 0, y], [0, 0, 0], color="0.5", lw=0.8, ls="--")
    _arrow(ax, P, 0.8 * r * h, "$h$", color="C0")
    ax.plot(*np.c_[P, P + 0.6 * r * _E[0]], color="C0", lw=0.8, ls="--")
    ax.plot(*_arc(P, _E[0], _E[1], 0.45 * r, 0, phi), color="C0", lw=1)
    tip = _arc(P, _E[0], _E[1], 0.6 * r, phi / 2, phi / 2, 1)[:, 0]
    ax.text(*tip, r"$\phi$", color="C0", fontsize=11)
    ax.plot(*_arc(C, -_E[2], -h, 0.45 * r, 0, theta), color="C3", lw=1)
    tip = _arc(C, -_E[2], -h, 0.62 * r, theta / 2, theta / 2, 1)[:, 0]
    ax.text(*tip, r"$\theta$", color="C3", fontsize=11)
    _finish(ax, extent, 2.2 * r, title)
    return ax


def falling_disc_diagram(ax=None, *, phi=0.7, theta=0.85, psi=1.0, x=1.0, y=0.8, r=0.7, title=None):
    """Draw the falling rolling disc (paper §4.4) and its coordinates (φ, θ, ψ, x, y).

    The heading φ of the horizontal diameter A_x from the x-axis, the tilt θ
    between the ground and the contact–centre radius B_y (θ = π/2 is upright),
    the spin ψ of a marked rim point about the axis B_z, and the contact point
    (x, y) (see :func:`falling_disc_points`).  Returns the 3-D Axes.
    """
    ax = _axes3d(ax)
    p = falling_disc_points(phi, theta, psi, x, y, r)
    P, C = p["contact"], p["centre"]
    extent = ((0, x + 1.2 * r), (0, y + 1.2 * r))
    _ground(ax, extent)
    ax.plot(*p["rim"], color="C3", lw=2)
    ax.plot(*np.c_[P, C], color="0.4", lw=1)
    ax.plot(*np.c_[C, p["marked"]], color="C3", lw=1.2)
    ax.plot(*p["marked"], "o", color="C3", ms=4)
    ax.plot(*P, "ko", ms=4)
    ax.text(*(P + np.array([0.05, -0.25, 0])), "$(x, y)$", fontsize=10)
    ax.plot([0, x, x], [0, 0, y], [0, 0, 0], color="0.5", lw=0.8, ls="--")
    _arrow(ax, P, 0.8 * r * p["Ax"], "$A_x$", color="C0")
    _arrow(ax, C, 0.7 * r * p["Bz"], "$B_z$", color="C2")
    ax.text(*(0.5 * (P + C) + 0.08 * p["Ay"]), "$B_y$", color="0.3", fontsize=10)
    ax.plot(*np.c_[P, P + 0.6 * r * _E[0]], color="C0", lw=0.8, ls="--")
    ax.plot(*_arc(P, _E[0], _E[1], 0.45 * r, 0, phi), color="C0", lw=1)
    tip = _arc(P, _E[0], _E[1], 0.6 * r, phi / 2, phi / 2, 1)[:, 0]
    ax.text(*tip, r"$\phi$", color="C0", fontsize=11)
    ax.plot(*np.c_[P, P + 0.6 * r * p["Ay"]], color="0.4", lw=0.8, ls="--")
    ax.plot(*_arc(P, p["Ay"], _E[2], 0.4 * r, 0, theta), color="0.2", lw=1)
    tip = _arc(P, p["Ay"], _E[2], 0.55 * r, theta / 2, theta / 2, 1)[:, 0]
    ax.text(*tip, r"$\theta$", color="0.2", fontsize=11)
    ax.plot(*_arc(C, -p["By"], -p["Ax"], 0.4 * r, 0, psi), color="C3", lw=1)
    tip = _arc(C, -p["By"], -p["Ax"], 0.58 * r, psi / 2, psi / 2, 1)[:, 0]
    ax.text(*tip, r"$\psi$", color="C3", fontsize=11)
    _finish(ax, extent, 2.2 * r, title)
    return ax


def rigid_body_diagram(ax=None, *, psi=0.6, theta=-0.35, phi=0.5, sides=(1.2, 0.8, 0.45), title=None):
    """Draw the free rigid body (paper §5.3): the space frame and the body frame.

    The body, a box with edges along its principal axes, is turned by
    R = R_z(ψ) R_y(θ) R_x(φ) (type-I Euler angles,
    :func:`bhutils.attitude.euler_matrix`); the columns of R are the body axes
    b_x, b_y, b_z, along which the quasi-velocities u = (ω_x, ω_y, ω_z) are the
    components of the angular velocity.  Returns the 3-D Axes.
    """
    import itertools

    ax = _axes3d(ax)
    R = euler_matrix(psi, theta, phi)
    half = np.asarray(sides, dtype=float) / 2
    corners = np.array(list(itertools.product(*[(-h, h) for h in half])))
    for i, j in itertools.combinations(range(8), 2):
        if np.count_nonzero(corners[i] != corners[j]) == 1:
            ax.plot(*np.c_[R @ corners[i], R @ corners[j]], color="C3", lw=0.9)
    for e, name in zip(_E, ("$x$", "$y$", "$z$")):
        _arrow(ax, np.zeros(3), 0.9 * e, name, color="0.55")
    for k, name in enumerate((r"$b_x\ (\omega_x)$", r"$b_y\ (\omega_y)$", r"$b_z\ (\omega_z)$")):
        _arrow(ax, np.zeros(3), 1.0 * R[:, k], name, color=f"C{k}")
    lim = 1.0
    ax.view_init(30, -10)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_zlim(-lim, lim)
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()
    ax.set_title(title if title is not None else
                 r"$R = R_z(\psi)\,R_y(\theta)\,R_x(\phi)$", fontsize=10)
    return ax
