"""Compact JSON for telemetry and logs that never fails on NaN/Inf (they become null).

JSON has no NaN; MAVLink messages carry them on purpose (ODOMETRY's "covariance unknown"), so
both the Zenoh bridge and the MCAP writer encode through here.

The encoder is orjson (Rust): 10-14x faster than the standard library's ``json.dumps`` on our
records (docs/logging.md has the measurement), and it already writes NaN/Inf as null. What it
refuses (bytes, integers beyond 64 bits, non-string keys) goes through :func:`finite` and the
standard library instead, so nothing a caller passes today fails.
"""

from __future__ import annotations

import json
import math
from typing import Any

import orjson


def dumps(obj: Any) -> bytes:
    """``obj`` as compact UTF-8 JSON, non-finite floats as null, bytes as lists of ints."""
    try:
        return orjson.dumps(obj)
    except TypeError:
        return sanitized_dumps(obj)


def sanitized_dumps(obj: Any) -> bytes:
    """The slow path of :func:`dumps`, for data orjson refuses (bytes, huge ints, odd keys)."""
    return json.dumps(finite(obj), separators=(",", ":")).encode()


def finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (recursively), bytes as int lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    if isinstance(obj, (bytes, bytearray)):
        return list(obj)
    return obj
