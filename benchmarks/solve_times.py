"""Solve times of bhutils' default ``solve`` against the strongest direct baseline, side by side.

For every problem of ``opti_baseline.PROBLEMS`` (the paper's examples and the
systems beyond the paper) four solvers are timed in this one process:

* ``solve`` — the default ``bhutils.solve(system, T, start, end)`` of the
  Boltzmann–Hamel optimal-control system (``kinematic_optimal_control`` /
  ``dynamic_optimal_control``), with its verification;
* baseline — ``opti_baseline``: the problem typed into CasADi for speed (LG3
  collocation built once, SX, end points as bounds, one fatrop solve from the
  default guess) on the smallest grid that reaches 1e-6 relative cost; and the
  same NLP solved by IPOPT (a column for reference: fatrop was the faster);
* bhutils.direct — one ``bhutils.direct.solve_direct`` on its own smallest
  grid reaching 1e-6 (the row of the previous table, kept as a second column).

Each side gets one warm-up call on the nominal end points, timed as its first
call (bhutils compiles its kernels into an empty ``BHUTILS_CACHE``; the
baselines build their NLP; bhutils.direct builds its NLP), then ``--runs``
repeats on end points moved a little (seeded, ``opti_baseline.moved_endpoints``),
the same end points for every side, the sides taking turns within each repeat.
The table gives medians, the ratios ``solve`` / baseline and ``solve`` /
bhutils.direct, failures, and each side's largest relative cost error against
the reference of the same end points: the cheapest of the baseline's
transcription on N = 256 from its guess and from the mirror-image guess (its
bumps reversed), or the analytic π|Δz|/T for Heisenberg.

The bhutils systems beyond the paper are built with the current public API
(a full invertible Ψ whose first rows are the constraints, then Theorem 1 or 2),
one small function per system (``car_setup``, ``plate_ball_setup``,
``sleigh_setup``, ``martinet_setup``).

Usage: python benchmarks/solve_times.py [--runs 9] [--only car sleigh] [--moves generic] [--markdown FILE] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import statistics
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import machine, write_markdown  # noqa: E402  (puts src/ on the path)

import numpy as np  # noqa: E402
import sympy as sp  # noqa: E402

import opti_baseline as ob  # noqa: E402

REL = 1e-6


# ----------------------------------------------------------------------------- the bhutils side
@dataclass
class Setup:
    """A problem as bhutils sees it: the optimal-control system, the direct problem and the state symbols.

    ``symbols`` are bhutils' states in the order of the baseline's states, so
    that one array of end points serves both.
    """

    system: object
    example: object  # a bhutils.examples.Example: the input of bhutils.direct.solve_direct
    symbols: tuple
    parameters: dict

    def ends(self, start, end):
        return dict(zip(self.symbols, map(float, start))), dict(zip(self.symbols, map(float, end)))


def _paper(E, dynamic: bool) -> Setup:
    from bhutils import dynamic_optimal_control, kinematic_optimal_control

    B = E.basis
    if dynamic:
        S = dynamic_optimal_control(B, E.lagrangian, E.cost)
        symbols = tuple(B.q) + tuple(B.u[B.m:])
    else:
        S = kinematic_optimal_control(B, E.cost)
        symbols = tuple(B.q)
    return Setup(S, E, symbols, dict(E.values))


def _example(name, basis, cost, start, end, lagrangian=None):
    from bhutils.examples import Example

    syms = tuple(basis.q) + (tuple(basis.u[basis.m:]) if lagrangian is not None else ())
    return Example(name=name, section="beyond the paper", basis=basis, lagrangian=lagrangian, cost=cost,
                   start=dict(zip(syms, map(float, start))), end=dict(zip(syms, map(float, end))))


# One small function per system beyond the paper: the constraints as the first rows of an
# invertible Ψ (the current public API), then Theorem 1 or 2.

def car_setup() -> Setup:
    """Kinematic car: u1 = sin θ ẋ − cos θ ẏ = 0, u2 = θ̇ − tan φ (cos θ ẋ + sin θ ẏ) = 0, u3 = v, u4 = φ̇."""
    from bhutils import QuasiBasis

    x, y, th, ph = sp.symbols("x y theta phi", real=True)
    c, s, t = sp.cos(th), sp.sin(th), sp.tan(ph)
    B = QuasiBasis([x, y, th, ph], [[s, -c, 0, 0], [-t * c, -t * s, 1, 0], [c, s, 0, 0], [0, 0, 0, 1]], 2)
    cost = (B.u[2] ** 2 + B.u[3] ** 2) / 2
    p = ob.PROBLEMS["car"]
    return _paper(_example("kinematic car", B, cost, p.start, p.end), dynamic=False)


def _plate_ball_basis():
    from bhutils import QuasiBasis

    x, y, ps, th, ph = sp.symbols("x y psi theta phi", real=True)
    cp, sp_, ct, st = sp.cos(ps), sp.sin(ps), sp.cos(th), sp.sin(th)
    # rows 1–3: ω_s − (−ẏ, ẋ, 0) = 0 with ω_s = ψ̇ e_z + θ̇ R_z(ψ)e_y + φ̇ R_z(ψ)R_y(θ)e_x; u4 = ẋ, u5 = ẏ
    Psi = [[0, 1, 0, -sp_, cp * ct], [-1, 0, 0, cp, sp_ * ct], [0, 0, 1, 0, -st], [1, 0, 0, 0, 0],
           [0, 1, 0, 0, 0]]
    return QuasiBasis([x, y, ps, th, ph], Psi, 3)


def plate_ball_setup(key: str = "plate_ball") -> Setup:
    """Plate–ball: a unit ball rolling without slipping or spinning; controls ẋ, ẏ."""
    B = _plate_ball_basis()
    cost = (B.u[3] ** 2 + B.u[4] ** 2) / 2
    p = ob.PROBLEMS[key]
    return _paper(_example(p.title, B, cost, p.start, p.end), dynamic=False)


def sleigh_setup() -> Setup:
    """Chaplygin sleigh: u1 = −sin θ ẋ + cos θ ẏ = 0, u2 = v, u3 = ω; m = 1, a = 1/2, I = 1."""
    from bhutils import QuasiBasis

    x, y, th = sp.symbols("x y theta", real=True)
    m, a, inertia = 1, sp.Rational(1, 2), 1
    c, s = sp.cos(th), sp.sin(th)
    B = QuasiBasis([x, y, th], [[-s, c, 0], [c, s, 0], [0, 0, 1]], 1)
    xd, yd, thd = B.qdot
    L = m * ((xd - a * s * thd) ** 2 + (yd + a * c * thd) ** 2) / 2 + inertia * thd**2 / 2
    cost = (B.Q[1] ** 2 + B.Q[2] ** 2) / 2
    p = ob.PROBLEMS["sleigh"]
    return _paper(_example("Chaplygin sleigh", B, cost, p.start, p.end, lagrangian=L), dynamic=True)


def martinet_setup(alpha=0) -> Setup:
    """Martinet: u1 = ż − ½y²ẋ = 0, u2 = ẋ, u3 = ẏ; cost ½((1 + αy)² u2² + u3²)."""
    from bhutils import QuasiBasis

    x, y, z = sp.symbols("x y z", real=True)
    B = QuasiBasis([x, y, z], [[-y**2 / 2, 0, 1], [1, 0, 0], [0, 1, 0]], 1)
    cost = ((1 + alpha * y) ** 2 * B.u[1] ** 2 + B.u[2] ** 2) / 2
    p = ob.PROBLEMS["martinet"]
    return _paper(_example("Martinet", B, cost, p.start, p.end), dynamic=False)


def setup(key: str) -> Setup:
    from bhutils import examples

    paper = {
        "heisenberg": lambda: _paper(examples.heisenberg(a=1.0, T=1.0), False),
        "vertical_disc": lambda: _paper(examples.vertical_disc(), False),
        "falling_disc": lambda: _paper(examples.falling_disc(), False),
        "vertical_disc_dynamic": lambda: _paper(examples.vertical_disc(dynamic=True), True),
        "sphere": lambda: _paper(examples.rigid_body(inertia=(1, 1, 1)), True),
        "body_123": lambda: _paper(examples.rigid_body(inertia=(1, 2, 3)), True),
        "car": car_setup,
        "plate_ball_turn": lambda: plate_ball_setup("plate_ball_turn"),
        "plate_ball": plate_ball_setup,
        "sleigh": sleigh_setup,
        "martinet": martinet_setup,
    }
    return paper[key]()


# ----------------------------------------------------------------------------- references and grids
def reference(key: str, start, end) -> float:
    """The cheapest converged cost known for these end points (see the module docstring)."""
    p = ob.PROBLEMS[key]
    if key == "heisenberg" and np.allclose(start[:2], end[:2]):
        # the relative displacement g0⁻¹g1 is vertical: the minimum is π|Δz|/T (Δz in the left-invariant sense)
        dz = end[2] - start[2] - start[1] * end[0] + start[0] * end[1]
        return math.pi * abs(dz) / p.T
    costs = [ob.reference(key, start, end)]
    if p.bump:  # the mirror-image guess may lead to the other of two near-symmetric minima
        flipped = dataclasses.replace(p, bump=tuple((i, -amp, k) for i, amp, k in p.bump))
        try:
            costs.append(ob.reference(key, start, end, problem=flipped))
        except RuntimeError:
            pass
    return min(costs)


def direct_grid(st: Setup, ref: float, max_n: int = 64) -> int:
    """The smallest N at which bhutils.direct.solve_direct reaches ``REL`` on the nominal end points."""
    from bhutils import ConvergenceError
    from bhutils.direct import solve_direct

    for N in range(2, max_n + 1):
        try:
            sol = solve_direct(st.example, intervals=N, details=False)
        except ConvergenceError:
            continue
        if abs(sol.cost - ref) <= REL * abs(ref):
            return N
    raise RuntimeError(f"bhutils.direct reaches no relative cost error {REL:g} with N ≤ {max_n}")


# ----------------------------------------------------------------------------- timing
SIDES = ("bhutils", "baseline", "ipopt", "direct")


@dataclass
class Side:
    times: list = field(default_factory=list)  # wall-clock seconds
    cpu: list = field(default_factory=list)  # CPU seconds of this process (robust on a shared machine)
    costs: list = field(default_factory=list)
    failures: int = 0
    first: float = float("nan")


def _timed(fn):
    """(wall seconds, CPU seconds, cost, success) of one call; an exception counts as a failure."""
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        cost, ok = fn()
    except Exception as exc:  # a failed solve is counted, the others go on
        print(f"    {type(exc).__name__}: {str(exc).splitlines()[0][:160]}", file=sys.stderr)
        cost, ok = float("nan"), False
    return time.perf_counter() - t0, time.process_time() - c0, cost, ok


def row(key: str, runs: int, moves: str, seed: int = 0) -> dict:
    """Time every side on ``runs`` moved end points of one problem (see the module docstring)."""
    import bhutils
    from bhutils.direct import _NLP_CACHE, direct_problem, solve_direct

    p = ob.PROBLEMS[key]
    st = setup(key)
    ref0 = reference(key, np.array(p.start, float), np.array(p.end, float))
    Nd = direct_grid(st, ref0)
    E = st.example
    built = {}

    def run_bhutils(a, b):
        s, e = st.ends(a, b)
        sol = bhutils.solve(st.system, p.T, s, e, parameters=st.parameters or None)
        return sol.cost, sol.converged

    def baseline(solver):
        def run(a, b):
            if solver not in built:  # the first call builds the NLP, as a user's first call would
                built[solver] = ob.build(key, solver=solver)
            cost, _, ok = built[solver].solve(a, b)
            return cost, ok
        return run

    def run_direct(a, b):
        s, e = st.ends(a, b)
        sol = solve_direct(E, p.T, s, e, intervals=Nd, parameters=st.parameters or None, details=False,
                           raise_on_failure=False)
        return sol.cost, sol.converged

    sides = {"bhutils": run_bhutils, "baseline": baseline("fatrop"), "ipopt": baseline("ipopt"),
             "direct": run_direct}
    out = {k: Side() for k in sides}
    _NLP_CACHE.pop(direct_problem(E), None)  # so that its first call builds the NLP (direct_grid built it)
    for k, fn in sides.items():  # warm-up on the nominal end points, timed as the first call
        out[k].first = _timed(lambda: fn(p.start, p.end))[0]
    ends = ob.moved_endpoints(key, runs, seed=seed, moves=moves)
    refs = []
    order = list(sides)
    for i, (a, b) in enumerate(ends):
        refs.append(reference(key, a, b))
        for k in order[i % len(order):] + order[: i % len(order)]:  # take turns: no side always runs first
            t, cpu, c, ok = _timed(lambda: sides[k](a, b))
            out[k].times.append(t)
            out[k].cpu.append(cpu)
            out[k].costs.append(c)
            out[k].failures += not ok
    return {"key": key, "title": p.title, "N": p.grid, "Nd": Nd, "refs": refs, "ref0": ref0, "sides": out}


def _err(costs, refs):
    e = [abs(c - r) / abs(r) for c, r in zip(costs, refs)]
    return max(e) if e and all(np.isfinite(e)) else float("nan")


def _hits(costs, refs, rel=1e-5):
    """How many runs ended at the cheapest known minimum (within ``rel``, above the grids' 1e-6)."""
    return sum(bool(abs(c - r) <= rel * abs(r)) for c, r in zip(costs, refs))


def markdown(rows, runs, moves) -> str:
    lines = [f"### Solve times: bhutils `solve` vs the CasADi baseline (fatrop; IPOPT) and bhutils.direct "
             f"(median of {runs} moved end points, `--moves {moves}`)", "",
             "CPU time of this process per call (the machine may be shared: CPU time leaves out the time "
             "the process waited for a core); the wall-clock ratio is given too.", "",
             "| problem | N | baseline, fatrop (ms) | baseline, IPOPT (ms) | bhutils `solve` (ms) | "
             "ratio `solve` / baseline (CPU; wall) | bhutils.direct N | bhutils.direct (ms) | "
             "ratio `solve` / direct | max rel. cost error: baseline / `solve` / direct | "
             "runs at the cheapest minimum: baseline / `solve` / direct | "
             "failures: baseline / IPOPT / `solve` / direct | first call: `solve` / baseline / direct (s) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---|---|"]
    for r in rows:
        S = r["sides"]
        cpu = {k: statistics.median(v.cpu) for k, v in S.items()}
        wall = {k: statistics.median(v.times) for k, v in S.items()}
        err = {k: _err(v.costs, r["refs"]) for k, v in S.items()}
        hits = {k: _hits(v.costs, r["refs"]) for k, v in S.items()}
        lines.append(
            f"| {r['title']} | {r['N']} | {1e3 * cpu['baseline']:.2f} | {1e3 * cpu['ipopt']:.2f} | "
            f"{1e3 * cpu['bhutils']:.2f} | {cpu['bhutils'] / cpu['baseline']:.2f}; "
            f"{wall['bhutils'] / wall['baseline']:.2f} | {r['Nd']} | {1e3 * cpu['direct']:.2f} | "
            f"{cpu['bhutils'] / cpu['direct']:.2f} | {err['baseline']:.1e} / {err['bhutils']:.1e} / "
            f"{err['direct']:.1e} | {hits['baseline']} / {hits['bhutils']} / {hits['direct']} | "
            f"{S['baseline'].failures} / {S['ipopt'].failures} / "
            f"{S['bhutils'].failures} / {S['direct'].failures} | "
            f"{S['bhutils'].first:.2f} / {S['baseline'].first:.2f} / {S['direct'].first:.2f} |")
    lines += ["", f"A run is at the cheapest minimum when its cost is within 1e-5 of the reference; "
              f"{runs} runs per row.", "", machine()]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=9, help="repeats on moved end points (≥ 5)")
    ap.add_argument("--only", nargs="*", default=None, help="problem keys (default: all of opti_baseline.PROBLEMS)")
    ap.add_argument("--moves", choices=("problem", "generic"), default="problem")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--markdown", metavar="FILE")
    ap.add_argument("--json", metavar="FILE", help="also write every run's end points, costs and times")
    args = ap.parse_args(argv)
    if args.runs < 5:
        ap.error("--runs must be ≥ 5")
    # An empty kernel cache, so that the first-call column shows the one-time compilation.
    os.environ.setdefault("BHUTILS_CACHE", tempfile.mkdtemp(prefix="bhutils-bench-"))
    rows = []
    for key in args.only or list(ob.PROBLEMS):
        if key not in ob.PROBLEMS:
            ap.error(f"unknown problem {key!r}; known: {', '.join(ob.PROBLEMS)}")
        print(f"-- {key}", file=sys.stderr, flush=True)
        try:
            rows.append(row(key, args.runs, args.moves, args.seed))
        except Exception:  # report, keep timing the rest
            traceback.print_exc()
    text = markdown(rows, args.runs, args.moves)
    print(text)
    write_markdown(args.markdown, text)
    if args.json:
        import json

        with open(args.json, "w") as fh:
            json.dump([{**{k: v for k, v in r.items() if k != "sides"},
                        "sides": {k: dataclasses.asdict(v) for k, v in r["sides"].items()}} for r in rows],
                      fh, indent=1, default=float)


if __name__ == "__main__":
    main()
