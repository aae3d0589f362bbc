"""Integer limits and saturating conversions for MAVLink's integer fields (one definition), and
the plane norm the controller's envelope takes.

A value that does not fit is clamped, never wrapped or raised: NaN becomes 0, +-inf the
nearest limit. ``clamp_i32`` is symmetric (+-(2^31 - 1)), as MAVLink's degE7 / mm users expect.
"""

from __future__ import annotations

import math

INT16_MIN = -32768
INT16_MAX = 32767
UINT16_MAX = 65535
INT32_MAX = 2**31 - 1


def clamp_int(v: float, lo: int, hi: int) -> int:
    """``round(v)`` saturated to [lo, hi]; NaN -> 0, +-inf -> hi / lo."""
    if not math.isfinite(v):
        return 0 if math.isnan(v) else (hi if v > 0 else lo)
    return int(max(lo, min(hi, round(v))))


def clamp_i16(v: float) -> int:
    """``v`` rounded into int16."""
    return clamp_int(v, INT16_MIN, INT16_MAX)


def clamp_i32(v: float) -> int:
    """``v`` rounded into +-(2^31 - 1)."""
    return clamp_int(v, -INT32_MAX, INT32_MAX)


def norm2(x: float, y: float) -> float:
    """|(x, y)|: ``math.hypot``. A project function so that compiled code (marscoax_base.jit)
    takes an exact stand-in for it: CPython's hypot is its own correctly rounded algorithm, and
    the libm hypot numba would call differs from it in the last bit on ~0.3 % of inputs."""
    return math.hypot(x, y)
