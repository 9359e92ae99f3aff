"""The seed loop: seeds to extremals, extremals to one verified minimum.

:class:`Search` keeps the attempts of one two-point problem.

1. **Refine** (:meth:`Search.refine_all`).  Seeds (the multistart's and the
   edge probes, :func:`.seeding.edge_probe_seeds`) are taken in the order of
   their own cost estimate (collocation seeds, cheapest first; the others in
   index order) through the globalisation (:func:`.globalise.refine`).  A seed
   whose Newton run fails escalates: its own finer version (a 4× finer
   collocation), and, after every seed has run, its collocation on the fine
   grid of the direct cross-check and then the random seed of the same index
   with endpoint continuation (the slow steps, spent only when no extremal is
   known or the failed seed was cheaper than the best one).  A
   seed that reproduces an earlier collocation minimum is not refined again
   (nor a finer collocation that reproduces the one an earlier Newton run
   started from: it stands for that run's extremal or failure),
   and a collocation seed whose Newton run converges to an extremal more than
   5 % costlier than the seed itself (Newton left its basin) is refined once
   more from its 4× finer collocation, the cheaper extremal kept;
   a collocation seed whose cost exceeds the best extremal found so far by
   more than the collocation's observed error (at least 10 %) is recorded but
   not refined: a local minimum of the coarse NLP that much costlier cannot
   hold the cheapest extremal.  A collocation minimum pressed against the
   chart's edge (det Ψ = 0 or a pole of Ψ or Φ, where the necessary
   conditions break down) comes after every interior seed.  Once an extremal
   is known, and for an edge probe always, only its 4× finer collocation is
   made (none for one that costs more than ten times the best extremal,
   :data:`EDGE_MARGIN`): if that leaves the edge,
   it is refined as an interior seed; if not, its cost is kept for the flags
   and Newton is not tried (it cannot converge to a motion on that edge).
2. **Verify** (:meth:`Search.result`).  Converged attempts are verified
   cheapest first (:mod:`.verification`), a failure escalating to twice the
   segments and steps; the first that passes is the result.  The costlier
   extremals are listed in ``Solution.extremals`` without a verification of
   their own (``"verified": False``).
3. **Judge what the seeds say about it** (flags, never silence):
   ``"not-confirmed-minimum"`` when no second seed reached it,
   ``"cheaper-seed-unresolved"`` when an interior collocation minimum clearly
   cheaper than it led to no extremal, ``"cheaper-at-singularity"`` when a
   collocation minimum on the chart's edge is cheaper (the infimum may not be
   attained inside the chart), ``"costlier-than-seed"`` when it is clearly
   costlier than its own seed.  The edge minima are kept on the Solution
   (``info["edge_minima"]``), so that a later stage of the driver that
   replaces it still flags them (:func:`flag_cheaper_edge`).

Adding seeds can only add converged attempts, and the cheapest verified one is
returned, so ``starts=k+1`` never returns a costlier extremal than ``starts=k``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..solution import finalize
from . import seeding
from .globalise import Attempt, refine
from .options import DEFAULT_STARTS
from .result import build_solution, trajectory
from .verification import distinct_by_cost

__all__ = ["Search", "plan", "flag_cheaper_edge"]

#: A collocation seed costlier than the best extremal by more than this (or the observed error) is not refined.
SKIP_MARGIN = 0.10
#: A collocation seed on the chart's edge costlier than the best extremal by more than this (or the skip margin;
#: relative) gets no finer collocation.  An edge seed's coarse cost says little: on a rigid body's moved end
#: point (2026-12-18) one at 320.8 left the edge on 12 intervals and led to the extremal 51.525, 6.2 times less;
#: on the sweep's draws the finer ones cost 0.82–1.2 times the coarse ones (the falling disc's probes
#: 11.5 → 9.7, the car's 1.54 → 1.31 times the extremal).  The seeds above ten times the extremal were the rigid
#: bodies' at the gimbal edge, 450–950 times it, whose 12-interval collocations took 0.4 s each (of a 1.4 s solve)
#: to reach 1100–2300 times it.
EDGE_MARGIN = 9.0
#: A reseeded search refines only the seeds cheaper than its bar by more than this (relative).
BAR_MARGIN = 1e-4
#: A failed seed of a reseeded search this much below its bar (relative) flags the earlier extremal.
UNRESOLVED_MARGIN = 0.01
#: Relative gap between the extremals and their coarse collocation seeds' costs above which the default search
#: is repeated on a 4× finer collocation (measured: the sweep's systems up to 0.031, a 2-link arm up to 0.041, a
#: 3-link arm 0.16–0.39, the 6-link arm 0.81).  The driver reseeds (``driver._should_reseed``), and a search that
#: will be reseeded spends no escalation on its failed seeds (:meth:`Search._escalate`).
RESEED_ERROR = 0.10


def _costlier_than_seed(cost: float, seed) -> bool:
    """An extremal clearly costlier (by more than 5 %) than the collocation minimum it was refined from."""
    return seed.kind == "collocation" and seed.cost is not None and \
        cost > 1.05 * seed.cost + 1e-6 * (1 + abs(seed.cost))


def plan(tp, guess, opts, reseeded: bool = False, memo=None) -> tuple[list, str]:
    """The seeds of a solve, in order, as (seed, use_continuation) pairs, and a note on where they came from.

    A collocation start that failed is replaced by the random seed of its index, with continuation,
    except in a ``reseeded`` search that has collocation seeds: the first search of the call had its
    own random seeds, and the reseeding looks for what the finer grid sees (the 6-link arm's random
    seed with continuation took 26 s there and reached nothing).
    """
    k = opts.starts if opts.starts is not None else (1 if guess is not None else DEFAULT_STARTS)
    if guess is not None:
        guesses = guess if isinstance(guess, list) else [guess]
        out = [(seeding.from_guess(tp, g), True) for g in guesses]
        for s_, (seed, _) in zip(range(len(out)), out):
            seed.index, seed.label = s_, seed.label + (f" {s_}" if len(out) > 1 else "")
        user = out[0][0]
        rng = np.random.default_rng([opts.seed, 7])
        for i in range(len(out), k):
            waves = np.array([np.sin(j * np.pi * user.t / tp.T) / j for j in (1, 2, 3)])  # (3, grid)
            noise = rng.standard_normal((tp.n, 3)) @ waves
            X = user.X + 0.1 * opts.amplitude * noise * (1.0 + np.max(np.abs(user.X), axis=1, keepdims=True))
            out.append((seeding.Seed(label=f"guess + perturbation {i}", kind="guess", t=user.t, X=X, index=i), True))
        return out, "the user's guess" + ("es" if len(guesses) > 1 else "") + \
            (f" and {k - len(guesses)} perturbations" if k > len(guesses) else "")
    seeds, note = [], "random smooth seeds"
    if opts.seeding == "collocation":
        seeds, note = seeding.collocation_seeds(tp, k, seed=opts.seed, intervals=opts.collocation_intervals,
                                                tol=opts.collocation_tol, memo=memo)
    out = []
    # A reseeded search whose grid gave no seed at all still searches (a random seed that the first search
    # ran already comes from the memo).
    replace_failed = not (reseeded and any(s is not None for s in seeds))
    for i in range(k):
        s = seeds[i] if i < len(seeds) else None
        if s is not None:
            out.append((s, False))
        elif replace_failed:
            out.append((seeding.random_seed(tp, i, seed=opts.seed, amplitude=opts.amplitude), True))
    out += [(s, False) for s in seeds[k:] if s is not None]  # start 0's mirror image
    if opts.seeding == "collocation" and seeds:
        probes = seeding.edge_probe_seeds(tp, intervals=opts.collocation_intervals, tol=opts.collocation_tol,
                                          seed=opts.seed, memo=memo)
        out += [(s, False) for s in probes]
        if probes:
            note += f", {len(probes)} edge probe(s)"
    # Cheapest collocation minimum first: it usually holds the answer, and it sets the bar for the others.
    # Seeds on the chart's edge last: Newton cannot converge to a motion there.
    out.sort(key=lambda sc: (sc[0].boundary, sc[0].cost is None, sc[0].cost if sc[0].cost is not None else 0.0,
                             sc[0].index))
    return out, note


def flag_cheaper_edge(sol, *sources) -> None:
    """Flag ``sol`` "cheaper-at-singularity" if a collocation minimum on the chart's edge recorded in
    ``sources`` (Solutions of earlier stages of the same call: their ``info["edge_minima"]``) is cheaper.

    The stage that replaces a Solution (Newton seeded by a fine direct collocation after every
    seed failed, a cross-check's restart, the best of several representatives) starts from a
    guess and makes no collocation seeds of its own; without this, the evidence that the seeds
    found would be lost with the Solution that carried it.
    """
    if not sol.converged:
        return
    minima = [m for src in sources if src is not None for m in src.info.get("edge_minima", [])]
    have = sol.info.setdefault("edge_minima", [])
    have += [m for m in minima if m not in have]
    cheaper = [m for m in have if m["cost"] < sol.cost * (1 - 1e-6)]
    if not cheaper:
        return
    sol.flags = sorted(set(sol.flags) | {"cheaper-at-singularity"})
    record = sol.info.setdefault("cheaper_seeds", [])
    for m in cheaper:
        entry = {"seed": m["seed"], "cost": m["cost"], "where": "chart's edge"}
        if entry not in record:
            record.append(entry)


#: The strategy of an attempt recorded for a seed that repeats an earlier collocation minimum.
_TWIN = "same collocation minimum as"


def _twin_attempt(seed, twin, label: str, escalations=()) -> Attempt:
    """The attempt recorded for ``seed``, which repeats the collocation minimum of ``twin``'s seed (``label``):
    not refined, with the earlier attempt's outcome (its cost if it converged, else its failure)."""
    return Attempt(seed=seed, V=twin.V, M=twin.M, K=twin.K, ok=False, cost=twin.cost if twin.ok else float("nan"),
                   reason="" if twin.ok else f"as {label}: {twin.reason}", strategy=f"{_TWIN} {label}",
                   escalations=list(escalations))


def _is_twin(att) -> bool:
    """The attempt stands for a seed that repeated an earlier one (:meth:`Search._twin`), not refined itself."""
    return att.strategy.startswith(_TWIN)


def _twin_of_extremal(att) -> bool:
    """A twin of a converged attempt: it stands for an extremal already found, and is never escalated."""
    return _is_twin(att) and np.isfinite(att.cost)


class Search:
    """The attempts and verified extremals of one two-point problem ``tp`` under ``opts``."""

    def __init__(self, tp, opts, memo: dict | None = None, bar: float | None = None, reseeds: bool = False):
        self.tp, self.opts = tp, opts
        # The driver repeats this search on a 4× finer seeding grid if its seeds misjudge the costs by more
        # than RESEED_ERROR: their escalations would then be spent on a grid that misplaces its basins.
        self.reseeds = reseeds
        # The collocation cost, on this search's grid, of an extremal found before (a reseeded search):
        # a seed that is not cheaper leads back to it or to a costlier one and is not refined.
        self.bar = bar
        # Attempts of earlier searches of the same call (the default's widening repeats its first seeds).
        self._memo = memo if memo is not None else {}
        self.attempts: list[Attempt] = []
        self.singular = 0
        self._margin = SKIP_MARGIN
        self._rngs: dict = {}
        self._planned = 0

    # ------------------------------------------------------------------ stage 1: seeds → extremals
    def refine_all(self, seeds) -> None:
        """Every seed, then the random-continuation fallback of those that failed and still matter.

        In a search that the driver repeats on a finer grid because its seeds misjudge the costs
        (``reseeds``, :meth:`_reseed_due`), the escalations are left to that search.  Every seed
        is still refined: the arm with 3 links reaches its minimum only from one of the coarse
        seeds after another had shown the misjudgement (its 12-interval seeds all lead back to
        the costlier extremal).

        The fallback is the slow escalation; it runs after all seeds so that it is spent only
        where it can change the answer: when no extremal is known yet, or for a failed seed
        cheaper than the best extremal whose finer collocation did not press against the
        chart's edge.
        """
        seeds = list(seeds)
        self._planned = len(seeds)
        pending = [i for i in (self.run(seed, c) for seed, c in seeds) if i is not None]
        for i in pending:
            self._escalate(i)

    def give_up(self, seed, reason: str) -> None:
        """Record a seed as failed without refining it (the problem is known to be unsolvable)."""
        M = self.opts.segments
        self.attempts.append(Attempt(seed=seed, V=seed.nodes(self.tp, M), M=M, K=self.opts.steps, ok=False,
                                     reason=reason, strategy="not refined"))

    def run(self, seed, use_continuation: bool) -> int | None:
        """Take one seed through refinement and its finer version; record the attempt.

        Returns the attempt's index when it failed and has a random-continuation fallback left.
        """
        tp, opts = self.tp, self.opts
        twin = self._twin(seed)
        if twin is not None:
            # Refining it again would repeat the earlier attempt: the same extremal, or the same failure.
            return self._record_twin(_twin_attempt(seed, twin, twin.source.label))
        best = self._best_cost()
        if seed.boundary and seed.kind == "collocation" and seed.cost is not None and best is not None and \
                seed.cost > best * (1 + max(EDGE_MARGIN, self._margin)) + 1e-12:
            # Far costlier than the best extremal, its finer collocation is all but sure to be costlier too (then it
            # neither leads to a cheaper extremal nor flags the best one), and it is slow where the NLP presses
            # against the edge (see EDGE_MARGIN).
            return self._skip(seed, f"its collocation minimum ({seed.cost:.6g}) presses against the chart's edge and "
                                    f"exceeds the best extremal {best:.6g} by more than "
                                    f"{100 * max(EDGE_MARGIN, self._margin):.0f} %",
                              "costlier collocation minimum at the chart's edge")
        if seed.boundary and (best is not None or seed.index >= seeding.EDGE_PROBE_INDEX):
            # A coarse cost at the edge is a poor estimate either way (7.54 for a 6.15 motion of the
            # falling disc); the 4× finer collocation says whether the seed stays there and what it costs.
            # An edge probe that stays there is evidence only: Newton cannot converge to a motion on
            # the edge, and the multistart's seeds have their own escalations.
            finer = self._edge_finer(seed, use_continuation)
            if finer is None or finer.boundary:
                cost = seed.cost if finer is None else finer.cost
                return self._skip(seed, f"its collocation minimum ({cost:.6g}) presses against the chart's edge, "
                                        "where the necessary conditions break down",
                                  "collocation minimum at the chart's edge", finest=finer)
            seed = replace(finer, index=seed.index,
                           refine=lambda N=None, coarse=seed: coarse.refine(N) if N is not None else None)
        if self.bar is not None and seed.kind == "collocation" and seed.cost is not None and \
                seed.cost >= self.bar * (1 - BAR_MARGIN):
            return self._skip(seed, f"its collocation cost {seed.cost:.6g} is not below {self.bar:.6g}, that of the "
                                    "extremal found before on the same grid", "not below the earlier extremal")
        if seed.kind == "collocation" and seed.cost is not None and best is not None and \
                seed.cost > best * (1 + self._margin) + 1e-12:
            return self._skip(seed, f"its collocation cost {seed.cost:.6g} exceeds the best extremal {best:.6g} by "
                                    f"more than {100 * self._margin:.0f} %", "costlier collocation minimum")
        key = self._key(seed, use_continuation)
        if key in self._memo:
            att, rng = self._memo[key]
            att = replace(att, escalations=list(att.escalations))
            return self._record_twin(att) if _twin_of_extremal(att) else self._record(att, seed, rng)
        rng = np.random.default_rng([opts.seed, 101, seed.index])
        att = self._refine(seed, use_continuation, rng)
        if att.singular:
            self.singular += 1
            if opts.on_singular == "raise":
                from ..errors import SingularError

                raise SingularError(f"{att.reason} (seed: {seed.label}); pass on_singular='perturb' to perturb it")
        for retry in range(1, 4):  # a singular start: the same seed with its coordinates perturbed smoothly
            if att.ok or not att.singular:
                break
            again = seeding.perturbed(tp, seed, retry, amplitude=opts.amplitude, base=opts.seed)
            att = self._refine(again, use_continuation, rng, att)
            att.strategy = "perturbed seed after a singular start; " + att.strategy
        edge = seed.boundary
        if not att.ok and seed.refine is not None:
            finer = seed.refine()
            if finer is not None:
                edge = edge or finer.boundary
                twin = self._twin(finer, ran=True)
                if twin is None:
                    att = self._refine(finer, False, rng, att)
                else:
                    # Two coarse minima whose finer collocations agree: Newton would repeat the earlier run
                    # (the 6-link arm: 3 of its 7 finer seeds, 2.3 s each on 128 segments).
                    att = _twin_attempt(finer, twin, twin.seed.label,
                                        escalations=att.escalations + [f"{att.seed.label}: {att.reason}"])
        elif att.ok and seed.refine is not None and _costlier_than_seed(att.cost, seed):
            # Newton left the seed's basin: the coarse minimum (the car's 5.513, whose motion costs 5.482)
            # led to a costlier extremal (6.060).  Its 4× finer collocation is closer to its own extremal.
            finer = seed.refine()
            if finer is not None and not finer.boundary:
                again = self._refine(finer, False, rng, att)
                if again.ok and again.cost < att.cost * (1 - 1e-9):
                    att = again
                else:
                    att.escalations.append(f"{finer.label}: " + (f"reached {again.cost:.10g}, no cheaper"
                                                                  if again.ok else again.reason))
        att.origin, att.edge = seed, edge
        self._memo[key] = (replace(att, escalations=list(att.escalations)), rng)  # before verification acts on it
        return self._record_twin(att) if _twin_of_extremal(att) else self._record(att, seed, rng)

    def _record_twin(self, att) -> None:
        """Record a twin attempt without escalating it (a seed twin, or the finer twin of a converged attempt)."""
        self.attempts.append(att)
        self._report(None, "same collocation minimum as an earlier seed")

    def _skip(self, seed, why: str, short: str, finest=None) -> None:
        """Record a seed that is not refined, and why (``finest``: its finer collocation, if one was made)."""
        self.attempts.append(Attempt(seed=seed, V=np.zeros((self.tp.n, 1)), M=0, K=0, ok=False,
                                     strategy=f"not refined: {why}", finest=finest))
        self._report(None, f"not refined ({short})")

    def _edge_finer(self, seed, use_continuation):
        """The 4× finer collocation of a seed at the chart's edge (None if it failed), made once per search."""
        key = ("edge-finer",) + self._key(seed, use_continuation)
        if key not in self._memo:
            self._memo[key] = seed.refine() if seed.refine is not None else None
        return self._memo[key]

    def _record(self, att, seed, rng) -> int | None:
        if att.ok and seed.kind == "collocation" and seed.cost is not None and att.seed is seed:
            # The coarse collocation's observed error widens the skip margin for the other seeds.
            self._margin = max(self._margin, 3 * abs(att.cost - seed.cost) / max(abs(att.cost), 1e-300))
        self.attempts.append(att)
        self._report(att.cost if att.ok else None, att.reason)
        self._rngs[len(self.attempts) - 1] = rng
        return len(self.attempts) - 1 if not att.ok and seed.kind == "collocation" else None

    def _key(self, seed, use_continuation):
        """What makes a seed's attempt reproducible: the problem, the seed and the options that act."""
        return (*seeding.problem_key(self.tp), seed.kind, seed.label, seed.index, seed.cost, use_continuation)

    def _escalate(self, i: int) -> None:
        """The failed collocation seed of attempt i, if it still matters: its fine collocation, then the
        random seed of its index with continuation."""
        tp, opts = self.tp, self.opts
        att = self.attempts[i]
        seed = att.origin
        best = self._best_cost()
        if self._reseed_due():
            # The 6-link arm's first search spent 34 of its 59 s here, on 3-interval seeds whose costs
            # (168–217) misjudge the extremals' (949–959) by 81 %; the reseeded search repeats every seed
            # on the 4× finer grid, with escalations of its own.
            att.escalations.append(f"escalation deferred: the coarse collocation misjudges the extremals' costs by "
                                   f"{100 * self.seed_error():.0f} %, and the search is repeated on a "
                                   f"{seeding.RESEED_GRID}× finer grid")
            return
        if best is not None and att.edge:
            att.escalations.append("random-seed fallback not tried: the seed's finer collocation presses against "
                                   "the chart's edge, and an extremal is known")
            return
        if best is not None and seed.cost is not None and seed.cost > best * (1 + self._margin) + 1e-12:
            att.escalations.append(f"random-seed fallback not tried: the seed's cost {seed.cost:.6g} exceeds the "
                                   f"best extremal {best:.6g}")
            return
        key = ("escalated",) + self._key(seed, True)
        if key in self._memo:
            nxt = replace(self._memo[key], escalations=list(self._memo[key].escalations))
        else:
            nxt = self._escalate_fine(seed, att, i)
            if not nxt.ok and self.bar is not None:
                # A reseeded search: random continuation from the same starts is no better guided by a finer grid
                # (the first search of a call that reseeds defers it as well); the driver's rescue, Newton from
                # fine direct minima, is the next step where a clearly cheaper seed failed.
                nxt.escalations.append("random-seed fallback not tried: a reseeded search")
            elif not nxt.ok and (not nxt.edge or self._best_cost() is None):
                other = seeding.random_seed(tp, seed.index, seed=opts.seed, amplitude=opts.amplitude)
                nxt = self._refine(other, True, self._rngs.pop(i), nxt)
                nxt.origin, nxt.edge = seed, att.edge
            self._memo[key] = replace(nxt, escalations=list(nxt.escalations))
        self.attempts[i] = nxt
        self._report(nxt.cost if nxt.ok else None, nxt.reason, i)

    def _escalate_fine(self, seed, att: Attempt, i: int) -> Attempt:
        """The failed seed's collocation on the fine grid (:data:`~.seeding.FINE_INTERVALS`), then Newton.

        Where the coarse and the 4× finer seeds are too far from the extremal for Newton (a long
        arm whips its outer links between the collocation points), the fine collocation from the
        same minimum usually is close enough, and it is much cheaper than random continuation.
        """
        fine = seed.refine(seeding.FINE_INTERVALS) if seed.refine is not None else None
        if fine is None:
            att.escalations.append(f"no {seeding.FINE_INTERVALS}-interval collocation from the seed")
            return att
        if fine.boundary and self._best_cost() is not None:
            att.escalations.append(f"{fine.label}: presses against the chart's edge, and an extremal is known")
            att.edge = True
            return att
        nxt = self._refine(fine, False, self._rngs[i], att)
        nxt.origin, nxt.edge = seed, att.edge or fine.boundary
        return nxt

    def _refine(self, seed, use_continuation, rng, previous: Attempt | None = None) -> Attempt:
        att = refine(self.tp, seed, self.opts, rng, use_continuation=use_continuation)
        if getattr(seed, "kind", None) == "collocation" and seed.cost is not None:
            att.finest = seed
        elif previous is not None:
            att.finest = previous.finest
        if previous is not None:
            att.escalations = previous.escalations + [f"{previous.seed.label}: {previous.reason}"] + att.escalations
        return att

    def _report(self, cost, message, i: int | None = None):
        """Progress: seed i (by default the last attempt) of the seeds of this search."""
        if self.opts.report:
            i = len(self.attempts) - 1 if i is None else i
            self.opts.report(i, max(self._planned, i + 1), cost, message)

    def _best_cost(self):
        costs = [a.cost for a in self.attempts if a.ok]
        return min(costs) if costs else None

    def _twin(self, seed, ran: bool = False):
        """An earlier attempt (converged or failed) from the same collocation minimum, if any.

        The same minimum means the same motion: the coordinates agree to 1e-3 and the costs
        to 1e-4, both well inside what the coarse NLP's tolerance leaves between two starts
        that converge to one minimum.  The other states (u, μ) are recovered from finite
        differences and are noisier, so they are not compared.  Compared with the seed each
        attempt came from, or (``ran``: a finer collocation made after a seed failed) with the
        seed its Newton run started from.
        """
        if seed.kind != "collocation" or seed.cost is None:
            return None
        rows = seeding.coordinate_rows(self.tp)
        for a in self.attempts:
            s = a.seed if ran else a.source
            if getattr(s, "kind", None) == "collocation" and s.cost is not None and a.M > 0 and \
                    not _is_twin(a) and \
                    abs(s.cost - seed.cost) <= 1e-4 * (1 + abs(seed.cost)) and s.X.shape == seed.X.shape and \
                    np.max(np.abs(s.X[rows] - seed.X[rows]) / (1 + np.abs(s.X[rows]))) < 1e-3:
                return a
        return None

    def _cheaper_seeds(self, best) -> set:
        """Flags for collocation minima cheaper than the returned extremal that led to no extremal.

        An interior one must be cheaper by more than the collocation's error (the margin the
        search observed, at least :data:`SKIP_MARGIN`); one on the chart's edge only cheaper,
        since its cost is a limit the interior motions approach (:meth:`edge_minima`).
        """
        flags, record = set(), []
        for a in self.attempts:
            s = a.source
            if getattr(s, "kind", None) != "collocation" or s.cost is None or \
                    _is_twin(a) or s.boundary or a.edge:
                continue
            # The finest collocation of that origin that was refined estimates its cost best: a coarse
            # 3-interval cost can be far off where the motion is rich (a long arm's: 168 for 959).
            c = a.finest if a.finest is not None else s
            if a.ok and a.cost <= c.cost * (1 + self._margin):
                continue  # it led to an extremal as cheap as itself
            if c.cost < best.cost / (1 + self._margin):
                flags.add("cheaper-seed-unresolved")
                record.append({"seed": c.label, "cost": c.cost, "where": "interior"})
        edge = self.edge_minima(below=best.cost * (1 - 1e-6))
        if edge:
            flags.add("cheaper-at-singularity")
            record = [{**m, "where": "chart's edge"} for m in edge] + record
        if record:
            best.info["cheaper_seeds"] = record
        return flags

    def edge_minima(self, below: float = np.inf) -> list:
        """The collocation minima on the chart's edge cheaper than ``below``: [{"seed", "cost"}].

        Each is judged by the finest collocation of its origin, and only if it is a motion of
        the chart: a collocation whose polynomial crosses the edge between its points
        (``Seed.crossed``) is refined once more, on :data:`~.seeding.FINE_INTERVALS` intervals,
        and counts only if that one still presses against the edge without crossing it.  The
        seeds are taken cheapest first, and once one counts, ``below`` drops to its cost: the
        list ends with the cheapest motion on the edge that is known to be one (for a failed
        search, whose ``below`` is infinite, at most the crossing seeds cheaper than it are refined).

        Kept on the Solution (``info["edge_minima"]``) whether or not an extremal was verified, so
        that a later stage which replaces the Solution (the driver's rescue, the cross-check, the
        representatives) still knows what the edge costs (:func:`flag_cheaper_edge`).
        """
        edge = []
        for a in self.attempts:
            s = a.source
            if getattr(s, "kind", None) != "collocation" or s.cost is None or _is_twin(a):
                continue
            c = a.finest if a.finest is not None else s
            if (s.boundary or a.edge) and not (a.ok and a.cost <= c.cost * (1 + self._margin)):
                edge.append((c.cost, a))
        out = []
        for cost, a in sorted(edge, key=lambda e: e[0]):
            if cost >= below:
                break
            ev = self._motion_on_edge(a)
            if ev is not None and ev.cost < below:
                out.append({"seed": ev.label, "cost": float(ev.cost)})
                below = ev.cost
        return out

    def _motion_on_edge(self, a):
        """The finest collocation of an edge attempt's origin if it is a motion of the chart, else None."""
        s = a.source
        c = a.finest if a.finest is not None else s
        if not c.crossed:
            return c
        base = c if c.refine is not None else s  # from the finest collocation: closer, fewer iterations
        key = ("edge-fine",) + self._key(base, False)
        if key not in self._memo:
            self._memo[key] = base.refine(seeding.FINE_INTERVALS) if base.refine is not None else None
        f = self._memo[key]
        return f if f is not None and f.boundary and not f.crossed else None

    def _reseed_due(self) -> bool:
        """The driver will repeat this search on a 4× finer grid: the seeds converged so far misjudge the
        costs by more than :data:`RESEED_ERROR`.  The escalations of its failed seeds are left to that search."""
        if not self.reseeds:
            return False
        error = self.seed_error()
        return error is not None and error > RESEED_ERROR

    def seed_error(self) -> float | None:
        """How far the collocation seeds' costs were from the extremals they led to (relative; None before
        an interior collocation seed converged).

        The median over the converged interior seeds, so that one seed whose Newton run left its basin
        does not decide: a coarse grid that misjudges costs by more than :data:`RESEED_ERROR` also
        misplaces its basins (the driver reseeds).
        """
        gaps = [abs(a.cost - a.source.cost) / max(abs(a.cost), 1e-300) for a in self.attempts
                if a.ok and a.source.kind == "collocation" and a.source.cost is not None and not a.edge]
        return float(np.median(gaps)) if gaps else None

    # ------------------------------------------------------------------ stage 2: extremals → one verified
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
            nxt.seed, nxt.origin, nxt.edge = att.seed, att.origin, att.edge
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
        order = sorted((i for i, a in enumerate(self.attempts) if a.ok), key=lambda i: self.attempts[i].cost)
        best, best_i = None, None
        for i in order:
            att, sol = self._verified(self.attempts[i])
            self.attempts[i] = att
            if sol is not None:
                best, best_i = sol, i
                break
        if best is None:
            tried = [a for a in self.attempts if a.M > 0]
            if tried:
                failed = min(tried, key=lambda a: a.residual if np.isfinite(a.residual) else np.inf)
            else:
                # Every seed was recorded without a Newton run (a reseeded search whose seeds are none of
                # them below its bar): report the first seed itself, as a failure.
                a0, M = self.attempts[0], self.opts.segments
                failed = replace(a0, V=a0.seed.nodes(self.tp, M), M=M, K=self.opts.steps,
                                 reason=a0.reason or a0.strategy)
            best = self._solution(failed, verify=failed.ok and failed.M > 0) if failed.M else None
            if best is None:
                raise RuntimeError("no attempt to report")  # pragma: no cover - every seed makes an attempt
            best.solver_success = False
            finalize(best, best.checks, solver_message=failed.reason or best.reason)
        good = [a for a in self.attempts if a.ok]
        if best.converged:
            same = [a for a in good if abs(a.cost - best.attempt_cost) <= 1e-7 * (1 + abs(best.attempt_cost))]
            twins = [a for a in self.attempts if _is_twin(a)
                     and abs(a.cost - best.attempt_cost) <= 1e-7 * (1 + abs(best.attempt_cost))]
            if len(same) + len(twins) < 2:
                best.flags = sorted(set(best.flags) | {"not-confirmed-minimum"})
            batt = self.attempts[best_i]
            if _costlier_than_seed(best.cost, batt.seed):
                best.flags = sorted(set(best.flags) | {"costlier-than-seed"})
            best.flags = sorted(set(best.flags) | self._cheaper_seeds(best))
            error = self.seed_error()
            if error is not None:
                best.info["seed_error"] = error
        distinct = distinct_by_cost(sorted(good, key=lambda a: a.cost), lambda a: a.cost)
        chosen = self.attempts[best_i] if best_i is not None else None
        best.extremals = [{"cost": a.cost, "seed": a.seed.label, "verified": a is chosen,
                           "solution": best if a is chosen else self._solution(a, verify=False)} for a in distinct]
        # A verified extremal needs only the edge motions cheaper than itself (the same list as its flag's).
        best.info["edge_minima"] = self.edge_minima(below=best.cost * (1 - 1e-6) if best.converged else np.inf)
        if self.bar is not None:
            # Seeds of a reseeded search clearly cheaper than its bar that led to no extremal: evidence that
            # the extremal found before is not the minimum (the driver flags it).
            best.info["unresolved_below_bar"] = sorted(
                a.source.cost for a in self.attempts
                if not a.ok and a.M > 0 and not a.edge and not _is_twin(a) and a.source.kind == "collocation" and
                a.source.cost is not None and a.source.cost < self.bar * (1 - UNRESOLVED_MARGIN))
        best.info.update(seeds=len(self.attempts), converged_seeds=len(good), singular_starts=self.singular,
                         attempts=[a.log() for a in self.attempts],
                         iterations=sum(a.iterations for a in self.attempts), distinct_extremals=len(distinct))
        return best
