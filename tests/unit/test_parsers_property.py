"""Property tests: hostile bytes and non-finite numbers never raise into the control loop.

STYLE habit 8 ("bad input is counted and dropped, never raised"), checked with hypothesis on
the pure parts every datagram goes through: the stateless framer
(:func:`marscoax_base.mavlink_frames.decode_datagram`), the HIL decoder, the controller's fault
path and the mission validator. Frames are built with pymavlink's socket-free codec.
"""

from __future__ import annotations

import dataclasses
import math

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.control.controller import ControllerConfig, FlatnessController
from autopilot.guidance.reference import H3Reference
from autopilot.mavlink.hil_decode import state_from_odometry
from autopilot.records import MissionItem, VehicleState
from marscoax_base.geo import JEZERO_HOME
from marscoax_base.mavlink_frames import decode_datagram

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
any_float = st.floats(allow_nan=True, allow_infinity=True, width=32)
finite_float = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, width=32)
u8 = st.integers(0, 255)
KINDS = ("odometry", "actuators", "heartbeat", "command", "statustext", "param_set")


def _parser() -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)


@st.composite
def frames(draw: st.DrawFn, floats: st.SearchStrategy[float] = finite_float, kinds: tuple[str, ...] = KINDS
           ) -> bytes:
    """One valid MAVLink 2 frame of a message type the stack exchanges, random contents."""
    enc = mavlink2.MAVLink(None, srcSystem=draw(u8), srcComponent=draw(u8))
    enc.seq = draw(u8)
    kind = draw(st.sampled_from(kinds))
    f = lambda: draw(floats)  # noqa: E731 - a short local draw helper
    if kind == "odometry":
        msg = enc.odometry_encode(draw(st.integers(0, 2**64 - 1)), 1, 12, f(), f(), f(), [f(), f(), f(), f()],
                                  f(), f(), f(), f(), f(), f(), [f()] * 21, [f()] * 21)
    elif kind == "actuators":
        msg = enc.hil_actuator_controls_encode(draw(st.integers(0, 2**64 - 1)), [f() for _ in range(16)],
                                               draw(u8), draw(st.integers(0, 2**64 - 1)))
    elif kind == "heartbeat":
        msg = enc.heartbeat_encode(draw(u8), draw(u8), draw(u8), draw(st.integers(0, 2**32 - 1)), draw(u8))
    elif kind == "command":
        msg = enc.command_long_encode(draw(u8), draw(u8), draw(st.integers(0, 65535)), draw(u8),
                                      f(), f(), f(), f(), f(), f(), f())
    elif kind == "statustext":
        msg = enc.statustext_encode(draw(u8), draw(st.binary(max_size=50)))
    else:
        msg = enc.param_set_encode(draw(u8), draw(u8), draw(st.binary(max_size=16)), f(), draw(st.integers(1, 10)))
    return bytes(msg.pack(enc))


# --------------------------------------------------------------------- framing
@SETTINGS
@given(st.binary(max_size=600))
def test_arbitrary_bytes_never_raise_and_are_counted(data: bytes) -> None:
    msgs, raws, bad = decode_datagram(_parser(), data)
    assert len(msgs) == len(raws)
    assert sum(len(r) for r in raws) <= len(data)
    if not msgs and data:
        assert bad == 1  # one garbage run: a datagram with no frame counts exactly once


@SETTINGS
@given(frames(any_float))
def test_valid_frames_with_nan_inf_fields_decode(frame: bytes) -> None:
    msgs, raws, bad = decode_datagram(_parser(), frame)
    assert raws == [frame] and bad == 0


@SETTINGS
@given(frames(), st.data())
def test_truncated_frames_are_rejected(frame: bytes, data: st.DataObject) -> None:
    cut = data.draw(st.integers(1, len(frame) - 1))
    msgs, raws, bad = decode_datagram(_parser(), frame[:cut])
    assert msgs == [] and bad == 1


@SETTINGS
@given(frames(), st.data())
def test_single_bit_flips_are_rejected(frame: bytes, data: st.DataObject) -> None:
    pos = data.draw(st.integers(0, len(frame) - 1))
    bit = data.draw(st.integers(0, 7))
    flipped = bytearray(frame)
    flipped[pos] ^= 1 << bit
    msgs, raws, bad = decode_datagram(_parser(), bytes(flipped))
    # CRC-16/MCRF4XX catches every single-bit error of the covered bytes; a flipped magic
    # byte makes the whole datagram garbage; a flipped signed flag makes it "truncated".
    assert frame not in raws
    assert msgs == [] and bad == 1


