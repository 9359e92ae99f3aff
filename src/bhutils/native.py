"""CasADi functions as machine code: C from CasADi's code generator, compiled once, called through ctypes.

The solvers evaluate a few small functions (a right-hand side, one Runge–Kutta
step with its transition matrix) thousands of times.  CasADi's virtual machine
evaluates them correctly, but a call from Python costs about 80 µs of argument
conversion, far more than the arithmetic.  :func:`native` turns a
``casadi.Function`` into a :class:`NativeFunction`:

1. CasADi's :class:`casadi.CodeGenerator` writes the function (with its
   outputs made dense) as self-contained C;
2. the C compiler (``$CC``, default ``cc``) builds a shared library into an
   on-disk cache keyed by the SHA-256 of the source, the CasADi version and
   the compiler command, so each function is compiled once per machine
   (``$BHUTILS_CACHE``, default ``~/.cache/bhutils``);
3. calls go through :mod:`ctypes` into preallocated buffers, one set per calling
   thread (the generated code keeps no state, and ctypes releases the GIL, so threads
   run one function on several cores at once): a few µs each.

:func:`start_build` returns at once while the compiler runs in a child process; its
:meth:`Build.functions` waits for it (the solver solves its seeding collocations
meanwhile).  A wait that Ctrl-C interrupts kills the compiler's process group and
removes its files, and a later call compiles again.

Where no compiler works (or ``BHUTILS_NATIVE=0``), :func:`native` returns a
:class:`VMFunction` with the same interface that calls CasADi's virtual
machine; results agree to round-off, only the speed differs.
:func:`status` says which backend is in use and why.

Examples
--------
>>> import casadi as ca, numpy as np
>>> x = ca.SX.sym("x", 2)
>>> f = native(ca.Function("f_doc", [x], [ca.vertcat(x[0] * x[1], ca.sin(x[0]))]))
>>> [round(float(v), 6) for v in f(np.array([0.5, 2.0]))[0].ravel()]
[1.0, 0.479426]
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shlex
import signal
import subprocess
import tempfile
import threading
import weakref
from collections.abc import Callable

import numpy as np

__all__ = ["native", "native_many", "start_build", "Build", "NativeFunction", "VMFunction", "status", "cache_dir"]

_LOCK = threading.RLock()
_STATE: dict = {"backend": None, "reason": ""}
_CFLAGS = ("-shared", "-fPIC")
#: Optimisation level by the size of the generated C (characters): GCC's optimisers grow faster than
#: linearly on the long straight-line functions CasADi writes, so a large system is compiled at a
#: lower level.  The 6-link arm's 1.4 MB library (measured on a loaded 2-core machine): -O0 5 s,
#: -Og 12 s, -O1 21 s, -O2 minutes; its RK8 step with transition matrices runs 4× faster at -Og
#: than at -O0 and as fast as at -O1.
#: A small library gets -O1, not -O2: two of the paper systems' libraries (204 and 236 kB of C) compiled
#: in 1.18 and 1.45 s at -O1 against 1.75 and 2.26 s at -O2, and the kernels ran as fast or faster (the
#: rigid body's RK8 steps with transition matrices over a chunk of 16 segments 295 against 340 µs,
#: Heisenberg's 80 against 103 µs; at -Og Heisenberg's took 118–182 µs), with bit-identical outputs.
_OPT_LEVELS = ((300_000, "-O1"), (4_000_000, "-Og"), (float("inf"), "-O0"))
#: GCC's register allocator splits a function into regions by its loops; CasADi's long straight-line
#: functions have none worth the work.  One region: the 6-link arm's library compiled in a median 7.3 s
#: instead of 9.4 s (6 runs each, GCC 12), and its RK8 step ran as fast.
_GCC_EXTRA = {"-Og": ("-fira-region=one",)}


def _cflags(source: str) -> tuple[str, ...]:
    """The compiler flags for one generated source: the level of :data:`_OPT_LEVELS`, :data:`_CFLAGS`,
    and for GCC the flags of :data:`_GCC_EXTRA`."""
    level = next(o for limit, o in _OPT_LEVELS if len(source) <= limit)
    return (level, *_CFLAGS, *(_GCC_EXTRA.get(level, ()) if _is_gcc() else ()))


_GCC: dict = {}


def _is_gcc() -> bool:
    """Whether ``$CC`` is GCC (asked once per compiler command): other compilers may refuse GCC's flags."""
    cc = tuple(_compiler())
    if cc not in _GCC:
        try:
            proc = subprocess.run([*cc, "--version"], capture_output=True, text=True, timeout=30)
            text = proc.stdout + proc.stderr
            _GCC[cc] = proc.returncode == 0 and "Free Software Foundation" in text and "clang" not in text.lower()
        except (OSError, subprocess.SubprocessError):
            _GCC[cc] = False
    return _GCC[cc]


