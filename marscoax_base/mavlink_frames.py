"""Stateless MAVLink framing of UDP datagrams.

Every datagram is parsed on its own (a truncated frame never swallows the start of the
next datagram, as a stream parser's carried-over buffer would). Bad bytes are counted
and skipped, never raised: hostile input cannot reach the control loop as an exception.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
_SIGNED = 0x01


def decode_datagram(mav: Any, data: bytes) -> tuple[list[Any], list[bytes], int]:
    """Decode every MAVLink frame in ``data`` with the pymavlink codec ``mav``.

    Returns (messages, their raw frames, number of rejected frames/garbage runs). A
    frame is rejected on truncation, bad length, bad CRC or failed signature, or a payload
    length its message cannot have (``payload_length_ok``); after a rejection the scan resumes
    one byte later so a valid frame behind garbage is kept.
    """
    msgs: list[Any] = []
    raws: list[bytes] = []
    bad = 0
    i = 0
    n = len(data)
    in_garbage = False
    while i < n:
        b = data[i]
        if b == MAGIC_V2 and i + 3 <= n:
            flen = 12 + data[i + 1] + (13 if data[i + 2] & _SIGNED else 0)
        elif b == MAGIC_V1 and i + 2 <= n:
            flen = 8 + data[i + 1]
        else:
            if not in_garbage:
                bad += 1
                in_garbage = True
            i += 1
            continue
        if i + flen > n:
            if not in_garbage:
                bad += 1
                in_garbage = True
            i += 1
            continue
        frame = data[i:i + flen]
        try:
            msg = mav.decode(bytearray(frame))
        except Exception:  # MAVError, struct.error, ... : all hostile-input paths
            msg = None
        if (msg is None or msg.get_type().startswith(("UNKNOWN", "BAD_DATA"))
                or not payload_length_ok(b, data[i + 1], msg)):
            if not in_garbage:
                bad += 1
                in_garbage = True
            i += 1
            continue
        in_garbage = False
        msgs.append(msg)
        raws.append(bytes(frame))
        i += flen
    return msgs, raws, bad


@lru_cache(maxsize=1)
def _v1_payload_lengths() -> dict[int, int]:
    """Each message's MAVLink 1 payload length: its fields without extensions (pymavlink's
    MAVLink 1 dialect has exactly those)."""
    from pymavlink.dialects.v10 import common as v10

    return {msgid: cls.unpacker.size for msgid, cls in v10.mavlink_map.items()}


def payload_length_ok(magic: int, payload_len: int, msg: Any) -> bool:
    """Whether a frame of ``msg``'s type may carry ``payload_len`` bytes of payload.

    MAVLink 2 trims trailing zero bytes but never the first (1 to the full length); MAVLink 1
    has neither truncation nor extensions, so its frames carry the base fields, at most the
    extensions too (the C library's MAVLINK_CHECK_MESSAGE_LENGTH bounds). pymavlink pads any
    short payload with zeros, so without this an 8-byte MAVLink 1 frame whose 16-bit CRC
    matched by chance inside garbage decoded as an all-zero message of any type (a
    SET_POSITION_TARGET_LOCAL_NED to target 0 from a corrupted ground frame: test_fuzz)."""
    full = int(msg.unpacker.size)
    if magic == MAGIC_V2:
        return 1 <= payload_len <= full
    base = _v1_payload_lengths().get(msg.get_msgId())
    return base is not None and base <= payload_len <= full
