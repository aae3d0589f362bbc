"""Table-driven MAVLink frame decoding to plain dicts, built from pymavlink's own message tables.

Why: pymavlink's ``MAVLink.decode`` + ``to_dict`` costs 25-50 µs per frame in pure Python
(header unpack, a Python CRC loop, one message object per frame). The flight logger decodes
every frame of both links, so that cost set the pace of a lockstep flight with a complete log
(docs/logging.md). This module does the same work with the tables pymavlink generated for the
common dialect (struct layout, wire order, array lengths, CRC extra) and C routines: the X.25
CRC of MAVLink is computed with ``binascii.crc_hqx`` over bit-reversed bytes (CRC-16/MCRF4XX is
the bit-reflected form of the CCITT polynomial ``crc_hqx`` computes).

pymavlink stays the codec of record: ``tests/contract/test_mavlink_codec.py`` checks, for every
message type of the dialect and for random, truncated (MAVLink 2 zero-trimmed), signed, MAVLink 1
and corrupted frames, that :func:`FrameDecoder.decode` returns exactly ``msg.to_dict()`` of
pymavlink's decode, or rejects exactly the frames pymavlink rejects. Signatures are not checked
(the logger, its only user, has no key; pymavlink without a key does not check them either).
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as _mavlink2

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
_IFLAG_SIGNED = 0x01
_SIGNATURE_LEN = 13

_BITREV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_BITREV16_HI = [int(f"{i:08b}"[::-1], 2) for i in range(256)]


def x25_crc(data: bytes) -> int:
    """MAVLink's checksum (CRC-16/MCRF4XX: X.25 polynomial, reflected, init 0xFFFF) of ``data``."""
    c = binascii.crc_hqx(data.translate(_BITREV8), 0xFFFF)
    return (_BITREV16_HI[c & 0xFF] << 8) | _BITREV16_HI[c >> 8]


class DecodeError(ValueError):
    """The frame is not one pymavlink would decode (length, CRC, unknown id, payload)."""


def _ascii_split(v: bytes) -> str:
    return v.split(b"\x00", 1)[0].decode("ascii", errors="replace")


def _backslash(v: bytes) -> str:
    return v.decode(errors="backslashreplace").rstrip("\x00")


def _string_rules(cls: Any) -> tuple[Callable[[bytes], str] | None, ...]:
    """Per field, how ``to_dict`` turns its bytes into text: pymavlink's generated classes
    either convert a char array in ``__init__`` (cut at the first NUL, ASCII with
    replacement) or keep bytes for ``format_attr`` (UTF-8 with backslash escapes). Which one a
    class does is read off an instance, so a regenerated dialect is followed, not guessed."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args: list[Any] = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        args.append(b"a\x00\xff" if ftype == "char" else [0] * lengths[name] if lengths[name] else 0)
    probe = cls(*args)
    rules: list[Callable[[bytes], str] | None] = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        if ftype != "char":
            rules.append(None)
        else:
            rules.append(_ascii_split if isinstance(getattr(probe, name), str) else _backslash)
    return tuple(rules)


def _plan(cls: Any) -> tuple[Any, ...]:
    """(name, unpacker, crc_extra byte, field names, (index, text rule) of the char fields,
    wire tuple -> values in declaration order)."""
    orders = list(cls.orders)
    lengths = list(cls.lengths)
    reorder: Callable[[tuple[Any, ...]], list[Any]]
    if sum(lengths) == len(lengths):  # no arrays: a permutation
        def permute(t: tuple[Any, ...], _o: list[int] = orders) -> list[Any]:
            return [t[i] for i in _o]
        reorder = permute
    else:
        starts = [sum(lengths[:k]) for k in range(len(lengths))]
        spans = [(starts[o], lengths[o]) for o in orders]

        def gather(t: tuple[Any, ...], _s: list[tuple[int, int]] = spans) -> list[Any]:
            out = []
            for tip, n in _s:
                v = t[tip]
                out.append(v if n == 1 or type(v) is bytes else list(t[tip:tip + n]))
            return out
        reorder = gather
    rules = _string_rules(cls)
    texts = tuple((i, r) for i, r in enumerate(rules) if r is not None)
    return cls.msgname, cls.unpacker, bytes((cls.crc_extra,)), tuple(cls.fieldnames), texts, reorder


class FrameDecoder:
    """Decode single MAVLink 1/2 frames of the common dialect into ``to_dict()``-equal dicts.

    Not thread-safe only in the trivial sense that it is stateless after construction.
    """

    def __init__(self, mavlink_map: dict[int, Any] | None = None) -> None:
        self._map = mavlink_map if mavlink_map is not None else _mavlink2.mavlink_map
        self._plans: dict[int, Any] = {}

    def _plan_for(self, msgid: int) -> Any:
        plan = self._plans.get(msgid)
        if plan is None:
            cls = self._map.get(msgid)
            if cls is None:
                raise DecodeError(f"unknown message id {msgid}")
            plan = self._plans[msgid] = _plan(cls)
        return plan

    def decode(self, frame: bytes) -> tuple[int, str, dict[str, Any]]:
        """(msgid, type name, dict equal to pymavlink's ``to_dict()``) of one whole frame
        (``bytes``); DecodeError where pymavlink's ``decode`` raises or returns an unknown
        message."""
        n = len(frame)
        if n < 8:
            raise DecodeError("frame shorter than a header")
        magic = frame[0]
        plen = frame[1]
        if magic == MAGIC_V2:
            if n < 12:
                raise DecodeError("frame shorter than a header")
            sig = _SIGNATURE_LEN if frame[2] & _IFLAG_SIGNED else 0
            head = 10
            msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        elif magic == MAGIC_V1:
            sig = 0
            head = 6
            msgid = frame[5]
        else:
            raise DecodeError(f"invalid MAVLink prefix {magic:#x}")
        if plen != n - (head + 2 + sig):
            raise DecodeError("length byte disagrees with the frame's size")
        name, unpacker, crc_extra, fields, texts, reorder = self._plan_for(msgid)
        end = head + plen
        crc = frame[end] | (frame[end + 1] << 8)
        if crc != x25_crc(frame[1:end] + crc_extra):
            raise DecodeError(f"invalid CRC in msgid {msgid}")
        size = unpacker.size
        payload = frame[head:end]
        if plen < size:
            payload += bytes(size - plen)  # MAVLink 2 trims trailing zeros
        try:
            values = reorder(unpacker.unpack(payload[:size]))
        except struct.error as exc:
            raise DecodeError(str(exc)) from None
        for i, text in texts:
            values[i] = text(values[i].rstrip(b"\x00"))
        d: dict[str, Any] = {"mavpackettype": name}
        d.update(zip(fields, values, strict=True))
        return msgid, name, d