def _private(d: str) -> str | None:
    """Why ``d`` is not a private directory of this user (None if it is): owner, mode, kind."""
    try:
        st = os.lstat(d)
    except OSError as exc:
        return f"cannot stat it ({exc})"
    import stat

    if not stat.S_ISDIR(st.st_mode):
        return "it is not a directory (or is a symbolic link)"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"it belongs to uid {st.st_uid}, not to this user ({os.getuid()})"
    if st.st_mode & 0o022:
        return f"it is writable by group or others (mode {oct(st.st_mode & 0o777)})"
    if not os.access(d, os.W_OK | os.X_OK):
        return "it is not writable"
    return None


_FALLBACK: dict = {}


def cache_dir() -> str:
    """Directory of the compiled libraries: ``$BHUTILS_CACHE`` or ``~/.cache/bhutils``, private to this user.

    The directory is created with mode 0700; an existing one is used only if
    it belongs to this user and nobody else may write to it, because a library
    loaded from it runs code in this process.  If neither is usable, a fresh
    private temporary directory (``tempfile.mkdtemp``, mode 0700) serves this
    process, and :func:`status` says why; a shared, predictable path under
    /tmp is never used.
    """
    d = os.environ.get("BHUTILS_CACHE")
    if not d:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        d = os.path.join(base, "bhutils")
    with _LOCK:
        try:
            os.makedirs(d, mode=0o700, exist_ok=True)
            why = _private(d)
        except OSError as exc:
            why = f"it cannot be created ({exc})"
        if why is None:
            return d
        if "dir" not in _FALLBACK:
            _FALLBACK["dir"] = tempfile.mkdtemp(prefix="bhutils-")
            _FALLBACK["why"] = f"the cache {d} is not used: {why}; this process compiles into {_FALLBACK['dir']}"
            _STATE["cache_warning"] = _FALLBACK["why"]
        return _FALLBACK["dir"]


def _compiler() -> list[str]:
    return shlex.split(os.environ.get("CC", "cc"))


def status() -> dict:
    """``{"backend": "native" | "casadi-vm" | None, "reason": str, "cache": path}``; None before first use.

    ``cache_warning`` says why the configured cache directory was not used, and
    ``repaired`` lists damaged cached libraries that were rebuilt.
    """
    return dict(_STATE, cache=cache_dir())


class VMFunction:
    """A ``casadi.Function`` called through CasADi's virtual machine, returning dense NumPy arrays."""

    backend = "casadi-vm"

    def __init__(self, fn):
        self.fn = fn
        self.name = fn.name()
        self.n_in, self.n_out = fn.n_in(), fn.n_out()

    def __call__(self, *args) -> tuple[np.ndarray, ...]:
        with _LOCK:  # one casadi.Function object is not called from two threads at once
            out = self.fn(*args)
        if self.n_out == 1:
            out = (out,)
        return tuple(np.array(o, dtype=float).reshape(self.fn.size_out(i)) for i, o in enumerate(out))

    def bind_first(self, *rest, ode: bool = False) -> Callable:
        """``x ↦`` the first output, flattened, with the other inputs fixed to ``rest`` (``(t, x) ↦`` if ``ode``)."""
        fn = self.fn

        def call(x):
            return np.asarray(fn(x, *rest)[0] if self.n_out > 1 else fn(x, *rest), dtype=float).ravel(order="F")

        if not ode:
            return call
        return lambda _t, x: call(x)

    def __repr__(self):
        return f"VMFunction({self.name!r})"