@SETTINGS
@given(frames(), u8)
def test_wrong_length_byte_is_rejected(frame: bytes, new_len: int) -> None:
    assume(new_len != frame[1])
    bad_frame = frame[:1] + bytes([new_len]) + frame[2:]
    msgs, raws, bad = decode_datagram(_parser(), bad_frame)
    assert msgs == [] and bad == 1


def _v1_frame(msgid: int, payload: bytes, seq: int = 7, sysid: int = 200, compid: int = 1) -> bytes:
    """A MAVLink 1 frame built from the spec (header, payload, X.25 CRC with CRC_EXTRA)."""
    from pymavlink.generator.mavcrc import x25crc

    body = bytes([len(payload), seq, sysid, compid, msgid]) + payload
    crc = x25crc(body)
    crc.accumulate(bytes([mavlink2.mavlink_map[msgid].crc_extra]))
    return bytes([0xFE]) + body + crc.crc.to_bytes(2, "little")


def test_mavlink1_frames_of_every_message_decode_at_their_length_only() -> None:
    """MAVLink 1 has no payload truncation: a frame carries the base fields (the C library also
    takes the extensions). A shorter one is rejected even with a valid CRC: pymavlink would pad
    it with zeros, so an 8-byte frame that matched its CRC by chance inside garbage decoded as an
    all-zero message of any type (test_fuzz, instance 88: a SET_POSITION_TARGET_LOCAL_NED)."""
    from pymavlink.dialects.v10 import common as v10

    checked = 0
    for msgid, cls in v10.mavlink_map.items():
        base, full = cls.unpacker.size, mavlink2.mavlink_map[msgid].unpacker.size
        for plen, ok in ((base, True), (full, True), (base - 1, False), (0, False), (full + 1, False)):
            if plen < 0 or (plen == base - 1 and base == 0) or plen > 255:
                continue
            msgs, _raws, bad = decode_datagram(_parser(), _v1_frame(msgid, bytes(range(plen))))
            assert (len(msgs), bad) == ((1, 0) if ok else (0, 1)), (cls.msgname, plen, base, full)
        checked += 1
    assert checked > 100
    # pymavlink's own MAVLink 1 frames decode (it sends the base fields)
    enc = v10.MAVLink(None, srcSystem=255, srcComponent=190)
    for msg in (enc.heartbeat_encode(6, 8, 0, 0, 4), enc.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                enc.manual_control_encode(1, 10, -10, 500, 0, 0), enc.command_ack_encode(400, 0)):
        msgs, _raws, bad = decode_datagram(_parser(), bytes(msg.pack(enc)))
        assert bad == 0 and [m.get_type() for m in msgs] == [msg.get_type()]


@SETTINGS
@given(frames())
def test_mavlink2_frames_with_no_payload_are_rejected(frame: bytes) -> None:
    """MAVLink 2 never trims the payload's first byte: a frame with length 0 is no sender's."""
    from pymavlink.generator.mavcrc import x25crc

    body = bytes([0]) + frame[2:10]           # length 0, the same flags, seq, ids and msgid
    crc = x25crc(body)
    crc.accumulate(bytes([mavlink2.mavlink_map[int.from_bytes(frame[7:10], "little")].crc_extra]))
    msgs, _raws, bad = decode_datagram(_parser(), bytes([0xFD]) + body + crc.crc.to_bytes(2, "little"))
    assert msgs == [] and bad == 1


