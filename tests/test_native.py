"""bhutils.native: compiled CasADi functions agree with CasADi's virtual machine, and fall back cleanly."""

from __future__ import annotations

import os

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

from bhutils import native  # noqa: E402


def _functions():
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p", 2)
    f = ca.vertcat(ca.sin(x[0]) * p[0], x[1] * x[2] + p[1], ca.exp(-x[0] ** 2))
    F = ca.Function("t_native_f", [x, p], [f, ca.jacobian(f, x)])  # sparse Jacobian output
    X = ca.MX.sym("X", 3, 4)
    G = ca.Function("t_native_g", [X], [X.T, ca.sum2(X)])
    return F, G


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("BHUTILS_CACHE", str(tmp_path))
    monkeypatch.delenv("BHUTILS_NATIVE", raising=False)
    return tmp_path


def test_native_matches_the_virtual_machine(cache):
    F, G = _functions()
    nF, nG = native.native_many([F, G], "t_native_lib")
    assert nF.backend == "native" and nG.backend == "native"
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, p = rng.standard_normal(3), rng.standard_normal(2)
        f, J = nF(x, p)
        assert f.shape == (3, 1) and J.shape == (3, 3)
        assert np.allclose(f.ravel(), np.array(F(x, p)[0]).ravel(), rtol=0, atol=1e-15)
        assert np.allclose(J, np.array(ca.densify(F(x, p)[1])), rtol=0, atol=1e-15)
        X = rng.standard_normal((3, 4))
        XT, s = nG(X)
        assert np.array_equal(XT, X.T) and np.allclose(s.ravel(), X.sum(axis=1))
    # Outputs are copies: a later call does not change an earlier result.
    f1, _ = nF(np.ones(3), np.ones(2))
    nF(np.zeros(3), np.zeros(2))
    assert np.allclose(f1.ravel(), np.array(F(np.ones(3), np.ones(2))[0]).ravel())


def test_library_is_cached_on_disk(cache):
    F, _ = _functions()
    a = native.native(F)
    libs = list(cache.glob("*.so"))
    assert len(libs) == 1 and a.library == str(libs[0])
    b = native.native(F)
    assert b.library == a.library and len(list(cache.glob("*.so"))) == 1


def test_bind_first_and_ode_signature(cache):
    F, _ = _functions()
    nF = native.native(F)
    p = np.array([2.0, -1.0])
    call = nF.bind_first(p)
    rhs = nF.bind_first(p, ode=True)
    x = np.array([0.3, 0.2, -0.5])
    ref = np.array(F(x, p)[0]).ravel()
    assert np.allclose(call(x), ref) and np.allclose(rhs(0.0, x), ref)
    # A binding keeps its own parameter copy: calls with other parameters do not disturb it.
    nF(x, np.zeros(2))
    assert np.allclose(call(x), ref)
    with pytest.raises(ValueError, match="elements"):
        nF.bind_first(np.zeros(5))
    with pytest.raises(TypeError, match="inputs"):
        nF.bind_first()


def test_bad_input_is_named(cache):
    F, _ = _functions()
    nF = native.native(F)
    with pytest.raises(ValueError, match="input 0 has 2 elements where 3"):
        nF(np.zeros(2), np.zeros(2))
    with pytest.raises(TypeError, match="takes 2 inputs"):
        nF(np.zeros(3))


def test_disabled_native_code_falls_back_to_the_vm(cache, monkeypatch):
    monkeypatch.setenv("BHUTILS_NATIVE", "0")
    F, _ = _functions()
    vF = native.native(F)
    assert vF.backend == "casadi-vm"
    assert native.status()["backend"] == "casadi-vm" and "BHUTILS_NATIVE" in native.status()["reason"]
    x, p = np.array([0.1, 0.2, 0.3]), np.array([1.0, 2.0])
    f, J = vF(x, p)
    assert np.allclose(f.ravel(), np.array(F(x, p)[0]).ravel()) and J.shape == (3, 3)
    assert np.allclose(vF.bind_first(p, ode=True)(0.0, x), f.ravel())
    assert not list(cache.glob("*.so"))


def test_a_broken_compiler_falls_back_with_the_reason(cache, monkeypatch):
    monkeypatch.setenv("CC", os.path.join(str(cache), "no-such-compiler"))
    F, _ = _functions()
    vF = native.native(F)
    assert vF.backend == "casadi-vm"
    assert "no native code" in native.status()["reason"]
    assert np.allclose(vF(np.zeros(3), np.ones(2))[0].ravel(), np.array(F(np.zeros(3), np.ones(2))[0]).ravel())


