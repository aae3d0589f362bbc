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
import functools
import inspect
import keyword
import struct
from collections.abc import Callable
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as _mavlink2
from pymavlink.generator import mavcrc as _mavcrc

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
_IFLAG_SIGNED = 0x01
_SIGNATURE_LEN = 13

_BITREV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_BITREV16_HI = [int(f"{i:08b}"[::-1], 2) for i in range(256)]


def _x25_crc_hqx(data: bytes) -> int:
    """MAVLink's checksum (CRC-16/MCRF4XX: X.25 polynomial, reflected, init 0xFFFF) of ``data``."""
    c = binascii.crc_hqx(data.translate(_BITREV8), 0xFFFF)
    return (_BITREV16_HI[c & 0xFF] << 8) | _BITREV16_HI[c >> 8]


# pymavlink's own CRC routine (fastcrc's, a dependency of pymavlink: ~4x faster than the
# bit-reversed crc_hqx above), where it has one; the crc_hqx form otherwise
x25_crc: Callable[[bytes], int] = _mavcrc.mcrf4xx if getattr(_mavcrc, "mcrf4xx", None) else _x25_crc_hqx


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


def _wire_picks(cls: Any) -> list[str]:
    """Per field in declaration order, the expression that takes its value out of the unpacked
    wire tuple ``t``: ``t[i]`` for a scalar or a char array (one ``s`` item), ``list(t[a:b])``
    for a numeric array."""
    lengths = list(cls.lengths)
    starts = [sum(lengths[:k]) for k in range(len(lengths))]
    return [f"t[{starts[o]}]" if lengths[o] == 1 else f"list(t[{starts[o]}:{starts[o] + lengths[o]}])"
            for o in cls.orders]


def _compile(name: str, source: str, env: dict[str, Any]) -> Callable[..., Any]:
    """A function generated from ``source`` (one expression over the wire tuple ``t``), the way
    ``collections.namedtuple`` builds its methods: one call per frame instead of a loop over
    the fields (the decode is the logger's largest cost, docs/logging.md §2)."""
    code = f"def {name}(t):\n    return {source}\n"
    ns: dict[str, Any] = dict(env)
    exec(compile(code, f"<mavlink_codec {name}>", "exec"), ns)  # noqa: S102 - source built from the dialect's tables
    return ns[name]


class _Plan(NamedTuple):
    """How one message class decodes (built once per class from pymavlink's tables)."""

    name: str
    unpacker: struct.Struct
    crc_extra: bytes
    # wire tuple -> the values in declaration order (char arrays cut at their NULs), for the class
    values: Callable[[tuple[Any, ...]], list[Any]]
    # wire tuple -> the ``to_dict()`` dict
    as_dict: Callable[[tuple[Any, ...]], dict[str, Any]]


@functools.cache
def _plan(cls: Any) -> _Plan:
    rules = _string_rules(cls)
    raw = [f"{e}.rstrip(NUL)" if rules[k] is not None else e for k, e in enumerate(_wire_picks(cls))]
    values = _compile("values", "[" + ", ".join(raw) + "]", {"NUL": b"\x00"})
    env: dict[str, Any] = {"NUL": b"\x00", "NAME": cls.msgname}
    items = ['"mavpackettype": NAME']
    for k, (field, e) in enumerate(zip(cls.fieldnames, raw, strict=True)):
        if rules[k] is not None:
            env[f"R{k}"] = rules[k]
            e = f"R{k}({e})"
        items.append(f"{field!r}: {e}")
    as_dict = _compile("as_dict", "{" + ", ".join(items) + "}", env)
    return _Plan(cls.msgname, cls.unpacker, bytes((cls.crc_extra,)), values, as_dict)


@functools.cache
def _class_and_plan(msgid: int) -> tuple[Any, _Plan] | None:
    """The common dialect's class of ``msgid`` and its decode plan (None: unknown id)."""
    cls = _mavlink2.mavlink_map.get(msgid)
    return None if cls is None else (cls, _plan(cls))


def _checked_payload(frame: bytes, head: int, plen: int, plan: _Plan) -> tuple[int, tuple[Any, ...]] | None:
    """(CRC, the unpacked wire tuple) of a frame whose length byte is checked, or None when its
    CRC is wrong. The payload is padded to the struct's size (MAVLink 2 trims trailing zeros)
    and cut to it (newer extension fields)."""
    unpacker, crc_extra = plan.unpacker, plan.crc_extra
    end = head + plen
    crc = frame[end] | (frame[end + 1] << 8)
    if crc != x25_crc(frame[1:end] + crc_extra):
        return None
    size = unpacker.size
    payload = frame[head:end]
    if plen < size:
        payload += bytes(size - plen)
    return crc, unpacker.unpack(payload[:size])


