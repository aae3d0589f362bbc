"""Compact JSON for telemetry and logs that never fails on NaN/Inf (they become null).

JSON has no NaN; MAVLink messages carry them on purpose (ODOMETRY's "covariance unknown"), so
both the Zenoh bridge and the MCAP writer encode through here.
"""

from __future__ import annotations

import json
import math
from typing import Any


def dumps(obj: Any) -> bytes:
    """``obj`` as compact UTF-8 JSON, non-finite floats as null, bytes as lists of ints."""
    try:
        return strict_dumps(obj)
    except (ValueError, TypeError):
        return sanitized_dumps(obj)


def strict_dumps(obj: Any) -> bytes:
    """Compact UTF-8 JSON of plain finite data; ValueError on NaN/Inf, TypeError on bytes etc."""
    return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()


def sanitized_dumps(obj: Any) -> bytes:
    """The slow path of :func:`dumps`, for data known to hold NaN/Inf or bytes."""
    flat = finite_flat(obj) if isinstance(obj, dict) else None
    return json.dumps(flat if flat is not None else finite(obj), separators=(",", ":")).encode()


def finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (recursively)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    if isinstance(obj, (bytes, bytearray)):
        return list(obj)
    return obj


def finite_flat(d: dict[str, Any]) -> dict[str, Any] | None:
    """Fast path of :func:`finite` for flat dicts of scalars and scalar lists (every decoded
    MAVLink message); None when ``d`` is not flat."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        t = type(v)
        if t is float:
            out[k] = v if v - v == 0.0 else None
        elif t is list:
            if any(type(x) in (dict, list, tuple, bytes, bytearray) for x in v):
                return None
            out[k] = [x if type(x) is not float or x - x == 0.0 else None for x in v]
        elif t in (int, str, bool) or v is None:
            out[k] = v
        else:
            return None
    return out
