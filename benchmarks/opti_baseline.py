"""The strongest direct baseline: each problem typed into CasADi for speed, independently of bhutils.

Issue 16 asks what a user who knows CasADi would write instead of bhutils, and
times bhutils' ``solve`` against it.  This module is that user's code: every
problem is typed in from its equations (no sympy, no bhutils), transcribed once
by Legendre–Gauss collocation of degree 3 (``LG3``) on the smallest uniform
grid that reaches 1e-6 relative cost, expanded to SX, and solved by
``casadi.nlpsol``.  One NLP serves every pair of end points: they fix the first
and last mesh states through the variable bounds ``lbx = ubx``.

Solver
    ``fatrop`` (shipped with CasADi; an interior-point method that factorises
    the KKT system stage by stage with a Riccati recursion; its structure is
    detected from the stage-wise ordering of variables and constraints) is the
    default: on every problem it returns IPOPT's cost to 1e-15, failed on none of
    40 moved end points per problem, and took 1.5–3 times less CPU time than
    IPOPT with MUMPS (``--compare-options`` times all the variants tried side
    by side: IPOPT with bounds or with parameters, with ``mu_init``,
    ``mu_strategy``, a looser ``tol``, L-BFGS, ``sqpmethod`` with ``qrqp``, an
    ``Opti`` formulation with ``opti.parameter`` end points as in the issue, and
    fatrop).  ``Baseline(..., solver="ipopt")`` is the IPOPT baseline.  The one
    case where fatrop fails and IPOPT does not is the plate–ball's turn in place
    at its exact nominal end points, whose minimisers form a one-parameter
    family (the KKT matrix is singular there).

Initial guess
    Each call is an honest single solve from the default guess, nothing reused
    from a previous call: the coordinates blend the end points (linearly for
    kinematic problems; by 3s² − 2s³ for rest-to-rest dynamic ones, whose
    velocity states are then the rates of that path), the controls are the
    least-squares controls of the guessed path (ẋ ≈ f(x, w) at every
    collocation point), and where the straight line is a singular point of the
    constraints (no control moves z on the Heisenberg line x = y = 0, none moves
    the vertical disc sideways on φ = 0, none turns the ball on x = y = 0) a
    fixed bump of the lowest harmonics is added, the same at every call.

References and grids
    ``reference`` is the same transcription on N = 256 (the analytic π for
    Heisenberg checks it); ``smallest_grid`` scans N = 2, 3, … for the first
    grid within 1e-6 of it (``Problem.grid`` stores the result, ``--grids``
    recomputes it).

Usage:
    python benchmarks/opti_baseline.py [--grids] [--compare-options] [--runs 9] [--only KEY ...]

From a benchmark::

    from opti_baseline import PROBLEMS, build
    b = build("sphere")
    cost, seconds, success = b.solve(PROBLEMS["sphere"].start, PROBLEMS["sphere"].end)
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["Problem", "PROBLEMS", "Baseline", "OptiBaseline", "build", "reference", "smallest_grid",
           "moved_endpoints", "lg_matrices", "SOLVER_OPTIONS", "FORMULATIONS", "FINE_N"]

#: Options of each solver (quiet; otherwise its defaults, which were the fastest reliable choice).
SOLVER_OPTIONS = {
    "fatrop": {"structure_detection": "auto", "expand": True, "print_time": False, "error_on_fail": False,
               "fatrop.print_level": 0},
    "ipopt": {"expand": True, "print_time": False, "error_on_fail": False,
              "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-8},
    "sqpmethod": {"expand": True, "print_time": False, "error_on_fail": False, "qpsol": "qrqp",
                  "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
                  "print_iteration": False, "print_header": False, "print_status": False},
}


# ----------------------------------------------------------------------------- the problems
@dataclass(frozen=True)
class Problem:
    """One two-point optimal-control problem: minimise ∫₀ᵀ L(x, w) dt s.t. ẋ = f(x, w), x(0), x(T) given.

    ``grid`` is the smallest N whose cost is within 1e-6 of the converged one
    (``--grids`` rescans it).  ``moved`` are the indices of the states that the
    benchmark perturbs between repeats (the coordinates; velocities stay at
    rest), or ``move`` a function doing it.  ``bump`` lists fixed bumps (state
    index, amplitude A, harmonic k) added to the straight-line guess of the
    coordinates, A sin(kπβ(t)), where the straight line is a singular point of
    the constraints; β is the blend of the end points (``Baseline._path``).  For dynamic
    problems ``kinematics(q, q̇)`` gives the velocity states of a guessed path
    and ``nq`` counts the coordinates (the first states).
    """

    key: str
    title: str
    states: tuple
    controls: tuple
    f: Callable
    L: Callable
    start: tuple
    end: tuple
    grid: int
    T: float = 1.0
    moved: tuple = ()
    analytic: float | None = None
    bump: tuple = ()
    kinematics: Callable | None = None
    nq: int | None = None
    move: Callable | None = None
    source: str = ""


def _vc(*rows):
    return ca.vertcat(*rows)


def _heisenberg_f(x, w):
    return _vc(w[0], w[1], x[1] * w[0] - x[0] * w[1])


def _vertical_disc_f(x, w):
    return _vc(ca.cos(x[3]) * w[0], ca.sin(x[3]) * w[0], w[0], w[1])


def _falling_disc_f(x, w, r=1.0):
    # (φ, θ, ψ, x, y); u1 = φ̇ sin θ, u2 = θ̇, u3 = φ̇ cos θ + ψ̇; no slip ẋ = −rψ̇ cos φ, ẏ = −rψ̇ sin φ.
    phi, th = x[0], x[1]
    phid = w[0] / ca.sin(th)
    psid = w[2] - ca.cos(th) * phid
    return _vc(phid, w[1], psid, -r * psid * ca.cos(phi), -r * psid * ca.sin(phi))


def _vertical_disc_dynamic_f(x, w):
    # (x, y, θ, φ, θ̇, φ̇): (m + I) θ̈ = Q3, J φ̈ = Q4 with m = 1, I = 1/2, J = 1/4.
    return _vc(ca.cos(x[3]) * x[4], ca.sin(x[3]) * x[4], x[4], x[5], w[0] / 1.5, w[1] / 0.25)


def _rigid_f(inertia):
    Ix, Iy, Iz = map(float, inertia)

    def f(x, M):
        # Type-I Euler angles (ψ, θ, φ); ω = Ψ(q) q̇ inverted by hand; Euler's equations I ω̇ = M − ω × Iω.
        th, ph = x[1], x[2]
        wx, wy, wz = x[3], x[4], x[5]
        psid = (ca.sin(ph) * wy + ca.cos(ph) * wz) / ca.cos(th)
        thd = ca.cos(ph) * wy - ca.sin(ph) * wz
        phd = wx + ca.sin(th) * psid
        return _vc(psid, thd, phd,
                   (M[0] - (Iz - Iy) * wy * wz) / Ix,
                   (M[1] - (Ix - Iz) * wz * wx) / Iy,
                   (M[2] - (Iy - Ix) * wx * wy) / Iz)

    return f


def _car_f(x, w):
    th, ph = x[2], x[3]
    return _vc(ca.cos(th) * w[0], ca.sin(th) * w[0], ca.tan(ph) * w[0], w[1])


def _plate_ball_f(x, w):
    # (x, y, ψ, θ, φ); ψ̇ e_z + θ̇ R_z(ψ)e_y + φ̇ R_z(ψ)R_y(θ)e_x = (−ẏ, ẋ, 0), solved for the angle rates.
    psi, th = x[2], x[3]
    xd, yd = w[0], w[1]
    phid = (ca.sin(psi) * xd - ca.cos(psi) * yd) / ca.cos(th)
    return _vc(xd, yd, ca.sin(th) * phid, ca.cos(psi) * xd + ca.sin(psi) * yd, phid)


def _sleigh_f(x, w, m=1.0, a=0.5, I=1.0):
    # (x, y, θ, v, ω): m v̇ − m a ω² = Q2, (I + m a²) ω̇ + m a v ω = Q3.
    th, v, om = x[2], x[3], x[4]
    return _vc(ca.cos(th) * v, ca.sin(th) * v, om, (w[0] + m * a * om**2) / m, (w[1] - m * a * v * om) / (I + m * a**2))


def _martinet_f(x, w):
    return _vc(w[0], w[1], 0.5 * x[1] ** 2 * w[0])


def _disc_rates(q, qd):
    return qd[2:4]


def _body_rates(q, qd):
    """ω = Ψ(q) q̇ for type-I Euler angles (ψ, θ, φ)."""
    th, ph = q[1], q[2]
    return _vc(-ca.sin(th) * qd[0] + qd[2],
               ca.cos(th) * ca.sin(ph) * qd[0] + ca.cos(ph) * qd[1],
               ca.cos(th) * ca.cos(ph) * qd[0] - ca.sin(ph) * qd[1])


def _sleigh_rates(q, qd):
    th = q[2]
    return _vc(ca.cos(th) * qd[0] + ca.sin(th) * qd[1], qd[2])


def _half_sq(x, w):
    return 0.5 * ca.sumsqr(w)


def _martinet_L(alpha):
    return lambda x, w: 0.5 * ((1 + alpha * x[1]) ** 2 * w[0] ** 2 + w[1] ** 2)


def _move_generic(p: "Problem", rng, a, b, size):
    k = list(p.moved)
    a[k] += rng.uniform(-size, size, len(k))
    b[k] += rng.uniform(-size, size, len(k))
    return a, b


def _move_heisenberg(p, rng, a, b, size):
    """A left translation g of both end points (an exact symmetry) and a relative change of z(T).

    (x, y, z) ↦ g·(x, y, z) = (x + g₁, y + g₂, z + g₃ + g₂x − g₁y) maps solutions to
    solutions of the same cost, so the problem keeps its one-parameter family of
    minimisers (a generic move would break it into a nearly singular problem,
    which is a different benchmark: ``--moves generic``).
    """
    g = rng.uniform(-size, size, 3)
    b = b.copy()
    b[2] *= 1 + rng.uniform(-size, size)

    def act(q):
        return np.array([q[0] + g[0], q[1] + g[1], q[2] + g[2] + g[1] * q[0] - g[0] * q[1]])

    return act(a), act(b)


_PI = math.pi

PROBLEMS: dict[str, Problem] = {p.key: p for p in [
    Problem("heisenberg", "Heisenberg (a=1, T=1)", ("x", "y", "z"), ("w1", "w2"), _heisenberg_f, _half_sq,
            (0, 0, 0), (0, 0, 1), grid=10, moved=(0, 1, 2), analytic=_PI, bump=((0, 0.3, 1), (1, 0.3, 2)),
            move=_move_heisenberg,
            source="paper §4.2"),
    Problem("vertical_disc", "vertical disc (kinematic)", ("x", "y", "theta", "phi"), ("w3", "w4"),
            _vertical_disc_f, _half_sq, (0, 0, 0, 0), (0, 1, 0, 0), grid=10, moved=(0, 1, 2, 3),
            bump=((3, 0.3, 2), (2, 0.3, 1)), source="paper §4.3"),
    Problem("falling_disc", "falling disc (kinematic)", ("phi", "theta", "psi", "x", "y"), ("u1", "u2", "u3"),
            _falling_disc_f, _half_sq, (0, _PI / 2, 0, 0, 0), (_PI / 2, _PI / 2, -_PI / 2, 1, 1), grid=3,
            moved=(0, 1, 2, 3, 4), source="paper §4.4"),
    Problem("vertical_disc_dynamic", "vertical disc (dynamic)", ("x", "y", "theta", "phi", "thetadot", "phidot"),
            ("Q3", "Q4"), _vertical_disc_dynamic_f, _half_sq, (0,) * 6, (0, 1, 0, 0, 0, 0), grid=14,
            moved=(0, 1, 2, 3), bump=((3, 0.3, 2), (2, 0.3, 1)), kinematics=_disc_rates, nq=4, source="paper §5.2"),
    Problem("sphere", "rigid sphere", ("psi", "theta", "phi", "omega_x", "omega_y", "omega_z"), ("Mx", "My", "Mz"),
            _rigid_f((1, 1, 1)), _half_sq, (0,) * 6, (_PI, -_PI / 4, _PI / 5, 0, 0, 0), grid=6, moved=(0, 1, 2),
            kinematics=_body_rates, nq=3,
            source="paper §5.3"),
    Problem("body_123", "asymmetric body (1, 2, 3)", ("psi", "theta", "phi", "omega_x", "omega_y", "omega_z"),
            ("Mx", "My", "Mz"), _rigid_f((1, 2, 3)), _half_sq, (0,) * 6, (_PI, -_PI / 4, _PI / 5, 0, 0, 0),
            grid=8, moved=(0, 1, 2), kinematics=_body_rates, nq=3, source="paper §5.3"),
    Problem("car", "kinematic car", ("x", "y", "theta", "phi"), ("v", "w"), _car_f, _half_sq, (0,) * 4,
            (1, 0.4, 0.5, 0), grid=10, moved=(0, 1, 2, 3), source="beyond the paper"),
    Problem("plate_ball_turn", "plate–ball (turn in place)", ("x", "y", "psi", "theta", "phi"), ("xdot", "ydot"),
            _plate_ball_f, _half_sq, (0,) * 5, (0, 0, 0.5, 0, 0), grid=18, moved=(0, 1, 2, 3, 4),
            bump=((0, 0.5, 2), (1, 0.5, 1)),
            source="beyond the paper"),
    Problem("plate_ball", "plate–ball (general)", ("x", "y", "psi", "theta", "phi"), ("xdot", "ydot"),
            _plate_ball_f, _half_sq, (0,) * 5, (1, 0.5, 0.3, 0.2, -0.1), grid=17, moved=(0, 1, 2, 3, 4),
            source="beyond the paper"),
    Problem("sleigh", "Chaplygin sleigh (dynamic)", ("x", "y", "theta", "v", "omega"), ("Q2", "Q3"), _sleigh_f,
            _half_sq, (0,) * 5, (1, 0.5, 0.5, 0, 0), grid=8, moved=(0, 1, 2),
            kinematics=_sleigh_rates, nq=3, source="beyond the paper"),
    Problem("martinet", "Martinet (α = 0)", ("x", "y", "z"), ("xdot", "ydot"), _martinet_f, _martinet_L(0.0),
            (0, 0, 0), (1, 0.5, 0.2), grid=6, moved=(0, 1, 2), source="beyond the paper"),
]}


# ----------------------------------------------------------------------------- the transcription
def lg_matrices(d: int = 3):
    """Legendre–Gauss points τ on [0, 1] and the collocation matrices of a degree-d state polynomial.

    The polynomial interpolates the interval's left end (node 0) and the d LG
    points.  ``C[r, j]`` is the derivative of the r-th Lagrange basis polynomial
    at τ_j, ``D[r]`` its value at 1 (continuity), ``B[j]`` the quadrature weight
    of LG point j.
    """
    tau = np.array(ca.collocation_points(d, "legendre"))
    nodes = np.concatenate([[0.0], tau])
    C, D, B = np.zeros((d + 1, d)), np.zeros(d + 1), np.zeros(d)
    for r in range(d + 1):
        p = np.poly1d([1.0])
        for j in range(d + 1):
            if j != r:
                p *= np.poly1d([1.0, -nodes[j]]) / (nodes[r] - nodes[j])
        D[r] = p(1.0)
        C[r] = np.polyder(p)(tau)
        if r:
            B[r - 1] = np.polyint(p)(1.0)
    return tau, C, D, B


class Baseline:
    """The LG3 NLP of one problem on one grid, built once; :meth:`solve` is one solve from the default guess.

    Decision vector, stage by stage: for each interval k its left state X_k,
    its d collocation states and d controls; then X_N.  Constraints, stage by
    stage: the continuity X_{k+1} = Σ_r D_r X_kr (fatrop's gap-closing rows)
    and the d collocation equations h f(X_kj, W_kj) = Σ_r C_rj X_kr.
    ``fix="parameters"`` (IPOPT only) imposes the end points as equality
    constraints on parameters instead of bounds.
    """

    def __init__(self, problem: Problem, N: int | None = None, *, degree: int = 3, solver: str = "fatrop",
                 options: dict | None = None, fix: str = "bounds", T: float | None = None):
        if fix not in ("bounds", "parameters") or (fix == "parameters" and solver == "fatrop"):
            raise ValueError(f"fix={fix!r} with solver={solver!r}: use 'bounds' (or 'parameters' with ipopt)")
        self.problem = p = problem
        self.N = N = int(N or p.grid)
        self.d = d = int(degree)
        self.T = T = float(T or p.T)
        self.fix, self.solver_name = fix, solver
        nx, nw = len(p.states), len(p.controls)
        self.nx, self.nw = nx, nw
        self.tau = lg_matrices(d)[0]
        self.stage = nx * (d + 1) + nw * d
        V = ca.SX.sym("V", N * self.stage + nx)
        g, J = self.transcribe(V)
        nlp = {"x": V, "f": J}
        if fix == "parameters":
            P = ca.SX.sym("p", 2 * nx)
            g = [V[:nx] - P[:nx]] + g + [V[N * self.stage:] - P[nx:]]
            nlp["p"] = P
        nlp["g"] = ca.vertcat(*g)
        opts = dict(SOLVER_OPTIONS[solver])
        opts.update(options or {})
        if solver == "fatrop":  # the continuity rows close the gaps; the collocation rows are stage constraints
            opts["equality"] = ([True] * nx + [False] * (nx * d)) * N
        self.solver = ca.nlpsol(f"lg{d}_{p.key}", solver, nlp, opts)
        self.lbx = np.full(V.shape[0], -np.inf)
        self.ubx = np.full(V.shape[0], np.inf)
        h = T / N
        tb = np.linspace(0.0, T, N + 1)
        self.t_nodes = np.concatenate([np.concatenate([[tb[k]], tb[k] + h * self.tau]) for k in range(N)] + [[T]])
        self.t_colloc = np.concatenate([tb[k] + h * self.tau for k in range(N)])
        self._guess = self._guess_function()

    def transcribe(self, V):
        """(constraints, cost) of the LG collocation in the decision vector V (SX or MX)."""
        p, N, d, nx, nw, stage = self.problem, self.N, self.d, self.nx, self.nw, self.stage
        _, C, D, B = lg_matrices(d)
        h = self.T / N
        xs, ws = ca.SX.sym("x", nx), ca.SX.sym("w", nw)
        f = ca.Function("f", [xs, ws], [p.f(xs, ws)])
        L = ca.Function("L", [xs, ws], [p.L(xs, ws)])
        g, J = [], 0
        for k in range(N):
            o = k * stage
            X = [V[o + r * nx: o + (r + 1) * nx] for r in range(d + 1)]
            W = [V[o + nx * (d + 1) + j * nw: o + nx * (d + 1) + (j + 1) * nw] for j in range(d)]
            g.append(V[(k + 1) * stage: (k + 1) * stage + nx] - sum(D[r] * X[r] for r in range(d + 1)))
            for j in range(d):
                g.append(h * f(X[j + 1], W[j]) - sum(C[r, j] * X[r] for r in range(d + 1)))
                J += h * B[j] * L(X[j + 1], W[j])
        return g, J

    # ------------------------------------------------------------------ the default guess
    def _path(self, a, b, s):
        """The guessed states at normalised time s ∈ [0, 1] between the end points a and b (SX)."""
        p = self.problem
        nq = p.nq or self.nx
        # rest to rest: the blend 3s² − 2s³ has zero rate at both ends
        blend = 3 * s**2 - 2 * s**3 if p.kinematics else s
        q = [a[i] + (b[i] - a[i]) * blend for i in range(nq)]
        for i, amp, k in p.bump:  # a function of the blend, so that it, too, starts and ends at rest
            q[i] += amp * ca.sin(k * np.pi * blend)
        q = ca.vertcat(*q)
        if not p.kinematics:
            return q
        return ca.vertcat(q, p.kinematics(q, ca.jacobian(q, s) / self.T))  # velocities: the path's rates

    def _guess_function(self):
        """guess(a, b) → the decision vector: the path at the mesh nodes, its least-squares controls.

        The controls solve ẋ ≈ f(x, w) = f(x, 0) + (∂f/∂w) w in the least-squares
        sense at every collocation point (the systems here are control-affine).
        One CasADi function, so that a call costs microseconds.
        """
        nx, nw, N, d, T = self.nx, self.nw, self.N, self.d, self.T
        a, b, s = ca.SX.sym("a", nx), ca.SX.sym("b", nx), ca.SX.sym("s")
        x = self._path(a, b, s)
        xdot = ca.jacobian(x, s) / T
        w = ca.SX.sym("w", nw)
        fx = self.problem.f(x, w)
        f0 = ca.substitute(fx, w, ca.DM.zeros(nw))
        Jw = ca.substitute(ca.jacobian(fx, w), w, ca.DM.zeros(nw))
        wls = ca.solve(ca.mtimes(Jw.T, Jw), ca.mtimes(Jw.T, xdot - f0))
        point = ca.Function("point", [a, b, s], [x, wls])
        Xn = point.map(len(self.t_nodes))(a, b, ca.DM(self.t_nodes / T).T)[0]
        Wc = point.map(N * d)(a, b, ca.DM(self.t_colloc / T).T)[1]
        parts = [a]
        for k in range(N):
            block = Xn[:, k * (d + 1): (k + 1) * (d + 1)]
            parts += [ca.vec(block)[nx:] if k == 0 else ca.vec(block), ca.vec(Wc[:, k * d: (k + 1) * d])]
        parts.append(b)
        return ca.Function("guess", [a, b], [ca.vertcat(*parts)])

    def guess(self, start, end) -> np.ndarray:
        """The decision vector of the default guess (see the module docstring)."""
        return np.asarray(self._guess(np.asarray(start, float), np.asarray(end, float))).ravel()

    # ------------------------------------------------------------------ one solve
    def solve(self, start, end):
        """(cost, seconds, success) of one solve from the default guess; the seconds include the guess."""
        t0 = time.perf_counter()
        res, ok = self._solve(start, end)
        return float(res["f"]), time.perf_counter() - t0, ok

    def _solve(self, start, end):
        a, b = np.asarray(start, float), np.asarray(end, float)
        v0 = self._guess(a, b)
        if self.fix == "parameters":
            res = self.solver(x0=v0, p=np.concatenate([a, b]), lbg=0.0, ubg=0.0)
        else:
            lbx, ubx = self.lbx.copy(), self.ubx.copy()
            lbx[: self.nx] = ubx[: self.nx] = a
            lbx[-self.nx:] = ubx[-self.nx:] = b
            res = self.solver(x0=v0, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        return res, bool(self.solver.stats()["success"])

    def trajectory(self, start, end):
        """(t, states (nx, k), cost, success) of one solve, on the mesh nodes."""
        res, ok = self._solve(start, end)
        V = np.asarray(res["x"]).ravel()
        N, d, nx, stage = self.N, self.d, self.nx, self.stage
        X = np.concatenate([V[k * stage: k * stage + nx * (d + 1)].reshape(d + 1, nx) for k in range(N)]
                           + [V[N * stage:][None, :]]).T
        return self.t_nodes, X, float(res["f"]), ok


class OptiBaseline(Baseline):
    """The same transcription written with ``casadi.Opti``: end points as ``opti.parameter``, IPOPT, expand.

    The issue's recipe; only ``opti.solve()`` (with setting the parameters and
    the initial guess) is timed.  Kept for ``--compare-options``.
    """

    def __init__(self, problem: Problem, N: int | None = None, *, degree: int = 3, options: dict | None = None):
        super().__init__(problem, N, degree=degree, solver="ipopt")
        nx = self.nx
        self.opti = opti = ca.Opti()
        self.V = V = opti.variable(self.lbx.shape[0])
        self.P = P = opti.parameter(2 * nx)
        g, J = self.transcribe(V)
        opti.subject_to(V[:nx] == P[:nx])
        opti.subject_to(ca.vertcat(*g) == 0)
        opti.subject_to(V[-nx:] == P[nx:])
        opti.minimize(J)
        ipopt = {"print_level": 0, "sb": "yes", "tol": 1e-8}
        ipopt.update(options or {})
        opti.solver("ipopt", {"expand": True, "print_time": False}, ipopt)

    def _solve(self, start, end):
        a, b = np.asarray(start, float), np.asarray(end, float)
        self.opti.set_value(self.P, np.concatenate([a, b]))
        self.opti.set_initial(self.V, self.guess(a, b))
        try:
            sol = self.opti.solve()
            return {"f": sol.value(self.opti.f), "x": sol.value(self.V)}, True
        except RuntimeError:
            return {"f": self.opti.debug.value(self.opti.f), "x": self.opti.debug.value(self.V)}, False


def build(name: str, N: int | None = None, **kw) -> Baseline:
    """The baseline NLP of problem ``name`` (a key of :data:`PROBLEMS`) on its grid (or ``N``)."""
    if name not in PROBLEMS:
        raise KeyError(f"unknown problem {name!r}; known: {', '.join(PROBLEMS)}")
    return Baseline(PROBLEMS[name], N, **kw)


# ----------------------------------------------------------------------------- reference, grids, moves
FINE_N = 256


def reference(name: str, start=None, end=None, N: int = FINE_N, problem: Problem | None = None) -> float:
    """The converged cost: the same LG3 transcription on N = 256 from the default guess (IPOPT, tol 1e-12)."""
    p = problem or PROBLEMS[name]
    b = Baseline(p, N, solver="ipopt", options={"ipopt.tol": 1e-12})
    cost, _, ok = b.solve(p.start if start is None else start, p.end if end is None else end)
    if not ok:
        raise RuntimeError(f"{name}: the reference solve on N = {N} did not converge")
    return cost


def smallest_grid(name: str, ref: float | None = None, rel: float = 1e-6, max_n: int = 64) -> tuple[int, float]:
    """(N, cost): the smallest grid whose converged cost is within ``rel`` of the reference."""
    p = PROBLEMS[name]
    ref = (p.analytic if p.analytic is not None else reference(name)) if ref is None else ref
    for N in range(2, max_n + 1):
        cost, _, ok = Baseline(p, N, solver="ipopt").solve(p.start, p.end)
        if ok and abs(cost - ref) <= rel * abs(ref):
            return N, cost
    raise RuntimeError(f"{name}: no N ≤ {max_n} reaches relative cost error {rel:g}")


def moved_endpoints(name: str, repeats: int, seed: int = 0, size: float = 0.02, moves: str = "problem"):
    """``repeats`` seeded pairs (start, end) near the problem's end points.

    The coordinates ``Problem.moved`` are shifted by U(−size, size) at both ends
    (``moves="generic"``), except where ``Problem.move`` is set (Heisenberg):
    a generic move turns its exact one-parameter family of minimisers into a
    nearly singular problem, on which every Newton-type solver slows down, so
    there an exact symmetry is applied and only the size of the manoeuvre
    changes (``moves="problem"``, the default).  (The plate–ball's turn in place
    has such a family too, but there the exact family is what stalls IPOPT and
    fatrop alike, and a generic move is what they solve reliably.)
    """
    p = PROBLEMS[name]
    rng = np.random.default_rng(seed)
    move = p.move if (moves == "problem" and p.move is not None) else _move_generic
    return [move(p, rng, np.array(p.start, float), np.array(p.end, float), size) for _ in range(repeats)]


# ----------------------------------------------------------------------------- variants tried
#: label → (class, keyword arguments): the variants ``--compare-options`` times side by side.
FORMULATIONS = {
    "fatrop (baseline)": (Baseline, {}),
    "ipopt, bounds": (Baseline, {"solver": "ipopt"}),
    "ipopt, parameters": (Baseline, {"solver": "ipopt", "fix": "parameters"}),
    "Opti + ipopt, parameters": (OptiBaseline, {}),
    "ipopt, mu_init 1e-3": (Baseline, {"solver": "ipopt", "options": {"ipopt.mu_init": 1e-3}}),
    "ipopt, mu_strategy adaptive": (Baseline, {"solver": "ipopt", "options": {"ipopt.mu_strategy": "adaptive"}}),
    "ipopt, tol 1e-6": (Baseline, {"solver": "ipopt", "options": {"ipopt.tol": 1e-6}}),
    "ipopt, L-BFGS (max_iter 500)": (Baseline, {"solver": "ipopt", "options": {
        "ipopt.hessian_approximation": "limited-memory", "ipopt.max_iter": 500}}),
    "sqpmethod + qrqp": (Baseline, {"solver": "sqpmethod"}),
}


def compare_options(names, runs: int, moves: str = "problem"):
    """Markdown table rows: median time of each variant on ``runs`` moved end points, failures, nominal error."""
    yield "| problem | " + " | ".join(FORMULATIONS) + " |"
    yield "|---|" + "---:|" * len(FORMULATIONS)
    for name in names:
        p = PROBLEMS[name]
        ref = p.analytic if p.analytic is not None else reference(name)
        ends = moved_endpoints(name, runs, seed=1, moves=moves)
        built = {}
        for label, (cls, kw) in FORMULATIONS.items():
            try:
                built[label] = cls(p, **kw)
                built[label].solve(p.start, p.end)  # warm-up
            except Exception as exc:  # a variant that does not apply is reported, the others go on
                built[label] = exc
        times = {label: [] for label in built}
        fails = dict.fromkeys(built, 0)
        for a, b in ends:  # the variants take turns on each pair of end points
            for label, bl in built.items():
                if isinstance(bl, Exception):
                    continue
                c0 = time.process_time()  # CPU time: robust on a shared machine
                _, _, ok = bl.solve(a, b)
                times[label].append(time.process_time() - c0)
                fails[label] += not ok
        cells = []
        print(f"  {name}: " + ", ".join(f"{k} {sum(v):.1f} s" for k, v in times.items()), file=sys.stderr,
              flush=True)
        for label, bl in built.items():
            if isinstance(bl, Exception):
                cells.append(f"error: {type(bl).__name__}")
                continue
            nominal, _, ok = bl.solve(p.start, p.end)
            fail = f" **{fails[label]} failed**" if fails[label] else ""
            cells.append(f"{1e3 * statistics.median(times[label]):.2f} ms{fail} ({abs(nominal - ref) / abs(ref):.0e})")
        yield f"| {name} | " + " | ".join(cells) + " |"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grids", action="store_true", help="rescan the smallest grids against the references")
    ap.add_argument("--compare-options", action="store_true", help="time the variants of FORMULATIONS")
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--moves", choices=("problem", "generic"), default="problem")
    ap.add_argument("--only", nargs="*", default=None)
    args = ap.parse_args(argv)
    names = args.only or list(PROBLEMS)
    if args.grids:
        print("| problem | reference (N = 256) | N (stored) | N (scan) | cost at N | rel. error |")
        print("|---|---:|---:|---:|---:|---:|")
        for name in names:
            p = PROBLEMS[name]
            ref = reference(name)
            target = p.analytic if p.analytic is not None else ref
            N, c = smallest_grid(name, target)
            extra = f" (analytic {p.analytic:.12f})" if p.analytic is not None else ""
            print(f"| {name} | {ref:.12f}{extra} | {p.grid} | {N} | {c:.10f} | {abs(c - target) / abs(target):.1e} |",
                  flush=True)
    if args.compare_options:
        print(f"CPU time, median of {args.runs} moved end points (--moves {args.moves}); in brackets the "
              "relative cost error at the nominal end points.\n")
        for line in compare_options(names, args.runs, args.moves):
            print(line, flush=True)


if __name__ == "__main__":
    main()
