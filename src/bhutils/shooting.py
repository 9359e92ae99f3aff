"""Shooting kernels: one order-8 Runge–Kutta step with its transition matrix, for all segments at once.

Multiple shooting cuts [0, T] into M segments and integrates each with K
fixed steps of the Dormand–Prince 8 method (the tableau of
``scipy.integrate.DOP853``).  For Newton's method it also needs the
transition matrix ∂x(end of segment)/∂x(start), which is propagated exactly
through the stages alongside the state (the variational equation of the
discrete scheme, so the Jacobian is that of the computed map, not an
approximation of it):

    k_i = f(x_i),  x_i = x + h Σ_j a_ij k_j,
    K_i = ∂f/∂x(x_i) · (Φ + h Σ_j a_ij K_j),
    x⁺ = x + h Σ_i b_i k_i,   Φ⁺ = Φ + h Σ_i b_i K_i,

with the running cost ∫ C dt carried as one more state.  :class:`Kernels`
builds these steps as CasADi functions of one system, mapped over the M
segments, plus point-wise maps of f, ∂f/∂x, (∂f/∂x)f and the control/cost
outputs, and compiles them together into one native library
(:mod:`bhutils.native`).  A K-step segment map is K calls of one step, so
one compiled library serves every step count the mesh refinement picks.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .native import Build, start_build

__all__ = ["PointKernels", "SegmentKernels", "build_library", "start_library", "rk8_tableau", "segment_threads"]


def rk8_tableau() -> tuple[np.ndarray, np.ndarray]:
    """(A, b) of the 12-stage Dormand–Prince 8 method (SciPy's DOP853 coefficients)."""
    from scipy.integrate._ivp import dop853_coefficients as d

    s = d.N_STAGES
    return np.asarray(d.A[:s, :s], dtype=float), np.asarray(d.B[:s], dtype=float)


def _stages(A, fn, x, p, h, n, Phi=None):
    """The stage values k_i = fn(x_i) of one explicit RK step (CasADi MX), and K_i = ∂f/∂x(x_i)·Φ_i if Phi is given.

    ``fn`` returns [f; C] (and ∂f/∂x when Phi is given); the running-cost entry
    C never feeds back into the stages.
    """
    import casadi as ca

    ks, Ks = [], []
    for i in range(A.shape[0]):
        xi, Pi = x, Phi
        for j in range(i):
            if A[i, j] != 0.0:
                xi = xi + (h * A[i, j]) * ks[j][:n]
                if Phi is not None:
                    Pi = Pi + (h * A[i, j]) * Ks[j]
        if Phi is None:
            ks.append(fn(xi, p))
        else:
            fi, Ji = fn(xi, p)
            ks.append(fi)
            Ks.append(ca.mtimes(Ji, Pi))
    return ks, Ks


#: Chunk sizes of the segment maps: M segments are advanced by maps over 16, 4 and 1 segments, so
#: one compiled library serves every number of segments (the mesh refinement doubles M).
SEGMENT_CHUNKS = (16, 4, 1)
#: Chunk sizes of the point-wise maps: a grid of any size wastes at most 7 evaluations.
POINT_CHUNKS = (64, 8)


def _chunks(M: int, sizes=SEGMENT_CHUNKS, first: int = 0) -> list[tuple[int, int]]:
    """(chunk size, first segment) covering segments first … first + M − 1 exactly, largest chunks first."""
    out, i = [], 0
    for C in sizes:
        while M - i >= C:
            out.append((C, first + i))
            i += C
    return out


#: A step of every segment is shared out among threads only if it took longer than this (seconds) when
#: run alone: handing work to a thread costs tens of µs, more than a small system's whole step (16
#: segments of Heisenberg: about 30 µs), while one of the 6-link arm's 128 segments takes 0.1 s.
PARALLEL_MIN_TIME = 2e-3
#: Fewest segments one thread is given.
PARALLEL_MIN_SEGMENTS = 4
_MAX_THREADS = 8
_POOL: dict = {}
_POOL_LOCK = threading.Lock()


def segment_threads() -> int:
    """Threads that advance the shooting segments together: ``$BHUTILS_THREADS``, else the usable cores (≤ 8).

    The segments of multiple shooting are independent, and the compiled kernels release the
    GIL, so a large system's steps run on several cores.  The threads compute exactly what
    one thread computes (each segment by the same code), so results do not depend on this;
    ``BHUTILS_THREADS=1`` runs everything in the calling thread.
    """
    raw = os.environ.get("BHUTILS_THREADS", "").strip()
    if raw:
        try:
            k = int(raw)
        except ValueError:
            k = 0
        if k < 1:
            raise ValueError(f"BHUTILS_THREADS must be a positive integer, not {raw!r}; set it to 1 to run the "
                             "shooting kernels in one thread, or unset it to use every usable core")
        return min(k, 64)
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(cores, _MAX_THREADS))


