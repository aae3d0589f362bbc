"""marscoax_base.mavlink_codec against pymavlink, the codec of record (docs/logging.md).

For every message type of the common dialect: random field values packed by pymavlink as
MAVLink 2 (with its trailing-zero trimming), signed MAVLink 2 and MAVLink 1 frames must decode
to exactly pymavlink's ``to_dict()``; corrupted frames must be rejected exactly when pymavlink
rejects them.
"""

from __future__ import annotations

import inspect
import json
import math
import random
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator import mavcrc

from marscoax_base.mavlink_codec import DecodeError, FrameDecoder, _x25_crc_hqx, x25_crc

_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1),
               "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
               "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}


def _scalar(rng: random.Random, ftype: str) -> object:
    if ftype in _INT_RANGES:
        lo, hi = _INT_RANGES[ftype]
        return rng.choice((0, lo, hi, rng.randint(lo, hi), rng.randint(0, min(hi, 9))))
    if ftype == "float":
        v = rng.choice((0.0, rng.uniform(-1e6, 1e6), float("nan"), float("inf"), rng.gauss(0, 1)))
        return struct.unpack("<f", struct.pack("<f", v))[0]
    if ftype == "double":
        return rng.choice((0.0, rng.uniform(-1e12, 1e12), float("nan"), -float("inf")))
    raise AssertionError(ftype)


