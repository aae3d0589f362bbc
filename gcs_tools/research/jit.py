"""Compile the project's own pure functions with numba, unchanged (docs/campaigns.md, "Speed").

``compiled(fn)`` returns a numba ``njit`` version of ``fn`` built from *the same code object*: the
function's globals are copied and every global that is one of this project's plain functions is
replaced by its compiled version (recursively), so the plant step, the controller step and the
wire's numerics that the two processes run in Python are exactly what the campaign runs compiled;
nothing is restated. Two stand-ins, both exact:

- ``math.remainder`` (``marscoax_base.frames.wrap_pi``), which numba lacks: CPython's own
  algorithm (fmod-based; the remainder is exactly representable, so any correct implementation
  gives the same bits);
- ``wire_codec.f32`` (struct packing): numpy's float32 cast, the same IEEE round-to-nearest, with
  the OverflowError struct raises for a finite value past float32's range.

numba is imported only here, on first use (the processes and most tests never import it: it costs
~0.35 s per process, measured). Compiled code is cached on disk (``cache=True``) in a directory
named by a hash of every compiled function's source file, so a change anywhere in the chain
invalidates it (numba itself only checks the file of the outermost function).
``MARSCOAX_JIT=0`` disables the compiled path (``available()`` is then False).
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

_OWN = ("autopilot", "sitl", "marscoax_base", "gcs_tools")
_compiled: dict[Any, Any] = {}
_setup_done = False


def available() -> bool:
    """numba importable and not disabled by ``MARSCOAX_JIT=0``."""
    if os.environ.get("MARSCOAX_JIT", "1") == "0":
        return False
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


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


def _cache_dir(root: Callable[..., Any]) -> Path:
    import numba

    seen: dict[Any, None] = {}
    _own_functions(root, seen)
    h = hashlib.sha256(f"{numba.__version__} {sys.version}".encode())
    for f in sorted({Path(fn.__code__.co_filename) for fn in seen} | {Path(__file__)}):  # + the stand-ins
        h.update(str(f).encode())
        h.update(f.read_bytes())
    base = Path(os.environ.get("MARSCOAX_NUMBA_CACHE", Path.home() / ".cache" / "marscoax" / "numba"))
    return base / h.hexdigest()[:16]


def _setup() -> None:
    """Register the stand-ins numba needs (once per process)."""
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

    from gcs_tools.research import wire_codec

    _compiled[wire_codec.f32] = njit(cache=True)(_f32_cast)
    _setup_done = True


def _f32_cast(x: float) -> float:
    """``wire_codec.f32`` for compiled code: the float32 cast struct packing does."""
    y = np.float32(x)
    if np.isinf(y) and not np.isinf(x):
        raise OverflowError("float too large to pack with f format")
    return np.float64(y)  # (numba types float(float32) as float32: the decoder would then compute in float32)


def compiled(fn: Callable[..., Any]) -> Any:
    """The numba-compiled ``fn`` (same code object; project globals compiled recursively)."""
    got = _compiled.get(fn)
    if got is not None:
        return got
    # LLVM at -O1 unless set: a cold compile of the flight loop 2.5x cheaper than numba's -O3, the
    # flight within a few % (docs/campaigns.md, measured); no fast-math either way (bit-identical)
    os.environ.setdefault("NUMBA_OPT", "1")
    import numba

    if not _setup_done:
        # one cache directory for everything reachable from the first root compiled in this process
        numba.config.CACHE_DIR = str(_cache_dir(fn))  # type: ignore[attr-defined]
        _setup()
        got = _compiled.get(fn)
        if got is not None:
            return got
    glb = dict(fn.__globals__)
    for name in _names(fn.__code__):
        obj = fn.__globals__.get(name)
        if isinstance(obj, types.FunctionType) and obj.__module__.split(".")[0] in _OWN:
            glb[name] = compiled(obj)
    clone = types.FunctionType(fn.__code__, glb, fn.__name__, fn.__defaults__, fn.__closure__)
    clone.__module__ = fn.__module__
    clone.__qualname__ = fn.__qualname__
    clone.__doc__ = fn.__doc__
    got = numba.njit(cache=True, nogil=True)(clone)  # nogil: a Dask worker's profiler thread runs beside it
    _compiled[fn] = got
    return got