def test_solve_without_native_code_gives_the_same_extremal(cache, monkeypatch):
    import math

    from bhutils import examples, solve
    from bhutils.optimal import kinematic_optimal_control

    ex = examples.heisenberg(a=1.0, T=1.0)
    fast = solve(kinematic_optimal_control(ex.basis, ex.cost), ex.T, ex.start, ex.end)
    monkeypatch.setenv("BHUTILS_NATIVE", "0")
    system = kinematic_optimal_control(ex.basis, ex.cost)  # a new system: its kernels are built afresh
    slow = solve(system, ex.T, ex.start, ex.end)
    assert slow._compiled.model.points.backend == "casadi-vm"
    assert slow._compiled.model.kernels(slow.info["segments"]).backend == "casadi-vm"
    assert len(slow._compiled.model.kernels(64)._parts) == 1  # the virtual machine holds the GIL: no threads
    assert fast._compiled.model.points.backend == "native"
    assert slow.converged and abs(slow.cost - math.pi) <= 1e-9 * math.pi
    assert abs(slow.cost - fast.cost) <= 1e-12 * math.pi


# --------------------------------------------------------------------------- a damaged or shared cache
_CHILD = """
import importlib.util, sys, numpy as np, casadi as ca
# bhutils.native alone (it imports nothing else of bhutils): a child process starts in a fraction of a second.
spec = importlib.util.spec_from_file_location("bh_native", sys.argv[1])
native = importlib.util.module_from_spec(spec)
spec.loader.exec_module(native)
x = ca.SX.sym("x", 2)
f = native.native(ca.Function("t_native_damage", [x], [ca.vertcat(x[0] * x[1], ca.sin(x[0]))]))
print(f.backend, float(f(np.array([0.5, 2.0]))[0].ravel()[0]), native.status().get("repaired", []))
"""


def _child(cache, env_extra=None):
    import subprocess
    import sys

    env = dict(os.environ, BHUTILS_CACHE=str(cache), **(env_extra or {}))
    env.pop("BHUTILS_NATIVE", None)
    return subprocess.run([sys.executable, "-c", _CHILD, native.__file__], capture_output=True, text=True, env=env,
                          timeout=120)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "checksum missing"])
