"""The campaign's compiled functions: ``marscoax_base.jit`` plus the wire's float32 stand-in.

``compiled(fn)`` is ``marscoax_base.jit.compiled`` (the project's own function, same code object,
project globals compiled recursively; docs/campaigns.md "Speed") with one more exact stand-in
registered first: ``wire_codec.f32`` (struct packing), numpy's float32 cast, the same IEEE
round-to-nearest, with the OverflowError struct raises for a finite value past float32's range.
``MARSCOAX_JIT=0`` disables the compiled path (``available()`` is then False).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from gcs_tools.research import wire_codec
from marscoax_base import jit as base_jit
from marscoax_base.jit import available

__all__ = ["available", "compiled"]


def _f32_cast(x: float) -> float:
    """``wire_codec.f32`` for compiled code: the float32 cast struct packing does."""
    y = np.float32(x)
    if np.isinf(y) and not np.isinf(x):
        raise OverflowError("float too large to pack with f format")
    return np.float64(y)  # (numba types float(float32) as float32: the decoder would then compute in float32)


def compiled(fn: Callable[..., Any]) -> Any:
    """The numba-compiled ``fn``, ``wire_codec.f32`` compiled as its float32 cast."""
    base_jit.register_standin(wire_codec.f32, _f32_cast)
    return base_jit.compiled(fn)
