"""The binary batch formats of the Zenoh tap keys ``marscoax/S/tap/*`` (design §5.6).

Pure bytes (no Zenoh import): the autopilot's bridge encodes, the logger, ``marscoax monitor``
and ``log replay`` decode or re-encode, so the format has this one home.

Binary batch formats (little endian, version byte first so readers can refuse what they do not
know; ``seq`` counts batches per key from 0 so a reader can detect lost batches):

* frames:  ``<B version=1><B kind=1><I seq><H count>`` then per frame
  ``<Q t_us><B link (0 hil, 1 gcs)><B dir (0 rx, 1 tx)><H len><len bytes>``.
* records: ``<B version=1><B kind=2><I seq><H count><H n_fields><H names_len><names utf-8,
  comma separated>`` then per record ``<Q t_us><n_fields x d>``. Field names travel in every
  batch (cheap at 50 batches/s) so a late joiner needs no query.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence

BATCH_VERSION = 1
KIND_FRAMES = 1
KIND_RECORDS = 2
LINKS = ("hil", "gcs")
DIRECTIONS = ("rx", "tx")
_HEADER = struct.Struct("<BBIH")
_FRAME = struct.Struct("<QBBH")
_REC_HEADER = struct.Struct("<HH")


class BatchFormatError(ValueError):
    """A batch payload that this version cannot decode."""


def encode_frame_batch(seq: int, frames: Sequence[tuple[int, str, str, bytes]]) -> bytes:
    """Pack ``(t_us, link, direction, raw)`` tuples into one frames batch."""
    parts = [_HEADER.pack(BATCH_VERSION, KIND_FRAMES, seq & 0xFFFFFFFF, len(frames))]
    for t_us, link, direction, raw in frames:
        parts.append(_FRAME.pack(t_us, LINKS.index(link), DIRECTIONS.index(direction), len(raw)))
        parts.append(raw)
    return b"".join(parts)


def decode_frame_batch(payload: bytes) -> tuple[int, list[tuple[int, str, str, bytes]]]:
    """Inverse of ``encode_frame_batch``: ``(seq, [(t_us, link, direction, raw), ...])``."""
    version, kind, seq, count = _check_header(payload, KIND_FRAMES)
    off = _HEADER.size
    out: list[tuple[int, str, str, bytes]] = []
    view = memoryview(payload)
    for _ in range(count):
        if off + _FRAME.size > len(payload):
            raise BatchFormatError("frame header runs past the end of the batch")
        t_us, link, direction, n = _FRAME.unpack_from(payload, off)
        off += _FRAME.size
        if off + n > len(payload) or link >= len(LINKS) or direction >= len(DIRECTIONS):
            raise BatchFormatError("frame runs past the end of the batch")
        out.append((t_us, LINKS[link], DIRECTIONS[direction], bytes(view[off:off + n])))
        off += n
    return seq, out


def encode_record_batch(seq: int, fields: Sequence[str],
                        records: Sequence[tuple[int, Sequence[float]]]) -> bytes:
    """Pack ``(t_us, values)`` records sharing the layout ``fields``."""
    names = ",".join(fields).encode()
    row = _row_struct(len(fields))
    parts = [_HEADER.pack(BATCH_VERSION, KIND_RECORDS, seq & 0xFFFFFFFF, len(records)),
             _REC_HEADER.pack(len(fields), len(names)), names]
    parts.extend(row.pack(t_us, *values) for t_us, values in records)
    return b"".join(parts)


def decode_record_batch(payload: bytes) -> tuple[int, tuple[str, ...], list[tuple[int, tuple[float, ...]]]]:
    """Inverse of ``encode_record_batch``: ``(seq, field_names, [(t_us, values), ...])``."""
    seq, names, row, body = _record_rows(payload)
    return seq, names, [(r[0], r[1:]) for r in row.iter_unpack(body)]


def decode_record_batch_raw(payload: bytes) -> tuple[int, tuple[str, ...], list[tuple[int, bytes]]]:
    """``decode_record_batch`` with each record's values left as their wire bytes (``n_fields``
    little-endian float64): ``(seq, field_names, [(t_us, doubles), ...])``, checked alike. The
    logger stores them as they are (the CDR record's fields have the same bytes)."""
    seq, names, row, body = _record_rows(payload)
    size = row.size
    return seq, names, [(int.from_bytes(body[k:k + 8], "little"), body[k + 8:k + size])
                        for k in range(0, len(body), size)]


def _record_rows(payload: bytes) -> tuple[int, tuple[str, ...], struct.Struct, bytes]:
    """(seq, field names, the row struct, the rows' bytes) of a checked record batch."""
    version, kind, seq, count = _check_header(payload, KIND_RECORDS)
    off = _HEADER.size
    if off + _REC_HEADER.size > len(payload):
        raise BatchFormatError("record batch shorter than its header")
    n_fields, names_len = _REC_HEADER.unpack_from(payload, off)
    off += _REC_HEADER.size
    names = tuple(bytes(payload[off:off + names_len]).decode().split(",")) if names_len else ()
    off += names_len
    if len(names) != n_fields:
        raise BatchFormatError("field names do not match the field count")
    row = _row_struct(n_fields)
    if off + count * row.size != len(payload):
        raise BatchFormatError("record batch length mismatch")
    return seq, names, row, bytes(payload[off:])


@functools.cache
def _row_struct(n_fields: int) -> struct.Struct:
    return struct.Struct(f"<Q{n_fields}d")


def _check_header(payload: bytes, kind: int) -> tuple[int, int, int, int]:
    if len(payload) < _HEADER.size:
        raise BatchFormatError("batch shorter than its header")
    version, got_kind, seq, count = _HEADER.unpack_from(payload, 0)
    if version != BATCH_VERSION or got_kind != kind:
        raise BatchFormatError(f"unsupported batch version {version} kind {got_kind}")
    return version, got_kind, seq, count