@st.composite
def mixed_datagrams(draw: st.DrawFn) -> tuple[bytes, list[bytes], int]:
    """Intact frames separated by garbage runs (random bytes, or truncated/corrupted frames)."""
    parts: list[bytes] = []
    intact: list[bytes] = []
    garbage_runs = 0
    for _ in range(draw(st.integers(1, 5))):
        if draw(st.booleans()):
            g = draw(st.one_of(
                st.binary(min_size=1, max_size=40),
                frames().map(lambda b: b[: max(1, len(b) // 2)]),           # a truncated frame
                frames().map(lambda b: b[:-1] + bytes([b[-1] ^ 0x5A])),     # a bad CRC
                st.just(bytes([0xFD, 0xFF, 0x00])),                         # claims 255 bytes
            ))
            parts.append(g)
            garbage_runs += 1
        f = draw(frames())
        parts.append(f)
        intact.append(f)
    if draw(st.booleans()):
        parts.append(draw(st.binary(min_size=1, max_size=40)))
        garbage_runs += 1
    return b"".join(parts), intact, garbage_runs


@SETTINGS
@given(mixed_datagrams())
def test_every_intact_frame_behind_garbage_is_returned(case: tuple[bytes, list[bytes], int]) -> None:
    data, intact, garbage_runs = case
    msgs, raws, bad = decode_datagram(_parser(), data)
    # A garbage run can hold a spurious frame that passes CRC-16 and the CRC_EXTRA of a known
    # message (~2^-16 per try; Hypothesis found one: a truncated PARAM_SET whose claimed length
    # reached into the next frame, its "CRC" two bytes of that frame). MAVLink cannot tell it from
    # a real frame, and it may overlap the intact frame behind it: such cases are set aside.
    assume(all(r in intact for r in raws))
    # intact frames come back in order
    it = iter(raws)
    assert all(any(r == f for r in it) for f in intact), "an intact frame was lost"
    assert len(raws) == len(intact)
    assert 1 <= bad <= garbage_runs or (bad == 0 and garbage_runs == 0)


# ------------------------------------------------------------------ HIL decode
@SETTINGS
@given(frames(any_float, kinds=("odometry",)))
def test_state_from_odometry_with_nan_inf_never_raises(frame: bytes) -> None:
    msgs, _raws, _bad = decode_datagram(_parser(), frame)
    state = state_from_odometry(msgs[0])
    assert isinstance(state, VehicleState)


@SETTINGS
@given(st.lists(any_float, min_size=4, max_size=4), st.lists(any_float, min_size=9, max_size=9))
def test_state_from_odometry_all_field_combinations(q: list[float], rest: list[float]) -> None:
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=200)
    msg = enc.odometry_encode(0, 1, 12, rest[0], rest[1], rest[2], q, rest[3], rest[4], rest[5],
                              rest[6], rest[7], rest[8], [math.nan] * 21, [math.nan] * 21)
    decoded = _parser().decode(bytearray(msg.pack(enc)))
    state_from_odometry(decoded)


# ------------------------------------------------------------------ controller
bad_angle = st.one_of(st.floats(min_value=math.pi / 2, max_value=1e6), st.floats(max_value=-math.pi / 2,
                                                                                  min_value=-1e6))
state_float = st.one_of(st.floats(min_value=-50, max_value=50), st.just(math.nan), st.just(math.inf),
                        st.just(-math.inf), st.floats(allow_nan=True, allow_infinity=True))


@st.composite
def hostile_states(draw: st.DrawFn) -> VehicleState:
    v = [draw(st.floats(min_value=-5, max_value=5)) for _ in range(12)]
    if draw(st.booleans()):
        for i in draw(st.lists(st.integers(0, 11), min_size=1, max_size=12)):
            v[i] = draw(state_float)
    else:
        idx = draw(st.sampled_from([6, 7]))  # phi or theta at or past 90 degrees
        v[idx] = draw(bad_angle)
    return VehicleState(draw(st.floats(min_value=0, max_value=50)), (v[0], v[1], v[2]), (v[3], v[4], v[5]),
                        (v[6], v[7], v[8]), (v[9], v[10], v[11]))


@settings(max_examples=200, deadline=None)
@given(st.lists(hostile_states(), min_size=1, max_size=8), st.sampled_from(["paper", "tuned"]))
def test_controller_never_outputs_nan(states: list[VehicleState], preset: str) -> None:
    ref = H3Reference()
    ctl = FlatnessController(ControllerConfig.preset(preset))
    good = VehicleState(0.0, (3.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ctl.reset(good)
    # a healthy step, the hostile ones, then healthy again: output finite throughout
    for k, s in enumerate([good, *states, good]):
        u = ctl.update(s, ref.sample(0.004 * k), 0.004)
        assert len(u) == 4 and all(math.isfinite(c) for c in u), (s, u)


# ------------------------------------------------------------------ missions
i32 = st.integers(-(2**31), 2**31 - 1)
mission_items = st.builds(
    MissionItem, seq=st.integers(0, 65535), frame=st.integers(0, 255),
    command=st.one_of(st.sampled_from([16, 18, 19, 20, 21, 22, 93, 178]), st.integers(0, 65535)),
    param1=any_float, param2=any_float, param3=any_float, param4=any_float, x=i32, y=i32, z=any_float,
    current=u8, autocontinue=u8, mission_type=st.one_of(st.just(0), u8))


@SETTINGS
@given(st.lists(mission_items, max_size=8), st.booleans())
def test_validate_mission_returns_a_mav_mission_result(items: list[MissionItem], renumber: bool) -> None:
    from autopilot.guidance.mission import MissionLimits, MissionResult, validate_mission

    if renumber:  # reach the per-item checks, not only the sequence check
        items = [dataclasses.replace(it, seq=i) for i, it in enumerate(items)]
    res = validate_mission(items, MissionLimits(), JEZERO_HOME)
    assert res.result in {int(r) for r in MissionResult}
    assert res.ok == (res.result == 0)
    if not res.ok and res.seq is not None:
        assert 0 <= res.seq < max(1, len(items)) or res.seq in {it.seq for it in items}


# ---- mission file parsers (issue 13, finding 9): refuse with PlanFileError, never raise -------
json_leaf = st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(allow_nan=True),
                      st.text(max_size=8))
json_any = st.recursive(json_leaf, lambda kids: st.one_of(st.lists(kids, max_size=8),
                                                          st.dictionaries(st.text(max_size=6), kids, max_size=6)),
                        max_leaves=30)
plan_item = st.fixed_dictionaries({
    "type": st.sampled_from(["SimpleItem", "SimpleItem", "ComplexItem"]) | json_leaf,
    "command": st.sampled_from([16, 18, 19, 20, 21, 22, 93, 178]) | st.integers(-5, 2**33) | json_leaf,
    "frame": st.sampled_from([0, 1, 2, 3, 6]) | st.integers(-5, 2**33) | json_leaf,
    "params": st.lists(st.none() | st.floats(allow_nan=True) | st.integers(-(2**64), 2**64),
                       min_size=7, max_size=7) | json_any,
    "autoContinue": st.booleans() | json_leaf,
}) | json_any


def _check_loaded(path) -> None:
    """What a parser returns must upload cleanly: check_upload passes and pymavlink packs it."""
    from gcs_tools.client.mission_client import check_upload
    from gcs_tools.client.plan_files import PlanFileError, load_mission_file

    try:
        home, items = load_mission_file(path)
    except PlanFileError:
        return
    assert check_upload(items, home) is None
    mav = _parser()
    for it in items:
        mavlink2.MAVLink_mission_item_int_message(1, 1, it.seq, it.frame, it.command, it.current,
                                                  it.autocontinue, it.param1, it.param2, it.param3,
                                                  it.param4, it.x, it.y, it.z, 0).pack(mav)


PARSER_SETTINGS = settings(max_examples=120, deadline=None,
                           suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@PARSER_SETTINGS
@given(home=st.lists(st.floats(allow_nan=True) | st.integers(-(2**40), 2**40), min_size=0, max_size=4) | json_any,
       items=st.lists(plan_item, max_size=6) | json_any, top=json_any)
def test_plan_parser_refuses_or_returns_uploadable_items(tmp_path, home, items, top) -> None:
    """Old code: AttributeError / OverflowError / TypeError escaped for non-object items,
    infinite frames, odd homes; struct.error later at upload for out-of-range fields."""
    import json

    path = tmp_path / "m.plan"
    doc = {"fileType": "Plan", "mission": {"plannedHomePosition": home, "items": items}, "x": top}
    path.write_text(json.dumps(doc))
    _check_loaded(path)


wpl_field = st.sampled_from(["0", "1", "3", "16", "22", "5.5", "-1", "nan", "inf", "-inf", "1e39",
                             "99999999999", "18.44", "77.45", "x", ""]) | st.integers(-(2**40), 2**40).map(str)


@PARSER_SETTINGS
@given(rows=st.lists(st.lists(wpl_field, min_size=11, max_size=13), max_size=6), raw=st.binary(max_size=200))
def test_waypoints_parser_refuses_or_returns_uploadable_items(tmp_path, rows, raw) -> None:
    """WPL text with hostile fields (and arbitrary bytes) is refused, never raised."""
    base = tmp_path
    lines = ["QGC WPL 110", "0\t1\t0\t16\t0\t0\t0\t0\t18.4447\t77.4508\t-2569\t1"]
    lines += ["\t".join([str(k + 1), *r[1:]]) for k, r in enumerate(rows)]
    (base / "m.waypoints").write_text("\n".join(lines) + "\n")
    _check_loaded(base / "m.waypoints")
    (base / "raw.waypoints").write_bytes(b"QGC WPL 110\n" + raw)
    _check_loaded(base / "raw.waypoints")
