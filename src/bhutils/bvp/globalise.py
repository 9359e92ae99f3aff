"""Stage 3 — globalisation: from one seed to a converged extremal on an accurate mesh.

:func:`refine` takes the shooting nodes of one seed through

1. the first mesh (:func:`first_mesh`): the default segments, doubled while a
   segment's transition matrix at the seed amplifies by more than
   :data:`SEGMENT_GROWTH`;
2. a global phase: Newton on a coarse integration mesh (half the steps), with
   the singular-start test;
3. for seeds that are far from an extremal (random and user guesses), endpoint
   continuation when Newton alone fails (:func:`continuation`): an exact
   extremal through a perturbed initial state, whose end values are moved to
   the requested ones in adaptive steps;
4. the accurate phase: Newton on the full mesh, then the steps per segment
   doubled until the integration-error estimate (:func:`defect`, each segment
   integrated with K and 2K steps) is below tol/10, reusing the last
   factorisation for chord steps;
5. escalation: if any of this fails, the same seed is tried again with twice
   the segments (shorter segments keep the shooting map nearer to linear), up
   to ``max_segments``.  The driver also escalates an attempt whose
   verification fails.

Every seed gets the same budget, whatever its rank among the seeds, so adding
seeds can only add extremals (``starts=k+1`` never does worse than ``starts=k``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .newton import newton

__all__ = ["Attempt", "refine", "defect", "continuation", "resample_nodes"]


@dataclass
class Attempt:
    """One seed taken through the globalisation, converged or not.

    ``V`` are the nodes on M segments with K RK8 steps each; ``cost`` is ∫ C dt
    (NaN unless ``ok``); ``defect`` the integration-error estimate; ``strategy``
    says what was done, ``escalations`` what was tried after a failure.
    """

    seed: object
    V: np.ndarray
    M: int
    K: int
    ok: bool = False
    cost: float = float("nan")
    residual: float = float("inf")
    defect: float = float("nan")
    reason: str = ""
    iterations: int = 0
    nfev: int = 0
    singular: bool = False
    strategy: str = ""
    factor: object = None
    escalations: list = field(default_factory=list)
    verification: dict | None = None
    origin: object = None  # the search's seed this attempt escalated from (None: ``seed`` itself)
    edge: bool = False  # that seed, or its finer collocation, pressed against the chart's edge
    finest: object = None  # the finest collocation seed of that origin that was refined (its cost is the best estimate)

    @property
    def source(self):
        """The search's seed this attempt came from (``origin``, or ``seed`` when it did not escalate)."""
        return self.origin if self.origin is not None else self.seed

    def __repr__(self):
        label = self.seed.label if hasattr(self.seed, "label") else type(self.seed).__name__
        return (f"Attempt({label!r}, ok={self.ok}, cost={self.cost:.12g}, "
                f"M={self.M}, K={self.K}, reason={self.reason!r})")

    def log(self) -> dict:
        """A plain summary for ``Solution.info["attempts"]``."""
        label = self.seed.label if hasattr(self.seed, "label") else repr(type(self.seed))
        return {"seed": label, "ok": self.ok,
                "cost": self.cost if self.ok else None, "strategy": self.strategy,
                "iterations": self.iterations, "reason": self.reason, "segments": self.M,
                "steps_per_segment": self.K, "escalations": list(self.escalations)}


def resample_nodes(V: np.ndarray, T: float, M: int) -> np.ndarray:
    """Nodes on M segments from nodes on another number of segments (linear in time)."""
    Mo = V.shape[1]
    if Mo == M:
        return V.copy()
    to = np.linspace(0.0, T, Mo + 1)[:-1]
    tn = np.linspace(0.0, T, M + 1)[:-1]
    return np.array([np.interp(tn, to, row) for row in V])


def defect(tp, M: int, K: int, V: np.ndarray) -> tuple[float, float]:
    """Integration-error estimate: each segment with K and with 2K steps from the same nodes.

    Returns (estimate, ∫ C dt with K steps).
    """
    cp = tp.cp
    kern = cp.model.kernels(M)
    h = tp.T / (M * K)
    xa, ca_, _ = kern.propagate(V, cp.p, h, K)
    xb, cb_, _ = kern.propagate(V, cp.p, h / 2, 2 * K)
    d = float(np.max(np.abs(xa - xb) / (1.0 + np.abs(xb))))
    cost_a, cost_b = float(np.sum(ca_)), float(np.sum(cb_))
    dc = abs(cost_a - cost_b) / (1.0 + abs(cost_b))
    return max(d, dc), cost_a