class FrameDecoder:
    """Decode single MAVLink 1/2 frames of the common dialect into ``to_dict()``-equal dicts.

    Stateless: the plans per message id are shared (cached at module level).
    """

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
        found = _class_and_plan(msgid)
        if found is None:
            raise DecodeError(f"unknown message id {msgid}")
        plan = found[1]
        checked = _checked_payload(frame, head, plen, plan)
        if checked is None:
            raise DecodeError(f"invalid CRC in msgid {msgid}")
        return msgid, plan.name, plan.as_dict(checked[1])


_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


@functools.cache
def _pack_plan(cls: Any) -> tuple[tuple[str, int], ...]:
    """(attribute, array length or 0) in wire order: what the generated ``pack`` passes to the
    unpacker. A char array converted in ``__init__`` is packed from its ``_<name>_raw`` bytes."""
    rules = dict(zip(cls.fieldnames, _string_rules(cls), strict=True))
    plan = []
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        is_char = cls.fieldtypes[cls.fieldnames.index(name)] == "char"
        attr = f"_{name}_raw" if rules[name] is _ascii_split else name
        plan.append((attr, 0 if is_char else n))
    return tuple(plan)


class FastMAVLink(_mavlink2.MAVLink):
    """pymavlink's ``MAVLink`` codec with the two hot-path operations done from its tables:
    ``decode`` of unsigned frames (a real pymavlink message object, equal in every attribute
    to what ``MAVLink.decode`` builds) and :meth:`pack` of unsigned MAVLink 2 frames (the same
    bytes as ``msg.pack(mav)``, and the same ``_msgbuf``/``_header``/``_crc`` on the message).
    Signed frames, a configured signing key and MAVLink 1 output go through pymavlink itself.
    ``tests/contract/test_mavlink_codec.py`` proves both byte for byte over every message type."""

    def decode(self, msgbuf: bytearray) -> Any:
        n = len(msgbuf)
        if self.signing.secret_key is not None or n < 12 or msgbuf[0] != MAGIC_V2 or msgbuf[2] & _IFLAG_SIGNED:
            return super().decode(msgbuf)
        plen = msgbuf[1]
        msgid = msgbuf[7] | (msgbuf[8] << 8) | (msgbuf[9] << 16)
        found = _class_and_plan(msgid)
        if found is None or plen != n - 12:
            return super().decode(msgbuf)  # pymavlink's own error or unknown message, as before
        cls, plan = found
        checked = _checked_payload(bytes(msgbuf), 10, plen, plan)
        if checked is None:
            return super().decode(msgbuf)  # raises pymavlink's CRC error
        crc, wire = checked
        m = cls(*plan.values(wire))
        m._signed = False
        m._msgbuf = msgbuf
        m._payload = msgbuf[6:10 + plen]
        m._crc = crc
        m._header = _mavlink2.MAVLink_header(msgid, msgbuf[2], msgbuf[3], plen, msgbuf[4], msgbuf[5], msgbuf[6])
        return m

    def pack(self, msg: Any) -> bytes:
        """``msg.pack(self)``, the same bytes and message state, faster for unsigned MAVLink 2."""
        if self.signing.sign_outgoing or _mavlink2.WIRE_PROTOCOL_VERSION != "2.0":
            return bytes(msg.pack(self))
        cls: Any = type(msg)
        msgid = cls.id  # not msg.id: some messages have a field named "id"
        plan = _plan(cls)
        unpacker, crc_extra = plan.unpacker, plan.crc_extra
        values: list[Any] = []
        for attr, count in _pack_plan(cls):
            v = getattr(msg, attr)
            if count:
                part = v[:count]
                if len(part) != count:  # the generated pack indexes v[0..count-1]
                    raise IndexError(f"{msg.msgname}.{attr}: {len(part)} of {count} values")
                values.extend(part)
            else:
                values.append(v)
        payload = unpacker.pack(*values)
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:
            plen -= 1
        payload = payload[:plen]
        header = _V2_HEADER.pack(MAGIC_V2, plen, 0, 0, self.seq, self.srcSystem, self.srcComponent,
                                 msgid & 0xFFFF, msgid >> 16)
        body = header + payload
        crc = x25_crc(body[1:] + crc_extra)
        frame = body + _CRC.pack(crc)
        msg._payload = payload
        msg._header = _mavlink2.MAVLink_header(msgid, incompat_flags=0, compat_flags=0, mlen=plen, seq=self.seq,
                                               srcSystem=self.srcSystem, srcComponent=self.srcComponent)
        msg._msgbuf = bytearray(frame)
        msg._crc = crc
        return frame


def _numeric_only(cls: Any) -> bool:
    return "char" not in cls.fieldtypes


