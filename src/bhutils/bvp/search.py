"""The seed loop: every seed through globalisation and verification, escalating failures; the cheapest wins.

:class:`Search` keeps the attempts of one two-point problem.  For each seed
(in the fixed order of :func:`plan`) it

1. refines the seed to a converged extremal (:func:`.globalise.refine`);
2. assembles and verifies a Solution from it (:func:`.result.build_solution`);
3. escalates a seed whose Newton run or verification failed: the seed's own
   finer version (a 4× finer collocation), then twice the segments and a
   doubled mesh, then — for collocation seeds — the random seed of the same
   index with endpoint continuation;
4. skips a seed that reproduces an earlier seed's collocation minimum.

What happens to seed i depends on seed i only, so ``starts=k+1`` finds every
extremal ``starts=k`` finds.  :meth:`Search.result` returns the cheapest
verified extremal, lists the distinct ones, and flags a minimum that no
second seed confirmed.
"""

from __future__ import annotations

import numpy as np

from . import seeding
from .globalise import Attempt, refine
from .options import DEFAULT_STARTS
from .result import build_solution, trajectory

__all__ = ["Search", "plan"]


def plan(tp, guess, opts) -> tuple[list, str]:
    """The seeds of a solve, in order, as (seed, use_continuation) pairs, and a note on where they came from."""
    k = opts.starts if opts.starts is not None else (1 if guess is not None else DEFAULT_STARTS)
    if guess is not None:
        user = seeding.from_guess(tp, guess)
        out = [(user, True)]
        rng = np.random.default_rng([opts.seed, 7])
        for i in range(1, k):
            waves = np.array([np.sin(j * np.pi * user.t / tp.T) / j for j in (1, 2, 3)])  # (3, grid)
            noise = rng.standard_normal((tp.n, 3)) @ waves
            X = user.X + 0.1 * opts.amplitude * noise * (1.0 + np.max(np.abs(user.X), axis=1, keepdims=True))
            out.append((seeding.Seed(label=f"guess + perturbation {i}", kind="guess", t=user.t, X=X, index=i), True))
        return out, "the user's guess" + (f" and {k - 1} perturbations of it" if k > 1 else "")
    seeds, note = [], "random smooth seeds"
    if opts.seeding == "collocation":
        seeds, note = seeding.collocation_seeds(tp, k, seed=opts.seed, intervals=opts.collocation_intervals,
                                                tol=opts.collocation_tol)
    out = []
    for i in range(k):
        s = seeds[i] if i < len(seeds) else None
        out.append((s, False) if s is not None else
                   (seeding.random_seed(tp, i, seed=opts.seed, amplitude=opts.amplitude), True))
    return out, note