def _shoot(tp, M: int, K: int, x0: np.ndarray):
    """Integrate from x0 across the M segments; returns the nodes (n × M) and the end state (None if it blew up)."""
    cp = tp.cp
    kern = cp.model.kernels(M)
    h = tp.T / (M * K)
    V = np.empty((cp.n, M))
    x = np.asarray(x0, dtype=float)
    for j in range(M):
        V[:, j] = x
        with np.errstate(all="ignore"):
            x = kern.propagate(np.repeat(x[:, None], M, axis=1), cp.p, h, K)[0][:, 0]
        if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > 1e8:
            return V, None
    return V, x


def continuation(tp, M: int, K: int, V0: np.ndarray, *, tol: float, max_iter: int, rng, amplitude: float):
    """Endpoint continuation from an exact extremal through the guess's initial state.

    The unknown initial values of the guess are perturbed randomly; integrating
    from there gives an extremal that solves the problem with the end values it
    reaches, ê.  The end values are then moved from ê to ``end`` in adaptive
    steps, each solved by Newton from the previous solution (with a secant
    predictor).  Returns (V, iterations, nfev, residual, reason).
    """
    n = tp.n
    x0 = V0[:, 0].copy()
    x0[tp.S] = tp.s_val
    free = np.setdiff1d(np.arange(n), tp.S)
    iters = nfev = 0
    for k in range(3):
        xs = x0.copy()
        xs[free] += amplitude * (tp.scale / tp.T) * (0.5 ** k) * rng.standard_normal(len(free))
        V, xe = _shoot(tp, M, K, xs)
        if xe is not None:
            break
    else:
        return V0, iters, nfev, np.inf, "continuation: every perturbed initial state blew up"
    e0 = xe[tp.E].copy()
    lam, dlam = 0.0, 0.25
    V_prev, lam_prev = None, None
    rn = np.inf
    while lam < 1.0:
        lam_try = min(1.0, lam + dlam)
        e_try = (1 - lam_try) * e0 + lam_try * tp.e_val
        Vp = V if V_prev is None else V + (V - V_prev) * ((lam_try - lam) / (lam - lam_prev))
        final = lam_try == 1.0
        kw = dict(tol=tol if final else 1e-6, max_iter=max_iter if final else 12, e_val=e_try)
        res = newton(tp, M, K, Vp, **kw)
        iters += res.iterations
        nfev += res.nfev
        if not res.ok and Vp is not V:
            res = newton(tp, M, K, V, **kw)
            iters += res.iterations
            nfev += res.nfev
        rn = res.residual
        if res.ok:
            V_prev, lam_prev, V, lam = V, lam, res.V, lam_try
            dlam = min(2 * dlam, 0.5)
        else:
            dlam /= 4
            if dlam < 1.0 / 64 or iters > 3 * max_iter:
                return V, iters, nfev, rn, f"continuation stalled at λ = {lam:.3g} ({res.reason})"
    return V, iters, nfev, rn, ""