def _pool(workers: int) -> ThreadPoolExecutor:
    """The helper threads (made once per process: after a fork the parent's threads do not exist)."""
    with _POOL_LOCK:
        if _POOL.get("pid") != os.getpid() or _POOL.get("workers", 0) < workers:
            _POOL.update(pid=os.getpid(), workers=workers,
                         pool=ThreadPoolExecutor(max_workers=workers, thread_name_prefix="bhutils-segments"))
        return _POOL["pool"]


def build_library(core) -> dict:
    """Every kernel of a system (a :class:`bhutils.bvp.model.Model`), compiled into one native library.

    ``{(kind, chunk): function}``; :func:`start_library` without the wait.
    """
    names, build = start_library(core)
    return dict(zip(names, build.functions()))


def start_library(core) -> tuple[list, "Build"]:
    """Begin compiling every kernel of a system into one native library: (keys, :class:`~bhutils.native.Build`).

    One RK8 step without and with its transition matrix, mapped over
    :data:`SEGMENT_CHUNKS` segments, and the point-wise maps of
    :class:`PointKernels`.  The system's functions (for a mass-matrix system
    its mass matrix, right-hand side and their derivatives, the bulk of the
    code) appear once in the library, however many maps call them, and the
    library does not depend on the number of segments: a system is compiled
    once, not once per mesh.
    """
    import casadi as ca

    n, npar = core.n, core.p.shape[0]
    A, B = rk8_tableau()
    fj = core.FaugJ  # ([f; C], ∂f/∂x); for a mass-matrix system ∂f/∂x by the implicit function theorem
    x, p, h = ca.MX.sym("x", n), ca.MX.sym("p", npar), ca.MX.sym("h")
    Phi = ca.MX.sym("Phi", n, n)
    used = [i for i in range(len(B)) if B[i] != 0.0]
    ks, Ks = _stages(A, fj, x, p, h, n, Phi)
    xn = x + h * sum(B[i] * ks[i][:n] for i in used)
    cn = h * sum(B[i] * ks[i][n] for i in used)
    Pn = Phi + h * sum(B[i] * Ks[i] for i in used)
    stepjac = ca.Function("bh_stepjac", [x, Phi, p, h], [xn, cn, Pn])
    # The state-only step, built separately so that it carries no matrix arithmetic.
    ks, _ = _stages(A, core.Faug, x, p, h, n)
    step = ca.Function("bh_step", [x, p, h], [x + h * sum(B[i] * ks[i][:n] for i in used),
                                              h * sum(B[i] * ks[i][n] for i in used)])
    names, fns = [], []
    for C in SEGMENT_CHUNKS:
        names += [("step", C), ("stepjac", C)]
        fns += [step.map(f"bh_step_m{C}", "serial", C, [1, 2], []),
                stepjac.map(f"bh_stepjac_m{C}", "serial", C, [2, 3], [])]
    ps = core.sym.sym("p", npar)
    ya = core.sym.sym("y", n + 1)  # the states and the running cost, as the verification integrates them
    names.append(("faug_y", 1))
    fns.append(ca.Function("bh_faug_y", [ya, ps], [core.Faug(ya[:n], ps)]))
    for C in POINT_CHUNKS:
        names += [("fj", C), ("fdf", C), ("out", C)]
        fns += [core.FJ.map(f"bh_fj_c{C}", "serial", C, [1], []),
                core.FdF.map(f"bh_fdf_c{C}", "serial", C, [1], []),
                core.out.map(f"bh_out_c{C}", "serial", C, [1], [])]
    return names, start_build(fns, f"bh_n{n}")


