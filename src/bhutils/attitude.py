"""Rotations, and the rigid body's reorientation solved on SO(3) itself (an independent check of §5.3).

The paper's rigid-body example (§5.3) works in type-I Euler angles (ψ, θ, φ),
R = R_z(ψ) R_y(θ) R_x(φ), and fixes the end point in the chart:
q(1) = (π, −π/4, π/5).  The chart is not the rotation group: the attitude
R₁ = R_z(π) R_y(−π/4) R_x(π/5) is also (−π, −π/4, π/5), and the two end points
are reached by different motions of different cost (the first turns the long
way round).  This module states the problem on SO(3) with no chart at all, so
that its minimum can be compared with the cheapest Euler-angle representative.

Rotation helpers (NumPy)
    :func:`euler_matrix` (type-I Euler angles → R), :func:`axis_angle`
    (R → rotation angle in [0, π] and unit axis, robust near π),
    :func:`quaternion_to_matrix` / :func:`matrix_to_quaternion` (unit
    quaternions q = (w, x, y, z), scalar first), :func:`quaternion_multiply`,
    :func:`quaternion_conjugate`, :func:`check_rotation`.

Direct solve (:func:`solve_attitude_direct`)
    States: the unit quaternion q of the body-to-space rotation and the body
    angular velocity ω; controls: the body torques M.  Dynamics
    q̇ = ½ q ⊗ (0, ω) and Euler's equations M = I ω̇ + ω × I ω (the paper's eq. 17);
    cost ½∫‖M‖² dt.  Legendre–Gauss collocation of degree 3 on N uniform
    intervals (the Gauss–Legendre Runge–Kutta method: it conserves the quadratic
    invariant ‖q‖² exactly at the interval ends, so no norm constraint is needed
    and the norm is *checked* instead).  The end condition is on the rotation
    only: the vector part of conj(q₁) ⊗ q(T) vanishes, which with ‖q(T)‖ = 1
    means q(T) = ±q₁, so both covers of R₁ are admissible and the solver can
    turn either way round.  A multistart over eigen-axis rotations the short and
    the long way round, and over such rotations perturbed about random axes,
    returns the cheapest converged start; the grid is then doubled (each solve
    seeded by the previous one) until the cost settles.

Examples
--------
The paper's end attitude is one rotation by α ≈ 2.9045 rad about a fixed axis:

>>> import numpy as np
>>> R1 = euler_matrix(np.pi, -np.pi / 4, np.pi / 5)
>>> alpha, axis = axis_angle(R1)
>>> round(alpha, 6), round(6 * alpha**2, 4), round(6 * (2 * np.pi - alpha)**2, 4)
(2.904527, 50.6176, 68.492)
>>> q1 = matrix_to_quaternion(R1)
>>> bool(np.allclose(quaternion_to_matrix(q1), R1) and np.allclose(quaternion_to_matrix(-q1), R1))
True
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence

import numpy as np
import sympy as sp

from .errors import BHError, ConvergenceError, ShapeError
from .validation import check_horizon
from .solution import Check, Solution, finalize

__all__ = [
    "euler_matrix",
    "euler_angles",
    "axis_angle",
    "axis_angle_matrix",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "quaternion_multiply",
    "quaternion_conjugate",
    "check_rotation",
    "solve_attitude_direct",
    "QUATERNION",
    "OMEGA",
]

#: The state symbols of :func:`solve_attitude_direct`: the quaternion (scalar first) and ω.
QUATERNION = sp.symbols("q_0:4", real=True)
OMEGA = sp.symbols("omega_x omega_y omega_z", real=True)
_TORQUES = ("M_x", "M_y", "M_z")


# ----------------------------------------------------------------------------- rotation helpers
def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def euler_matrix(psi: float, theta: float, phi: float) -> np.ndarray:
    """R = R_z(ψ) R_y(θ) R_x(φ): the body-to-space rotation of type-I Euler angles (paper §5.3).

    Its body angular velocity ω = (RᵀṘ)^∨ is Ψ(q) q̇ with the rows of
    :func:`bhutils.examples.rigid_body`'s Ψ.

    >>> c, s = np.cos(0.3), np.sin(0.3)
    >>> bool(np.allclose(euler_matrix(0.3, 0, 0), [[c, -s, 0], [s, c, 0], [0, 0, 1]]))
    True
    """
    return _rz(float(psi)) @ _ry(float(theta)) @ _rx(float(phi))


def euler_angles(R) -> tuple[float, float, float]:
    """Type-I Euler angles (ψ, θ, φ) of a rotation matrix, R = R_z(ψ) R_y(θ) R_x(φ), with θ ∈ [−π/2, π/2].

    The principal representative; the others are (ψ + π, π − θ, φ + π) and 2π shifts.
    """
    R = check_rotation(R)
    theta = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    psi = float(np.arctan2(R[1, 0], R[0, 0]))
    phi = float(np.arctan2(R[2, 1], R[2, 2]))
    return psi, theta, phi


def _hat(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def axis_angle_matrix(angle: float, axis) -> np.ndarray:
    """exp(angle · axis^): the rotation by ``angle`` about the unit vector ``axis`` (Rodrigues)."""
    n = np.asarray(axis, float)
    n = n / np.linalg.norm(n)
    K = _hat(n)
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def check_rotation(R, name: str = "R", tol: float = 1e-9) -> np.ndarray:
    """R as a float array; :class:`~bhutils.errors.BHError` unless it is a 3×3 rotation (RᵀR = I, det R = +1)."""
    try:
        A = np.asarray(R, dtype=float)
    except (TypeError, ValueError):
        raise ShapeError(f"{name} must be a 3×3 array of numbers; got {R!r}") from None
    if A.shape != (3, 3):
        raise ShapeError(f"{name} must be a 3×3 rotation matrix; got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise BHError(f"{name} has non-finite entries")
    orth = float(np.max(np.abs(A.T @ A - np.eye(3))))
    det = float(np.linalg.det(A))
    if orth > tol or abs(det - 1) > tol:
        hint = "it is a reflection (det = −1)" if det < 0 else f"|RᵀR − I| = {orth:.1e}"
        raise BHError(f"{name} is not a rotation matrix: {hint}. Build it with euler_matrix, "
                      "axis_angle_matrix or quaternion_to_matrix, or re-orthonormalise it.")
    return A


def axis_angle(R) -> tuple[float, np.ndarray]:
    """(α, n): R = exp(α n^) with α ∈ [0, π] and ‖n‖ = 1 (n = e_x for the identity).

    Near α = π the axis is not read from the skew part R − Rᵀ (which vanishes
    there) but from the symmetric part: R + I = 2 n nᵀ (1 − cos α) + … has n as
    its dominant column; the sign is fixed by the skew part where it is
    informative.  The angle comes from atan2(‖skew‖, trace part), accurate at
    both ends of [0, π].

    >>> a, n = axis_angle(axis_angle_matrix(np.pi - 1e-9, [0, 0.6, 0.8]))
    >>> round(a, 8), np.round(n, 8).tolist()
    (3.14159265, [0.0, 0.6, 0.8])
    """
    R = check_rotation(R)
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # sin α · n
    s, c = float(np.linalg.norm(w)), 0.5 * (float(np.trace(R)) - 1.0)
    alpha = math.atan2(s, c)
    if s < 1e-12 and c > 0:
        return 0.0, np.array([1.0, 0.0, 0.0])
    if c < 0:  # near π: n nᵀ = (R + Rᵀ − 2cI) / (2(1 − c)); take its largest column
        S = (0.5 * (R + R.T) - c * np.eye(3)) / (1.0 - c)
        k = int(np.argmax(np.diag(S)))
        n = S[:, k] / math.sqrt(S[k, k])
        if float(n @ w) < 0:
            n = -n
    else:
        n = w / s
    return alpha, n / np.linalg.norm(n)


def quaternion_multiply(p, q) -> np.ndarray:
    """The Hamilton product p ⊗ q of quaternions (w, x, y, z); the last axis holds the components."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    pw, pv = p[..., 0], p[..., 1:]
    qw, qv = q[..., 0], q[..., 1:]
    w = pw * qw - np.sum(pv * qv, axis=-1)
    v = pw[..., None] * qv + qw[..., None] * pv + np.cross(pv, qv)
    return np.concatenate([w[..., None], v], axis=-1)


