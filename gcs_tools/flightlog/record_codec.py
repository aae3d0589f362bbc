"""Fixed-layout records in the flight log (``/controller``, ``/estimator``, ``/setpoint``) as
ROS 2 CDR with a ``ros2msg`` schema (docs/logging.md §2).

Why: the controller record is 57 float64 at the control rate. As JSON it was ~1.5 KB a record,
half the log's bytes, most of what zstd compressed and most of what ``log summary`` parsed.
As CDR it is a 4-byte encapsulation header and one ``struct`` pack: 476 bytes, and Foxglove
decodes it natively from the channel's ``ros2msg`` schema (plots by field name, as before).

Layout (little-endian CDR, ``00 01 00 00``; offsets after the header, naturally aligned):
``int64 t_us`` at 0, ``builtin_interfaces/Time timestamp`` (int32 sec, uint32 nanosec) at 8,
then one ``float64`` per declared field, in the channel's ``fields`` order, from 16. NaN stays
NaN (JSON wrote null, read back as NaN: the same columns).

Logs written before this change hold JSON records (message encoding ``json``);
:func:`decode_record` reads both.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from functools import cache

import orjson

ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
CDR_LE = b"\x00\x01\x00\x00"
_TIME_DEF = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_SEPARATOR = "=" * 80 + "\n"


def schema_name(topic: str) -> str:
    """The ros2msg type name of record topic ``topic`` (e.g. ``marscoax_msgs/msg/Controller``)."""
    return "marscoax_msgs/msg/" + "".join(p.capitalize() for p in topic.split("_"))


def ros2msg_schema(fields: Sequence[str]) -> str:
    """The ``ros2msg`` definition of a record with ``fields`` (with its one dependency)."""
    lines = ["int64 t_us", "builtin_interfaces/Time timestamp", *(f"float64 {f}" for f in fields)]
    return "\n".join(lines) + "\n" + _SEPARATOR + _TIME_DEF


_HEAD = struct.Struct("<4sqiI")  # header, t_us, timestamp.sec, timestamp.nanosec; the fields follow


@cache
def _struct(n_fields: int) -> struct.Struct:
    return struct.Struct(_HEAD.format + f"{n_fields}d")


@cache
def _doubles(n_fields: int) -> struct.Struct:
    return struct.Struct(f"<{n_fields}d")


def encode_record(t_us: int, values: Sequence[float]) -> bytes:
    """One record's CDR bytes (``timestamp`` = ``t_us`` as seconds and nanoseconds)."""
    return encode_record_raw(t_us, _doubles(len(values)).pack(*values))


def encode_record_raw(t_us: int, doubles: bytes) -> bytes:
    """``encode_record`` of values given as their little-endian float64 bytes (what a Zenoh
    record batch carries, ``marscoax_base.zenoh_batch.decode_record_batch_raw``): no unpack
    and pack again, the same bytes."""
    t = int(t_us)
    return _HEAD.pack(CDR_LE, t, t // 1_000_000, (t % 1_000_000) * 1000) + doubles


def unpack_doubles(doubles: bytes) -> tuple[float, ...]:
    """The values of ``encode_record_raw``'s ``doubles``."""
    return _doubles(len(doubles) // 8).unpack(doubles)


def decode_record(encoding: str, fields: Sequence[str], data: bytes) -> tuple[int, tuple[float, ...]]:
    """``(t_us, values in fields order)`` of one logged record, CDR or (older logs) JSON; a field
    a JSON record lacks or holds as null is NaN. Raises ValueError on bytes that do not fit."""
    if encoding == ENCODING:
        s = _struct(len(fields))
        if len(data) != s.size or data[:4] != CDR_LE:
            raise ValueError(f"CDR record of {len(data)} bytes, {s.size} expected for {len(fields)} fields")
        head = s.unpack(data)
        return head[1], head[4:]
    try:
        body = orjson.loads(data)
    except orjson.JSONDecodeError:  # a NaN literal from an older writer
        import json

        body = json.loads(data)
    nan = math.nan
    values = []
    for k in fields:
        v = body.get(k)
        values.append(nan if v is None else float(v))
    return body["t_us"], tuple(values)


def record_size(n_fields: int) -> int:
    """Bytes of one CDR record with ``n_fields`` fields."""
    return _struct(n_fields).size
