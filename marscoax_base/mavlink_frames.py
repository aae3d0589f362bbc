"""Stateless MAVLink framing of UDP datagrams.

Every datagram is parsed on its own (a truncated frame never swallows the start of the
next datagram, as a stream parser's carried-over buffer would). Bad bytes are counted
and skipped, never raised: hostile input cannot reach the control loop as an exception.
"""

from __future__ import annotations

from typing import Any

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
_SIGNED = 0x01


def decode_datagram(mav: Any, data: bytes) -> tuple[list[Any], list[bytes], int]:
    """Decode every MAVLink frame in ``data`` with the pymavlink codec ``mav``.

    Returns (messages, their raw frames, number of rejected frames/garbage runs). A
    frame is rejected on truncation, bad length, bad CRC or failed signature; after a
    rejection the scan resumes one byte later so a valid frame behind garbage is kept.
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
        if msg is None or msg.get_type().startswith(("UNKNOWN", "BAD_DATA")):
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