class NativeFunction:
    """A compiled ``casadi.Function``: same inputs, dense NumPy outputs (shape ``fn.size_out(i)``).

    Inputs are anything NumPy can turn into an array with the number of
    elements of the corresponding (dense) input, read in column-major order as
    CasADi does; scalars broadcast only where the input is 1 × 1.
    """

    backend = "native"

    def __init__(self, fn, library: str):
        self.fn = fn
        self.name = fn.name()
        self.library = library
        self._lib = ctypes.CDLL(library)
        self._c = getattr(self._lib, self.name)
        self._c.restype = ctypes.c_int
        self._c.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self.n_in, self.n_out = fn.n_in(), fn.n_out()
        self._in_shape = [fn.size_in(i) for i in range(self.n_in)]
        self._out_shape = [fn.size_out(i) for i in range(self.n_out)]
        self._local = threading.local()

    def _buffers(self):
        """Input and output buffers, work arrays and the argument tuple of one calling context.

        Returns (inputs, outputs, owner, pointers): ``owner`` holds every array the
        pointers refer to and must live as long as they are used.
        """
        fn = self.fn
        ibuf = [np.zeros(int(np.prod(s))) for s in self._in_shape]
        obuf = [np.zeros(int(np.prod(s))) for s in self._out_shape]
        arg = (ctypes.c_void_p * max(fn.sz_arg(), 1))(*[b.ctypes.data for b in ibuf])
        res = (ctypes.c_void_p * max(fn.sz_res(), 1))(*[b.ctypes.data for b in obuf])
        iw = np.zeros(max(fn.sz_iw(), 1), dtype=np.int64)
        w = np.zeros(max(fn.sz_w(), 1))
        ptrs = (ctypes.addressof(arg), ctypes.addressof(res), iw.ctypes.data, w.ctypes.data, 0)
        return ibuf, obuf, (ibuf, obuf, arg, res, iw, w), ptrs

    def _context(self):
        """This thread's calling context: (input buffers, input views, output views, pointers).

        Each thread gets buffers of its own, made at its first call, so that threads call one
        compiled function at the same time without a lock: the generated code keeps no state
        of its own (no static data, ``with_mem`` off), and ctypes releases the GIL during
        the call, so threads run the kernels on several cores (the shooting segments do).
        """
        ctx = getattr(self._local, "ctx", None)
        if ctx is None:
            ibuf, obuf, keep, ptrs = self._buffers()
            # Column-major views: CasADi stores matrices by columns, NumPy assigns through the view.
            iview = [b.reshape(s, order="F") for b, s in zip(ibuf, self._in_shape)]
            oview = [b.reshape(s, order="F") for b, s in zip(obuf, self._out_shape)]
            ctx = self._local.ctx = (ibuf, iview, oview, ptrs, keep)
        return ctx

    def _load(self, ibuf, i: int, a) -> None:
        """Copy input i into its buffer (the cases :meth:`__call__` does not take inline)."""
        if type(a) is np.ndarray and a.ndim == 1 and a.shape[0] == ibuf[i].shape[0]:
            ibuf[i][:] = a
            return
        a = np.asarray(a, dtype=float)
        buf = ibuf[i]
        if a.size == buf.size:
            buf[:] = a.ravel(order="F")
        elif a.size == 1:
            buf[:] = a.ravel()[0]
        else:
            raise ValueError(f"{self.name}: input {i} has {a.size} elements where {buf.size} "
                             f"(shape {self._in_shape[i]}) are expected")

    def __call__(self, *args) -> tuple[np.ndarray, ...]:
        if len(args) != self.n_in:
            raise TypeError(f"{self.name} takes {self.n_in} inputs; got {len(args)}")
        ibuf, iview, oview, ptrs, _ = self._context()
        for i, a in enumerate(args):
            ta = type(a)
            if ta is np.ndarray and a.shape == iview[i].shape:
                iview[i][...] = a
            elif ta is float and ibuf[i].shape[0] == 1:
                ibuf[i][0] = a
            else:
                self._load(ibuf, i, a)
        flag = self._c(*ptrs)
        out = tuple([v.copy() for v in oview])
        if flag:
            raise RuntimeError(f"the compiled function {self.name} returned error flag {flag}")
        return out

    def bind_first(self, *rest, ode: bool = False) -> Callable:
        """``x ↦`` the first output, flattened, with the other inputs fixed to ``rest``.

        The lean path for an ODE right-hand side called thousands of times:
        the binding has buffers of its own, so the fixed inputs are copied
        once and no lock is taken (one binding must not be called from two
        threads at once).  ``ode=True`` gives the ``(t, x) ↦`` signature of
        :func:`scipy.integrate.solve_ivp`.
        """
        if len(rest) != self.n_in - 1:
            raise TypeError(f"{self.name} takes {self.n_in} inputs; bind_first got {len(rest)} besides x")
        ibuf, obuf, keep, ptrs = self._buffers()  # the closure owns the memory the pointers refer to
        for b, r in zip(ibuf[1:], rest):
            r = np.asarray(r, dtype=float).ravel(order="F")
            if r.size != b.size:
                raise ValueError(f"{self.name}: a bound input has {r.size} elements where {b.size} are expected")
            b[:] = r
        x_buf, out, c, name = ibuf[0], obuf[0], self._c, self.name

        def call(x, _keep=keep):
            x_buf[:] = x
            if c(*ptrs):
                raise RuntimeError(f"the compiled function {name} returned an error flag")
            return out.copy()

        if not ode:
            return call
        return lambda _t, x: call(x)

    def __repr__(self):
        return f"NativeFunction({self.name!r}, {self.library!r})"