def test_a_damaged_cached_library_is_detected_and_rebuilt(cache, damage):
    """A truncated library killed every later process with SIGBUS inside ctypes.CDLL; now it is rebuilt."""
    first = _child(cache)
    assert first.returncode == 0 and first.stdout.startswith("native 1.0"), first.stderr
    (lib,) = cache.glob("t_native_damage-*.so")
    if damage == "truncate":
        data = lib.read_bytes()
        lib.write_bytes(data[: len(data) // 3])
    elif damage == "garbage":
        lib.write_bytes(b"\x7fELF" + os.urandom(2000))
    else:
        os.remove(str(lib) + ".sha256")
    again = _child(cache)  # in a child process: a crash here would be a SIGBUS, not a test failure message
    assert again.returncode == 0, (again.returncode, again.stderr[-2000:])
    backend, value, repaired = again.stdout.split(" ", 2)
    assert backend == "native" and float(value) == 1.0 and "rebuilt" in repaired
    third = _child(cache)  # the rebuilt library is intact: loaded without another rebuild
    assert third.stdout.strip().endswith("[]")


def test_the_cache_directory_is_private(tmp_path, monkeypatch):
    fresh = tmp_path / "new" / "cache"
    monkeypatch.setenv("BHUTILS_CACHE", str(fresh))
    monkeypatch.setattr(native, "_FALLBACK", {})
    assert native.cache_dir() == str(fresh)
    assert (os.stat(fresh).st_mode & 0o777) == 0o700
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)  # world-writable: another user could plant a library there
    monkeypatch.setenv("BHUTILS_CACHE", str(shared))
    used = native.cache_dir()
    assert used != str(shared) and (os.stat(used).st_mode & 0o777) == 0o700
    assert "writable by group or others" in native.status()["cache_warning"]
    # Owned by someone else (simulated: this process pretends to be another user).
    monkeypatch.setattr(native, "_FALLBACK", {})
    mine = tmp_path / "mine"
    mine.mkdir(mode=0o700)
    monkeypatch.setenv("BHUTILS_CACHE", str(mine))
    real_uid = os.getuid()
    monkeypatch.setattr(os, "getuid", lambda: real_uid + 1)
    assert native.cache_dir() != str(mine)
    assert "belongs to uid" in native.status()["cache_warning"]


def test_a_library_planted_by_someone_else_is_not_loaded(cache):
    """A library with the right name but no checksum of ours (or a wrong one) is never loaded."""
    first = _child(cache)
    (lib,) = cache.glob("t_native_damage-*.so")
    # Plant: another shared object with a constructor that would announce itself when loaded.
    src = cache / "evil.c"
    src.write_text('#include <stdio.h>\n__attribute__((constructor)) static void hi(void) { puts("PLANTED"); }\n')
    import subprocess

    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    again = _child(cache)
    assert "PLANTED" not in again.stdout and again.returncode == 0 and "rebuilt" in again.stdout, \
        (first.stdout, again.stdout, again.stderr[-500:])


def test_threads_call_one_compiled_function_at_once(cache):
    """Each thread has buffers of its own: concurrent calls do not mix their inputs or outputs."""
    import threading

    F, _ = _functions()
    nF = native.native(F)
    assert nF.backend == "native"
    rng = np.random.default_rng(3)
    inputs = [(rng.standard_normal(3), rng.standard_normal(2)) for _ in range(4)]
    expected = [np.array(F(x, p)[0]).ravel() for x, p in inputs]
    wrong = []

    def work(j):
        x, p = inputs[j]
        for _ in range(3000):
            if not np.array_equal(nF(x, p)[0].ravel(), expected[j]):
                wrong.append(j)
                return

    threads = [threading.Thread(target=work, args=(j,)) for j in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert wrong == []


@pytest.fixture
def slow_compiler(cache, monkeypatch):
    """$CC: the system compiler, after a pause of ``cache / "pause"`` seconds (default 1.5)."""
    script = cache / "slowcc"
    script.write_text('#!/bin/sh\ncase "$1" in --version) exec cc "$@";; esac\n'
                      f'sleep "$(cat {cache / "pause"} 2>/dev/null || echo 1.5)"\nexec cc "$@"\n')
    script.chmod(0o700)
    monkeypatch.setenv("CC", str(script))
    return script


def _temporary_files(cache):
    return sorted(p.name for p in cache.iterdir() if p.suffix in (".c", ".err", ".sha256", ".so")
                  and p.name.startswith("tmp"))


def test_the_compiler_runs_while_the_caller_goes_on(slow_compiler, cache):
    import time

    F, _ = _functions()
    t0 = time.perf_counter()
    build = native.start_build([F], "t_native_async")
    assert time.perf_counter() - t0 < 1.0 and not build.done()  # returned while the compiler sleeps
    (nF,) = build.functions()
    assert build.done() and nF.backend == "native"
    assert np.allclose(nF(np.ones(3), np.ones(2))[0].ravel(), np.array(F(np.ones(3), np.ones(2))[0]).ravel())
    assert _temporary_files(cache) == []
    again = native.start_build([F], "t_native_async")  # from the cache: ready at once
    assert again.done() and again.functions()[0].library == nF.library


def test_ctrl_c_while_waiting_for_the_compiler_kills_it_and_a_later_call_compiles_again(slow_compiler, cache):
    F, _ = _functions()
    build = native.start_build([F], "t_native_interrupted")
    job = build._job
    proc = job.proc
    real_wait, calls = proc.wait, []

    def interrupted_once(*a, **kw):
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt  # as Ctrl-C would, while the caller waits for the compiler
        return real_wait(*a, **kw)

    proc.wait = interrupted_once
    with pytest.raises(KeyboardInterrupt):
        build.functions()
    assert proc.returncode is not None and proc.returncode < 0  # the compiler was killed, not left running
    assert _temporary_files(cache) == [] and list(cache.glob("t_native_interrupted-*.so")) == []
    (cache / "pause").write_text("0")
    (nF,) = build.functions()
    assert nF.backend == "native" and build._job is not job


def test_a_first_solve_solves_finer_collocations_while_the_kernels_compile(slow_compiler, cache, monkeypatch):
    """The seeds' 4× finer collocations solved during the compilation are those the search uses: same result."""
    from bhutils import examples, solve
    from bhutils.bvp import seeding
    from bhutils.optimal import kinematic_optimal_control

    (cache / "pause").write_text("3")
    ex = examples.falling_disc()
    real, ahead = seeding._ahead_while_compiling, []

    def counted(*a, **kw):
        out = real(*a, **kw)
        ahead.append(len(out))
        return out

    monkeypatch.setattr(seeding, "_ahead_while_compiling", counted)
    end = dict(ex.end)
    first = solve(kinematic_optimal_control(ex.basis, ex.cost), ex.T, ex.start, end, parameters=dict(ex.values))
    assert ahead[0] >= 1  # the first search's seeds: solved ahead while the compiler ran
    ahead.clear()
    warm = solve(kinematic_optimal_control(ex.basis, ex.cost), ex.T, ex.start, end, parameters=dict(ex.values))
    assert ahead[0] == 0  # compiled: nothing is solved ahead
    assert first.converged and warm.converged and first.cost == warm.cost
    assert [(a["seed"], a["ok"], a.get("cost")) for a in first.info["attempts"]] == \
        [(a["seed"], a["ok"], a.get("cost")) for a in warm.info["attempts"]]


def test_a_child_forked_during_a_compilation_compiles_its_own_and_leaves_the_parents_alone(slow_compiler, cache):
    """The parent's compiler and files are the parent's: a forked child neither waits for nor removes them."""
    F, _ = _functions()
    build = native.start_build([F], "t_native_forked")
    parent_proc = build._job.proc
    pid = os.fork()
    if pid == 0:  # the child: its own compiler run, then exit without running the parent's clean-up
        code = 1
        try:
            (f,) = build.functions()
            code = 0 if f.backend == "native" and build._job.proc is not parent_proc else 3
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.WEXITSTATUS(status) == 0
    (nF,) = build.functions()  # the parent's compiler was not disturbed by the child
    assert nF.backend == "native" and parent_proc.returncode == 0
    assert _temporary_files(cache) == []
