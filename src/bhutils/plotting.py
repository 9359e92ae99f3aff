"""Static matplotlib figures of solutions: states and controls against time, and the planar path.

The figures are meant for print: one panel per state (labelled with its
symbol in LaTeX), one panel per control, a shared time axis "t [s]", and,
when the states contain symbols named ``x`` and ``y``, the path in the plane.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

__all__ = ["plot_solution", "animation_html"]


def _label(sym) -> str:
    return "$" + sp.latex(sym) + "$"


def plot_solution(solution, ax=None, *, states=None, controls=True, path=True, dense: int = 400,
                  title: str | None = None, figsize=None):
    """Plot a :class:`~bhutils.solution.Solution`; returns the matplotlib Figure.

    Parameters
    ----------
    solution : Solution
    ax : matplotlib Axes or None
        If given, everything is drawn into this one Axes (states and controls
        against time, labelled in a legend); otherwise a new figure with one
        panel per state and control (and the path) is made.
    states : sequence of symbols or names, optional
        Which states to show (default: all).
    controls : bool
        Also plot the recovered controls.
    path : bool
        Add the planar path (x against y) when both are states.
    dense : int
        Number of points at which the dense interpolant is drawn.
    """
    import matplotlib.pyplot as plt

    syms = list(solution.states) if states is None else [solution.states[solution.index(s)] for s in states]
    T = float(solution.T if np.isfinite(solution.T) else solution.t[-1])
    tt = np.linspace(0.0, T, dense)
    X = solution.sol(tt) if solution.sol is not None else None

    def values(sym):
        i = solution.index(sym)
        if X is not None:
            return tt, X[i]
        return solution.t, solution.x[i]

    ctrl = dict(solution.controls) if controls else {}
    if ax is not None:
        fig = ax.figure
        for s in syms:
            ax.plot(*values(s), label=_label(s))
        for name, v in ctrl.items():
            ax.plot(solution.t, v, "--", label=_label(sp.Symbol(name)))
        ax.set_xlabel("t [s]")
        ax.legend(loc="best", fontsize="small", ncol=2)
        if title:
            ax.set_title(title)
        return fig

    names = [str(s) for s in solution.states]
    has_path = path and "x" in names and "y" in names
    panels = len(syms) + len(ctrl)
    ncols = 3 if panels > 4 else 2
    nrows = int(np.ceil(panels / ncols)) + (1 if has_path else 0)
    if figsize is None:
        figsize = (3.2 * ncols, 2.2 * nrows + 0.4)
    fig = plt.figure(figsize=figsize, constrained_layout=True)
    grid = fig.add_gridspec(nrows, ncols)
    k = 0
    for s in syms:
        a = fig.add_subplot(grid[k // ncols, k % ncols])
        a.plot(*values(s), color="k", lw=1.2)
        a.set_ylabel(_label(s))
        a.set_xlabel("t [s]")
        a.grid(True, lw=0.3)
        k += 1
    for name, v in ctrl.items():
        a = fig.add_subplot(grid[k // ncols, k % ncols])
        a.plot(solution.t, v, color="C3", lw=1.2)
        a.set_ylabel(_label(sp.Symbol(name)))
        a.set_xlabel("t [s]")
        a.grid(True, lw=0.3)
        k += 1
    if has_path:
        a = fig.add_subplot(grid[nrows - 1, :])
        xi, yi = solution.index("x"), solution.index("y")
        px = X[xi] if X is not None else solution.x[xi]
        py = X[yi] if X is not None else solution.x[yi]
        a.plot(px, py, color="k", lw=1.2)
        a.plot(px[0], py[0], "o", color="C2", label="start")
        a.plot(px[-1], py[-1], "s", color="C3", label="end")
        a.set_xlabel("$x$")
        a.set_ylabel("$y$")
        a.set_aspect("equal", adjustable="datalim")
        a.legend(loc="best", fontsize="small")
        a.grid(True, lw=0.3)
    head = title if title is not None else (getattr(solution.system, "name", "") or "")
    if head:
        fig.suptitle(f"{head}  (cost {solution.cost:.6g})", fontsize="medium")
    return fig


#: Text glyphs for the player's Font Awesome icons, which matplotlib loads from a CDN.
_PLAYER_GLYPHS = {
    "fa-fast-backward": "⏮", "fa-fast-forward": "⏭", "fa-minus": "−", "fa-plus": "+", "fa-pause": "⏸",
    "fa-play fa-flip-horizontal": "◀", "fa-play": "▶", "fa-step-backward": "⏴", "fa-step-forward": "⏵",
}


def animation_html(animation, **kwargs):
    """An animation as self-contained HTML: ``to_jshtml`` without its one download.

    matplotlib's player links Font Awesome from a CDN for its button icons; the book
    must render offline, so the link is dropped and each icon becomes a text glyph.
    The frames are embedded as before.  ``kwargs`` go to
    :meth:`matplotlib.animation.Animation.to_jshtml` (``fps``, ``default_mode``, ...).

    Returns an :class:`IPython.display.HTML` object.
    """
    import re

    from IPython.display import HTML

    fig = getattr(animation, "_fig", None)  # matplotlib keeps no public handle on the figure
    if fig is not None and fig.get_layout_engine() is not None:
        # The layout once, from the first frame: saving re-runs a constrained or tight layout for every
        # frame (half of the time of a 40-frame player), although the frames move no axes or labels.
        fig.canvas.draw()
        fig.set_layout_engine("none")
    html = animation.to_jshtml(**kwargs)
    html = re.sub(r'<link rel="stylesheet"\s+href="https?://[^"]*font-awesome[^"]*">', "", html)
    for cls, glyph in _PLAYER_GLYPHS.items():
        html = html.replace(f'<i class="fa {cls}"></i>', glyph)
    if re.search(r'(src|href)="https?://', html):
        raise RuntimeError("the animation's HTML still references a remote resource")
    return HTML(html)
