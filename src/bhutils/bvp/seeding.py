"""Stage 4 — seeding: where Newton starts from.

A :class:`Seed` is a guess of every state on a time grid, with its provenance.
Seeds come, in a fixed order, from

* **collocation** (the default): the original optimal-control problem (not the
  necessary conditions) transcribed by Legendre–Gauss collocation
  (:mod:`bhutils.direct`) on a coarse grid and solved by IPOPT from ``starts``
  diverse guesses.  A direct method descends the cost, so it lands near a
  minimum rather than near any extremal.  Each start that converges is one
  seed, and it carries its own escalation: a finer, tighter collocation
  warm-started from it.  One more start is always made: start 0's mirror
  image (its small bump reversed), for the other branch of a nearly
  symmetric problem.
* **edge probes** (with collocation seeding, where the chart has an edge): the
  same coarse collocation started from paths through points on the chart's
  margin (det Ψ = 0 or a pole of Ψ or Φ, :func:`edge_probe_seeds`), which the
  random starts, near the straight path between the ends, do not reach.
* **random** smooth paths: the coordinates blend from start to end plus a
  random smooth perturbation (deterministic given ``seed``), used when the
  problem cannot be transcribed or collocation is switched off.
* **the user's guess**: a Solution of any method, a callable t ↦ states, an
  array on an even grid, a (t, x) pair, or a dict {state: values}; it may hold
  every state or only some (e.g. only the coordinates).

A direct solution (a collocation seed, or a user's guess from ``method="direct"``)
of a Theorem 1 problem also gives its controls and its costate estimates: the
states u^I and the multipliers μ_σ (:func:`solution_rows`, :data:`ESTIMATED`).  In every
case the states a seed still lacks are recovered layer by layer by pointwise
least squares on the equations themselves (:func:`recover`): a state whose
equation involves unknown states fixes them from its finite-difference
derivative (q̇ = Φu gives u; u̇ = a gives a; eq. 9 or 13 gives the multipliers μ).
Recovered multipliers are the noisier (each layer differentiates once more):
that is why the estimates are used where they exist.

Seed i depends only on ``seed`` and i, never on how many seeds are drawn, so
the seeds of ``starts=k`` are the first k of those of ``starts=k+1``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import sympy as sp

from ..errors import BHError, ShapeError
from ..solution import Solution
from ..validation import guess_array, symbol_name

__all__ = ["Seed", "recover", "from_guess", "random_seed", "collocation_seeds", "edge_probe_seeds",
           "derivative", "problem_key", "MIRROR_INDEX"]


@dataclass
class Seed:
    """A guess of every state on the grid ``t`` (n × len(t)), and where it came from.

    ``cost`` is the seed method's own value of the cost (the collocation NLP's),
    ``refine`` a callable giving a better seed of the same origin (or None): ``refine()`` the
    collocation on a 4× finer grid, ``refine(N)`` on N intervals (:data:`FINE_INTERVALS`).
    ``boundary`` is True for a collocation minimum pressed against the chart's edge (det Ψ = 0 or a pole, the
    chart's edge, see :func:`collocation_seeds`), ``crossed`` for one whose polynomial crosses that edge
    between the collocation points (no motion of the chart: its cost is no evidence of a cheaper one).
    """

    label: str
    kind: str
    t: np.ndarray
    X: np.ndarray
    cost: float | None = None
    index: int = 0
    refine: Callable | None = None
    boundary: bool = False
    crossed: bool = False

    def nodes(self, tp, M: int) -> np.ndarray:
        """The guess at the M shooting nodes jT/M (j < M)."""
        tn = np.linspace(0.0, tp.T, M + 1)[:-1]
        return resample(self.t, self.X, tn)


def resample(tg, X, t):
    return np.array([np.interp(t, tg, row) for row in X])


def derivative(Y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """dY/dt along axis 1, second order (central inside, one-sided at the ends), as ``np.gradient``."""
    h = np.diff(t)
    if Y.shape[1] < 3 or float(h.max() - h.min()) > 1e-9 * abs(float(h[0])):
        return np.gradient(Y, t, axis=1, edge_order=2)
    h0 = h[0]
    D = np.empty_like(Y)
    D[:, 1:-1] = (Y[:, 2:] - Y[:, :-2]) / (2 * h0)
    D[:, 0] = (-3 * Y[:, 0] + 4 * Y[:, 1] - Y[:, 2]) / (2 * h0)
    D[:, -1] = (3 * Y[:, -1] - 4 * Y[:, -2] + Y[:, -3]) / (2 * h0)
    return D


def recover(cp, t: np.ndarray, rows: dict, fill: np.ndarray | None = None, iterations: int = 2,
            reg: float = 1e-2) -> np.ndarray:
    """States on the grid t: the given ``rows`` {state index: values}, the rest by pointwise least squares.

    Layer by layer (:meth:`~.model.Model.layers`), each unknown layer takes
    ``iterations`` regularised Gauss–Newton steps on ``f_E(x) = d/dt x_E``,
    damped towards the previous values with weight ``reg`` (relative to the
    mean squared sensitivity).  Guesses and collocation seeds take two steps
    with ``reg`` = 1e-3 (:func:`_seed_states`).
    """
    model = cp.model
    n = model.n
    X = np.zeros((n, len(t))) if fill is None else np.array(fill, dtype=float)
    for i, row in rows.items():
        X[i] = row
    k = len(t)
    for E, U in model.layers(frozenset(rows)):
        Xdot = derivative(X[E], t)
        X0U = X[U].copy()
        for _ in range(iterations):
            Fv, Jv = model.points.pointwise("fj", X, cp.p)
            Jv = Jv.reshape(n, n, k, order="F").transpose(2, 0, 1)  # (k, n, n)
            res = Fv[E] - Xdot
            A = Jv[:, E][:, :, U]  # (k, |E|, |U|)
            AtA = np.einsum("kei,kej->kij", A, A)
            scale = np.trace(AtA, axis1=1, axis2=2).mean() / len(U) + 1e-300
            lam = reg * scale + 1e-12
            Atb = np.einsum("kei,ek->ki", A, -res) - lam * (X[U] - X0U).T
            with np.errstate(all="ignore"):
                delta = np.linalg.solve(AtA + lam * np.eye(len(U)), Atb[..., None])[..., 0]
            if not np.all(np.isfinite(delta)):
                break
            X[U] += delta.T
    return X


def _bump(rng, tau):
    out = np.zeros_like(tau)
    for kk in range(1, 4):
        out += rng.standard_normal() * np.sin(np.pi * tau) * np.sin(kk * np.pi * tau) / kk
    return out


def coordinate_rows(tp) -> list:
    """The rows of the states that are coordinates (or, without a basis, the states fixed at the start)."""
    system = tp.system
    idx = {s: i for i, s in enumerate(system.states)}
    return [idx[c] for c in (system.coordinates or system.fixed_start) if c in idx]


def random_seed(tp, i: int, *, seed: int, amplitude: float, retry: int = 0, grid: int = 257) -> Seed:
    """Seed i of the random smooth family: coordinates blend start → end plus a smooth random bump.

    Seed 0 has a small bump (0.2 × ``amplitude``), the others the full one;
    ``retry`` > 0 draws another bump of the same seed (after a singular start).
    """
    system = tp.system
    rng = np.random.default_rng([seed, i, retry])
    t = np.linspace(0.0, tp.T, grid)
    tau = t / tp.T
    blend = 3 * tau**2 - 2 * tau**3
    amp = amplitude * (0.2 if i == 0 and retry == 0 else 1.0)
    rows = {}
    idx = {s: k for k, s in enumerate(system.states)}
    for k in coordinate_rows(tp):
        c = system.states[k]
        q0 = tp.start.get(c, tp.end.get(c, 0.0))
        q1 = tp.end.get(c, tp.start.get(c, 0.0))
        rows[k] = q0 + (q1 - q0) * blend + amp * tp.scale * _bump(rng, tau)
    fill = np.zeros((tp.n, grid))
    free = [k for k in range(tp.n) if k not in rows]
    fill[free] = 0.1 * amp * rng.standard_normal((len(free), 1))
    for s, v in {**tp.start, **tp.end}.items():  # fixed non-coordinate states (velocities) blend too
        k = idx[s]
        if k not in rows:
            a, b = tp.start.get(s, v), tp.end.get(s, v)
            fill[k] = a + (b - a) * blend
    X = recover(tp.cp, t, rows, fill)
    return Seed(label=f"random {i}" + (f" (retry {retry})" if retry else ""), kind="random", t=t, X=X, index=i)


def perturbed(tp, seed: Seed, retry: int, *, amplitude: float, base: int = 0) -> Seed:
    """The seed with its coordinates moved by a smooth random bump and the other states recovered again.

    Used after a singular start (the necessary conditions are degenerate at
    the seed, e.g. u ≡ 0 on the Heisenberg system).
    """
    rng = np.random.default_rng([base, seed.index, 1000 + retry])
    tau = seed.t / tp.T
    # The lowest mode only: higher harmonics would put loops into the path (Heisenberg's costlier extremals).
    rows = {k: seed.X[k] + amplitude * tp.scale * rng.standard_normal() * np.sin(np.pi * tau)
            for k in coordinate_rows(tp)}
    X = recover(tp.cp, seed.t, rows, np.zeros_like(seed.X))
    return Seed(label=f"{seed.label}, perturbed ({retry})", kind=seed.kind, t=seed.t, X=X, index=seed.index)


# --------------------------------------------------------------------------- user guesses
def _rows_by_name(states, names) -> dict:
    """{row in ``states``: row in the guess} for the guess rows named like states."""
    where = {symbol_name(s): i for i, s in enumerate(states)}
    out = {}
    for j, nm in enumerate(names):
        if nm in where:
            out[where[nm]] = j
    return out


#: The formulations whose states a direct solution estimates besides q: Theorem 1's u^I and μ_σ (module
#: docstring of :mod:`bhutils.direct`), which with q are all its states.  Other forms name other things alike
#: (the multiplier form's μ are the constraints' Lagrange multipliers; the minimum principle's p are not the
#: direct method's p).  Theorem 2's μ_σ are estimated too, but its a and ȷ are not: a seed that mixes the
#: estimated μ with a and ȷ recovered by differentiation sent Newton from a dynamic sleigh's coarse minimum
#: (204.9) to an extremal of 1511, where the recovered μ reach the minimum 204.10.
ESTIMATED = {"kinematic-boltzmann-hamel": ("multipliers", "controls")}


def estimated_states(system) -> set:
    """Names of the states of ``system`` that a direct solution's controls and costates estimate (see
    :data:`ESTIMATED`)."""
    what = ESTIMATED.get(getattr(system, "formulation", None), ())
    out = {symbol_name(m) for m in system.multipliers} if "multipliers" in what else set()
    if "controls" in what and system.basis is not None:
        out |= {symbol_name(u) for u in system.basis.u} & {symbol_name(s) for s in system.states}
    return out


def solution_rows(sol, estimated: set, t) -> tuple[np.ndarray, list]:
    """The rows of a Solution at the times ``t``: its states, then those of its controls and costate estimates
    named in ``estimated`` (:func:`estimated_states`; only a direct solution's); (rows, their names).

    A direct solution's estimates are far better than multipliers recovered by differentiating its
    coordinates (:func:`recover`): recovered layer by layer, the chained form's μ₅ came out 10⁵ times
    too large from a 64-interval minimum, and Newton failed from it.  On the 3-interval seeds of
    random end points Newton converged from 19 of 20 with the estimates against 15 of 20 recovered
    (the car), 9 against 4 (the plate–ball), 10 against 7 (the chained form with 5 coordinates).
    """
    tg = np.asarray(sol.t, float)
    X = np.asarray(sol.sol(t)) if sol.sol is not None else resample(tg, sol.x, t)
    got = [symbol_name(s) for s in sol.states]
    if sol.info.get("method") != "direct":
        return X, got
    extra = [(symbol_name(k), np.asarray(v, float)) for d in (sol.controls, sol.costates) for k, v in d.items()]
    extra = [(k, v) for k, v in extra
             if k in estimated and k not in got and v.shape == tg.shape and np.all(np.isfinite(v))]
    if extra:
        X = np.vstack([X] + [resample(tg, v[None], t) for _, v in extra])
        got = got + [k for k, _ in extra]
    return X, got


#: The recovery of the states a guess lacks (:func:`recover`'s iterations and damping).
GUESS_RECOVERY = {"iterations": 2, "reg": 1e-3}


def from_guess(tp, guess, grid: int = 257) -> Seed:
    """A seed from a user's guess (see the module docstring for the accepted forms).

    Rows are matched to states by name; a guess with only some states (at
    least the coordinates, or the states fixed at both ends) has the rest
    recovered by :func:`recover`.  A guess on another horizon is rescaled in time.
    """
    system = tp.system
    n = tp.n
    states = system.states
    t = np.linspace(0.0, tp.T, grid)
    names = [symbol_name(s) for s in states]
    if isinstance(guess, Solution):
        tg = np.asarray(guess.t, float)
        if not np.all(np.isfinite(guess.x)):
            raise BHError("the guess Solution contains non-finite states; pass a finite guess")
        tq = t * (tg[-1] / tp.T)
        Xg, gnames = solution_rows(guess, estimated_states(system), np.clip(tq, 0.0, tg[-1]))
        return _seed_from_rows(tp, t, Xg, gnames, "the guess Solution")
    if isinstance(guess, Mapping):
        rows, gnames = [], []
        for k, v in guess.items():
            arr = guess_array(np.atleast_2d(np.asarray(v, dtype=float)), 1, f"guess for {k}")
            rows.append(resample(np.linspace(0.0, tp.T, arr.shape[1]), arr, t)[0])
            gnames.append(symbol_name(k))
        return _seed_from_rows(tp, t, np.array(rows), gnames, "the guess dict")
    if callable(guess):
        try:
            X = np.asarray(guess(t), dtype=float)
        except Exception as exc:  # noqa: BLE001 - the user's function failed: say so, with its error
            raise BHError(f"the guess callable failed at t = linspace(0, T, {grid}): {type(exc).__name__}: {exc}") from exc
        if X.ndim != 2 or X.shape[1] != grid:
            # Checked before the rows: a function that ignores t (returns one state vector) is the usual slip.
            raise ShapeError(f"guess(t) must return one column per time point of t = linspace(0, T, {grid}): "
                             f"shape (rows, {grid}); got {X.shape}")
        X = guess_array(X, X.shape[0], "array returned by the guess callable")
        return _seed_from_rows(tp, t, X, _default_names(tp, X.shape[0]), "the guess callable")
    if isinstance(guess, tuple) and len(guess) == 2:
        tg = np.asarray(guess[0], dtype=float)
        X = guess_array(guess[1], np.shape(guess[1])[0] if np.ndim(guess[1]) == 2 else -1, "guess x of (t, x)")
        if tg.ndim != 1 or len(tg) != X.shape[1] or not np.all(np.diff(tg) > 0):
            raise ShapeError(f"a (t, x) guess needs increasing t with len(t) = x.shape[1]; got t {tg.shape}, "
                             f"x {X.shape}")
        return _seed_from_rows(tp, t, resample(tg * (tp.T / tg[-1]), X, t), _default_names(tp, X.shape[0]),
                               "the (t, x) guess")
    X = guess_array(guess, np.shape(guess)[0] if np.ndim(guess) == 2 else -1, "guess array")
    Xr = resample(np.linspace(0.0, tp.T, X.shape[1]), X, t)
    return _seed_from_rows(tp, t, Xr, _default_names(tp, X.shape[0]), "the guess array")


def _default_names(tp, rows: int) -> list:
    """Names of the rows of an unnamed guess: every state, or the coordinates, or the states fixed at the ends."""
    system = tp.system
    if rows == tp.n:
        return [symbol_name(s) for s in system.states]
    coords = list(system.coordinates or system.fixed_start)
    if rows == len(coords):
        return [symbol_name(s) for s in coords]
    fixed = [s for s in system.states if s in set(system.fixed_start) | set(system.fixed_end)]
    if rows == len(fixed):
        return [symbol_name(s) for s in fixed]
    raise ShapeError(
        f"an unnamed guess must have one row per state ({tp.n}), per coordinate ({len(coords)}: "
        f"{', '.join(map(symbol_name, coords))}) or per fixed state ({len(fixed)}); got {rows} rows. "
        "Pass a dict {state: values} to give other rows."
    )


def _seed_from_rows(tp, t, Xg, gnames, what) -> Seed:
    system = tp.system
    if not np.all(np.isfinite(Xg)):
        raise BHError(f"{what} contains non-finite values (NaN or inf); a guess must be finite at every time")
    where = _rows_by_name(system.states, gnames)
    coords = set(coordinate_rows(tp))
    if not where:
        raise ShapeError(f"{what} names none of the states {', '.join(map(symbol_name, system.states))}")
    if not coords <= set(where):
        missing = [symbol_name(system.states[k]) for k in sorted(coords - set(where))]
        raise ShapeError(f"{what} lacks the coordinates {missing}; a guess must give at least every coordinate")
    rows = {k: Xg[j] for k, j in where.items()}
    complete = len(rows) == tp.n
    X = np.array([rows[k] for k in range(tp.n)]) if complete else recover(tp.cp, t, rows, **GUESS_RECOVERY)
    return Seed(label="guess", kind="guess", t=t, X=X)


# --------------------------------------------------------------------------- collocation seeds
#: Index of the seed from start 0's mirror image: apart from the multistart's, so that no ``starts`` shares it.
MIRROR_INDEX = 900

#: IPOPT's iteration limit for the collocations on the seeding grid (the seeds, the edge probes, the bar of a
#: reseeded search and the representatives' coarse costs; the refinements and the direct method's own solves
#: keep IPOPT's 3000).  On 168 default solves (8 draws of each system of the robustness sweep and of the unseen
#: systems) every seeding start converged within 322 iterations, most within 5–50.  One start of the 6-link
#: arm's 12-interval reseeding took 1170 (15.9 s of its 16 s) and led to no extremal; a start that needs more
#: than this is wandering and counts as failed.
SEED_MAX_ITER = 500


def collocation_seeds(tp, count: int, *, seed: int, intervals: int, tol: float, memo=None) -> tuple[list, str]:
    """One seed per start of a coarse collocation multistart (None where IPOPT failed), and a note.

    The list has ``count`` + 1 entries: the last is the collocation from start 0's mirror
    image (index :data:`MIRROR_INDEX`).  Start 0 is the straight path between the ends with a
    small bump; where the problem is nearly symmetric (the paper's sideways shift of the disc,
    moved a little) the bump chooses one of two mirror-image branches, and the larger random
    starts need not find the other, which may be the cheaper one.  It is part of every
    ``starts``, so the seeds of ``starts=k`` stay a subset of those of ``starts=k+1``.

    Returns ([], reason) if the problem cannot be transcribed (no ControlProblem and no
    reading of the equations as a control system).  ``memo`` (the solve call's) keeps each
    start's collocation, which a later search of the call on the same grid repeats (see
    :func:`collocate`).
    """
    from .. import direct

    try:
        prob = direct.direct_problem(tp.system)
    except (BHError, TypeError, ValueError) as exc:
        return [], f"no collocation seeds ({type(exc).__name__}: {exc})"
    try:
        starts = collocate(tp, prob=prob, intervals=intervals, tol=tol, starts=count, seed=seed, mirror=True,
                           details=True, max_iter=SEED_MAX_ITER, memo=memo)
    except (BHError, TypeError, ValueError) as exc:
        return [], f"no collocation seeds ({type(exc).__name__}: {exc})"
    labels = [(i, f"collocation {i}") for i in range(count)] + [(MIRROR_INDEX, "collocation 0, mirrored")]
    early = _ahead_while_compiling(tp, prob, starts, count=count, intervals=intervals, tol=tol, seed=seed, memo=memo)
    seeds = [None if dsol is None else _collocation_seed(tp, prob, dsol, i, label, intervals=intervals,
                                                         tol=tol, seed=seed, finer=early.get(j, _UNSOLVED))
             for j, ((i, label), dsol) in enumerate(zip(labels, starts))]
    edge = sum(s is not None and s.boundary for s in seeds)
    note = (f"collocation seeds (LG3, {intervals} intervals, IPOPT tol {tol:g}, {count} start(s) and start 0's "
            f"mirror image, {sum(s is not None for s in seeds)} converged"
            + (f", {edge} at the chart's edge" if edge else "") + ")")
    return seeds, note


def _finer(tp, prob, dsol, N: int, tol: float, seed: int):
    """The collocation on N intervals warm-started from the minimum ``dsol`` (None if IPOPT failed)."""
    return collocate(tp, prob=prob, intervals=N, tol=tol, seed=seed, guess=dsol, details=True)[0]


#: A seed's finer collocation (``refine()``), in multiples of its grid.
FINER_GRID = 4


def _finer_tol(tol: float) -> float:
    """IPOPT's tolerance for the 4× finer collocation of a seed."""
    return min(tol, 1e-8)


#: The reseeded search's grid, in multiples of the first seeding grid (:func:`bhutils.bvp.driver.solve`).
RESEED_GRID = 4


def _ahead_while_compiling(tp, prob, starts: list, *, count: int, intervals: int, tol: float, seed: int,
                           memo=None) -> dict:
    """Collocations that the search may need next, solved while the kernels compile.

    Turning a minimum into a seed needs the compiled kernels (:func:`recover`), and a first
    solve of a large system waits for the compiler here: the 6-link arm's library takes
    7–9 s.  Meanwhile, until the compiler is done:

    1. the 4× finer collocations of the coarse minima, cheapest first: a seed whose Newton
       run fails goes on to its finer collocation (:meth:`.search.Search.run`), and its
       ``refine`` then uses this one instead of solving it again;
    2. with the call's ``memo``, kept there as :func:`collocate` keeps them: the starts that a
       widened search adds on this grid (``count`` … 2 ``count`` − 1), then the starts of the
       reseeded search's grid (:data:`RESEED_GRID` × ``intervals``, with start 0's mirror
       image), for the reseeding that a misjudging coarse grid causes (the arms), then the
       starts that a widening adds there.

    Each is the NLP that would be solved later, from the same start, so the result does not
    change; with the kernels compiled, nothing is solved ahead.  Returns {position in
    ``starts``: its finer collocation or None}.
    """
    model = tp.cp.model
    early: dict = {}
    order = sorted((j for j, d in enumerate(starts) if d is not None), key=lambda j: starts[j].attempt_cost)
    for j in order:
        if not model.library_compiling():
            return early
        early[j] = _finer(tp, prob, starts[j], FINER_GRID * intervals, _finer_tol(tol), seed)
    if memo is None:
        return early
    reseed = RESEED_GRID * intervals
    # (grid, starts, mirror): each call solves one start that the memo does not have yet.
    plan = [(intervals, k, False) for k in range(count + 1, 2 * count + 1)] + \
        [(reseed, k, False) for k in range(1, count + 1)] + [(reseed, count, True)] + \
        [(reseed, k, False) for k in range(count + 1, 2 * count + 1)]
    for grid, k, mirror in plan:
        if not model.library_compiling():
            break
        collocate(tp, prob=prob, intervals=grid, tol=tol, starts=k, seed=seed, mirror=mirror, details=True,
                  max_iter=SEED_MAX_ITER, memo=memo)
    return early


_UNSOLVED = object()


def _collocation_seed(tp, prob, dsol, i: int, label: str, *, intervals: int, tol: float, seed: int,
                      finer=_UNSOLVED):
    """The Seed of one collocation minimum ``dsol`` (None if its states cannot be recovered), with its
    ``refine``: the same collocation on a finer grid, warm-started from it (``finer``: the 4× finer
    one, if solved already; it is solved once)."""
    grid = np.linspace(0.0, tp.T, 8 * max(intervals, 8) + 1)
    X = _seed_states(tp, dsol, grid)
    if X is None:
        return None
    solved = {} if finer is _UNSOLVED else {None: finer}

    def refine(n_intervals=None):
        # The 4× finer grid by default; a finer one (FINE_INTERVALS) is the search's last step
        # before random continuation, and is solved to the cross-check's tolerance.
        N = FINER_GRID * intervals if n_intervals is None else n_intervals
        tol_N = _finer_tol(tol) if n_intervals is None else 1e-10
        if n_intervals not in solved:
            solved[n_intervals] = _finer(tp, prob, dsol, N, tol_N, seed)
        fine = solved[n_intervals]
        if fine is None:
            return None
        how = f"{FINER_GRID}× finer" if n_intervals is None else f"{N} intervals"
        # Its own refine starts from it, not from the coarse minimum: 2.4 times fewer IPOPT iterations
        # for the plate–ball's 32 intervals from 12 than from 3.
        return _collocation_seed(tp, prob, fine, i, f"{label} ({how})", intervals=N, tol=tol_N, seed=seed)

    return Seed(label=label, kind="collocation", t=grid, X=X, cost=dsol.attempt_cost, index=i, refine=refine,
                boundary=on_boundary(dsol), crossed=bool(dsol.info.get("chart_crossed")))


# --------------------------------------------------------------------------- edge probes
#: Edge probes made at most per solve (the nearest points; see :func:`bhutils.direct.collocation_edge_probes`).
EDGE_PROBES = 4
#: Index of the first edge probe: apart from the multistart's, so that no ``starts`` shares it.
EDGE_PROBE_INDEX = 1000


def edge_probe_seeds(tp, *, intervals: int, tol: float, seed: int, memo=None) -> list:
    """Collocation seeds whose start visits the chart's edge: the minima an interior multistart misses.

    A random start of the multistart stays near the straight path between the ends, but the
    cheapest motion may press against the chart's edge, where an angle of the coordinates makes
    a quasi-velocity cheap (the falling disc tilted flat turns its heading for almost nothing).
    :func:`bhutils.direct.collocation_edge_probes` starts the coarse collocation from paths
    through points on the chart's margin.  The probes do not depend on ``starts``
    (index :data:`EDGE_PROBE_INDEX` on), so the seeds of ``starts=k`` stay a subset of those of
    ``starts=k+1``.  A probe that ends inside the chart is an ordinary seed; one on the edge is
    the evidence behind the flag ``"cheaper-at-singularity"`` (:mod:`.search`).  ``memo`` (the
    solve call's) keeps the probes' collocations for a later search of the call on the same grid.
    """
    from .. import direct

    key = ("edge probes", problem_key(tp), intervals, tol)
    try:
        prob = direct.direct_problem(tp.system)
        if memo is not None and key in memo:
            probes = memo[key]
        else:
            start, end = (_direct_endpoints(tp, prob, v) for v in (tp.start, tp.end))
            probes = direct.collocation_edge_probes(prob, tp.T, start, end, parameters=tp.cp.parameters,
                                                    intervals=intervals, tol=tol, reach=max(np.pi, 2.0 * tp.scale),
                                                    limit=EDGE_PROBES, max_iter=SEED_MAX_ITER,
                                                    details=bool(estimated_states(tp.system)))
            if memo is not None:
                memo[key] = probes
    except (BHError, TypeError, ValueError):
        return []
    seeds = []
    for j, (where, dsol) in enumerate(probes):
        s = None if dsol is None else _collocation_seed(tp, prob, dsol, EDGE_PROBE_INDEX + j,
                                                        f"edge probe {j} ({where})", intervals=intervals,
                                                        tol=tol, seed=seed)
        if s is not None:
            seeds.append(s)
    return seeds


#: Intervals of the fine collocation that a failed seed that matters is refined to before random continuation
#: (the grid of the direct cross-check).
FINE_INTERVALS = 32

#: A collocation minimum whose smallest |det Ψ| is within this factor of the chart margin is on the edge.
BOUNDARY_SLACK = 2.0


def on_boundary(dsol) -> bool:
    """The collocation minimum presses against the chart's edge (its margin constraint is active)."""
    slack = dsol.info.get("chart_slack")
    return slack is not None and slack < BOUNDARY_SLACK


def problem_key(tp) -> tuple:
    """What a collocation or a Newton run of ``tp`` depends on besides its own settings: the problem, its
    parameters, T and the end points (the key of the solve call's memo)."""
    return (id(tp.cp), tuple(sorted((str(k), float(v)) for k, v in tp.cp.parameters.items())), float(tp.T),
            tuple(sorted((str(k), float(v)) for k, v in tp.start.items())),
            tuple(sorted((str(k), float(v)) for k, v in tp.end.items())))


def collocate(tp, *, intervals: int, tol: float, starts: int = 1, seed: int = 0, guess=None, prob=None,
              mirror: bool = False, details: bool = False, max_iter: int = 3000, memo=None) -> list:
    """LG3 collocations of the original problem behind ``tp`` (``bhutils.direct.collocation_starts``).

    One lightweight Solution per start (and, with ``mirror``, one more from start 0's mirror
    image), None where IPOPT failed; with ``details`` they carry the controls and costate
    estimates too (:func:`bhutils.direct.collocation_starts`), where a seed would use them
    (:func:`estimated_states`; elsewhere they are not computed).  The one way the indirect
    solver calls the direct method: seeds, the representatives' coarse costs and the
    cross-check of suspect extremals.  ``max_iter`` is IPOPT's iteration limit per start
    (:data:`SEED_MAX_ITER` on the seeding grid).  The motion is kept where det Ψ has the start's sign
    (``chart=True`` of :func:`bhutils.direct.solve_direct`): the necessary conditions hold
    only there, and a collocation may otherwise cross det Ψ = 0 between its points.

    With ``memo`` (and no ``guess``) each start's result is kept there: a start's collocation
    depends on its index and ``seed`` only, so a later search of the same call on the same grid
    (the widening asks twice the starts, and its first ones are these) solves only the starts
    it has not seen.  On the 6-link arm the widened search's 12-interval collocations took
    3.7 s, of which the 7 repeated starts were 2.3 s.
    """
    from .. import direct

    prob = prob if prob is not None else direct.direct_problem(tp.system)
    start, end = (_direct_endpoints(tp, prob, v) for v in (tp.start, tp.end))
    details = details and bool(estimated_states(tp.system))

    def run(count, first=0, with_mirror=mirror):
        return direct.collocation_starts(prob, tp.T, start, end, parameters=tp.cp.parameters, intervals=intervals,
                                         tol=tol, starts=count, seed=seed, guess=guess, chart=True,
                                         mirror=with_mirror, details=details, max_iter=max_iter, first=first)

    if memo is None or guess is not None:
        return run(starts)
    key = ("collocation", problem_key(tp), intervals, tol, seed, details, max_iter)
    have = memo.setdefault(key, {})
    first = next((i for i in range(starts) if i not in have), starts)
    want_mirror = mirror and starts >= 1 and "mirror" not in have
    if first < starts or want_mirror:
        new = run(starts, first, want_mirror)
        for i in range(first, starts):
            have[i] = new[i - first]
        if want_mirror:
            have["mirror"] = new[-1]
    return [have[i] for i in range(starts)] + ([have["mirror"]] if mirror and starts >= 1 else [])


def _direct_endpoints(tp, prob, values: dict) -> dict:
    """End values of the collocation's states: the system's own, with u^I = Ψ^I(q) q̇ where only q̇ is given."""
    out = {s: values[s] for s in prob.states if s in values}
    missing = [s for s in prob.states if s not in out]
    basis = tp.system.basis
    if missing and basis is not None:
        q = {c: values[c] for c in basis.q if c in values}
        qd = [values.get(v) for v in basis.qdot]
        if len(q) == basis.n and all(v is not None for v in qd):
            Psi = basis.Psi.subs({**q, **{p: v for p, v in tp.cp.parameters.items()}})
            u = [float(e) for e in Psi * sp.Matrix(qd)]
            for s in missing:
                if s in basis.u:
                    out[s] = u[basis.u.index(s)]
    return out


#: The recovery of a collocation seed's missing states (:func:`recover`'s iterations and damping): that of a
#: guess.  They are missing for Theorem 2, whose a, ȷ and μ come from differentiating the coordinates;
#: Theorem 1's seeds carry every state (the estimates).
SEED_RECOVERY = GUESS_RECOVERY


def _seed_states(tp, dsol, grid):
    """Every state on ``grid`` from a collocation solution: its states, controls and costate estimates
    (:func:`solution_rows`), the rest recovered as a guess's are.

    The recovered layers differentiate the collocation polynomial, whose derivatives jump at the interval
    ends.  One lightly damped step (``reg`` = 1e-4, used before 2026-12-25) passed that noise on: from the
    6-link arm's 12-interval minimum (949.306) Newton stalled at residual 137 on 128 segments, and converged
    to the minimum 948.990 from the same minimum with two steps damped by 1e-3 (:data:`SEED_RECOVERY`, the
    guess path's recovery).  The damping pulls towards the previous values, zero for a state not given:
    where large multipliers are recovered (Theorem 1 without its estimates, the chained form's μ up to 48)
    the light step did better, but those seeds carry the estimates.
    """
    idx = {symbol_name(s): i for i, s in enumerate(tp.system.states)}
    Xd, got = solution_rows(dsol, estimated_states(tp.system), grid)
    rows = {idx[name]: Xd[k] for k, name in enumerate(got) if name in idx}
    if not rows:
        return None
    X = recover(tp.cp, grid, rows, **SEED_RECOVERY)
    return X if np.all(np.isfinite(X)) else None