def _dense_version(fn):
    """The same function with every output densified (generated code writes nonzeros only)."""
    import casadi as ca

    if all(fn.sparsity_out(i).is_dense() for i in range(fn.n_out())) and \
            all(fn.sparsity_in(i).is_dense() for i in range(fn.n_in())):
        return fn
    ins = [ca.MX.sym(fn.name_in(i), fn.size_in(i)) for i in range(fn.n_in())]
    outs = fn.call(ins)
    return ca.Function(fn.name(), ins, [ca.densify(o) for o in outs],
                       [fn.name_in(i) for i in range(fn.n_in())], [fn.name_out(i) for i in range(fn.n_out())])


_ELF = b"\x7fELF"


def _digest(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _intact(lib: str) -> str | None:
    """Why a cached library must not be loaded (None if it may): missing checksum, wrong owner, damage.

    ``ctypes.CDLL`` on a truncated library can kill the process (SIGBUS while
    mapping it), so a library is loaded only if its SHA-256 equals the one
    recorded beside it when it was built.
    """
    side = lib + ".sha256"
    try:
        st = os.stat(lib)
        with open(side) as fh:
            recorded = fh.read().strip()
    except OSError as exc:
        return f"no checksum ({exc.strerror})"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return "it belongs to another user"
    if st.st_mode & 0o022:
        return "it is writable by group or others"
    with open(lib, "rb") as fh:
        if fh.read(4) != _ELF:
            return "it is not a shared library (no ELF header)"
    if _digest(lib) != recorded:
        return "its checksum does not match (truncated or modified)"
    return None


class _Job:
    """One compiler run in a child process, writing a library into the cache (see :func:`_begin`).

    :meth:`wait` finishes it: the checksum beside the library, then both renamed into place.
    A job that is interrupted (Ctrl-C while waiting) or dropped unfinished kills its compiler
    and removes its temporary files.
    """

    def __init__(self, proc, lib: str, files: tuple[str, str, str, str], command: str):
        self.proc, self.lib, self.files, self.command = proc, lib, files, command
        self.pid = os.getpid()
        self._finalizer = weakref.finalize(self, _abandon, proc, files, self.pid)

    def ours(self) -> bool:
        """Started by this process: a forked child must neither wait for its parent's compiler nor touch its files."""
        return self.pid == os.getpid()

    def done(self) -> bool:
        return self.proc.poll() is not None

    def wait(self) -> str:
        _, tmp, side_tmp, err = self.files
        try:
            code = self.proc.wait()
            if code != 0:
                with open(err, errors="replace") as fh:
                    raise OSError(f"{self.command} failed: {fh.read().strip()[:500]}")
            os.chmod(tmp, 0o700)
            with open(side_tmp, "w") as fh:
                fh.write(_digest(tmp))
            os.replace(side_tmp, self.lib + ".sha256")
            os.replace(tmp, self.lib)  # atomic: concurrent builders of the same source are harmless
        finally:
            self._finalizer()  # kills the compiler if it still runs (an interrupted wait), removes the files
        return self.lib


def _abandon(proc, files, pid: int) -> None:
    """Stop the compiler (if it still runs) and remove the job's temporary files (in the process that started it)."""
    if os.getpid() != pid:
        return
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the compiler driver and its cc1 and as
        except OSError:
            proc.kill()
        proc.wait()
    _remove(files)


def _remove(files) -> None:
    for f in files:
        if os.path.exists(f):
            os.remove(f)


def _begin(fns, name: str):
    """The cached library holding ``fns`` (its path), or a :class:`_Job` compiling it now.

    The library and its checksum are written to temporary files in the cache and renamed
    into place (atomic), the checksum first; a damaged or unverifiable cached library is
    removed and rebuilt.
    """
    import casadi as ca

    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False, "with_mem": False})
    for fn in fns:
        cg.add(fn)
    source = cg.dump()
    cc = _compiler()
    flags = _cflags(source)
    key = hashlib.sha256("\0".join([source, ca.__version__, " ".join(cc), " ".join(flags)]).encode()).hexdigest()
    d = cache_dir()
    lib = os.path.join(d, f"{name}-{key[:20]}.so")
    if os.path.exists(lib):
        why = _intact(lib)
        if why is None:
            return lib
        _STATE["repaired"] = _STATE.get("repaired", []) + [f"{os.path.basename(lib)}: {why}; rebuilt"]
        for f in (lib, lib + ".sha256"):
            try:
                os.remove(f)
            except OSError:
                pass
    fd, src = tempfile.mkstemp(suffix=".c", dir=d)
    with os.fdopen(fd, "w") as fh:
        fh.write(source)
    files = (src, src[:-2] + ".so", src[:-2] + ".sha256", src[:-2] + ".err")
    try:
        # The compiler's messages go to a file: a pipe that nobody reads while it runs could fill and stall it.
        with open(files[3], "w") as err:
            # A session of its own: Ctrl-C in a terminal reaches the caller, which then stops the compiler
            # and its children as one group (:func:`_abandon`).
            proc = subprocess.Popen([*cc, *flags, "-o", files[1], src, "-lm"], stdout=subprocess.DEVNULL,
                                    stderr=err, stdin=subprocess.DEVNULL, start_new_session=True)
    except BaseException:
        _remove(files)
        raise
    return _Job(proc, lib, files, " ".join(cc))