def _random_message(rng: random.Random, cls: type) -> object:
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    values = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[name]
        if ftype == "char":
            size = max(n, 1)
            k = rng.randint(0, size)
            values.append(bytes(rng.choice(b"abcXYZ_09 \xff") for _ in range(k)))
        elif n:
            zeros = rng.random() < 0.3  # trailing zeros: what MAVLink 2 trims
            values.append([0 if zeros and i > n // 2 else _scalar(rng, ftype) for i in range(n)])
        else:
            values.append(0 if rng.random() < 0.2 else _scalar(rng, ftype))
    return cls(*values)


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def _pymavlink_dict(frame: bytes) -> dict | None:
    mav = mavlink2.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    try:
        msg = mav.decode(bytearray(frame))
    except Exception:
        return None
    if msg is None or msg.get_type().startswith(("UNKNOWN", "BAD_DATA")):
        return None
    return msg.to_dict()


def _ours(frame: bytes) -> dict | None:
    try:
        return FrameDecoder().decode(frame)[2]
    except DecodeError:
        return None


def _packer(signed: bool = False) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, 7, 42)
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.link_id = 3
        mav.signing.timestamp = 123456789
        mav.signing.sign_outgoing = True
    return mav


def _assert_equal(frame: bytes) -> None:
    ref = _pymavlink_dict(frame)
    got = _ours(frame)
    assert (ref is None) == (got is None), (frame.hex(), ref, got)
    if ref is not None:
        assert ref.keys() == got.keys()
        for k in ref:
            assert _same(ref[k], got[k]), (ref["mavpackettype"], k, ref[k], got[k])


def test_crc_matches_pymavlink():
    """Both CRC routines (fastcrc's through pymavlink where present, the crc_hqx fallback)
    against pymavlink's reference loop in pure Python."""
    rng = random.Random(1)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
        ref = mavcrc.x25crc_slow(bytearray(data)).crc
        assert x25_crc(data) == ref
        assert _x25_crc_hqx(data) == ref


@pytest.mark.parametrize("variant", ["v2", "v2_signed", "v1"])
def test_every_message_type_decodes_like_pymavlink(variant):
    rng = random.Random(variant)
    checked = 0
    for msgid, cls in sorted(mavlink2.mavlink_map.items()):
        if variant == "v1" and msgid > 255:
            continue
        for _ in range(4):
            mav = _packer(signed=variant == "v2_signed")
            frame = bytes(_random_message(rng, cls).pack(mav, force_mavlink1=variant == "v1"))
            assert _pymavlink_dict(frame) is not None
            _assert_equal(frame)
            checked += 1
    assert checked > 400


def test_corrupted_frames_are_rejected_exactly_when_pymavlink_rejects_them():
    rng = random.Random(7)
    classes = list(mavlink2.mavlink_map.values())
    rejected = 0
    for _ in range(3000):
        cls = rng.choice(classes)
        frame = bytearray(_random_message(rng, cls).pack(_packer(signed=rng.random() < 0.2)))
        how = rng.randrange(4)
        if how == 0:
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        elif how == 1:
            del frame[rng.randrange(len(frame)):]
        elif how == 2:
            frame[7] = rng.randrange(256)  # another message id
        else:
            frame[1] = rng.randrange(256)  # another length
        _assert_equal(bytes(frame))
        rejected += _ours(bytes(frame)) is None
    assert rejected > 2500  # the corruptions are real: almost all are caught by both


def test_returns_the_message_id_and_name():
    frame = bytes(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(_packer()))
    msgid, name, d = FrameDecoder().decode(frame)
    assert (msgid, name, d["type"], d["base_mode"]) == (0, "HEARTBEAT", 2, 0)


# ---- FastMAVLink: the hot-path codec of the HIL link --------------------------------------------
def _state(msg) -> tuple:
    h = msg.get_header()
    return (msg.to_dict(), bytes(msg.get_msgbuf()), bytes(msg._payload), msg._crc, msg._signed,
            (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent))


def _same_state(a: tuple, b: tuple) -> bool:
    da, db = a[0], b[0]
    return da.keys() == db.keys() and all(_same(da[k], db[k]) for k in da) and a[1:] == b[1:]


@pytest.mark.parametrize("variant", ["v2", "v2_signed", "v1"])
def test_fast_decode_builds_the_message_pymavlink_builds(variant):
    from marscoax_base.mavlink_codec import FastMAVLink

    rng = random.Random("fast-" + variant)
    for msgid, cls in sorted(mavlink2.mavlink_map.items()):
        if variant == "v1" and msgid > 255:
            continue
        for _ in range(3):
            frame = bytearray(_random_message(rng, cls).pack(_packer(signed=variant == "v2_signed"),
                                                             force_mavlink1=variant == "v1"))
            ref = mavlink2.MAVLink(None, 255, 190).decode(bytearray(frame))
            got = FastMAVLink(None, 255, 190).decode(bytearray(frame))
            assert type(got) is type(ref) and _same_state(_state(got), _state(ref)), cls.msgname


def test_fast_decode_raises_where_pymavlink_raises():
    from marscoax_base.mavlink_codec import FastMAVLink

    rng = random.Random(11)
    classes = list(mavlink2.mavlink_map.values())
    for _ in range(2000):
        frame = bytearray(_random_message(rng, rng.choice(classes)).pack(_packer()))
        frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        outcomes = []
        for codec in (mavlink2.MAVLink(None, 255, 190), FastMAVLink(None, 255, 190)):
            try:
                m = codec.decode(bytearray(frame))
                outcomes.append(("ok", m.get_type(), json.dumps(m.to_dict(), default=repr, sort_keys=True)))
            except Exception as exc:
                outcomes.append(("raise", type(exc).__name__))
        assert outcomes[0] == outcomes[1], (frame.hex(), outcomes)


def test_fast_pack_is_pymavlinks_bytes_and_message_state():
    from marscoax_base.mavlink_codec import FastMAVLink

    rng = random.Random(5)
    for msgid, cls in sorted(mavlink2.mavlink_map.items()):
        for k in range(3):
            values_msg = _random_message(rng, cls)
            ref_mav, fast_mav = mavlink2.MAVLink(None, 9, 77), FastMAVLink(None, 9, 77)
            ref_mav.seq = fast_mav.seq = (msgid + k) % 256
            ref = bytes(values_msg.pack(ref_mav))
            ref_state = _state(values_msg)
            got = fast_mav.pack(values_msg)
            assert got == ref, cls.msgname
            assert _same_state(_state(values_msg), ref_state), cls.msgname
    signed = FastMAVLink(None, 9, 77)
    signed.signing.secret_key, signed.signing.sign_outgoing = bytes(32), True
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    assert len(signed.pack(hb)) == 12 + 9 + 13  # signing goes through pymavlink


# ---- ValuesPacker / ValuesUnpacker: the per-step HIL messages without a message object ----------
def _numeric_classes() -> list[tuple[int, type]]:
    return [(i, c) for i, c in sorted(mavlink2.mavlink_map.items()) if "char" not in c.fieldtypes]


def _values(msg) -> list:
    return [getattr(msg, name) for name in type(msg).fieldnames]


def test_values_packer_is_pymavlinks_bytes():
    from marscoax_base.mavlink_codec import FastMAVLink, ValuesPacker

    rng = random.Random(16)
    classes = _numeric_classes()
    assert len(classes) > 150 and mavlink2.MAVLink_odometry_message in dict(classes).values()
    for msgid, cls in classes:
        fast_mav = FastMAVLink(None, 9, 77)
        packer = ValuesPacker(fast_mav, cls)
        for k in range(3):
            msg = _random_message(rng, cls)
            ref_mav = mavlink2.MAVLink(None, 9, 77)
            ref_mav.seq = fast_mav.seq = (msgid + 7 * k) % 256
            ref = bytes(msg.pack(ref_mav))
            assert packer.pack(*_values(msg)) == ref, cls.msgname
            assert packer.pack(**dict(zip(cls.fieldnames, _values(msg), strict=True))) == ref, cls.msgname
        defaults = cls() if all(p.default is not inspect.Parameter.empty for p in
                                 list(inspect.signature(cls.__init__).parameters.values())[1:]) else None
        if defaults is not None:
            ref_mav = mavlink2.MAVLink(None, 9, 77)
            ref_mav.seq = fast_mav.seq
            assert packer.pack() == bytes(defaults.pack(ref_mav)), cls.msgname
    # the extension fields' defaults are the constructor's
    ext = mavlink2.MAVLink_odometry_message
    some = _random_message(rng, ext)
    head = [getattr(some, n) for n in ext.fieldnames[:15]]  # without reset_counter, estimator_type, quality
    ref_mav, fast_mav = mavlink2.MAVLink(None, 9, 77), FastMAVLink(None, 9, 77)
    assert ValuesPacker(fast_mav, ext).pack(*head) == bytes(ext(*head).pack(ref_mav))
    signed = FastMAVLink(None, 9, 77)
    signed.signing.secret_key, signed.signing.sign_outgoing = bytes(32), True
    hb = ValuesPacker(signed, mavlink2.MAVLink_heartbeat_message)
    assert len(hb.pack(2, 12, 0, 0, 4, 3)) == 12 + 9 + 13  # signing goes through pymavlink
    with pytest.raises(ValueError):
        ValuesPacker(fast_mav, mavlink2.MAVLink_statustext_message)


def _pymavlink_values(frame: bytes):
    try:
        m = mavlink2.MAVLink(None, 255, 190).decode(bytearray(frame))
    except Exception:
        return None
    h = m.get_header()
    return h.seq, h.srcSystem, h.srcComponent, _values(m)


def test_values_unpacker_returns_pymavlinks_values_or_none():
    """Whole unsigned MAVLink 2 frames of the type: exactly pymavlink's values (seq and source
    too); every other datagram (signed, MAVLink 1, another type, two frames, corrupted): None
    unless pymavlink decodes it to the same values."""
    from marscoax_base.mavlink_codec import ValuesUnpacker

    rng = random.Random(61)
    classes = _numeric_classes()
    by_id = dict(classes)
    for msgid, cls in classes:
        unpack = ValuesUnpacker(cls)
        for _ in range(3):
            mav = _packer()
            mav.seq = rng.randrange(256)
            frame = bytes(_random_message(rng, cls).pack(mav))
            got, ref = unpack(frame), _pymavlink_values(frame)
            assert ref is not None and got is not None
            assert got[:3] == ref[:3] and all(_same(a, b) for a, b in zip(got[3], ref[3], strict=True)), cls.msgname
            assert unpack(frame + frame) is None
            assert unpack(bytes(_random_message(rng, cls).pack(_packer(signed=True)))) is None
            if msgid < 256:
                assert unpack(bytes(_random_message(rng, cls).pack(_packer(), force_mavlink1=True))) is None
    hot = [mavlink2.MAVLink_odometry_message, mavlink2.MAVLink_hil_actuator_controls_message]
    accepted = 0
    for _ in range(3000):
        cls = rng.choice(hot if rng.random() < 0.7 else list(by_id.values()))
        frame = bytearray(_random_message(rng, cls).pack(_packer()))
        how = rng.randrange(4)
        if how == 0:
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        elif how == 1:
            del frame[rng.randrange(len(frame)):]
        elif how == 2:
            frame[7] = rng.choice((frame[7], rng.randrange(256)))
        # how == 3: intact
        target = rng.choice(hot)
        got = ValuesUnpacker(target)(bytes(frame))
        if got is not None:
            ref = _pymavlink_values(bytes(frame))
            assert ref is not None and type(mavlink2.MAVLink(None, 1, 1).decode(bytearray(frame))) is target
            assert got[:3] == ref[:3] and all(_same(a, b) for a, b in zip(got[3], ref[3], strict=True))
            accepted += 1
    assert accepted > 300
