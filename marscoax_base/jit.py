"""Compile the project's own pure functions with numba, unchanged (docs/design.md §4.1, docs/campaigns.md "Speed").

``compiled(fn)`` returns a numba ``njit`` version of ``fn`` built from *the same code object*: the
function's globals are copied and every global that is one of this project's plain functions is
replaced by its compiled version (recursively), so what the SITL's plant and the campaign's
flight run compiled is exactly the code the processes run in Python; nothing is restated.
Stand-ins, exact:

- ``math.remainder`` (``marscoax_base.frames.wrap_pi``), which numba lacks: CPython's own
  algorithm (fmod-based; the remainder is exactly representable, so any correct implementation
  gives the same bits);
- ``marscoax_base.numeric.norm2`` (``math.hypot``): CPython's own algorithm, which the libm's
  hypot that numba calls differs from in the last bit now and then; checked against
  ``math.hypot`` on 20,000 pairs when first compiled in a process (a mismatch: no twin);
- whatever a caller registers with ``register_standin`` before its first compile (the ground
  tools register ``wire_codec.f32``'s float32 cast).

``HotPath`` is how the two processes use it: a callable that runs ``fn`` itself until it has
the compiled twin (loaded from the disk cache before the process's loop, or built in a background
thread when asked), then the twin, and ``fn`` again for any call whose compiled result is not one
Python would have returned (a non-finite value, where Python may have raised instead) or whose
argument types were not compiled for.

numba is imported only on first use (~0.35 s per process, measured). Compiled code is cached on
disk (``cache=True``), a directory per root named by a hash of the source file of every function
it reaches, so a change anywhere in the chain invalidates it (numba itself only checks the file of the outermost
function). ``MARSCOAX_JIT=0`` disables compiling (``available()`` is then False).
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import threading
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

_OWN = ("autopilot", "sitl", "marscoax_base", "gcs_tools")
# process-wide memo of what was compiled (a compiled function is a property of its code, not state)
_compiled: dict[Any, Any] = {}
_standins: dict[Any, Callable[..., Any]] = {}
_lock = threading.RLock()
_setup_done = False


def available() -> bool:
    """numba importable and not disabled by ``MARSCOAX_JIT=0``."""
    if os.environ.get("MARSCOAX_JIT", "1") == "0":
        return False
    try:
        _numba()
    except ImportError:
        return False
    return True


def _numba() -> Any:
    """numba, imported with this module's settings in the environment first: numba re-reads its
    ``NUMBA_*`` variables at every compile and, when one changed since its import, resets all its
    config (``CACHE_DIR`` too), so they are set before the import and never changed after."""
    # LLVM at -O1 unless set: a cold compile of the flight loop 2.5x cheaper than numba's -O3, the
    # flight within a few % (docs/campaigns.md, measured); no fast-math either way (bit-identical)
    os.environ.setdefault("NUMBA_OPT", "1")
    import numba

    return numba


def register_standin(fn: Callable[..., Any], impl: Callable[..., Any]) -> None:
    """Compile ``impl`` wherever compiled code calls ``fn`` (``impl`` must give ``fn``'s results
    exactly). Register before the process's first ``compiled`` call: the cache directory hashes
    the stand-ins' files then."""
    with _lock:
        if fn in _compiled or fn in _standins:
            return
        _standins[fn] = impl
        if _setup_done:  # (late: compiled into the directory already chosen)
            from numba import njit

            _compiled[fn] = njit(cache=True)(impl)


def _own_functions(fn: Callable[..., Any], seen: dict[Any, None]) -> None:
    """Every project function reachable from ``fn`` through its globals (into ``seen``, in order)."""
    if fn in seen:
        return
    seen[fn] = None
    for name in _names(fn.__code__):
        obj = fn.__globals__.get(name)
        if isinstance(obj, types.FunctionType) and obj.__module__.split(".")[0] in _OWN:
            _own_functions(obj, seen)


def _names(code: types.CodeType) -> set[str]:
    names = set(code.co_names)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            names |= _names(c)
    return names