def quaternion_conjugate(q) -> np.ndarray:
    """conj(w, x, y, z) = (w, −x, −y, −z), the inverse of a unit quaternion."""
    q = np.array(q, dtype=float)
    q[..., 1:] *= -1
    return q


def quaternion_to_matrix(q) -> np.ndarray:
    """The rotation of the unit quaternion q = (w, x, y, z) (normalised first; q and −q give the same R)."""
    q = np.asarray(q, float)
    if q.shape != (4,):
        raise ShapeError(f"a quaternion has 4 components (w, x, y, z); got shape {q.shape}")
    nq = float(np.linalg.norm(q))
    if not math.isfinite(nq) or nq == 0:
        raise BHError("the quaternion must be finite and nonzero")
    w, x, y, z = q / nq
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(R) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of a rotation matrix, with w ≥ 0 (Shepperd's method).

    Of the four candidate formulas the one with the largest of w², x², y², z²
    is used, so no component is found by dividing by a small number; this
    keeps rotations by angles near π accurate.
    """
    R = check_rotation(R)
    tr = float(np.trace(R))
    d = np.array([tr, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(d))
    if k == 0:
        w = 0.5 * math.sqrt(1 + tr)
        q = np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])
    else:
        i, j, m = k - 1, k % 3, (k + 1) % 3
        v = np.zeros(3)
        v[i] = 0.5 * math.sqrt(max(0.0, 1 + 2 * R[i, i] - tr))
        v[j] = (R[j, i] + R[i, j]) / (4 * v[i])
        v[m] = (R[m, i] + R[i, m]) / (4 * v[i])
        w = (R[m, j] - R[j, m]) / (4 * v[i])
        q = np.concatenate([[w], v])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


# ----------------------------------------------------------------------------- the collocation NLP
def _lg_matrices(d: int):
    """LG points τ on [0, 1]; C[r, j] = ℓ_r'(τ_j), D[r] = ℓ_r(1), B[j] = ∫ℓ_{j+1}, and the basis polynomials."""
    import casadi as ca

    tau = np.array(ca.collocation_points(d, "legendre"))
    nodes = np.concatenate([[0.0], tau])
    C, D, B, polys = np.zeros((d + 1, d)), np.zeros(d + 1), np.zeros(d), []
    for r in range(d + 1):
        p = np.poly1d([1.0])
        for j in range(d + 1):
            if j != r:
                p *= np.poly1d([1.0, -nodes[j]]) / (nodes[r] - nodes[j])
        polys.append(p)
        D[r] = p(1.0)
        C[r] = np.polyder(p)(tau)
        if r:
            B[r - 1] = np.polyint(p)(1.0)
    return tau, C, D, B, polys


@functools.lru_cache(maxsize=16)
def _nlp(inertia: tuple, T: float, N: int, d: int, tol: float, max_iter: int):
    """The NLP for one body, horizon and grid; the end quaternion q₁ is its parameter."""
    import casadi as ca

    tau, C, D, B, _ = _lg_matrices(d)
    h = T / N
    Iv = ca.DM(inertia)
    x, M = ca.SX.sym("x", 7), ca.SX.sym("M", 3)
    q, w = x[:4], x[4:]
    # q̇ = ½ q ⊗ (0, ω): body angular velocity
    qdot = 0.5 * ca.vertcat(-q[1] * w[0] - q[2] * w[1] - q[3] * w[2],
                            q[0] * w[0] + q[2] * w[2] - q[3] * w[1],
                            q[0] * w[1] + q[3] * w[0] - q[1] * w[2],
                            q[0] * w[2] + q[1] * w[1] - q[2] * w[0])
    wdot = (M - ca.cross(w, Iv * w)) / Iv  # Euler's equations, I diagonal
    f = ca.Function("f", [x, M], [ca.vertcat(qdot, wdot)])
    nx, nw = 7, 3
    stage = nx * (d + 1) + nw * d
    V = ca.SX.sym("V", N * stage + nx)
    P = ca.SX.sym("q1", 4)
    g, J = [], 0
    for k in range(N):
        o = k * stage
        X = [V[o + r * nx: o + (r + 1) * nx] for r in range(d + 1)]
        W = [V[o + nx * (d + 1) + j * nw: o + nx * (d + 1) + (j + 1) * nw] for j in range(d)]
        for j in range(d):
            g.append(h * f(X[j + 1], W[j]) - sum(C[r, j] * X[r] for r in range(d + 1)))
            J += h * B[j] * 0.5 * ca.sumsqr(W[j])
        g.append(V[(k + 1) * stage: (k + 1) * stage + nx] - sum(D[r] * X[r] for r in range(d + 1)))
    qT = V[N * stage: N * stage + 4]
    # vector part of conj(q1) ⊗ q(T): zero iff q(T) = ±q1 (given |q(T)| = 1)
    g.append(P[0] * qT[1:] - qT[0] * P[1:] - ca.cross(P[1:], qT[1:]))
    opts = {"print_time": False, "expand": True, "error_on_fail": False,
            "ipopt": {"print_level": 0, "sb": "yes", "tol": tol, "max_iter": max_iter}}
    solver = ca.nlpsol("attitude", "ipopt", {"x": V, "f": J, "g": ca.vertcat(*g), "p": P}, opts)
    return solver, stage


class _Grid:
    """Times, guesses and read-out of one collocation grid."""

    def __init__(self, inertia, T, N, d, tol, max_iter):
        self.inertia, self.T, self.N, self.d = np.asarray(inertia, float), T, N, d
        self.solver, self.stage = _nlp(tuple(map(float, inertia)), T, N, d, tol, max_iter)
        self.tau, _, _, _, self.polys = _lg_matrices(d)
        self.h = T / N
        tb = np.linspace(0.0, T, N + 1)
        self.t_b = tb
        # stage times: interval start then its LG points
        self.t_stage = (tb[:N, None] + self.h * np.concatenate([[0.0], self.tau])[None, :])
        self.n = self.solver.size1_in(0)

    def pack(self, X_stage, W, X_end):
        """Decision vector from states (N, d+1, 7), controls (N, d, 3), end state (7,)."""
        v = np.empty(self.n)
        for k in range(self.N):
            o = k * self.stage
            v[o: o + 7 * (self.d + 1)] = X_stage[k].ravel()
            v[o + 7 * (self.d + 1): o + self.stage] = W[k].ravel()
        v[self.N * self.stage:] = X_end
        return v

    def unpack(self, v):
        v = np.asarray(v, float).ravel()
        N, d, s = self.N, self.d, self.stage
        X = np.stack([v[k * s: k * s + 7 * (d + 1)].reshape(d + 1, 7) for k in range(N)])
        W = np.stack([v[k * s + 7 * (d + 1): (k + 1) * s].reshape(d, 3) for k in range(N)])
        return X, W, v[N * s:]

    def guess_from_path(self, qfun):
        """Decision vector from a quaternion path q(t): ω = 2 vec(conj q ⊗ q̇), M = Iω̇ + ω × Iω."""
        eps = 1e-5 * self.T

        def omega(t):
            qp, qm = qfun(t + eps), qfun(t - eps)
            qd = (qp - qm) / (2 * eps)
            return 2 * quaternion_multiply(quaternion_conjugate(qfun(t)), qd)[..., 1:]

        t = self.t_stage
        Q = qfun(t)
        Wm = omega(t)
        tc = t[:, 1:]
        wd = (omega(tc + eps) - omega(tc - eps)) / (2 * eps)
        wc = omega(tc)
        M = self.inertia * wd + np.cross(wc, self.inertia * wc)
        Xs = np.concatenate([Q, Wm], axis=-1)
        return self.pack(Xs, M, np.concatenate([qfun(np.array(self.T)), omega(np.array(self.T))]))

    def guess_from(self, other: "_Grid", v):
        """Decision vector on this grid from a solution ``v`` on another grid (its collocation polynomials)."""
        xfun = other.state_function(v)
        wfun = other.control_function(v)
        t = self.t_stage
        Xs = xfun(t.ravel()).T.reshape(self.N, self.d + 1, 7)
        W = wfun(t[:, 1:].ravel()).T.reshape(self.N, self.d, 3)
        return self.pack(Xs, W, xfun(np.array([self.T]))[:, 0])

    def _interval(self, t):
        t = np.atleast_1d(np.asarray(t, float))
        k = np.clip(np.floor(t / self.h).astype(int), 0, self.N - 1)
        return t, k, (t - k * self.h) / self.h

    def state_function(self, v):
        X, _, Xend = self.unpack(v)

        def xfun(t):
            t, k, s = self._interval(t)
            L = np.stack([p(s) for p in self.polys])  # (d+1, len t)
            out = np.einsum("rk,krn->nk", L, X[k])
            at_end = np.isclose(t, self.T, rtol=0, atol=1e-14)
            out[:, at_end] = Xend[:, None]
            return out

        return xfun

    def control_function(self, v):
        _, W, _ = self.unpack(v)
        tau = self.tau
        polys = []
        for j in range(self.d):  # Lagrange basis through the d LG points (degree d − 1)
            p = np.poly1d([1.0])
            for m in range(self.d):
                if m != j:
                    p *= np.poly1d([1.0, -tau[m]]) / (tau[j] - tau[m])
            polys.append(p)

        def wfun(t):
            t, k, s = self._interval(t)
            L = np.stack([p(s) for p in polys])
            return np.einsum("jk,kjn->nk", L, W[k])

        return wfun

    def solve(self, v0, x0, w1, q1):
        lbx, ubx = np.full(self.n, -np.inf), np.full(self.n, np.inf)
        lbx[:7] = ubx[:7] = x0
        e = self.N * self.stage
        lbx[e + 4: e + 7] = ubx[e + 4: e + 7] = w1
        v0 = np.clip(v0, lbx, ubx)
        res = self.solver(x0=v0, p=q1, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        st = self.solver.stats()
        return np.asarray(res["x"]).ravel(), float(res["f"]), bool(st["success"]), st

    def mesh(self, v):
        """(t, x) on the interval ends and LG points, and the controls there."""
        X, W, Xend = self.unpack(v)
        t = np.concatenate([self.t_stage.ravel(), [self.T]])
        x = np.concatenate([X.reshape(-1, 7), Xend[None, :]]).T
        return t, x, self.control_function(v)(t)


# ----------------------------------------------------------------------------- the solve
def _check_vector(v, name):
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ShapeError(f"{name} must be 3 numbers; got {v!r}") from None
    if a.shape != (3,):
        raise ShapeError(f"{name} must have 3 components; got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise BHError(f"{name} must be finite; got {a}")
    return a


def _check_inertia(inertia):
    try:
        a = np.asarray(inertia, dtype=float)
    except (TypeError, ValueError):
        raise ShapeError(f"inertia must be the 3 principal moments (I_xx, I_yy, I_zz); got {inertia!r}") from None
    if a.shape != (3,):
        raise ShapeError(f"inertia must be the 3 principal moments (I_xx, I_yy, I_zz); got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise BHError(f"the principal moments of inertia must be positive and finite; got {a.tolist()}")
    return a


def _eigen_path(q0, alpha, n, T, bump=None):
    """q(t) = q₀ ⊗ exp(½ θ(t) n) ⊗ exp(½ b sin(πs) m): an eigen-axis turn by α, optionally bent about m."""
    n = np.asarray(n, float)

    def qfun(t):
        s = np.clip(np.asarray(t, float) / T, 0.0, 1.0)
        th = alpha * (3 * s**2 - 2 * s**3)
        e = np.concatenate([np.cos(th / 2)[..., None], np.sin(th / 2)[..., None] * n], axis=-1)
        q = quaternion_multiply(q0, e)
        if bump is not None:
            b, m = bump
            ph = b * np.sin(np.pi * s)
            q = quaternion_multiply(q, np.concatenate([np.cos(ph / 2)[..., None], np.sin(ph / 2)[..., None] * m],
                                                      axis=-1))
        return q

    return qfun


def _distinct(costs, rel: float = 1e-6) -> list:
    """The distinct local minima among the start costs, cheapest first: {cost, start, solution=None}."""
    out = []
    for i, c in sorted((ic for ic in enumerate(costs) if np.isfinite(ic[1])), key=lambda ic: ic[1]):
        if not out or abs(c - out[-1]["cost"]) > rel * abs(c):
            out.append({"cost": float(c), "start": i, "solution": None})
    return out


def solve_attitude_direct(inertia, T, R0, R1, omega0=(0.0, 0.0, 0.0), omega1=(0.0, 0.0, 0.0), *,
                          intervals: int = 8, max_intervals: int = 256, starts: int = 6, seed: int = 0,
                          tol: float = 1e-10, rel_tol: float = 1e-8, residual_tol: float = 1e-8,
                          max_iter: int = 1000, degree: int = 3) -> Solution:
    """Minimise ½∫₀ᵀ‖M‖² dt for a free rigid body from (R₀, ω₀) to (R₁, ω₁), on SO(3) (paper §5.3, eq. 17).

    Parameters
    ----------
    inertia : 3 numbers
        Principal moments (I_xx, I_yy, I_zz) > 0; body axes are principal axes.
    T : float
        Horizon, > 0.
    R0, R1 : 3×3 rotation matrices
        Start and end attitudes (body to space).  Only the rotation R₁ is
        imposed: both quaternions ±q₁ of it are admissible end points.
    omega0, omega1 : 3 numbers
        Body angular velocities at the ends (default at rest).
    intervals : int
        The grid N of the multistart; it is then doubled until the cost settles.
    max_intervals : int
        The largest grid tried.
    starts : int
        Initial guesses: 1 is the eigen-axis rotation the short way (angle α of
        R₀ᵀR₁), 2 the long way (α − 2π), further ones these turns bent about
        seeded random axes by up to 1.5 rad.
    seed : int
        Seed of the random axes and bends.
    tol : float
        IPOPT's tolerance.
    rel_tol : float
        The grid is doubled until two successive costs agree to this relative tolerance.
    residual_tol : float
        Largest accepted end-rotation residual ‖vec(conj q₁ ⊗ q(T))‖ and
        quaternion-norm residual max_k ‖ ‖q(t_k)‖ − 1 ‖ at the interval ends.

    Returns
    -------
    bhutils.solution.Solution
        States :data:`QUATERNION` (q₀..q₃) and :data:`OMEGA` on the mesh (interval
        ends and LG points), ``sol(t)`` the collocation polynomials, controls
        ``M_x, M_y, M_z``, the cost, and ``info``: ``method`` ("attitude-direct"),
        ``intervals`` (the final grid), ``degree``, ``start_costs`` (each start's
        cost on the first grid, NaN where it failed), ``best_start`` (the first
        start reaching the cheapest minimum), ``costs`` (one per grid),
        ``end_residual``, ``norm_residual``, ``rotation_angle`` (the angle α of
        R₀ᵀR₁), ``end_cover`` (+1 if q(T) = q₁, −1 if q(T) = −q₁), ``iterations``
        and ``time``; ``extremals`` the distinct minima the starts reached,
        cheapest first.  ``converged`` is True: otherwise
        :class:`~bhutils.errors.ConvergenceError` is raised.

    Raises
    ------
    BHError
        Bad input: R₀ or R₁ not a rotation, a moment of inertia ≤ 0, T ≤ 0, …
    ConvergenceError
        No start converged, the cost did not settle by ``max_intervals``, or a
        residual exceeds ``residual_tol``; carries the best attempt.

    Examples
    --------
    The sphere turning the short way round costs 6α²/T³:

    >>> R1 = euler_matrix(np.pi, -np.pi / 4, np.pi / 5)
    >>> sol = solve_attitude_direct((1, 1, 1), 1.0, np.eye(3), R1, starts=2)
    >>> alpha = axis_angle(R1)[0]
    >>> bool(abs(sol.cost - 6 * alpha**2) < 1e-6 * sol.cost), sol.converged
    (True, True)
    """
    t_begin = time.perf_counter()
    Iv = _check_inertia(inertia)
    T = check_horizon(T)
    R0, R1 = check_rotation(R0, "R0"), check_rotation(R1, "R1")
    w0, w1 = _check_vector(omega0, "omega0"), _check_vector(omega1, "omega1")
    for name, val, lo in (("intervals", intervals, 1), ("max_intervals", max_intervals, 1), ("starts", starts, 1),
                          ("degree", degree, 1), ("max_iter", max_iter, 1)):
        if isinstance(val, bool) or int(val) != val or val < lo:
            raise BHError(f"{name} must be a positive integer; got {val!r}")
    if max_intervals < intervals:
        raise BHError(f"max_intervals ({max_intervals}) must be ≥ intervals ({intervals})")
    for name, val in (("tol", tol), ("rel_tol", rel_tol), ("residual_tol", residual_tol)):
        if not (np.isfinite(val) and val > 0):
            raise BHError(f"{name} must be positive and finite; got {val}")

    q0, q1 = matrix_to_quaternion(R0), matrix_to_quaternion(R1)
    alpha, n = axis_angle(R0.T @ R1)  # R1 = R0 exp(α n^): n in the body frame of R0
    rng = np.random.default_rng(seed)
    paths = [_eigen_path(q0, alpha, n, T), _eigen_path(q0, alpha - 2 * np.pi, n, T)]
    while len(paths) < starts:
        m = rng.standard_normal(3)
        m /= np.linalg.norm(m)
        turn = alpha if len(paths) % 2 == 0 else alpha - 2 * np.pi
        paths.append(_eigen_path(q0, turn, n, T, bump=(rng.uniform(-1.5, 1.5), m)))
    paths = paths[:starts]

    x0 = np.concatenate([q0, w0])
    grid = _Grid(Iv, T, int(intervals), int(degree), float(tol), int(max_iter))
    start_costs, results, iterations = [], [], 0
    for qfun in paths:
        v, cost, ok, st = grid.solve(grid.guess_from_path(qfun), x0, w1, q1)
        iterations += int(st.get("iter_count", 0))
        start_costs.append(cost if ok else float("nan"))
        if ok:
            results.append((cost, v))
    if not results:
        raise ConvergenceError(
            f"no start of the SO(3) collocation converged on N = {intervals} (IPOPT: {st.get('return_status')}); "
            "try more starts, a finer grid (intervals=…) or a larger max_iter")
    cheapest = np.nanmin(start_costs)
    best = next(i for i, c in enumerate(start_costs) if c <= cheapest + 1e-9 * abs(cheapest))  # first to reach it
    cost, v = min(results, key=lambda r: r[0])
    costs = [cost]
    settled, failed = False, ""
    while 2 * grid.N <= max_intervals:
        finer = _Grid(Iv, T, 2 * grid.N, int(degree), float(tol), int(max_iter))
        v_new, c_new, ok, st = finer.solve(finer.guess_from(grid, v), x0, w1, q1)
        iterations += int(st.get("iter_count", 0))
        if not ok:
            failed = (f"IPOPT failed on the refined grid N = {finer.N} ({st.get('return_status')}); "
                      "try a larger max_iter or a looser tol")
            break
        grid, v = finer, v_new
        costs.append(c_new)
        if abs(c_new - cost) <= rel_tol * abs(c_new):
            cost, settled = c_new, True
            break
        cost = c_new

    t, x, W = grid.mesh(v)
    X, _, Xend = grid.unpack(v)
    ends = np.concatenate([X[:, 0, :4], Xend[None, :4]])
    norm_res = float(np.max(np.abs(np.linalg.norm(ends, axis=1) - 1)))
    qT = Xend[:4]
    end_res = float(np.linalg.norm(quaternion_multiply(quaternion_conjugate(q1), qT)[1:]))
    change = abs(costs[-1] - costs[-2]) / abs(costs[-1]) if len(costs) > 1 else float("inf")
    checks = [Check("end-rotation residual", end_res, residual_tol, 2, "tighten tol"),
              Check("quaternion norm residual", norm_res, residual_tol, 3, "refine the grid"),
              Check("the cost has not settled (relative change at the last grid doubling)", change if not failed else 0.0,
                    rel_tol, 3, f"raise max_intervals or loosen rel_tol (costs {costs})")]
    states = tuple(QUATERNION) + tuple(OMEGA)
    sol = Solution(
        t=t, x=x, states=states, sol=grid.state_function(v), controls=dict(zip(_TORQUES, W)),
        attempt_cost=float(cost),
        info={"method": "attitude-direct", "intervals": grid.N, "degree": int(degree), "start_costs": start_costs,
              "best_start": best, "costs": costs, "end_residual": end_res, "norm_residual": norm_res,
              "rotation_angle": float(alpha), "iterations": iterations, "end_cover": int(np.sign(qT @ q1)),
              "time": time.perf_counter() - t_begin},
        extremals=_distinct(start_costs),
        T=T, start=dict(zip(states, map(float, x0))), end=dict(zip(OMEGA, map(float, w1))), tol=float(tol),
        solver_success=not failed,
    )
    sol.verification = {"method": "end rotation and quaternion norm residuals; cost settled under grid doubling"}
    sol.boundary_residuals = {s: {"start": float(x[i, 0] - x0[i])} for i, s in enumerate(states)}
    for i, s in enumerate(OMEGA):
        sol.boundary_residuals[s]["end"] = float(x[4 + i, -1] - w1[i])
    finalize(sol, checks, solver_message=failed)
    reasons = [] if sol.converged else [sol.reason]
    if reasons:
        raise ConvergenceError("solve_attitude_direct: " + sol.reason, solution=sol)
    return sol
