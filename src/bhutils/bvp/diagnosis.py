"""Checks before a solve and explanations after a failed one.

:func:`precheck` refuses, before any numerics, two-point problems that cannot
be solved as posed, each with the cause and the next step:

* Ψ singular at the start or end point (the chart degenerates there: e.g. the
  falling disc's θ = 0, where φ and ψ turn about the same axis);
* constraints whose multipliers the equations cannot determine: if
  γ^σ_{IJ} = 0 for every pair of free indices (the Frobenius condition for
  row σ), μ_σ drops out of the equations for the free quasi-velocities, the
  Newton system is singular in μ_σ, and when it holds for every σ the
  constraints are integrable (holonomic), e.g. d(xy − z) = 0.

:func:`explain` turns a failed search into a message that names the likely
cause — a chart singularity on the path, multipliers growing without bound
(a possibly abnormal extremal), a verification failure — and the next step.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ..errors import SingularError

__all__ = ["precheck", "explain", "undetermined_multipliers"]


def _det_at(basis, values: dict, parameters: dict) -> float:
    point = {q: values[q] for q in basis.q if q in values}
    if len(point) < basis.n:
        return float("nan")
    subs = {**point, **{p: v for p, v in parameters.items() if p in set(basis.parameters)}}
    try:
        M = np.array(basis.Psi.subs(subs).evalf(), dtype=float)
    except (TypeError, ValueError):
        return float("nan")
    s = np.linalg.svd(M, compute_uv=False)
    return float(s[-1] / s[0]) if s[0] > 0 else 0.0


def undetermined_multipliers(basis) -> list:
    """The constraint indices σ with γ^σ_{IJ} ≡ 0 for all free I, J (their μ_σ is not determined)."""
    gamma = basis.gamma
    out = []
    for s in basis.constrained:
        if all(sp.simplify(gamma[s, I, J]) == 0 for I in basis.free for J in basis.free if I < J):
            out.append(s)
    return out


def precheck(tp) -> None:
    """Raise a clear error for a two-point problem that cannot be solved as posed (see the module docstring)."""
    system = tp.system
    basis = system.basis
    if basis is None:
        return
    for which, values in (("start", tp.start), ("end", tp.end)):
        c = _det_at(basis, values, tp.cp.parameters)
        if np.isfinite(c) and c < 1e-10:
            point = ", ".join(f"{q} = {values[q]:g}" for q in basis.q)
            raise SingularError(
                f"Ψ is singular at the {which} point ({point}): its smallest singular value is {c:.1e} of the "
                "largest, so the quasi-velocities are not defined there (a chart singularity of the "
                "coordinates). Move the end point off the singular set, or describe the system in coordinates "
                "that are regular there."
            )
    if system.multipliers and system.kind in ("kinematic", "dynamic") and basis.m:
        bad = undetermined_multipliers(basis)
        if bad:
            names = [str(basis.mu[s]) for s in bad]
            rows = [str(sp.Matrix(basis.Psi[s, :]).T) for s in bad]
            whole = len(bad) == basis.m
            raise SingularError(
                ("the constraints are integrable (holonomic)" if whole else
                 f"the constraint rows {bad} are in involution with the free directions")
                + f": γ^σ_IJ = 0 for every pair of free quasi-velocities (the Frobenius condition) for σ = {bad} "
                f"(rows {', '.join(rows)}), so the multipliers {names} drop out of the equations of the "
                "controls and the two-point problem is singular in them. A holonomic constraint confines the "
                "motion to a leaf: eliminate it by choosing coordinates on the leaf (e.g. solve the constraint "
                "for one coordinate), and check that the end point lies on the start's leaf."
            )


def explain(tp, search) -> str:
    """A message for a failed search: what happened, the likely cause, and the next step."""
    attempts = search.attempts
    reasons = [a.reason for a in attempts if a.reason]
    head = (f"no extremal was verified from {len(attempts)} seed(s)"
            + (f"; the last failure: {reasons[-1]}" if reasons else ""))
    causes = []
    system = tp.system
    mu_rows = [i for i, s in enumerate(system.states) if s in set(system.multipliers) | set(system.costates)]
    if mu_rows and any(np.isfinite(a.residual) and np.max(np.abs(a.V[mu_rows])) > 1e6 for a in attempts):
        causes.append("the multipliers grew beyond 1e6 along Newton's iterations: the minimiser may be an "
                      "abnormal extremal, which the necessary conditions of Theorems 1 and 2 (normal extremals) "
                      "cannot represent; solve it with method='direct'")
    basis = system.basis
    if basis is not None:
        qrows = [i for i, s in enumerate(system.states) if s in set(basis.q)]
        worst = np.inf
        for a in attempts:
            if a.V is None or not np.all(np.isfinite(a.V)):
                continue
            for j in range(a.V.shape[1]):
                worst = min(worst, _det_at(basis, dict(zip([system.states[i] for i in qrows], a.V[qrows, j])),
                                           tp.cp.parameters))
        if np.isfinite(worst) and worst < 1e-6:
            causes.append(f"the path passes near a chart singularity (Ψ's singular values reach a ratio of {worst:.1e}): "
                          "use coordinates that are regular along the motion, or a guess that avoids the singular set")
    if any("verification failed" in r for r in reasons):
        causes.append("Newton converged but the independent verification rejected it: pass segments= a larger "
                      "number (shorter segments) or a smaller tol")
    if any("max_nodes" in r for r in reasons):
        causes.append("the integration mesh needed more than max_nodes points: raise max_nodes or shorten T")
    if not causes:
        causes.append("Newton did not converge from the seeds: pass starts= a larger number, segments= a larger "
                      "number (e.g. 64), or a guess (a Solution of method='direct', or the coordinates)")
    return head + ". Likely cause and next step: " + "; or ".join(causes) + "."
