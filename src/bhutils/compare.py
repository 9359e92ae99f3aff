"""Side-by-side solves of the kinematic formulations: Boltzmann–Hamel, Lagrange multipliers, Pontryagin.

Chapter 5 and ``benchmarks/formulations.py`` compare the minimal form of
Theorem 1 with the classical ones *with the same solver* (scipy's
``solve_bvp``, analytic Jacobians, one tolerance, initial mesh and node limit)
from the *same* guesses.  The forms have different states, so a guess is
built once in Boltzmann–Hamel variables (q, u^I, μ) and mapped to the others:
q̇ = Φ_I u^I for the multiplier form (μ unchanged) and p = Ψᵀ(μ_σ, ∂C/∂u^I) for
Pontryagin's costate.  The multiplier form carries the constraint as an
ODE, so its boundary conditions add the constraint itself at t = 0 (the
system's ``start_conditions``, which :func:`bhutils.bvp.solve` imposes too).
"""

from __future__ import annotations

import datetime
import os
import platform
import time

import numpy as np
import sympy as sp
from scipy.integrate import solve_bvp

from . import bvp
from .classical import kinematic_pmp_map

__all__ = ["FormulationComparison", "timed", "machine_info", "machine_description", "TOL", "NODES", "MAX_NODES"]

def machine_info() -> dict:
    """What ran a measurement: cores available, CPU model, versions and the date."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    versions = {"python": platform.python_version()}
    for mod in ("casadi", "scipy", "numpy", "sympy"):
        try:
            versions[mod] = __import__(mod).__version__
        except ImportError:
            versions[mod] = "not installed"
    return {"cores": cores, "cpu": cpu, "versions": versions,
            "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds")}


def machine_description() -> str:
    """One sentence naming the machine, for tables of measurements."""
    m = machine_info()
    versions = ", ".join(f"{k} {v}" for k, v in m["versions"].items())
    return f"Machine: {m['cores']} cores, {m['cpu']}; {versions}; {m['date']}."


def timed(fn, *args, **kw):
    """(result, CPU seconds) of one call."""
    t0 = time.process_time()
    out = fn(*args, **kw)
    return out, time.process_time() - t0


TOL, NODES, MAX_NODES = 1e-6, 41, 1500


class FormulationComparison:
    """The kinematic forms of one example, with consistent guesses and one solver.

    Parameters
    ----------
    ex : bhutils.examples.Example
        Its basis, cost, parameter values and default endpoints are used.
    systems : dict
        ``{"BH": kinematic_optimal_control(...), "LM": kinematic_lagrange_multipliers(...),
        "PMP": kinematic_pmp(...)}`` (any subset that contains "BH").
    """

    def __init__(self, ex, systems):
        self.ex, self.B, self.systems = ex, ex.basis, systems
        self.values = dict(ex.values)
        B, vals = self.B, self.values
        self.compile_time, self.num = {}, {}
        for key, S in systems.items():
            self.num[key], self.compile_time[key] = timed(S.numeric, parameters=vals)
        q, uf = list(B.q), list(B.u_free)
        self.n = len(q)
        self.qdot_of = B.numeric(B.kinematics, [q, uf], vals)  # q̇ = Φ_I u^I
        self.Psi_free = B.numeric(B.Psi[B.m:, :], [q], vals)    # u^I = Ψ^I q̇
        # (q, u^I, μ) ↔ (q, p): p = Ψᵀ(μ, ∂C/∂u), u^I = w^I(q, p), μ_σ = p·Φ_σ
        self.to_pmp = kinematic_pmp_map(systems["BH"], systems["PMP"]) if "PMP" in systems else None
        LM = systems["LM"]  # its start_conditions are the constraints a(q) q̇, which its ODE only differentiates
        self.constraint = sp.lambdify([list(LM.states)], [sp.sympify(c).subs(vals) for c in LM.start_conditions])
        self.t = np.linspace(0.0, ex.T, NODES)
        self.q0 = np.array([ex.start[c] for c in q])
        self.q1 = np.array([ex.end[c] for c in q])

    def map_bh(self, X):
        """Boltzmann–Hamel states (q, u^I, μ) on a grid → the same curve in every form."""
        n, k = self.n, X.shape[1]
        Q, U, MU = X[:n], X[n:2 * n - self.B.m], X[2 * n - self.B.m:]
        out = {"BH": X, "LM": np.vstack([Q, self.qdot_of(Q, U)[:, 0, :], MU])}
        if self.to_pmp is not None:
            out["PMP"] = self.to_pmp.apply(X, self.values)
        return out

    def to_bh(self, key, sol):
        """A converged LM or PMP solution in Boltzmann–Hamel variables (q, u^I, μ) on its mesh."""
        n, X = self.n, sol.x
        Q = X[:n]
        if key == "LM":  # u^I = Ψ^I(q) q̇, μ unchanged
            return np.vstack([Q, np.einsum("ijk,jk->ik", self.Psi_free(Q), X[n:2 * n]), X[2 * n:]])
        # PMP: u^I = w^I (the eliminated controls), μ_σ = p_i Φ^i_σ
        return self.to_pmp.apply_inverse(X, self.values)

    def guess(self, seed, amplitude=0.2, mu_scale=1.0):
        rng = np.random.default_rng(seed)
        t, n = self.t, self.n
        tau = t / self.ex.T
        span = max(float(np.abs(self.q1 - self.q0).max()), 1.0)
        Q = self.q0[:, None] + (self.q1 - self.q0)[:, None] * (3 * tau**2 - 2 * tau**3)
        for k in range(1, 4):
            Q = Q + amplitude * span * rng.standard_normal((n, 1)) * np.sin(k * np.pi * tau) / k
        Qdot = np.gradient(Q, t, axis=1, edge_order=2)
        U = np.einsum("ijk,jk->ik", self.Psi_free(Q), Qdot)
        MU = mu_scale * rng.standard_normal((self.B.m, 1)) * np.ones_like(t)
        return self.map_bh(np.vstack([Q, U, MU]))

    def solve(self, key, X0, t0=None):
        S, num, n = self.systems[key], self.num[key], self.n
        q0, q1 = self.q0, self.q1
        extra = key == "LM"

        def bc(ya, yb):
            parts = [ya[:n] - q0, yb[:n] - q1]
            if extra:  # the constraint itself at t = 0 (its derivatives are in the ODE)
                parts.append(np.asarray(self.constraint(ya), float).ravel())
            return np.concatenate(parts)

        mesh = self.t if t0 is None else t0
        c0 = time.process_time()
        with np.errstate(all="ignore"):
            res = solve_bvp(num.f, bc, mesh, X0, fun_jac=num.jac, tol=TOL, max_nodes=MAX_NODES)
        cpu = time.process_time() - c0
        info = {"cpu": cpu, "iterations": res.niter, "mesh_nodes": len(res.x), "status": res.status}
        sol = bvp.build_solution(S, self.ex.T, self.ex.start, self.ex.end, res.x, res.y,
                                 parameters=self.values, solver_success=res.success, message=res.message,
                                 info=info, tol=TOL, verify_solution=res.success)
        if not res.success:
            sol.converged, sol.reason = False, res.message
        return sol