class Build:
    """Compiled functions that may still be compiling (:func:`start_build`).

    :meth:`done` says whether :meth:`functions` would return at once; :meth:`functions`
    waits for the compiler and loads the library, or falls back to CasADi's virtual
    machine with the reason in :func:`status`.  It may be called from several threads.
    """

    def __init__(self, fns, name: str, dense=None, job=None, reason: str | None = None):
        self._fns, self._name, self._dense, self._job, self._reason = fns, name, dense, job, reason
        self._out = None
        self._lock = threading.Lock()

    def done(self) -> bool:
        job = self._job
        return self._out is not None or not isinstance(job, _Job) or not job.ours() or job.done()

    def functions(self) -> list:
        with self._lock:
            if self._out is None:
                self._out = self._load()
            return self._out

    def _library(self) -> str:
        """The library's path, after this process's compiler run; one is started where none is (an
        earlier wait was interrupted and its compiler killed, or the run is a forked parent's)."""
        job = self._job
        if job is None or (isinstance(job, _Job) and not job.ours()):
            job = self._job = _begin(self._dense, self._name)
        if not isinstance(job, _Job):
            return job  # found intact in the cache
        try:
            return job.wait()
        except KeyboardInterrupt:
            self._job = None
            raise

    def _load(self) -> list:
        if self._reason is None:
            try:
                lib = self._library()
                out = [NativeFunction(f, lib) for f in self._dense]
                _STATE.update(backend="native", reason=f"compiled with {' '.join(_compiler())} {' '.join(_CFLAGS)} "
                                                       f"({_OPT_LEVELS[0][1]}; {_OPT_LEVELS[1][1]}, {_OPT_LEVELS[2][1]} for "
                                                       f"sources over {_OPT_LEVELS[0][0]}, {_OPT_LEVELS[1][0]} "
                                                       "characters)")
                return out
            except (OSError, AttributeError, subprocess.SubprocessError) as exc:
                self._reason = f"no native code: {exc}"
        _STATE.update(backend="casadi-vm", reason=self._reason)
        return [VMFunction(_vm_version(f)) for f in self._fns]


def start_build(fns, name: str) -> Build:
    """Begin compiling several ``casadi.Function`` objects into one library, without waiting.

    The compiler runs in a child process, so the caller can go on meanwhile (the solver
    solves its seeding collocations); :meth:`Build.functions` gives what :func:`native_many`
    returns.  A library found intact in the cache is ready at once.
    """
    if os.environ.get("BHUTILS_NATIVE", "1").strip().lower() in ("0", "no", "false", "off"):
        return Build(fns, name, reason="disabled by BHUTILS_NATIVE=0")
    dense = [_dense_version(f) for f in fns]
    try:
        return Build(fns, name, dense, _begin(dense, name))
    except (OSError, AttributeError, subprocess.SubprocessError) as exc:
        return Build(fns, name, reason=f"no native code: {exc}")


def native(fn):
    """Compile ``fn`` (a ``casadi.Function``) to machine code, or fall back to the CasADi VM.

    The fallback happens when ``BHUTILS_NATIVE=0`` or the compiler fails; the
    reason is in :func:`status`.
    """
    return native_many([fn], fn.name())[0]


def native_many(fns, name: str) -> list:
    """Compile several ``casadi.Function`` objects into one library (one compiler run).

    Returns one :class:`NativeFunction` per function, or :class:`VMFunction`
    objects for all of them if native code is disabled or fails.  Function
    names must be distinct C identifiers.
    """
    return start_build(fns, name).functions()


def _vm_version(fn):
    """For the virtual machine an SX expansion of an MX graph evaluates several times faster."""
    try:
        return fn.expand()
    except RuntimeError:
        return fn
