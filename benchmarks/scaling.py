"""How derivation, compilation and solving scale with the size of the system (issue 12).

Three families of growing size (``bhutils.examples``):

* ``arm``: the planar k-link arm, Theorem 2 (dynamic, cost ½ΣQ², Ψ = 1, m = 0), 4k states;
* ``heisenberg``: the generalised Heisenberg system in 2k + 1 coordinates, Theorem 1;
* ``chained``: the chained form in n coordinates with n − 2 constraints, Theorem 1.

Every size runs in its own fresh process (``--worker``), as the issue measured,
and is stopped after ``--timeout`` seconds.  Per size the columns are

* derive: ``kinematic_optimal_control`` / ``dynamic_optimal_control`` (the
  example's basis included: Φ, γ, the invertibility check; the imports of
  bhutils and of scipy.sparse.csgraph, which large bases use, are not);
* compile: ``bhutils.compile_problem(S)`` (the CasADi translation of the system);
* first solve: the first ``bhutils.solve(S, T, start, end)`` with defaults, which
  includes compiling the native shooting kernels (into an empty kernel cache);
* warm solve: the median of ``--runs`` further identical calls;
* CasADi direct, strong baseline: the problem typed into CasADi as in
  ``benchmarks/opti_baseline.py`` (no sympy, no bhutils; LG3 built once, expanded,
  fatrop), on the smallest grid of ``BASELINE_GRIDS`` whose cost is within 10⁻⁶
  of the indirect cost, median of ``--runs`` solves from its default guess
  (arm and Heisenberg families);
* bhutils.direct: ``bhutils.direct.solve_direct`` (LG3 collocation of the
  original problem, IPOPT) on the smallest grid N whose cost is within 10⁻⁶
  (relative) of the indirect cost, median of ``--runs`` warm calls; and the
  relative difference of the two costs (the cross-check).

Below the table, the growth exponent p of each column, fitted by least squares
to time ≈ c·nᵖ (n the number of coordinates) over the sizes where the column
is above 20 ms.

Usage::

    python benchmarks/scaling.py                       # the full table (tens of minutes)
    python benchmarks/scaling.py --quick               # a few sizes per family
    python benchmarks/scaling.py --family arm --sizes 1 2 3 --no-solve
    python benchmarks/scaling.py --src /path/to/other/src   # measure another bhutils
    python benchmarks/scaling.py --compare before.json after.json  # two --json runs side by side
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.join(os.path.dirname(HERE), "src")

#: Default sizes (the family's own size parameter) and up to which size a solve is attempted.
SIZES = {
    "arm": ([1, 2, 3, 4, 5, 6, 8, 10], 6),
    "heisenberg": ([1, 2, 4, 8, 16, 32, 48, 96], 32),
    "chained": ([3, 4, 5, 6, 8, 10, 20, 40], 10),
}
QUICK = {"arm": [1, 2, 3, 6], "heisenberg": [1, 4, 16, 32], "chained": [3, 5, 10]}
DIRECT_GRIDS = (2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64)
REL = 1e-6


def build(family: str, size: int):
    from bhutils import examples

    if family == "arm":
        return examples.planar_arm(size), "dynamic"
    if family == "heisenberg":
        return examples.generalised_heisenberg(size), "kinematic"
    if family == "chained":
        return examples.chained_form(size), "kinematic"
    raise ValueError(f"unknown family {family!r}")


def n_coordinates(family: str, size: int) -> int:
    return {"arm": size, "heisenberg": 2 * size + 1, "chained": size}[family]


def worker(family: str, size: int, solve_too: bool, runs: int, direct_too: bool = True) -> dict:
    """Measure one size in this process; returns a JSON-able dict."""
    out: dict = {"family": family, "size": size, "n": n_coordinates(family, size)}
    t0 = time.perf_counter()
    import scipy.sparse.csgraph  # noqa: F401 - imported lazily by large bases; a one-time cost, counted here
    import bhutils
    from bhutils.optimal import dynamic_optimal_control, kinematic_optimal_control

    out["import"] = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    ex, kind = build(family, size)
    if kind == "dynamic":
        S = dynamic_optimal_control(ex.basis, ex.lagrangian, ex.cost)
    else:
        S = kinematic_optimal_control(ex.basis, ex.cost)
    out["derive"] = time.perf_counter() - t0
    out["derive_cpu"] = time.process_time() - c0
    out["states"] = S.size
    out["form"] = "mass-matrix" if S.mass is not None else "explicit"
    _emit(out)
    t0, c0 = time.perf_counter(), time.process_time()
    cp = bhutils.compile_problem(S)
    out["compile"] = time.perf_counter() - t0
    out["compile_cpu"] = time.process_time() - c0
    _emit(out)
    if not solve_too:
        return out
    t0, c0 = time.perf_counter(), time.process_time()
    guess = None
    try:
        sol = bhutils.solve(cp, ex.T, ex.start, ex.end)
    except Exception as exc:  # noqa: BLE001 - the failure is a result to report
        out["first_solve"] = time.perf_counter() - t0
        out["error"] = f"default solve: {type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
        _emit(out)
        # The documented next step: a guess from the direct method (chapter 4), timed with it.
        from bhutils.direct import solve_direct

        t0 = time.perf_counter()
        try:
            guess = solve_direct(ex, intervals=32, raise_on_failure=False)
            sol = bhutils.solve(cp, ex.T, ex.start, ex.end, guess=guess)
        except Exception as exc2:  # noqa: BLE001
            out["error"] += f"; from a direct guess: {type(exc2).__name__}: {str(exc2).splitlines()[0][:200]}"
            return out
        out["guided_solve"] = time.perf_counter() - t0
        out["error"] += (f"; solved from a direct guess (solve_direct N = 32 + solve(guess=...)) in "
                         f"{out['guided_solve']:.3g} s; the warm solve is that call")
    else:
        out["first_solve_cpu"] = time.process_time() - c0  # this process only (the C compiler runs in a child)
        out["first_solve"] = time.perf_counter() - t0
    out["cost"] = sol.cost
    out["verified"] = bool(sol.converged)
    _emit(out)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        bhutils.solve(cp, ex.T, ex.start, ex.end, guess=guess)
        times.append(time.perf_counter() - t0)
    out["warm_solve"] = statistics.median(times)
    _emit(out)
    if baseline_problem(family, size, ex) is not None:
        out.update(baseline_column(family, size, ex, sol.cost, runs))
        _emit(out)
    if direct_too:
        out.update(direct_column(ex, sol, runs))
    return out


def direct_column(ex, indirect, runs: int) -> dict:
    """CasADi LG3 on the smallest grid of DIRECT_GRIDS within REL of the indirect cost.

    The collocation starts from its own default guess; where that converges to a
    different local minimum (the arm has several), it is started from the
    indirect solution instead ("seeded"), so that both methods are compared on
    the same extremal.
    """
    from bhutils.direct import solve_direct

    ref = indirect.cost
    for N in DIRECT_GRIDS:
        for how, guess in (("default guess", None), ("seeded", indirect)):
            try:
                sol = solve_direct(ex, intervals=N, guess=guess)
            except Exception:  # noqa: BLE001 - a grid that does not converge is skipped
                continue
            if abs(sol.cost - ref) <= REL * abs(ref):
                times = []
                for _ in range(runs):
                    t0 = time.perf_counter()
                    solve_direct(ex, intervals=N, guess=guess)
                    times.append(time.perf_counter() - t0)
                return {"direct": statistics.median(times), "direct_N": N, "direct_cost": sol.cost,
                        "direct_guess": how, "cross_check": abs(sol.cost - ref) / abs(ref)}
    return {"direct_note": f"no grid N ≤ {DIRECT_GRIDS[-1]} within {REL:g} of the indirect cost"}


def baseline_problem(family: str, size: int, ex):
    """The family's problem typed into CasADi (no sympy, no bhutils), as ``opti_baseline.Problem``.

    The user's strong baseline of issue 16 (``benchmarks/opti_baseline.py``): the equations
    written from the model, LG3 collocation built once, expanded, solved by fatrop.
    """
    import casadi as ca
    from opti_baseline import Problem

    def half_sq(x, w):
        return 0.5 * ca.sumsqr(w)

    names = [str(s) for s in ex.basis.q]
    if family == "heisenberg":
        k = size

        def f(x, w):  # ẋ_i = v_i, ẏ_i = w_i, ż = Σ (y_i ẋ_i − x_i ẏ_i)
            return ca.vertcat(w, ca.dot(x[k:2 * k], w[:k]) - ca.dot(x[:k], w[k:]))

        start = tuple(float(ex.start[q]) for q in ex.basis.q)
        end = tuple(float(ex.end[q]) for q in ex.basis.q)
        # k = 1 is the paper's problem, whose straight-line guess is singular: opti_baseline's bump
        bump = ((0, 0.3, 1), (1, 0.3, 2)) if k == 1 else ()
        return Problem(f"heisenberg{k}", ex.name, tuple(names), tuple(f"w{i}" for i in range(2 * k)), f, half_sq,
                       start, end, grid=0, T=float(ex.T), bump=bump)
    if family == "arm":
        k = size
        q, qd = ca.SX.sym("q", k), ca.SX.sym("qd", k)
        phi, phid = ca.cumsum(q), ca.cumsum(qd)
        L = 0
        for j in range(k):
            for l in range(k):
                L += 0.5 * (k - max(j, l)) * ca.cos(phi[j] - phi[l]) * phid[j] * phid[l]
        p_ = ca.gradient(L, qd)
        Mq = ca.jacobian(p_, qd)
        h = ca.mtimes(ca.jacobian(p_, q), qd) - ca.gradient(L, q)
        Q = ca.SX.sym("Q", k)
        acc = ca.Function("acc", [q, qd, Q], [ca.solve(Mq, Q - h)])

        def f(x, w):  # (q, q̇): q̈ = M(q)⁻¹ (Q − h(q, q̇))
            return ca.vertcat(x[k:], acc(x[:k], x[k:], w))

        start = tuple(float(ex.start[c]) for c in ex.basis.q) + (0.0,) * k
        end = tuple(float(ex.end[c]) for c in ex.basis.q) + (0.0,) * k
        return Problem(f"arm{k}", ex.name, tuple(names + [f"{c}dot" for c in names]),
                       tuple(f"Q{i}" for i in range(k)), f, half_sq, start, end, grid=0, T=float(ex.T),
                       kinematics=lambda q_, qd_: qd_, nq=k)
    return None


#: Grids the strong baseline scans for the smallest one within REL of the indirect cost.
BASELINE_GRIDS = (2, 3, 4, 5, 6, 8, 10, 12, 16, 20, 24, 32, 48, 64)


def baseline_column(family: str, size: int, ex, ref: float, runs: int) -> dict:
    """The strong CasADi baseline (fatrop, LG3) on the smallest grid within REL of the indirect cost.

    Build time is not counted (the NLP is built once and reused, as a user would); the time is
    the median of ``runs`` solves from the default guess.
    """
    sys.path.insert(0, HERE)
    from opti_baseline import Baseline

    p = baseline_problem(family, size, ex)
    if p is None:
        return {}
    last = None
    for N in BASELINE_GRIDS:
        try:
            b = Baseline(p, N)
            cost, _, ok = b.solve(p.start, p.end)
        except Exception as exc:  # noqa: BLE001 - a grid that fails is a result
            last = f"{type(exc).__name__}: {exc}"[:200]
            continue
        last = f"N = {N}: cost {cost:.10g} (ok={ok})"
        if ok and abs(cost - ref) <= REL * abs(ref):
            times = []
            for _ in range(runs):
                t0 = time.perf_counter()
                cost_i, _, ok_i = b.solve(p.start, p.end)
                times.append(time.perf_counter() - t0)
            return {"baseline": statistics.median(times), "baseline_N": N, "baseline_cost": cost,
                    "baseline_check": abs(cost - ref) / abs(ref)}
    return {"baseline_note": f"fatrop LG3: no grid N ≤ {BASELINE_GRIDS[-1]} within {REL:g} ({last})"}


def _emit(out: dict) -> None:
    """Print the partial result, so that a size stopped by the timeout still reports what it finished."""
    print("PARTIAL " + json.dumps(out), flush=True)


def run_size(family: str, size: int, solve_too: bool, runs: int, timeout: float, src: str,
             direct_too: bool = True) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("BHUTILS_CACHE", tempfile.mkdtemp(prefix="bhutils-scaling-"))
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", family, str(size), "--runs", str(runs)]
    if not solve_too:
        cmd.append("--no-solve")
    if not direct_too:
        cmd.append("--no-direct")
    error = None
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
        stdout = proc.stdout
        if proc.returncode:
            tail = (proc.stderr.strip().splitlines() or ["?"])[-1]
            error = f"worker exited {proc.returncode}: {tail[:200]}"
    except subprocess.TimeoutExpired as exc:
        stdout = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        error = f"stopped after {timeout:.0f} s"
    last: dict = {"family": family, "size": size, "n": n_coordinates(family, size)}
    for line in stdout.splitlines():
        if line.startswith(("PARTIAL ", "RESULT ")):
            last = json.loads(line.split(" ", 1)[1])  # the latest (most complete) report
    if error:
        last["error"] = error
        if "stopped" in error and "derive" not in last:
            last["timeout"] = timeout
    last["wall"] = time.perf_counter() - t0
    return last


def fit_exponent(rows: list[dict], key: str, floor: float = 0.02):
    """Least-squares p in t ≈ c·nᵖ over the rows where ``key`` is measured and above ``floor``."""
    pts = [(math.log(r["n"]), math.log(r[key])) for r in rows if r.get(key) and r[key] >= floor]
    if len(pts) < 2 or len({x for x, _ in pts}) < 2:
        return None
    mx = sum(x for x, _ in pts) / len(pts)
    my = sum(y for _, y in pts) / len(pts)
    return sum((x - mx) * (y - my) for x, y in pts) / sum((x - mx) ** 2 for x, _ in pts)


FAMILY_TITLES = {
    "arm": "planar k-link arm, Theorem 2 (size = k = n)",
    "heisenberg": "generalised Heisenberg, Theorem 1 (size = k, n = 2k + 1)",
    "chained": "chained form, Theorem 1 (size = n)",
}


def markdown(results: dict, title: str) -> str:
    def f(v, fmt=".3g"):
        return "–" if v is None else format(v, fmt)

    lines = [f"### {title}", ""]
    for family, rows in results.items():
        lines += [f"#### {FAMILY_TITLES[family]}", "",
                  "| size | n | states | form | derive (s) | compile (s) | derive + compile CPU (s) | "
                  "first solve (s) | warm solve (s) | CasADi direct, strong baseline (s) | N | "
                  "bhutils.direct (s) | N | costs agree to | note |",
                  "|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
        for r in rows:
            note = "; ".join(x for x in (r.get("error"), r.get("baseline_note"), r.get("direct_note")) if x)
            if r.get("direct_guess") == "seeded":
                note = (note + "; " if note else "") + "collocation seeded by the indirect solution"
            cpu = (r["derive_cpu"] + r["compile_cpu"]) if "compile_cpu" in r else None
            derive = r.get("derive")
            if derive is None and "timeout" in r:
                derive_s = f"> {r['timeout']:.0f}"
            else:
                derive_s = f(derive)
            lines.append(
                f"| {r['size']} | {r['n']} | {r.get('states', '–')} | {r.get('form', '–')} | {derive_s} | "
                f"{f(r.get('compile'))} | {f(cpu)} | {f(r.get('first_solve'))} | {f(r.get('warm_solve'))} | "
                f"{f(r.get('baseline'))} | {r.get('baseline_N', '–')} | "
                f"{f(r.get('direct'))} | {r.get('direct_N', '–')} | {f(r.get('cross_check'), '.1e')} | {note} |")
        fits = []
        for key, label in (("derive", "derive"), ("compile", "compile"), ("first_solve", "first solve"),
                           ("warm_solve", "warm solve"), ("baseline", "CasADi strong baseline"),
                           ("direct", "bhutils.direct")):
            p = fit_exponent(rows, key)
            if p is not None:
                fits.append(f"{label} ∝ n^{p:.2f}")
        if fits:
            lines += ["", "Fitted growth (least squares over the sizes above 20 ms): " + ", ".join(fits) + "."]
        lines.append("")
    return "\n".join(lines)


def compare(before: dict, after: dict) -> str:
    """A Markdown table of two runs' measurements side by side (``--compare BEFORE.json AFTER.json``)."""
    def f(v, fmt=".3g"):
        return "–" if v is None else format(v, fmt)

    lines = []
    for family in after:
        old = {r["size"]: r for r in before.get(family, [])}
        lines += [f"#### {FAMILY_TITLES[family]}", "",
                  "| size | n | derive before (s) | derive after (s) | derive speed-up | first solve before / after (s) | "
                  "warm solve before / after (s) | CasADi direct after (s) | note |",
                  "|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
        for r in after[family]:
            b = old.get(r["size"], {})
            d0 = b.get("derive")
            d0s = f"> {b['timeout']:.0f}" if d0 is None and "timeout" in b else f(d0)
            d1 = r.get("derive")
            speed = f"{d0 / d1:.0f}×" if d0 and d1 else (f"> {b['timeout'] / d1:.0f}×" if "timeout" in b and d1 else "–")
            note = r.get("error") or ""
            lines.append(f"| {r['size']} | {r['n']} | {d0s} | {f(d1)} | {speed} | "
                         f"{f(b.get('first_solve'))} / {f(r.get('first_solve'))} | "
                         f"{f(b.get('warm_solve'))} / {f(r.get('warm_solve'))} | {f(r.get('direct'))} | {note} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--family", choices=[*SIZES, "all"], default="all")
    ap.add_argument("--sizes", type=int, nargs="*", help="sizes of the family (default: its standard list)")
    ap.add_argument("--quick", action="store_true", help="a few sizes per family")
    ap.add_argument("--no-solve", action="store_true", help="derive and compile only")
    ap.add_argument("--no-direct", action="store_true", help="skip bhutils' own direct method (the strong baseline still runs)")
    ap.add_argument("--solve-up-to", type=int, help="attempt the solves up to this size (default per family)")
    ap.add_argument("--runs", type=int, default=3, help="warm calls whose median is reported (default 3)")
    ap.add_argument("--timeout", type=float, default=600.0,
                    help="seconds per size (default 600; 2400 for arm sizes that are solved)")
    ap.add_argument("--src", default=SRC, help="the bhutils source directory to measure (default: this checkout)")
    ap.add_argument("--title", default="Scaling with the size of the system")
    ap.add_argument("--markdown", metavar="FILE")
    ap.add_argument("--json", metavar="FILE", help="also write the raw measurements")
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"),
                    help="print a before/after table from two --json files and exit")
    ap.add_argument("--worker", nargs=2, metavar=("FAMILY", "SIZE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.compare:
        with open(args.compare[0]) as fh0, open(args.compare[1]) as fh1:
            print(compare(json.load(fh0), json.load(fh1)))
        return 0

    if args.worker:
        res = worker(args.worker[0], int(args.worker[1]), not args.no_solve, args.runs, not args.no_direct)
        print("RESULT " + json.dumps(res), flush=True)
        return 0

    families = list(SIZES) if args.family == "all" else [args.family]
    results = {}
    for family in families:
        sizes, solve_max = SIZES[family]
        if args.quick:
            sizes = QUICK[family]
        if args.sizes:
            sizes = args.sizes
        if args.solve_up_to is not None:
            solve_max = args.solve_up_to
        rows = []
        for size in sizes:
            solve_this = not args.no_solve and size <= solve_max
            timeout = max(args.timeout, 2400.0) if family == "arm" and solve_this and size >= 4 else args.timeout
            r = run_size(family, size, solve_this, args.runs, timeout, os.path.abspath(args.src), not args.no_direct)
            print(f"{family} {size}: " + json.dumps(r), file=sys.stderr, flush=True)
            rows.append(r)
        results[family] = rows
    sys.path.insert(0, SRC)
    from bhutils.compare import machine_description

    text = markdown(results, args.title) + "\n" + machine_description()
    print(text)
    if args.markdown:
        with open(args.markdown, "w") as fh:
            fh.write(text + "\n")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