class ValuesPacker:
    """``FastMAVLink.pack(cls(*values))`` of one numeric message type, from the constructor's
    values alone: the per-step messages of the HIL link (ODOMETRY, HIL_ACTUATOR_CONTROLS) are
    packed without building a pymavlink message first (docs/logging.md §6). The same bytes, seq
    and source ids; a signing codec or MAVLink 1 output goes through pymavlink itself.
    ``tests/contract/test_mavlink_codec.py`` proves it byte for byte over every numeric type."""

    def __init__(self, mav: Any, cls: Any) -> None:
        if not _numeric_only(cls):
            raise ValueError(f"{cls.msgname}: char fields are packed by FastMAVLink.pack")
        self.mav = mav
        self.cls = cls
        # the arguments are the field names (so ``pack(**fields)`` works like ``cls(**fields)``);
        # the body's own names start with an underscore, which no MAVLink field name does
        args = [n if n.isidentifier() and not keyword.iskeyword(n) and not n.startswith("_") else f"_a{k}"
                for k, n in enumerate(cls.fieldnames)]
        arg_of = dict(zip(cls.fieldnames, args, strict=True))
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        wire: list[str] = []
        for name in cls.ordered_fieldnames:  # the generated pack's order: v[0] .. v[n-1] per array
            n = lengths[name]
            wire.extend([f"{arg_of[name]}[{i}]" for i in range(n)] if n else [arg_of[name]])
        plan = _plan(cls)
        env: dict[str, Any] = {"_S": plan.unpacker.pack, "_H": _V2_HEADER.pack, "_C": _CRC.pack, "_X": x25_crc,
                               "_E": plan.crc_extra, "_NUL": b"\x00", "_M": mav, "_CLS": cls, "_V": _mavlink2,
                               "_L": len}
        a = ", ".join(args)
        # the constructor's defaults (MAVLink 2 extension fields), taken from it
        params = list(inspect.signature(cls.__init__).parameters.values())[1:]
        sig = []
        for k, (arg, par) in enumerate(zip(args, params, strict=True)):
            if par.default is inspect.Parameter.empty:
                sig.append(arg)
            else:
                env[f"_D{k}"] = par.default
                sig.append(f"{arg}=_D{k}")
        code = (f"def pack({', '.join(sig)}):\n"
                f"    _m = _M\n"
                f"    if _m.signing.sign_outgoing or _V.WIRE_PROTOCOL_VERSION != '2.0':\n"
                f"        return _m.pack(_CLS({a}))\n"
                f"    _p = _S({', '.join(wire)})\n"
                f"    _p = _p.rstrip(_NUL) or _p[:1]\n"
                f"    _b = _H(253, _L(_p), 0, 0, _m.seq, _m.srcSystem, _m.srcComponent, "
                f"{cls.id & 0xFFFF}, {cls.id >> 16}) + _p\n"
                f"    return _b + _C(_X(_b[1:] + _E))\n")
        ns: dict[str, Any] = dict(env)
        exec(compile(code, f"<mavlink_codec pack {cls.msgname}>", "exec"), ns)  # noqa: S102 - built from the dialect's tables
        self.pack: Callable[..., bytes] = ns["pack"]


class ValuesUnpacker:
    """The field values of one numeric message type straight from a datagram that is exactly one
    unsigned MAVLink 2 frame of that type with a good CRC: ``(seq, srcSystem, srcComponent,
    values)``, the values in the constructor's order and equal to the attributes of pymavlink's
    decode (numeric arrays as lists). None for anything else (another type, several frames,
    signed, MAVLink 1, a bad CRC or length): the caller then takes the full path
    (``decode_datagram``), so the fast path only ever sees what pymavlink decodes the same way.
    Proven against pymavlink in ``tests/contract/test_mavlink_codec.py``."""

    def __init__(self, cls: Any) -> None:
        if not _numeric_only(cls):
            raise ValueError(f"{cls.msgname}: char fields are decoded by FastMAVLink.decode")
        self.cls = cls
        self._plan = _plan(cls)
        self._id = (cls.id & 0xFF, (cls.id >> 8) & 0xFF, cls.id >> 16)

    def __call__(self, data: bytes) -> tuple[int, int, int, list[Any]] | None:
        n = len(data)
        if n < 12 or data[0] != MAGIC_V2 or data[2] & _IFLAG_SIGNED or data[1] != n - 12:
            return None
        lo, mid, hi = self._id
        if data[7] != lo or data[8] != mid or data[9] != hi:
            return None
        checked = _checked_payload(data, 10, n - 12, self._plan)
        if checked is None:
            return None
        return data[4], data[5], data[6], self._plan.values(checked[1])