def cache_dir(root: Callable[..., Any]) -> Path:
    """Where the compiled ``root`` and everything it calls is cached: a hash of numba's and
    Python's versions and of every source file involved (``MARSCOAX_NUMBA_CACHE`` moves the base)."""
    from importlib.metadata import version

    seen: dict[Any, None] = {}
    _own_functions(root, seen)
    h = hashlib.sha256(f"{version('numba')} {sys.version}".encode())
    files = {Path(fn.__code__.co_filename) for fn in seen} | {Path(__file__)}
    files |= {Path(_standins[fn].__code__.co_filename) for fn in seen if fn in _standins}
    for f in sorted(files):
        h.update(str(f).encode())
        h.update(f.read_bytes())
    base = Path(os.environ.get("MARSCOAX_NUMBA_CACHE", Path.home() / ".cache" / "marscoax" / "numba"))
    return base / h.hexdigest()[:16]


def _setup() -> None:
    """Register the stand-ins with numba (once per process)."""
    global _setup_done
    if _setup_done:
        return
    from numba import njit
    from numba.extending import overload

    @overload(math.remainder)
    def _remainder(x, y):  # type: ignore[no-untyped-def]  # CPython's own algorithm (docs/campaigns.md, Speed)
        def impl(x, y):  # type: ignore[no-untyped-def]  # (numba wants the typing signature's names, unannotated)
            if not (math.isfinite(x) and math.isfinite(y)):
                if math.isnan(x):
                    return x
                if math.isnan(y):
                    return y
                return math.nan if math.isinf(x) else x
            if y == 0.0:
                return math.nan
            absx = abs(x)
            absy = abs(y)
            m = np.fmod(absx, absy)
            c = absy - m
            if m < c:
                r = m
            elif m > c:
                r = -c
            else:
                r = m - 2.0 * np.fmod(0.5 * (absx - m), absy)
            return math.copysign(1.0, x) * r
        return impl

    for fn, impl in _standins.items():
        _compiled[fn] = njit(cache=True)(impl)
    _setup_done = True


_DBL_MIN = 2.2250738585072014e-308


def _two_product(a: float, b: float) -> tuple[float, float]:
    """(p, e) with p + e == a * b exactly (Veltkamp-Dekker; no overflow or underflow here)."""
    p = a * b
    t = 134217729.0 * a
    ah = t - (t - a)
    al = a - ah
    t = 134217729.0 * b
    bh = t - (t - b)
    bl = b - bh
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _norm_scaled(ax: float, ay: float, mx: float) -> float:
    """CPython's ``vector_norm`` for two finite non-negative values, max ``mx`` > 0, normal."""
    _m, e = math.frexp(mx)
    scale = math.ldexp(1.0, -e)
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for v in (ax * scale, ay * scale):   # lossless scaling, then lossless squares, compensated sum
        hi, lo = _two_product(v, v)
        s = csum + hi
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _two_product(-h, h)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    return (h + (csum - 1.0 + (frac1 + frac2)) / (2.0 * h)) / scale   # differential correction


def _hypot_cpython(x: float, y: float) -> float:
    """``math.hypot(x, y)`` as CPython computes it (Modules/mathmodule.c ``math_hypot`` and
    ``vector_norm``, 3.11 to 3.14: scaled, error-free squares, compensated sum, one Newton
    correction; correctly rounded), for compiled code. The products are Dekker's rather than
    CPython's fma: both give the exact error term, so the same bits (checked at build time)."""
    ax, ay = abs(x), abs(y)
    if math.isinf(ax) or math.isinf(ay):
        return math.inf
    if math.isnan(ax) or math.isnan(ay):
        return math.nan
    mx = ax if ax >= ay else ay
    if mx == 0.0:
        return mx
    if math.frexp(mx)[1] < -1023:   # deep subnormal max: normalise first, as CPython does
        return _DBL_MIN * _norm_scaled(ax / _DBL_MIN, ay / _DBL_MIN, mx / _DBL_MIN)
    return _norm_scaled(ax, ay, mx)