def _one_mesh(tp, seed, V0, M, K, opts, rng, use_continuation, lin=None):
    """Steps 1–3 on one number of segments (``lin``: the linearisation at these nodes, if made already)."""
    att = Attempt(seed=seed, V=V0, M=M, K=K)
    V = V0.copy()
    V[tp.S, 0] = tp.s_val
    Kc = max(1, K // 2)
    res = newton(tp, M, Kc, V, tol=max(opts.tol, 1e-8), max_iter=opts.max_iter,
                 check_singular=True, polish=False, first=lin)
    att.iterations, att.nfev = res.iterations, res.nfev
    att.singular = res.singular
    att.strategy = "Newton from the seed"
    factor = res.factor if res.ok else None
    if res.singular:
        # A degenerate seed (e.g. u ≡ 0 on Heisenberg): continuation from it finds an arbitrary extremal;
        # the search perturbs the seed instead.
        att.V, att.residual, att.reason = res.V, res.residual, res.reason
        return att
    if not res.ok and use_continuation:
        first = res.reason
        V, it, nf, rn, reason = continuation(tp, M, Kc, V0, tol=max(opts.tol, 1e-8), max_iter=opts.max_iter,
                                             rng=rng, amplitude=opts.amplitude)
        att.iterations += it
        att.nfev += nf
        att.strategy = f"endpoint continuation (Newton from the seed: {first})"
        if reason:
            att.V, att.residual, att.reason = V, rn, reason
            return att
    elif not res.ok:
        att.V, att.residual, att.reason = res.V, res.residual, res.reason
        return att
    else:
        V = res.V
    # The accurate phase, from the global phase's mesh, refined until the error estimate meets tol/10.
    K = Kc
    res = newton(tp, M, K, V, tol=opts.tol, max_iter=opts.max_iter, factor=factor)
    att.iterations += res.iterations
    att.nfev += res.nfev
    while res.ok:
        d, cost = defect(tp, M, K, res.V)
        if d <= max(0.1 * opts.tol, 1e-13):
            att.V, att.K, att.ok, att.cost, att.defect = res.V, K, True, cost, d
            att.residual, att.factor = res.residual, res.factor
            return att
        if M * 2 * K + 1 > opts.max_nodes:
            att.V, att.K, att.residual = res.V, K, res.residual
            att.reason = (f"the integration-error estimate {d:.2g} exceeds {0.1 * opts.tol:.2g} and refining "
                          f"would exceed max_nodes={opts.max_nodes}")
            return att
        K *= 2
        res = newton(tp, M, K, res.V, tol=opts.tol, max_iter=opts.max_iter, factor=res.factor)
        att.iterations += res.iterations
        att.nfev += res.nfev
    att.V, att.K, att.residual, att.reason = res.V, K, res.residual, res.reason
    return att


#: Largest scaled transition-matrix norm of a segment, at the seed, on the first mesh tried.
SEGMENT_GROWTH = 1e3


def first_mesh(tp, seed, M: int, K: int, max_segments: int):
    """The number of segments to start from, and the linearisation it was measured with.

    M is doubled while a segment's transition matrix at the seed (K steps; states scaled by 1 + their
    size along the seed) amplifies by more than :data:`SEGMENT_GROWTH`.  Newton on the shooting
    equations reaches an extremal from a rough seed only if each segment is nearly linear in its
    initial state.  The paper's examples and the sweep's systems stay below 10 on the default 16
    segments; a 6-link arm's jerks and costates give 10⁷–10¹⁰ there, and its Newton fails on 16,
    32 and 64 segments before converging on 128.  The norm falls about as 1/M (it is
    I + h ∂f/∂x + …), so the start is extrapolated from one linearisation.  (The point-wise
    h‖∂f/∂x‖ is cheaper but misjudges the chained form's guesses from a direct solution.)

    Returns (M, lin): ``lin`` = (nodes, end states, transition matrices) when M is the one
    measured, for Newton's first iteration to reuse, else None.
    """
    cp = tp.cp
    V = seed.nodes(tp, M)
    V[tp.S, 0] = tp.s_val
    with np.errstate(all="ignore"):
        xe, _, J = cp.model.kernels(M).propagate(V, cp.p, tp.T / (M * K), K, jac=True)
    n = cp.n
    d = 1.0 + np.max(np.abs(V), axis=1)
    G = np.asarray(J).reshape(n, M, n).transpose(1, 0, 2)  # (segment, row, column)
    growth = float(np.max(np.sum(np.abs(G) * (d[None, None, :] / d[None, :, None]), axis=2)))
    if not np.isfinite(growth) or growth <= SEGMENT_GROWTH:
        return M, (V, xe, J)
    while growth > SEGMENT_GROWTH and 2 * M <= max_segments:
        M, growth = 2 * M, growth / 2
    return M, None


def refine(tp, seed, opts, rng, *, use_continuation: bool, M: int | None = None, K: int | None = None) -> Attempt:
    """Take one seed (a :class:`~.seeding.Seed`) to a converged extremal, escalating the segments on failure.

    Without ``M``, the first mesh is chosen by :func:`first_mesh` from the default ``opts.segments``.
    """
    K = opts.steps if K is None else K
    lin = None
    if M is None:
        M, lin = first_mesh(tp, seed, opts.segments, max(1, K // 2), opts.max_segments)
    tried = []
    att = None
    while True:
        V0 = seed.nodes(tp, M)
        att = _one_mesh(tp, seed, V0, M, K, opts, rng, use_continuation, lin)
        lin = None
        att.escalations = tried
        if att.ok or att.singular:
            return att
        tried.append(f"{M} segments: {att.reason}")
        M2 = 2 * M
        if M2 > opts.max_segments or M2 * K + 1 > opts.max_nodes:
            return att
        M = M2