class SegmentKernels:
    """One RK8 step of every one of ``M`` shooting segments of a system (a :class:`bhutils.bvp.model.Model`).

    The steps are the library's maps over chunks of segments
    (:data:`SEGMENT_CHUNKS`); ``backend`` is "native" or "casadi-vm".  A step that took longer
    than :data:`PARALLEL_MIN_TIME` in one thread is from then on shared among
    :func:`segment_threads` threads, each advancing a contiguous block of segments (native
    kernels only: CasADi's virtual machine holds the GIL).
    """

    def __init__(self, core, M: int):
        n = core.n
        self.n, self.M = n, int(M)
        lib = core.library
        pair = {C: (lib[("step", C)], lib[("stepjac", C)]) for C in SEGMENT_CHUNKS}
        self._plan = [(pair[C], i, C) for C, i in _chunks(self.M)]
        self.backend = lib[("step", SEGMENT_CHUNKS[0])].backend
        self._eye = np.tile(np.eye(n), (1, self.M))
        threads = min(segment_threads(), self.M // PARALLEL_MIN_SEGMENTS) if self.backend == "native" else 1
        bounds = np.linspace(0, self.M, max(threads, 1) + 1).round().astype(int)
        self._parts = [[(pair[C], i, C) for C, i in _chunks(int(b - a), first=int(a))]
                       for a, b in zip(bounds[:-1], bounds[1:])]
        #: Per kind (0 the step, 1 the step with matrices): None until its first, timed, call; then
        #: whether it is shared among the threads.
        self._shared = [None, None] if len(self._parts) > 1 else [False, False]

    def step(self, X, p, h):
        """One step of every segment: (states n × M, step costs 1 × M)."""
        if len(self._plan) == 1 and self._shared[0] is False:
            return self._plan[0][0][0](X, p, h)
        Xn, c = np.empty_like(X), np.empty((1, self.M))

        def work(plan):
            for fns, i, C in plan:
                Xn[:, i:i + C], c[:, i:i + C] = fns[0](X[:, i:i + C], p, h)

        self._run(0, work)
        return Xn, c

    def stepjac(self, X, P, p, h):
        """One step with the transition matrices P (n × n·M, side by side): (states, costs, matrices)."""
        if len(self._plan) == 1 and self._shared[1] is False:
            return self._plan[0][0][1](X, P, p, h)
        n = self.n
        Xn, c, Pn = np.empty_like(X), np.empty((1, self.M)), np.empty_like(P)

        def work(plan):
            for fns, i, C in plan:
                Xn[:, i:i + C], c[:, i:i + C], Pn[:, i * n:(i + C) * n] = \
                    fns[1](X[:, i:i + C], P[:, i * n:(i + C) * n], p, h)

        self._run(1, work)
        return Xn, c, Pn

    def _run(self, kind: int, work) -> None:
        """``work`` over every segment: in this thread, or in blocks shared among the threads."""
        shared = self._shared[kind]
        if shared is None:
            t0 = time.perf_counter()
            work(self._plan)
            self._shared[kind] = time.perf_counter() - t0 > PARALLEL_MIN_TIME
            return
        if not shared:
            work(self._plan)
            return
        futures = [_pool(len(self._parts) - 1).submit(work, part) for part in self._parts[1:]]
        try:
            work(self._parts[0])
        finally:
            for f in futures:
                f.result()  # the blocks write into this call's arrays: wait for them (and raise their errors)

    # ------------------------------------------------------------------ segments
    def propagate(self, V: np.ndarray, p: np.ndarray, h: float, K: int, jac: bool = False):
        """K steps from the nodes V (n × M): (end states n × M, segment costs (M,), transition matrices).

        The matrices are laid side by side, n × (n·M), as CasADi's ``map`` lays
        out a Jacobian; None unless ``jac``.
        """
        X = V
        c = np.zeros(self.M)
        P = self._eye if jac else None
        for _ in range(K):
            if jac:
                X, ck, P = self.stepjac(X, P, p, h)
            else:
                X, ck = self.step(X, p, h)
            c += ck.ravel()
        return X, c, P

    def trajectory(self, V: np.ndarray, p: np.ndarray, h: float, K: int):
        """States at every step: array (n, M, K + 1) and the segment costs."""
        out = np.empty((self.n, self.M, K + 1))
        out[:, :, 0] = V
        X, c = V, np.zeros(self.M)
        for k in range(K):
            X, ck = self.step(X, p, h)
            out[:, :, k + 1] = X
            c += ck.ravel()
        return out, c


class PointKernels:
    """Point-wise functions of a system (a :class:`bhutils.bvp.model.Model`): [f; C] at one state, and chunked maps.

    :meth:`ode_rhs` is the right-hand side with the cost integrand appended,
    bound for the verification's ``solve_ivp``; :meth:`pointwise` evaluates f with ∂f/∂x,
    (∂f/∂x) f, or the controls and cost at many states.
    """

    CHUNKS = POINT_CHUNKS

    def __init__(self, core):
        lib = core.library
        self._faug_y = lib[("faug_y", 1)]
        self._maps = {C: {w: lib[(w, C)] for w in ("fj", "fdf", "out")} for C in self.CHUNKS}
        self.backend = self._faug_y.backend

    def ode_rhs(self, p: np.ndarray) -> Callable:
        """``(t, y) ↦ ẏ`` for y = (x, ∫ C dt), parameters bound: the right-hand side for ``solve_ivp``."""
        return self._faug_y.bind_first(p, ode=True)

    def pointwise(self, which: str, X: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, ...]:
        """``which`` ∈ {"fj", "fdf", "out"} at the columns of X (n × k): outputs side by side, as ``map(k)``.

        fj: (f n × k, ∂f/∂x n × (n·k)); fdf: (f, (∂f/∂x) f); out: (controls, C).
        """
        big, small = self.CHUNKS
        k = X.shape[1]
        nbig = k // big
        nsmall = -(-(k - nbig * big) // small)
        total = nbig * big + nsmall * small
        Xp = np.concatenate([X, np.repeat(X[:, -1:], total - k, axis=1)], axis=1) if total > k else X
        chunks, i = [], 0
        for C, count in ((big, nbig), (small, nsmall)):
            fn = self._maps[C][which]
            for _ in range(count):
                chunks.append(fn(Xp[:, i : i + C], p))
                i += C
        outs = []
        for j in range(len(chunks[0])):
            full = np.concatenate([ch[j] for ch in chunks], axis=1)
            per = full.shape[1] // total
            outs.append(full[:, : per * k])
        return tuple(outs)
