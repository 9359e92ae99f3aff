"""Faults a user's process must survive: several threads, Ctrl-C during a solve.

Each scenario runs in a child process, so that a crash (SIGSEGV, SIGBUS,
"malloc(): unaligned tcache chunk") shows up as that child's exit code
instead of taking the test run down with it.  The damaged and shared kernel
cache cases are in test_native.py.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest


def _run(code: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("BHUTILS_NATIVE", None)
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=timeout, env=env)


def test_solve_from_several_threads_on_one_system():
    """Two threads calling solve on one system (indirect and direct, shared caches) get the right answers."""
    out = _run("""
        import math, threading
        from bhutils import examples, kinematic_optimal_control, solve
        E = examples.heisenberg()
        S = kinematic_optimal_control(E.basis, E.cost)
        x, y, z = E.basis.q
        results, errors = {}, []
        def work(a, method):
            try:
                for _ in range(3):
                    s = solve(S, 1.0, E.start, {x: 0.0, y: 0.0, z: a}, method=method,
                              **({"intervals": 24} if method == "direct" else {}))
                    results.setdefault((a, method), []).append(s.cost)
            except Exception as exc:
                errors.append(repr(exc))
        threads = [threading.Thread(target=work, args=(a, m)) for a in (0.5, 1.5) for m in ("indirect", "direct")]
        for t in threads: t.start()
        for t in threads: t.join()
        assert not errors, errors
        for (a, m), costs in results.items():
            tol = 1e-9 if m == "indirect" else 1e-5
            assert all(abs(c - math.pi * a) <= tol * math.pi * a for c in costs), (a, m, costs)
        print("OK", len(results))
    """)
    assert out.returncode == 0, (out.returncode, out.stderr[-3000:])
    assert out.stdout.strip() == "OK 4"


@pytest.mark.parametrize("where", ["direct multistart (inside IPOPT)", "indirect multistart"])
def test_ctrl_c_stops_a_solve_within_a_second_and_leaves_the_state_sane(where):
    long_call = {
        "direct multistart (inside IPOPT)":
            "solve_direct(S, E.T, E.start, E.end, parameters=E.values, intervals=96, starts=500)",
        "indirect multistart": "solve(S, E.T, E.start, E.end, parameters=E.values, starts=500)",
    }[where]
    out = _run(f"""
        import os, signal, threading, time
        # Python keeps SIGINT ignored if it was started with it ignored (a job put in the background by
        # a non-interactive shell, as a CI runner may be); Ctrl-C at a terminal reaches the default handler.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        from bhutils import examples, kinematic_optimal_control, solve
        from bhutils.direct import solve_direct
        E = examples.falling_disc()
        S = kinematic_optimal_control(E.basis, E.cost)
        first = solve(S, E.T, E.start, E.end, parameters=E.values)  # compiles the kernels
        fired = []
        def ctrl_c():
            time.sleep(1.5)
            fired.append(time.perf_counter())
            os.kill(os.getpid(), signal.SIGINT)
        threading.Thread(target=ctrl_c, daemon=True).start()
        try:
            {long_call}
            print("NOT INTERRUPTED")
        except KeyboardInterrupt:
            print("INTERRUPTED", time.perf_counter() - fired[0])
        again = solve(S, E.T, E.start, E.end, parameters=E.values)
        print("AFTER", again.converged, abs(again.cost - first.cost) <= 1e-12 * first.cost)
    """)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.split("\n")
    verdict = [ln for ln in lines if ln.startswith(("INTERRUPTED", "NOT"))]
    assert verdict and verdict[0].startswith("INTERRUPTED"), out.stdout
    assert float(verdict[0].split()[1]) < 1.0
    assert "AFTER True True" in out.stdout


def test_a_failed_reintegration_raises_without_printing(capfd):
    """CVODES giving up inside the verification is reported by the caller, not dumped on stdout.

    A mapped CasADi integrator prints the inputs of the failing call before raising; the
    verifiers integrate column by column instead (``casadi_bridge.integrate_each``).
    """
    import casadi as ca
    import numpy as np

    from bhutils.casadi_bridge import integrate_each

    x, p = ca.SX.sym("x"), ca.SX.sym("p")
    F = ca.integrator("blowup", "cvodes", {"x": x, "p": p, "ode": p * x**2}, 0.0, [0.5, 1.0],
                      {"max_num_steps": 200, "disable_internal_warnings": True, "show_eval_warnings": False})
    ok = integrate_each(F, np.array([[0.1, 0.2]]), np.array([[1.0, 1.0]]))
    assert ok.shape == (1, 2, 2) and abs(ok[0, 0, 1] - 0.1 / (1 - 0.1)) < 1e-6  # x' = x², x(1) = x0/(1 − x0)
    capfd.readouterr()
    with pytest.raises(RuntimeError):
        integrate_each(F, np.array([[0.1, 10.0]]), np.array([[1.0, 1.0]]))  # x(t) = 10/(1 − 10 t) blows up
    out, err = capfd.readouterr()
    assert "blowup" not in out and "Input 0" not in out and "Input 0" not in err
