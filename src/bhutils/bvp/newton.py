"""Stage 2 — Newton's method on the multiple-shooting equations.

The unknowns are the states V (n × M) at the M segment nodes t_j = jT/M.  The
equations are the fixed start values (and the system's start conditions
g(x(0)) = 0), the continuity of the segments x_j(t_{j+1}) = V_{j+1}, and the
fixed end values::

    r(V) = [V_S,0 − s;  g(V_0);  x_0(t_1) − V_1; …; x_{M−2}(t_{M−1}) − V_{M−1};  x_{M−1}(T)_E − e].

Each linear system is condensed onto the free initial values
(:class:`Condensed`): δV_{j+1} = G_j δV_j + c_j makes every δV_j affine in
z (the free part of δV_0), and the end conditions leave a square |E| × |E|
system H z = −g.  H is solved by a truncated SVD after scaling its columns to
unit length: along a family of extremals (the rotations of the Heisenberg
circles) H is singular and the step must not run along the family, and the
multipliers of high-order systems (the chained form) enter the end states
with sensitivities many orders of magnitude apart, which column scaling
equilibrates.  When the products of the G_j grow past 10⁸ the condensed
system loses accuracy and the full block system is solved instead.

:func:`newton` adds a backtracking line search on ‖r‖², a Levenberg–Marquardt
fallback, a stall test, a blow-up test (:data:`BLOWUP`), and chord steps that
reuse a factorisation from an earlier mesh (after a refinement the solution
moves only by the change of the discretisation error).  It returns a :class:`NewtonResult`; failures carry a
reason, never an exception.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["NewtonResult", "Condensed", "newton", "residual", "assemble_jacobian", "step"]

#: Growth of the condensed products beyond which the full block system is solved.
CONDENSE_LIMIT = 1e8
#: Relative singular-value cut of the truncated-SVD step.
RCOND = 1e-12
#: A residual this many times the nodes' size (1 + max abs V) means that the segments' integration blew up:
#: Newton stops (see :func:`newton`).
BLOWUP = 1e12


@dataclass
class NewtonResult:
    """What one Newton run returns.

    ``reason`` is "" on convergence (the scaled max-norm residual of
    :func:`residual_scale` ≤ tol), else why it stopped; ``residual`` is the
    plain max-norm.
    ``singular`` marks a start at which the Newton equation has no solution
    (the residual lies outside the range of the Jacobian).  ``factor`` is the
    last factorisation (a :class:`Condensed`), for chord steps and for the
    verification's conditioning check.
    """

    V: np.ndarray
    iterations: int = 0
    nfev: int = 0
    residual: float = np.inf
    reason: str = ""
    singular: bool = False
    factor: "Condensed | None" = None
    history: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.reason


def residual(V, xe, S, s_val, E, e_val, g0=None):
    """[fixed start states − values; start conditions g(x(0)); continuity; fixed end states − values]."""
    r_start = V[S, 0] - s_val
    r_cont = (xe[:, :-1] - V[:, 1:]).ravel(order="F")
    r_end = xe[E, -1] - e_val
    if g0 is None:
        return np.concatenate([r_start, r_cont, r_end])
    return np.concatenate([r_start, np.ravel(g0), r_cont, r_end])


def residual_scale(V, S, s_val, E, e_val, n_g=0):
    """The scale of each row of :func:`residual`: 1 + the magnitude of the value it matches.

    Convergence is ``max |r_i| / scale_i ≤ tol``, the relative-plus-absolute measure that
    the integration-error estimate and the verification use.  An absolute test would ask
    states of size 10³ (the jerks and costates of a long arm) for 10⁻¹² relative accuracy,
    below the round-off of their mass-matrix solves, and Newton would stagnate at 10⁻⁹.
    """
    return np.concatenate([1.0 + np.abs(s_val), np.ones(n_g), (1.0 + np.abs(V[:, 1:])).ravel(order="F"),
                           1.0 + np.abs(e_val)])


def start_rows(n, S, D0=None):
    """The Jacobian rows of the start conditions: unit rows for the fixed states, then ∂g/∂x(0)."""
    R = np.zeros((len(S), n))
    R[np.arange(len(S)), S] = 1.0
    return R if D0 is None else np.vstack([R, D0])


def assemble_jacobian(Jseg, n, M, S, E, D0=None):
    """The full (sparse-structured, stored dense) Jacobian of :func:`residual`."""
    R0 = start_rows(n, S, D0)
    nS, nE = R0.shape[0], len(E)
    rows = nS + n * (M - 1) + nE
    J = np.zeros((rows, n * M))
    J[:nS, :n] = R0
    for j in range(M - 1):
        r0 = nS + j * n
        J[r0 : r0 + n, j * n : (j + 1) * n] = Jseg[:, j * n : (j + 1) * n]
        J[r0 : r0 + n, (j + 1) * n : (j + 2) * n] -= np.eye(n)
    J[rows - nE :, (M - 1) * n :] = Jseg[E, (M - 1) * n :]
    return J


def sparse_jacobian(Jseg, n, M, S, E, D0=None):
    """:func:`assemble_jacobian` as a ``scipy.sparse`` CSC matrix (block bidiagonal, (n·M)² · 2/M nonzeros)."""
    import scipy.sparse as sps

    R0 = start_rows(n, S, D0)
    nS, nE = R0.shape[0], len(E)
    rows = nS + n * (M - 1) + nE
    # The blocks as coordinates: R0, then G_j and −I for each continuity block, then G_{M−1}[E].
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    r_parts, c_parts, v_parts = [np.repeat(np.arange(nS), n)], [np.tile(np.arange(n), nS)], [R0.ravel()]
    for j in range(M - 1):
        r0 = nS + j * n
        r_parts += [(r0 + ii).ravel(), r0 + np.arange(n)]
        c_parts += [(j * n + jj).ravel(), (j + 1) * n + np.arange(n)]
        v_parts += [Jseg[:, j * n:(j + 1) * n].ravel(), -np.ones(n)]
    ei, ej = np.meshgrid(np.arange(nE), np.arange(n), indexing="ij")
    r_parts.append((rows - nE + ei).ravel())
    c_parts.append(((M - 1) * n + ej).ravel())
    v_parts.append(Jseg[E, (M - 1) * n:].ravel())
    return sps.csc_matrix((np.concatenate(v_parts), (np.concatenate(r_parts), np.concatenate(c_parts))),
                          shape=(rows, n * M))


def _full_step(J, r, V, Js=None):
    """LU if J is safely invertible, else a rank-revealing least-squares step: (δ, rank, unexplained).

    ``Js``, the same matrix in sparse form, is factorised by a sparse LU (SuperLU): the block
    bidiagonal system of M segments costs O(M n³) instead of the dense O(M³ n³).  The
    acceptance test is the same for either LU; a rejected step falls back to the dense
    rank-revealing least squares.  ``J`` may be a callable that builds the dense matrix: it is
    then called only for that fallback (or when there is no ``Js``).
    """
    from scipy.linalg import lstsq

    rn = float(np.linalg.norm(r))
    try:
        with np.errstate(all="ignore"):
            if Js is not None:
                import scipy.sparse.linalg as spl

                delta = spl.splu(Js).solve(-r)
                Jd = Js
            else:
                J = J() if callable(J) else J
                delta = np.linalg.solve(J, -r)
                Jd = J
        if np.all(np.isfinite(delta)):
            lin = float(np.linalg.norm(Jd @ delta + r))
            if lin <= 1e-10 * rn and np.max(np.abs(delta)) <= 1e6 * (1.0 + np.max(np.abs(V))):
                return delta, Jd.shape[1], lin / rn
    except (np.linalg.LinAlgError, RuntimeError):  # RuntimeError: SuperLU's "factor is exactly singular"
        pass
    J = J() if callable(J) else J
    delta, _, rank, _ = lstsq(J, -r, cond=RCOND, lapack_driver="gelsy", check_finite=False)
    return delta, rank, float(np.linalg.norm(J @ delta + r)) / rn


class Condensed:
    """The Newton system of multiple shooting, condensed onto the free initial values.

    ``ok`` is False when condensing is numerically unsafe (the caller then
    solves the full system).  ``H`` is the condensed matrix, ``singular_values``
    those of its column-scaled form and ``rank`` the number kept by the
    truncated SVD; :meth:`kernel` spans the directions it dropped.
    """

    def __init__(self, Jseg, n, M, S, E, D0=None):
        self.n, self.M, self.S, self.E = n, M, S, E
        # Contiguous blocks: products with strided views of Jseg miss BLAS's fast path (20× slower at n = 130).
        G = np.ascontiguousarray(Jseg.reshape(n, M, n).transpose(1, 0, 2))
        if D0 is None:
            mask = np.ones(n, dtype=bool)
            mask[S] = False
            free = np.flatnonzero(mask)
            self.nF, self.n0, self._P0 = len(free), len(S), None
            A = np.zeros((M, n, len(free)))
            A[0][free, np.arange(len(free))] = 1.0
        else:
            # General start conditions: δV_0 = N z + b_0 with N spanning the null space of their rows.
            R0 = start_rows(n, S, D0)
            _, s0, W0 = np.linalg.svd(R0)
            r0 = int(np.count_nonzero(s0 > 1e-12 * s0[0])) if s0.size else 0
            N = W0[r0:].T
            self.nF, self.n0 = N.shape[1], R0.shape[0]
            self._P0 = np.linalg.pinv(R0, rcond=1e-12)
            A = np.zeros((M, n, self.nF))
            A[0] = N
        for j in range(M - 1):
            A[j + 1] = G[j] @ A[j]
        self.G, self.A = G, A
        growth = float(np.max(np.abs(A[-1]))) if A.size else 0.0
        self.growth = growth
        self.ok = bool(np.isfinite(growth) and growth <= CONDENSE_LIMIT)
        self.rank = 0
        self.singular_values = np.zeros(0)
        if not self.ok:
            return
        self.GE = G[M - 1][E]
        H = self.GE @ A[M - 1]
        norms = np.linalg.norm(H, axis=0)
        scale = np.where(norms > 0, 1.0 / np.where(norms > 0, norms, 1.0), 1.0)
        try:
            U, sv, Wt = np.linalg.svd(H * scale[None, :])
        except np.linalg.LinAlgError:
            self.ok = False
            return
        keep = sv > RCOND * sv[0] if sv.size and sv[0] > 0 else np.zeros(sv.shape, bool)
        self.H, self.rank, self.singular_values, self._scale = H, int(np.count_nonzero(keep)), sv, scale
        self._U, self._sv, self._Wt = U[:, keep], sv[keep], Wt[keep]
        self._Wnull = Wt[~keep]

    @property
    def condition(self) -> float:
        """Condition number of the column-scaled condensed matrix (inf if singular)."""
        sv = self.singular_values
        if not sv.size:
            return 1.0
        return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")

    def kernel(self, tol: float = 1e-8) -> np.ndarray:
        """Directions of δV (n·M rows, column-major by node) in which the end conditions do not change.

        The null space of H to relative tolerance ``tol``, mapped to all nodes
        (δV_j = A_j z).  Empty (n·M × 0) if H has full rank.
        """
        sv = self.singular_values
        if not sv.size:
            return np.zeros((self.n * self.M, 0))
        drop = sv <= tol * sv[0]
        _, _, Wt = np.linalg.svd(self.H * self._scale[None, :])
        Z = (Wt[drop] * self._scale[None, :]).T  # back to unscaled z
        D = np.einsum("jnf,fk->jnk", self.A, Z)  # (M, n, k)
        return D.reshape(self.M * self.n, -1, order="C") if Z.size else np.zeros((self.n * self.M, 0))

    def correction(self, r, rcond: float = 1e-8) -> np.ndarray:
        """The Newton correction for r in the well-determined directions only (singular values > rcond·max).

        Used by the verification: directions below ``rcond`` are a (near-)kernel,
        judged separately (see :meth:`kernel`), not amplified noise.
        """
        n, M = self.n, self.M
        b, g = self._particular(r)
        sv = self.singular_values
        keep = sv > rcond * sv[0] if sv.size and sv[0] > 0 else np.zeros(sv.shape, bool)
        U, _, Wt = np.linalg.svd(self.H * self._scale[None, :])
        zs = -Wt[keep].T @ ((U[:, keep].T @ g) / sv[keep])
        D = np.einsum("jnf,f->jn", self.A, self._scale * zs) + b
        return D.ravel()

    def _particular(self, r):
        """(b, g): the particular solution of the continuity equations and the end residual it leaves."""
        n, M, S, E = self.n, self.M, self.S, self.E
        nS = self.n0
        rc = r[nS : nS + n * (M - 1)].reshape(M - 1, n)
        b = np.zeros((M, n))
        if self._P0 is None:
            b[0][S] = -r[:nS]
        else:
            b[0] = -self._P0 @ r[:nS]
        G = self.G
        for j in range(M - 1):
            b[j + 1] = G[j] @ b[j] + rc[j]
        g = r[len(r) - len(E):] + self.GE @ b[M - 1]
        return b, g

    def step(self, r, V):
        """(δ, rank of the full Jacobian, unexplained fraction ‖J δ + r‖ / ‖r‖) for the residual r."""
        n, M = self.n, self.M
        b, g = self._particular(r)
        zs = -self._Wt.T @ ((self._U.T @ g) / self._sv)
        z = self._scale * zs
        D = np.einsum("jnf,f->jn", self.A, z) + b  # (M, n)
        rn = float(np.linalg.norm(r))
        unexplained = float(np.linalg.norm(self.H @ z + g)) / rn if rn > 0 else 0.0
        return D.ravel(), n * M - (self.nF - self.rank), unexplained


def step(Jseg, r, V, n, M, S, E, D0=None):
    """Newton step (δ, rank, unexplained, condensed factorisation or None).

    Condensed if that is stable, else the full block system: sparse, and dense only for the
    rank-revealing fallback (a dense 3072² Jacobian of the 6-link arm took 22 ms to assemble, a
    sparse LU step fewer).
    """
    factor = Condensed(Jseg, n, M, S, E, D0)
    if factor.ok:
        return (*factor.step(r, V), factor)
    rows = len(S) + (0 if D0 is None else np.shape(D0)[0]) + n * (M - 1) + len(E)
    Js = sparse_jacobian(Jseg, n, M, S, E, D0) if rows == n * M else None
    return (*_full_step(lambda: assemble_jacobian(Jseg, n, M, S, E, D0), r, V, Js), None)


def _lm_solver(Js):
    """``lam ↦ δ`` solving (JᵀJ + λ diag(JᵀJ)) δ = −g for the sparse shooting Jacobian Js (g = Jsᵀ r).

    JᵀJ of the block-bidiagonal shooting Jacobian is block tridiagonal: a sparse LU costs O(M n³)
    where the dense normal equations cost O(M³ n³) (seconds per trial λ at 128 segments of 24 states).
    """
    import scipy.sparse as sps
    import scipy.sparse.linalg as spl

    JtJ = (Js.T @ Js).tocsc()
    d = np.maximum(JtJ.diagonal(), 1e-12)

    def solve(lam, g):
        try:
            out = spl.splu((JtJ + sps.diags(lam * d)).tocsc()).solve(-g)
        except RuntimeError as exc:  # SuperLU: "factor is exactly singular"
            raise np.linalg.LinAlgError(str(exc)) from None
        return out

    return solve


def _chord(V, factor, evaluate, norm, tol, polish, r=None):
    """Steps with a factorisation made earlier, as long as each cuts the residual 4-fold.

    Returns (V, residual max-norm or None if it has not converged, evaluations).
    ``r`` is the residual at V if known; ``norm(r, V)`` is the scaled max-norm that the
    convergence test uses (progress is measured on the plain one).
    """
    nfev = 0
    if r is None:
        r = evaluate(V)
        nfev = 1
    polished = False
    for _ in range(6):
        if not np.all(np.isfinite(r)):
            return V, None, nfev
        rn, done = float(np.max(np.abs(r))), norm(r, V)
        if done <= tol and (polished or not polish or done <= 1e-3 * tol):
            return V, rn, nfev
        Vt = V + factor.step(r, V)[0].reshape(factor.n, factor.M, order="F")
        rt = evaluate(Vt)
        nfev += 1
        ok = np.all(np.isfinite(rt)) and float(np.max(np.abs(rt))) <= 0.25 * rn
        if done <= tol:
            return (Vt, float(np.max(np.abs(rt))), nfev) if ok else (V, rn, nfev)
        if not ok:
            return V, None, nfev
        V, r = Vt, rt
    return V, None, nfev


def newton(tp, M: int, K: int, V, *, tol: float, max_iter: int, check_singular: bool = False,
           polish: bool = True, factor=None, e_val=None, first=None) -> NewtonResult:
    """Newton's method for the shooting equations of ``tp`` (a :class:`~.model.TwoPoint`) on M × K steps.

    ``factor`` is an earlier factorisation to try chord steps with first;
    ``e_val`` replaces the end values (endpoint continuation);
    ``first`` = (nodes, end states, transition matrices) already computed on this mesh
    (:func:`~.globalise.first_mesh`), used if the first linearisation is at those very nodes.
    """
    cp = tp.cp
    kern = cp.model.kernels(M)
    n = cp.n
    h = tp.T / (M * K)
    gfun = cp.model.start_conditions
    S, s_val, E = tp.S, tp.s_val, tp.E
    e_val = tp.e_val if e_val is None else e_val

    def evaluate(Vt):
        xe, _, _ = kern.propagate(Vt, cp.p, h, K)
        g0 = None if gfun is None else np.asarray(gfun(Vt[:, 0], cp.p)[0]).ravel()
        return residual(Vt, xe, S, s_val, E, e_val, g0)

    known = [first]

    def linearise(Vt):
        if known[0] is not None and np.array_equal(known[0][0], Vt):
            _, xe, Jseg = known[0]
        else:
            xe, _, Jseg = kern.propagate(Vt, cp.p, h, K, jac=True)
        known[0] = None
        if gfun is None:
            return xe, Jseg, None, None
        g0, D0 = gfun(Vt[:, 0], cp.p)
        return xe, Jseg, np.asarray(g0).ravel(), np.asarray(D0)

    n_g = 0 if gfun is None else int(gfun.size1_out(0))

    def norm(r, Vt):
        return float(np.max(np.abs(r) / residual_scale(Vt, S, s_val, E, e_val, n_g)))

    with np.errstate(over="ignore", invalid="ignore"):
        return _newton_loop(V, S, s_val, E, e_val, tol, max_iter, check_singular, polish, n, M,
                            linearise, evaluate, norm, factor)


def _newton_loop(V, S, s_val, E, e_val, tol, max_iter, check_singular, polish, n, M, linearise, evaluate, norm,
                 factor0):
    out = NewtonResult(V=V)
    if factor0 is not None:
        V, rn, nfev = _chord(V, factor0, evaluate, norm, tol, polish)
        out.nfev += nfev
        if rn is not None:
            out.V, out.residual, out.factor = V, rn, factor0
            return out
    history = out.history
    for it in range(max_iter + 1):
        xe, Jseg, g0, D0 = linearise(V)
        out.nfev += 1
        r = residual(V, xe, S, s_val, E, e_val, g0)
        out.iterations = it
        if not np.all(np.isfinite(r)) or not np.all(np.isfinite(Jseg)):
            out.V, out.residual = V, np.inf
            out.reason = "the integration overflowed (non-finite states)"
            return out
        rn, scaled = float(np.max(np.abs(r))), norm(r, V)
        out.V, out.residual = V, rn
        if rn > BLOWUP * (1.0 + float(np.max(np.abs(V)))):
            # The linearisation of a blown-up flow carries no information (its Jacobian spans 40 orders of
            # magnitude), and its steps cost a dense least-squares solve each: a rigid sphere's Euler–Poisson
            # form spent 40 of 48 s in such runs (residuals 1e15–1e251 at the start, none converged).
            out.reason = (f"the integration of the segments blew up (residual {rn:.3g} for nodes of size "
                          f"{float(np.max(np.abs(V))):.3g}): the seed is far from any extremal")
            return out
        if scaled <= tol:
            delta, _, _, factor = step(Jseg, r, V, n, M, S, E, D0)
            out.factor = factor
            if polish and scaled > 1e-3 * tol and it < max_iter:
                # One more Newton step: quadratic convergence takes the residual to round-off.
                Vt = V + delta.reshape(n, M, order="F")
                rt = evaluate(Vt)
                out.nfev += 1
                if np.all(np.isfinite(rt)) and np.max(np.abs(rt)) < rn:
                    out.V, out.residual, out.iterations = Vt, float(np.max(np.abs(rt))), it + 1
            return out
        if it == max_iter:
            out.reason = f"no convergence in {max_iter} Newton iterations (residual {rn:.3g})"
            return out
        history.append(rn)
        if len(history) > 6 and rn > 0.5 * history[-5]:
            out.reason = f"Newton stalled at residual {rn:.3g} (a local minimum of the mismatch)"
            return out
        delta, rank, unexplained, factor = step(Jseg, r, V, n, M, S, E, D0)
        out.factor = factor
        r2 = float(r @ r)
        if it == 0 and check_singular and unexplained > 1e-6:
            out.singular = True
            out.reason = (
                f"the necessary conditions are singular at the start: the Newton equation is rank-deficient "
                f"(rank {rank} of {n * M}) and {unexplained:.2g} of the residual lies outside the range "
                "of the Jacobian, so no step can meet the boundary conditions")
            return out
        accepted = False
        dV = delta.reshape(n, M, order="F")
        alpha = 1.0
        rt = None
        for _ in range(8):
            Vt = V + alpha * dV
            rt = evaluate(Vt)
            out.nfev += 1
            if np.all(np.isfinite(rt)) and float(rt @ rt) <= (1 - 1e-4 * alpha) * r2:
                V, accepted = Vt, True
                break
            alpha *= 0.5
        if accepted and factor is not None and alpha == 1.0 and norm(rt, Vt) <= tol:
            # Converged after a full step: polish with the linearisation just used instead of
            # paying for a fresh Jacobian only to confirm what the residual already shows.
            V, rn_c, nf = _chord(V, factor, evaluate, norm, tol, polish, r=rt)
            out.nfev += nf
            if rn_c is not None:
                out.V, out.residual, out.iterations = V, rn_c, it + 1
                return out
        if not accepted:
            # Levenberg–Marquardt fallback on the same linearisation, built sparse from its blocks (a
            # dense J, if the step made one, would only be converted; its zeros dropped, as that did).
            Js = sparse_jacobian(Jseg, n, M, S, E, D0)
            Js.eliminate_zeros()
            lm = _lm_solver(Js)
            g = Js.T @ r
            lam = 1e-3
            for _ in range(6):
                try:
                    dl = lm(lam, g)
                    if not np.all(np.isfinite(dl)):
                        raise np.linalg.LinAlgError("non-finite step")
                except np.linalg.LinAlgError:
                    lam *= 10
                    continue
                Vt = V + dl.reshape(n, M, order="F")
                rt = evaluate(Vt)
                out.nfev += 1
                if np.all(np.isfinite(rt)) and float(rt @ rt) < r2:
                    V, accepted = Vt, True
                    break
                lam *= 10
        if not accepted:
            out.V = V
            out.reason = f"Newton stagnated at residual {rn:.3g} (no descent step)"
            return out
    out.reason = "iteration limit"  # pragma: no cover - the loop returns before
    return out