class Search:
    """The attempts and verified extremals of one two-point problem ``tp`` under ``opts``."""

    def __init__(self, tp, opts):
        self.tp, self.opts = tp, opts
        self.attempts: list[Attempt] = []
        self.found: list = []  # (Solution, attempt)
        self.singular = 0

    def run(self, seed, use_continuation: bool) -> None:
        """Take one seed through refinement, verification and escalation; record what happened."""
        tp, opts = self.tp, self.opts
        twin = self._twin(seed)
        if twin is not None:
            self.attempts.append(Attempt(seed=seed, V=twin.V, M=twin.M, K=twin.K, ok=twin.ok, cost=twin.cost,
                                         reason=twin.reason, strategy=f"same collocation minimum as {twin.seed.label}"))
            return
        rng = np.random.default_rng([opts.seed, 101, seed.index])
        att, sol = self._try(seed, use_continuation, rng)
        if att.singular:
            self.singular += 1
            if opts.on_singular == "raise":
                from ..errors import SingularError

                raise SingularError(f"{att.reason} (seed: {seed.label}); pass on_singular='perturb' to perturb it")
        for retry in range(1, 4):  # a singular start: the same seed with its coordinates perturbed smoothly
            if sol is not None or not att.singular:
                break
            again = seeding.perturbed(tp, seed, retry, amplitude=opts.amplitude, base=opts.seed)
            att, sol = self._try(again, use_continuation, rng, att)
            att.strategy = "perturbed seed after a singular start; " + att.strategy
        if sol is None and seed.refine is not None:
            finer = seed.refine()
            if finer is not None:
                att, sol = self._try(finer, False, rng, att)
        if sol is None and seed.kind == "collocation":
            att, sol = self._try(seeding.random_seed(tp, seed.index, seed=opts.seed, amplitude=opts.amplitude),
                                 True, rng, att)
        self.attempts.append(att)
        if sol is not None:
            self.found.append((sol, att))
        if opts.report:
            opts.report(len(self.attempts) - 1, opts.starts or DEFAULT_STARTS,
                        sol.cost if sol is not None else None, att.reason)

    def _try(self, seed, use_continuation, rng, previous: Attempt | None = None):
        """(attempt, verified Solution or None) from one seed; the escalations of ``previous`` are kept."""
        att = refine(self.tp, seed, self.opts, rng, use_continuation=use_continuation)
        if previous is not None:
            att.escalations = previous.escalations + [f"{previous.seed.label}: {previous.reason}"] + att.escalations
        return self._verified(att)

    def _twin(self, seed):
        """An earlier attempt from the same collocation minimum, if any."""
        if seed.kind != "collocation" or seed.cost is None:
            return None
        for a in self.attempts:
            s = a.seed
            if getattr(s, "kind", None) == "collocation" and s.cost is not None and \
                    abs(s.cost - seed.cost) <= 1e-6 * (1 + abs(seed.cost)) and s.X.shape == seed.X.shape and \
                    np.max(np.abs(s.X - seed.X) / (1 + np.abs(s.X))) < 1e-3:
                return a
        return None

    def _verified(self, att: Attempt):
        """(attempt, verified Solution or None); a failed verification escalates to 2× segments and steps."""
        tp, opts = self.tp, self.opts
        while att.ok:
            sol = self._solution(att)
            att.verification = sol.verification
            if sol.converged:
                return att, sol
            if 4 * att.M * att.K + 1 > opts.max_nodes or 2 * att.M > opts.max_segments:
                att.ok, att.reason = False, f"verification failed: {sol.reason}"
                return att, None
            t, x = trajectory(tp, att.V, att.M, att.K, refine=1)
            nodes = seeding.Seed(label=f"{att.seed.label}, verification escalation", kind="escalation",
                                 t=t, X=x, index=getattr(att.seed, "index", 0))
            nxt = refine(tp, nodes, opts, np.random.default_rng(0), use_continuation=False, M=2 * att.M, K=2 * att.K)
            nxt.seed = att.seed
            nxt.escalations = att.escalations + [f"verification failed at {att.M} segments × {att.K} steps "
                                                 f"({sol.reason})"] + nxt.escalations
            att = nxt
        return att, None

    def _solution(self, att: Attempt, verify: bool = True):
        tp = self.tp
        t, x = trajectory(tp, att.V, att.M, att.K)
        info = {"method": "indirect multiple shooting (RK8, Newton)", "segments": att.M,
                "steps_per_segment": att.K, "mesh_nodes": len(t), "residual": att.residual,
                "integration_error_estimate": att.defect, "strategy": att.strategy, "seed": att.seed.label}
        return build_solution(tp.cp, tp.T, tp.start, tp.end, t, x, solver_success=True, info=info,
                              tol=self.opts.tol, cost=att.cost, attempt=att, verify_solution=verify,
                              verify_tol=self.opts.verify_tol)

    def result(self):
        """The cheapest verified extremal (or the best failed attempt), with the distinct extremals listed."""
        good = sorted(self.found, key=lambda sa: sa[0].cost)
        distinct = []
        for sol, att in good:
            if not any(abs(sol.cost - d.cost) <= 1e-7 * (1 + abs(d.cost)) and _distance(sol, d) < 1e-4
                       for d, _ in distinct):
                distinct.append((sol, att))
        if distinct:
            best, batt = distinct[0]
            same = [a for s, a in good if abs(s.cost - best.cost) <= 1e-7 * (1 + abs(best.cost))]
            if len(same) < 2:
                best.flags = sorted(set(best.flags) | {"not-confirmed-minimum"})
            if batt.seed.kind == "collocation" and batt.seed.cost is not None and \
                    best.cost > 1.05 * batt.seed.cost + 1e-6 * (1 + abs(batt.seed.cost)):
                best.flags = sorted(set(best.flags) | {"costlier-than-seed"})
        else:
            failed = min(self.attempts, key=lambda a: a.residual if np.isfinite(a.residual) else np.inf)
            best = self._solution(failed, verify=failed.ok)
            best.solver_success = False
            from ..solution import finalize

            finalize(best, best.checks, solver_message=failed.reason or best.reason)
        best.extremals = [{"cost": s.cost, "seed": a.seed.label, "solution": s} for s, a in distinct]
        best.info.update(seeds=len(self.attempts), converged_seeds=len(good), singular_starts=self.singular,
                         attempts=[a.log() for a in self.attempts],
                         iterations=sum(a.iterations for a in self.attempts),
                         distinct_extremals=len(distinct), seeding=getattr(plan, "note", ""))
        return best


def _distance(a, b) -> float:
    tq = np.linspace(0.0, a.T, 33)
    xa, xb = np.asarray(a.sol(tq)), np.asarray(b.sol(tq))
    return float(np.max(np.abs(xa - xb) / (1.0 + np.abs(xa) + np.abs(xb))))