def _check_hypot(twin: Callable[[float, float], float], n: int = 20_000) -> None:
    """The compiled stand-in against this interpreter's ``math.hypot`` (exact equality) over ``n``
    seeded pairs from 1e-12 to 1e12 and mixed scales; raises if one differs (no twin then)."""
    rng = np.random.default_rng(20261225)
    mags = np.exp(rng.uniform(-28.0, 28.0, (n, 2))) * rng.choice((-1.0, 1.0), (n, 2))
    mags[: n // 2] = rng.uniform(-20.0, 20.0, (n // 2, 2))
    for x, y in mags.tolist():
        if twin(x, y) != math.hypot(x, y):
            raise RuntimeError(f"compiled hypot differs from math.hypot at ({x!r}, {y!r})")


def compiled(fn: Callable[..., Any]) -> Any:
    """The numba-compiled ``fn`` (same code object; project globals compiled recursively).

    Each root caches in its own directory, ``cache_dir(fn)``: a process that compiles several
    roots (a test, a benchmark) writes each where a process compiling only that root (the SITL,
    the autopilot) looks for it. What an earlier root compiled is reused, not recompiled."""
    with _lock:
        got = _compiled.get(fn)
        if got is not None:
            return got
        numba = _numba()
        # numba reads CACHE_DIR when a dispatcher is made (njit), not when it compiles: every
        # dispatcher made below, under the lock, caches into this root's directory. The variable
        # too: a compile running meanwhile in another thread re-reads the environment
        where = str(cache_dir(fn))
        os.environ["NUMBA_CACHE_DIR"] = where
        numba.config.CACHE_DIR = where  # type: ignore[attr-defined]
        return _compiled_locked(fn)


def _compiled_locked(fn: Callable[..., Any]) -> Any:
    got = _compiled.get(fn)
    if got is not None:
        return got
    numba = _numba()
    if not _setup_done:
        _setup()
        got = _compiled.get(fn)
        if got is not None:
            return got
    from marscoax_base.numeric import norm2

    if fn is norm2:  # its stand-in, checked (once per process, when first needed)
        twin = _compiled_locked(_hypot_cpython)
        _check_hypot(twin)
        _compiled[norm2] = twin
        return twin
    glb = dict(fn.__globals__)
    for name in _names(fn.__code__):
        obj = fn.__globals__.get(name)
        if isinstance(obj, types.FunctionType) and obj.__module__.split(".")[0] in _OWN:
            glb[name] = _compiled_locked(obj)
    clone = types.FunctionType(fn.__code__, glb, fn.__name__, fn.__defaults__, fn.__closure__)
    clone.__module__ = fn.__module__
    clone.__qualname__ = fn.__qualname__
    clone.__doc__ = fn.__doc__
    got = numba.njit(cache=True, nogil=True)(clone)  # nogil: a Dask worker's profiler thread runs beside it
    _compiled[fn] = got
    return got


def built_marker(root: Callable[..., Any]) -> Path:
    """A file in ``root``'s cache directory saying its twin was built there (a ``HotPath`` that
    does not build may load it)."""
    return cache_dir(root) / f"{root.__module__}.{root.__qualname__}.built"


class HotPath:
    """``fn``, and its compiled twin once it has one (docs/design.md §4.1).

    ``load(*args)`` takes the twin for the argument types of ``args`` from the disk cache, on the
    caller's thread, only where an earlier build left it (``built_marker``); without one, ``fn``
    serves every call (status 'not built'). ``start(*args)`` builds it (one call of the pure
    ``fn`` with them, result discarded) in a daemon thread: a cold compile is seconds of pure
    Python holding the GIL, so a lockstep flight that builds runs ~4x slower meanwhile
    (docs/logging.md §6d), and the processes build only when asked (``--jit-build``). Either
    way compiling is then disabled, so a call with other types never compiles on the caller's
    thread: it runs ``fn`` (numba's exact conversions, int to float, still reach the twin).
    Until the twin is ready every call runs ``fn``. After, a call runs the twin and keeps its
    result when ``usable(result)`` (the caller's test that the result is one ``fn`` returns too:
    numba gives NaN where CPython's math raises); otherwise it runs ``fn`` with the same arguments
    (pure: nothing happened), so the caller sees exactly what ``fn`` does, exceptions included.
    """

    def __init__(self, fn: Callable[..., Any], usable: Callable[[Any], bool]) -> None:
        self.fn = fn
        self._usable = usable
        self.not_built = False                  # load() found nothing built to load
        self._twin: Callable[..., Any] | None = None
        self.calls = 0               # calls so far
        self.compiled_calls = 0      # calls the twin answered
        self.python_calls = 0        # calls ``fn`` answered after the twin was ready (the fall-backs)
        self.ready_at_call: int | None = None   # the call from which the twin served
        self.build_s: float | None = None       # wall time the thread took (import, compile or cache load)
        self.error: str | None = None           # why there is no twin
        self.off = False                        # numba missing or MARSCOAX_JIT=0 (found by load or start)
        self._thread: threading.Thread | None = None

    @property
    def status(self) -> str:
        """'python' (never loaded or started), 'off' (MARSCOAX_JIT=0 or no numba), 'not built'
        (loaded, nothing in the cache), 'building', 'compiled', or 'failed: <why>'."""
        if self.off:
            return "off"
        if self.error is not None:
            return f"failed: {self.error}"
        if self._twin is not None:
            return "compiled"
        if self._thread is not None:
            return "building"
        return "not built" if self.not_built else "python"

    def load(self, *args: Any) -> bool:
        """Load the twin for ``args``' types now, on the caller's thread, when an earlier build left
        it in the disk cache (``built_marker``): ~0.2-0.5 s with numba's import, so a process does it
        before its loop, where no step waits. Without a marker nothing is imported or compiled
        (status 'not built'). True when the twin is ready."""
        if self._twin is not None or self._thread is not None or self.error is not None or self.off:
            return self._twin is not None
        if os.environ.get("MARSCOAX_JIT", "1") == "0":
            self.off = True
            return False
        try:
            if not built_marker(self.fn).exists():
                self.not_built = True
                return False
        except Exception:  # numba not installed (its version is part of the cache's name)
            self.off = True
            return False
        if not available():
            self.off = True
            return False
        self._build(*args)
        return self._twin is not None

    def start(self, *args: Any) -> None:
        """Build the twin for ``args``' types in the background (once; no-op without numba)."""
        if self._twin is not None or self._thread is not None or self.error is not None or self.off:
            return
        if not available():
            self.off = True
            return
        self._thread = threading.Thread(target=self._build, args=args, name=f"jit-{self.fn.__name__}", daemon=True)
        self._thread.start()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the build thread is done (tests, benchmarks); True when the twin is ready."""
        if self._thread is not None:
            self._thread.join(timeout_s)
        return self._twin is not None

    def _build(self, *args: Any) -> None:
        import time

        t0 = time.perf_counter()
        try:
            marker = built_marker(self.fn)
            twin = compiled(self.fn)
            twin(*args)
            twin.disable_compile()
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.touch()
        except Exception as exc:  # no twin: fn serves every call (reported in the process's summary)
            self.error = f"{type(exc).__name__}: {str(exc).splitlines()[0][:160] if str(exc) else ''}"
            return
        self.build_s = time.perf_counter() - t0
        self._twin = twin

    def __call__(self, *args: Any) -> Any:
        self.calls += 1
        twin = self._twin
        if twin is None:
            return self.fn(*args)
        if self.ready_at_call is None:
            self.ready_at_call = self.calls
        try:
            out = twin(*args)
        except Exception:  # types not compiled for, or an error fn raises too: fn decides
            out = None
        if out is not None and self._usable(out):
            self.compiled_calls += 1
            return out
        self.python_calls += 1
        return self.fn(*args)

    def brief(self) -> str:
        """One token for a log line: 'compiled@call<N>(fallbacks=<F>,build=<S>s)', or the status."""
        if self.ready_at_call is None:
            return self.status.replace(" ", "_")
        return f"compiled@call{self.ready_at_call}(fallbacks={self.python_calls},build={self.build_s:.2f}s)"

    def report(self) -> dict[str, Any]:
        """For a process summary: status, calls answered compiled and in Python, build time."""
        return {"status": self.status, "calls": self.calls, "compiled_calls": self.compiled_calls,
                "python_fallbacks": self.python_calls, "ready_at_call": self.ready_at_call,
                "build_s": self.build_s}
