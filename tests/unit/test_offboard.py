"""Offboard (docs/guided.md §3), pure: setpoint decoding per frame and type_mask (the masks MAVSDK
4.1 sends, captured from it against a stub vehicle), PX4's entry rule, the flight of a square by
a vehicle that tracks its reference exactly, and the loss failsafe.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from autopilot.services.offboard import decode_setpoint
from autopilot.services.vehicle_status import FlightMode, mode_from_custom_mode
from marscoax_base.geo import JEZERO_HOME, enu_to_geo, to_e7
from tests.unit.test_supervisor import Vehicle

R = mavlink
GCS = mavlink.MAVLink(None, 255, 190)
VEH = mavlink.MAVLink(None, 1, 1)
LOCAL, BODY_NED, OFFSET = R.MAV_FRAME_LOCAL_NED, R.MAV_FRAME_BODY_NED, R.MAV_FRAME_LOCAL_OFFSET_NED
# MAVSDK 4.1's masks: set_position_ned 2552, set_velocity_ned 2503, set_velocity_body 1479 (BODY_NED),
# set_position_velocity_ned 2496, set_position_velocity_acceleration_ned 2048, set_acceleration_ned 3135.
POS, VEL, VEL_BODY, PV, PVA, ACC = 2552, 2503, 1479, 2496, 2048, 3135
HERE = (1.0, 2.0, 3.0)


def _local(frame, mask, p=(0, 0, 0), v=(0, 0, 0), a=(0, 0, 0), yaw=0.0, rate=0.0):
    m = GCS.set_position_target_local_ned_encode(0, 1, 1, frame, mask, *p, *v, *a, yaw, rate)
    (out,) = VEH.parse_buffer(m.pack(GCS))
    return out


def _decode(msg, psi=0.0):
    return decode_setpoint(msg, HERE, psi, (5.0, 6.0, 7.0), JEZERO_HOME)


def test_mavsdk_masks_in_local_ned():
    sp = _decode(_local(LOCAL, POS, p=(3.0, 1.0, -2.0), yaw=math.pi / 2)).setpoint
    assert sp.pos_enu_m == (1.0, 3.0, 2.0) and sp.vel_enu_mps is None and sp.acc_enu_mps2 is None
    assert sp.yaw_rad == pytest.approx(0.0, abs=1e-6)  # NED heading 90° = east = ψ 0
    sp = _decode(_local(LOCAL, VEL, v=(1.0, 0.0, -0.5), yaw=0.0)).setpoint
    assert sp.pos_enu_m is None and sp.vel_enu_mps == pytest.approx((0.0, 1.0, 0.5))
    assert sp.yaw_rad == pytest.approx(math.pi / 2, abs=1e-6)
    sp = _decode(_local(LOCAL, PV, p=(1, 1, -1), v=(0.5, 0, 0))).setpoint
    assert sp.pos_enu_m == (1, 1, 1) and sp.vel_enu_mps == pytest.approx((0.0, 0.5, 0.0)) and sp.acc_enu_mps2 is None
    sp = _decode(_local(LOCAL, PVA, p=(1, 1, -1), v=(0.5, 0, 0), a=(0.1, 0.2, 0.3))).setpoint
    assert sp.acc_enu_mps2 == pytest.approx((0.2, 0.1, -0.3))
    sp = _decode(_local(LOCAL, ACC, a=(0.1, 0, 0))).setpoint
    assert sp.pos_enu_m is None and sp.vel_enu_mps is None and sp.acc_enu_mps2 == pytest.approx((0.0, 0.1, 0.0))
    assert sp.yaw_rad is None and sp.yaw_rate_radps is None


def test_body_frames_rotate_by_the_heading():
    psi = math.pi / 2  # facing north
    sp = _decode(_local(BODY_NED, VEL_BODY, v=(1.0, 0.0, 0.0), rate=0.2), psi).setpoint
    assert sp.vel_enu_mps == pytest.approx((0.0, 1.0, 0.0))
    assert sp.yaw_rate_radps == pytest.approx(-0.2)    # clockwise (NED) = negative ψ rate
    # MAVProxy `guided forward 2`: x only (ArduCopter's rule un-ignores y, z): 2 m ahead of the vehicle
    sp = _decode(_local(BODY_NED, 1024 | 2048 | 56 | 448, p=(2.0, 0.0, 0.0)), psi).setpoint
    assert sp.pos_enu_m == pytest.approx((1.0, 4.0, 3.0))
    sp = _decode(_local(R.MAV_FRAME_BODY_FRD, POS, p=(0.0, 1.0, 0.0), yaw=0.5), psi).setpoint
    assert sp.pos_enu_m == pytest.approx((2.0, 2.0, 3.0))  # 1 m to the right of north = east
    assert sp.yaw_rad == pytest.approx(psi - 0.5)        # yaw relative to the heading
    sp = _decode(_local(OFFSET, POS, p=(1.0, 0.0, -1.0)), psi).setpoint
    assert sp.pos_enu_m == pytest.approx((1.0, 3.0, 4.0))  # NED offset, not rotated


def test_ignored_position_axis_keeps_the_reference():
    sp = _decode(_local(LOCAL, POS | 4, p=(3.0, 1.0, -2.0))).setpoint
    assert sp.pos_enu_m == (1.0, 3.0, 7.0)


def test_global_frames():
    g = enu_to_geo((10.0, -5.0, 0.0), JEZERO_HOME)
    for frame, alt, up in ((R.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 4.0, 4.0),
                           (R.MAV_FRAME_GLOBAL_INT, 4.0, 4.0 - JEZERO_HOME.alt_m)):
        m = GCS.set_position_target_global_int_encode(0, 1, 1, frame, POS, to_e7(g.lat_deg), to_e7(g.lon_deg), alt,
                                                      0, 0, 0, 0, 0, 0, 0, 0)
        (msg,) = VEH.parse_buffer(m.pack(GCS))
        sp = _decode(msg).setpoint
        assert sp.pos_enu_m == pytest.approx((10.0, -5.0, up), abs=0.02)
    m = GCS.set_position_target_global_int_encode(0, 1, 1, R.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, POS, 0, 0, 1, 0, 0, 0,
                                                  0, 0, 0, 0, 0)
    (msg,) = VEH.parse_buffer(m.pack(GCS))
    assert "terrain" in _decode(msg)


@pytest.mark.parametrize("frame, mask, words", [
    (LOCAL, 0x1000 | POS, "takeoff/land"), (LOCAL, 512 | 7 | 56, "force"), (LOCAL, 7 | 56 | 448, "ignores"),
    (R.MAV_FRAME_GLOBAL_INT, POS, "frame"), (R.MAV_FRAME_MISSION, POS, "frame"),
])
def test_refusals(frame, mask, words):
    assert words in _decode(_local(frame, mask, p=(1, 1, 1)))


def test_nan_position_refused():
    assert "non-finite" in _decode(_local(LOCAL, POS, p=(math.nan, 0, 0)))


# ------------------------------------------------------------------ in the supervisor
def _flying() -> Vehicle:
    v = Vehicle(MIS_CLIMB_SPD=1.0).ready()
    assert v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == R.MAV_RESULT_ACCEPTED
    assert v.command(R.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)[0] == R.MAV_RESULT_ACCEPTED
    while v.sup.status.mode is not FlightMode.HOLD:
        v.run(0.25)
    return v


def _stream(v: Vehicle, seconds: float, p_ned, rate_hz: float = 20.0, mask: int = POS, v_ned=(0, 0, 0)):
    for _ in range(int(round(seconds * rate_hz))):
        v.send(GCS.set_position_target_local_ned_encode(0, 1, 1, LOCAL, mask, *p_ned, *v_ned, 0, 0, 0,
                                                        math.pi / 2, 0))
        v.run(1.0 / rate_hz)


OFFBOARD = (129, 6, 0)


def test_offboard_needs_a_stream_then_flies_a_square_and_reports_offboard():
    v = _flying()
    res, texts = v.command(R.MAV_CMD_DO_SET_MODE, *OFFBOARD)
    assert res == R.MAV_RESULT_DENIED and "stream" in texts[0]
    v.send(GCS.set_position_target_local_ned_encode(0, 1, 1, LOCAL, POS, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0))
    v.run(0.52)
    res, _ = v.command(R.MAV_CMD_DO_SET_MODE, *OFFBOARD)
    assert res == R.MAV_RESULT_DENIED  # the newest setpoint is older than 1/(2 Hz): no stream
    _stream(v, 0.3, (0, 0, -2))
    start = v.pos
    assert v.command(R.MAV_CMD_DO_SET_MODE, *OFFBOARD)[0] == R.MAV_RESULT_ACCEPTED
    v.run(0.1)
    assert v.sup.status.mode is FlightMode.OFFBOARD
    assert mode_from_custom_mode(v.sup.status.custom_mode()) is FlightMode.OFFBOARD
    assert math.dist(v.pos, start) < 0.05  # the switch did not jump
    for corner in ((3.0, 0.0), (3.0, 3.0), (0.0, 3.0), (0.0, 0.0)):
        _stream(v, 8.0, (corner[1], corner[0], -2.0))
        assert math.dist(v.pos, (*corner, 2.0)) < 0.05, corner
    assert v.sup.offboard.rejected == 0


def test_stream_loss_holds_then_lands():
    v = _flying()
    v.param_set("OFFB_LOSS_ACT", struct_int(3), R.MAV_PARAM_TYPE_INT32)
    _stream(v, 0.3, (0, 0, -2), mask=VEL, v_ned=(0.5, 0, 0))
    assert v.command(R.MAV_CMD_DO_SET_MODE, *OFFBOARD)[0] == R.MAV_RESULT_ACCEPTED
    _stream(v, 2.0, (0, 0, -2), mask=VEL, v_ned=(0.5, 0, 0))
    last = v.now - round(0.05 / 0.004) * 0.004  # when the last setpoint went out (_stream ran 12 steps since)
    said = len(v.said)
    while v.sup.status.mode is FlightMode.OFFBOARD:
        v.run(0.004)
    assert 1.0 < v.now - last <= 1.0 + 0.004 + 1e-9   # OFFB_LOSS_T + one service period
    assert v.sup.status.mode is FlightMode.HOLD and any("offboard setpoints lost" in t for t in v.said[said:])
    v.run(1.05)
    assert v.sup.status.mode is FlightMode.LAND and any("LAND" in t for t in v.said[said:])


def test_operator_command_after_the_loss_hold_cancels_the_second_stage():
    v = _flying()
    v.param_set("OFFB_LOSS_ACT", struct_int(2), R.MAV_PARAM_TYPE_INT32)
    _stream(v, 0.3, (0, 0, -2))
    assert v.command(R.MAV_CMD_DO_SET_MODE, *OFFBOARD)[0] == R.MAV_RESULT_ACCEPTED
    _stream(v, 1.0, (0, 0, -2))
    v.run(1.1)
    assert v.sup.status.mode is FlightMode.HOLD
    assert v.command(R.MAV_CMD_DO_SET_MODE, 129, 4, 3)[0] == R.MAV_RESULT_ACCEPTED  # the operator: hold
    v.run(2.0)
    assert v.sup.status.mode is FlightMode.HOLD and not any("still lost" in t for t in v.said)


def struct_int(i: int) -> float:
    import struct
    return struct.unpack("<f", struct.pack("<i", i))[0]


def test_setpoints_outside_offboard_are_not_silently_ignored():
    """MAVProxy's `guided forward 2` (one BODY_NED setpoint) in HOLD: kept for a switch, not flown,
    and said once after 2 s; a MAVSDK-style switch within that time says nothing."""
    v = _flying()
    before = v.pos
    v.send(GCS.set_position_target_local_ned_encode(0, 1, 0, BODY_NED, 1024 | 2048 | 56 | 448, 2.0, 0, 0,
                                                    0, 0, 0, 0, 0, 0, 0, 0))
    v.run(2.1)
    assert math.dist(v.pos, before) < 1e-9
    told = [t for t in v.said if "not flown" in t]
    assert len(told) == 1 and "HOLD" in told[0] and "OFFBOARD" in told[0]
    v.run(3.0)
    assert len([t for t in v.said if "not flown" in t]) == 1
    v2 = _flying()
    _stream(v2, 0.3, (0, 0, -2))
    assert v2.command(R.MAV_CMD_DO_SET_MODE, *OFFBOARD)[0] == R.MAV_RESULT_ACCEPTED
    _stream(v2, 3.0, (0, 0, -2))
    assert not [t for t in v2.said if "not flown" in t]


def test_positions_outside_the_limits_are_refused_and_the_target_kept():
    v = _flying()
    _stream(v, 0.3, (0, 0, -2))
    assert v.command(R.MAV_CMD_DO_SET_MODE, *OFFBOARD)[0] == R.MAV_RESULT_ACCEPTED
    _stream(v, 6.0, (1.0, 1.0, -2.0))
    for p_ned, words in (((0, 0, 1.0), "below the ground"), ((0, 0, -60.0), "MIS_MAX_ALT"),
                         ((600.0, 0, -2.0), "MIS_MAX_DIST")):
        said = len(v.said)
        _stream(v, 2.5, p_ned)
        assert any(words in t for t in v.said[said:]), words
    assert math.dist(v.pos, (1.0, 1.0, 2.0)) < 0.01
    assert v.sup.offboard.rejected > 0


_f = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=80, deadline=None)
@given(kind=st.sampled_from(["local", "global"]), frame=st.integers(0, 25), mask=st.integers(0, 0xFFFF),
       p=st.tuples(_f, _f, _f), vel=st.tuples(_f, _f, _f), acc=st.tuples(_f, _f, _f), yaw=_f, rate=_f,
       lat=st.integers(-2**31, 2**31 - 1), lon=st.integers(-2**31, 2**31 - 1))
def test_decode_never_raises_and_gives_finite_setpoints(kind, frame, mask, p, vel, acc, yaw, rate, lat, lon):
    if kind == "local":
        m = GCS.set_position_target_local_ned_encode(0, 1, 1, frame, mask, *p, *vel, *acc, yaw, rate)
    else:
        m = GCS.set_position_target_global_int_encode(0, 1, 1, frame, mask, lat, lon, p[2], *vel, *acc, yaw, rate)
    (msg,) = VEH.parse_buffer(m.pack(GCS))
    out = _decode(msg, psi=0.7)
    if isinstance(out, str):
        return
    sp = out.setpoint
    for vec in (sp.pos_enu_m, sp.vel_enu_mps, sp.acc_enu_mps2):
        assert vec is None or all(math.isfinite(c) for c in vec)
    for x in (sp.yaw_rad, sp.yaw_rate_radps):
        assert x is None or math.isfinite(x)


def test_attitude_setpoints_are_refused_aloud():
    v = _flying()
    v.send(GCS.set_attitude_target_encode(0, 1, 1, 0, (1.0, 0.0, 0.0, 0.0), 0, 0, 0, 0.5))
    assert any("SET_ATTITUDE_TARGET unsupported" in t for t in v.said)
    res, _ = v.command(R.MAV_CMD_DO_SET_MODE, *OFFBOARD)
    assert res == R.MAV_RESULT_DENIED  # an attitude stream is no setpoint stream here


def test_setpoint_record_layout():
    """The /setpoint log record (docs/guided.md §3): one value per SETPOINT_FIELDS name, the raw
    setpoint as received (NaN where the mask ignores it) beside the shaped reference."""
    from autopilot.guidance.setpoint_shaper import SetpointShaper, ShaperLimits
    from autopilot.services.offboard import SETPOINT_FIELDS, setpoint_values

    raw = _decode(_local(LOCAL, VEL, v=(1.0, 0.0, -0.5), yaw=0.0))
    shaper = SetpointShaper(ShaperLimits(), (1.0, 0, 0, 0, 0), (2.0, 0, 0, 0, 0), (3.0, 0, 0), (0.0, 0, 0))
    shaper.set_target(raw.setpoint)
    shaper.step(0.004)
    rec = dict(zip(SETPOINT_FIELDS, setpoint_values(raw, shaper.target, shaper.reference(0.0)), strict=True))
    assert rec["raw_frame"] == LOCAL and rec["raw_type_mask"] == VEL
    assert math.isnan(rec["raw_x_m"]) and rec["raw_vy_mps"] == pytest.approx(1.0) and rec["raw_vz_mps"] == 0.5
    assert math.isnan(rec["raw_psi_rate_radps"]) and rec["raw_psi_rad"] == pytest.approx(math.pi / 2, abs=1e-6)
    assert rec["x_m"] == pytest.approx(1.0, abs=1e-3) and rec["z_m"] == pytest.approx(3.0, abs=1e-3)
    assert rec["ay_mps2"] > 0.0   # the shaper accelerates toward the 1 m/s north it was asked


def test_change_speed_reaches_the_offboard_shaper():
    v = _flying()
    _stream(v, 0.3, (0, 0, -2))
    assert v.command(R.MAV_CMD_DO_SET_MODE, *OFFBOARD)[0] == R.MAV_RESULT_ACCEPTED
    assert v.command(R.MAV_CMD_DO_CHANGE_SPEED, 1, 0.4)[0] == R.MAV_RESULT_ACCEPTED
    _stream(v, 6.0, (0.0, 10.0, -2.0))
    assert max(v.speeds_h(v.t - 3.0)) == pytest.approx(0.4, rel=0.03)
