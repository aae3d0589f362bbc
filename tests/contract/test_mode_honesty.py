"""Mode honesty (issue 18): every mode request MAVSDK, MAVProxy, QGC and pymavlink send, as they
send it, gets either ACCEPTED and then that mode in HEARTBEAT and in the navigator that flies,
or a refusal (DENIED / FAILED / ...) with a STATUSTEXT and the mode unchanged.

The byte values are the clients' own: MAVSDK 4.1 sends DO_SET_MODE(129 = custom | armed, main,
sub) when armed and p1 = 1 when disarmed (captured from the installed MAVSDK against a stub
vehicle); MAVProxy's `mode X` and pymavlink's ``set_mode()`` send DO_SET_MODE(1, ArduCopter
number, 0) for a generic autopilot (pymavlink ``mavutil.set_mode_apm``); QGC's PX4 plugin sends
the vehicle's base mode with the custom bit (157 in the air here) and PX4's main/sub; older
scripts send the SET_MODE message (design §5.5, commander module docstring).
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.services.vehicle_status import FlightMode, mode_from_custom_mode
from tests.unit.test_supervisor import Vehicle

R = mavlink
SET_MODE = R.MAV_CMD_DO_SET_MODE
ARMED = 129       # MAVSDK, armed: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | SAFETY_ARMED
QGC = 157         # QGC's PX4 plugin: our in-air base mode (custom | auto | guided | stabilize | armed)
AP = 1            # MAVProxy / pymavlink set_mode_apm
H, M, RTL, LAND, TAKEOFF = FlightMode.HOLD, FlightMode.MISSION, FlightMode.RTL, FlightMode.LAND, FlightMode.TAKEOFF

# (who, p1, p2, p3, expected mode; None = refused)
IN_AIR_CASES = [
    ("MAVSDK Action.hold", ARMED, 4, 3, H),
    ("MAVSDK Action.return_to_launch", ARMED, 4, 5, RTL),
    ("MAVSDK MissionRaw.start_mission", ARMED, 4, 4, M),
    ("MAVSDK set_flight_mode(Land)", ARMED, 4, 6, LAND),
    ("MAVSDK takeoff mode in the air", ARMED, 4, 2, None),
    ("MAVSDK Offboard.start without a setpoint stream", ARMED, 6, 0, None),
    ("QGC Offboard without a setpoint stream", QGC, 6, 0, None),
    ("MAVSDK ManualControl.start_position_control (POSCTL)", ARMED, 3, 0, None),
    ("MAVSDK ManualControl.start_altitude_control (ALTCTL)", ARMED, 2, 0, None),
    ("PX4 MANUAL", ARMED, 1, 0, None),
    ("PX4 ACRO", ARMED, 5, 0, None),
    ("PX4 STABILIZED", ARMED, 7, 0, None),
    ("PX4 RATTITUDE", ARMED, 8, 0, None),
    ("PX4 AUTO.READY", ARMED, 4, 1, None),
    ("MAVSDK FollowMe (AUTO.FOLLOW_TARGET)", ARMED, 4, 8, None),
    ("PX4 AUTO.PRECLAND", ARMED, 4, 9, None),
    ("MAVSDK Action.do_orbit (POSCTL.ORBIT)", ARMED, 3, 1, None),
    ("PX4 AUTO without sub mode", ARMED, 4, 0, None),
    ("QGC Hold", QGC, 4, 3, H),
    ("QGC Mission", QGC, 4, 4, M),
    ("QGC Return", QGC, 4, 5, RTL),
    ("QGC Land", QGC, 4, 6, LAND),
    ("QGC Position", QGC, 3, 0, None),
    ("QGC Altitude", QGC, 2, 0, None),
    ("QGC Manual", QGC, 1, 0, None),
    ("MAVProxy mode AUTO", AP, 3, 0, M),
    ("MAVProxy mode GUIDED", AP, 4, 0, H),
    ("MAVProxy mode LOITER", AP, 5, 0, H),
    ("MAVProxy mode RTL", AP, 6, 0, RTL),
    ("MAVProxy mode LAND", AP, 9, 0, LAND),
    ("MAVProxy mode POSHOLD", AP, 16, 0, H),
    ("MAVProxy mode BRAKE", AP, 17, 0, H),
    ("MAVProxy mode SMART_RTL", AP, 21, 0, RTL),
    *[(f"MAVProxy mode {name}", AP, num, 0, None)
      for name, num in (("STABILIZE", 0), ("ACRO", 1), ("ALT_HOLD", 2), ("CIRCLE", 7), ("DRIFT", 11),
                        ("SPORT", 13), ("FLIP", 14), ("AUTOTUNE", 15), ("THROW", 18), ("GUIDED_NOGPS", 20),
                        ("FLOWHOLD", 22), ("FOLLOW", 23), ("ZIGZAG", 24), ("AUTO_RTL", 27))],
    ("no custom-mode bit", 0, 4, 3, None),
    ("MAV_MODE_AUTO_ARMED (standard modes)", R.MAV_MODE_AUTO_ARMED, 0, 0, None),
]

GROUND_CASES = [  # armed on the ground, a mission uploaded
    ("MAVSDK takeoff mode", ARMED, 4, 2, TAKEOFF),
    ("MAVSDK mission on the ground", ARMED, 4, 4, M),
    ("MAVProxy mode AUTO on the ground", AP, 3, 0, M),
    ("MAVSDK hold on the ground", ARMED, 4, 3, None),
    ("MAVProxy mode RTL on the ground", AP, 6, 0, None),
    ("MAVSDK land on the ground", ARMED, 4, 6, None),
]

DISARMED_CASES = [  # MAVSDK sends p1 = 1 when disarmed
    ("MAVSDK hold, disarmed", AP, 4, 3, None),
    ("MAVSDK takeoff, disarmed", AP, 4, 2, None),
    ("MAVSDK Offboard.start, disarmed (reads as ArduCopter RTL)", AP, 6, 0, None),
    ("MAVProxy mode AUTO, disarmed", AP, 3, 0, None),
]


def _vehicle(where: str) -> Vehicle:
    v = Vehicle(MIS_CLIMB_SPD=1.0).ready()
    v.upload([(R.MAV_CMD_NAV_WAYPOINT, (4.0, 0.0, 1.0)), (R.MAV_CMD_NAV_LAND, (4.0, 0.0, 0.0))])
    if where == "disarmed":
        return v
    assert v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == R.MAV_RESULT_ACCEPTED
    v.run(0.05)
    if where == "in air":
        assert v.command(R.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0.5)[0] == R.MAV_RESULT_ACCEPTED
        for _ in range(40):
            v.run(0.25)
            if v.sup.status.mode is H:
                break
        assert v.sup.status.mode is H and not v.sup.status.on_ground
    return v


def _heartbeat_mode(v: Vehicle) -> FlightMode | None:
    (hb,) = [m for m in v.to_gcs.parse_buffer(v.sup.encoder.heartbeat(v.sup.status).pack(v.sup.mav))]
    return mode_from_custom_mode(hb.custom_mode)


def _check(v: Vehicle, who: str, result: int, texts: list[str], before: FlightMode,
           expected: FlightMode | None) -> None:
    if expected is None:
        assert result != R.MAV_RESULT_ACCEPTED, who
        assert texts, f"{who}: a refusal without a reason"
        v.run(0.2)
        assert _heartbeat_mode(v) is before, who
        return
    assert result == R.MAV_RESULT_ACCEPTED, (who, texts)
    v.run(0.2)  # a few control steps: the navigator flies it
    assert _heartbeat_mode(v) is expected, who
    assert v.sup.navigator.mode.value == expected.value, who
    assert v.phases[-1][1], f"{who}: acknowledged but not flying"


@pytest.mark.parametrize("where, who, p1, p2, p3, expected",
                         [("in air", *c) for c in IN_AIR_CASES] + [("on ground", *c) for c in GROUND_CASES]
                         + [("disarmed", *c) for c in DISARMED_CASES],
                         ids=lambda x: x if isinstance(x, str) else None)
def test_do_set_mode_ack_matches_the_flown_mode(where, who, p1, p2, p3, expected):
    v = _vehicle(where)
    before = v.sup.status.mode
    result, texts = v.command(SET_MODE, p1, p2, p3)
    _check(v, f"{where}, {who}: {p1}/{p2}/{p3}", result, texts, before, expected)


@pytest.mark.parametrize("base, custom, expected", [
    (AP, 5, H),                          # pymavlink set_mode_send(..., 1, 5): ArduCopter LOITER
    (AP, 6, RTL),                        # ArduCopter RTL
    (AP, 2, None),                       # ArduCopter ALT_HOLD
    (QGC, (4 << 16) | (3 << 24), H),     # PX4 AUTO.LOITER as SET_MODE.custom_mode
    (QGC, (4 << 16) | (5 << 24), RTL),
    (QGC, 3 << 16, None),                # PX4 POSCTL
    (AP, (4 << 16) | (3 << 24), H),      # PX4-encoded custom_mode with base 1 (MAVROS set_mode AUTO.LOITER)
    (AP, 6 << 16, None),                 # PX4 OFFBOARD (not ArduCopter RTL), refused: no setpoint stream
])
def test_set_mode_message_is_answered_and_honest(base, custom, expected):
    v = _vehicle("in air")
    before = v.sup.status.mode
    out = v.send(v.gcs.set_mode_encode(1, base, custom))
    (ack,) = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert ack.command == SET_MODE
    _check(v, f"SET_MODE {base}/{custom}", ack.result, [m.text for m in out if m.get_type() == "STATUSTEXT"],
           before, expected)


def test_offboard_with_a_stream_is_reported_and_flown():
    v = _vehicle("in air")
    for _ in range(5):  # 20 Hz, as MAVSDK streams
        v.send(v.gcs.set_position_target_local_ned_encode(0, 1, 1, R.MAV_FRAME_LOCAL_NED, 2552, 1.0, 0.0, -0.5,
                                                          0, 0, 0, 0, 0, 0, 0, 0))
        v.run(0.05)
    result, texts = v.command(SET_MODE, ARMED, 6, 0)
    _check(v, "MAVSDK Offboard.start", result, texts, H, FlightMode.OFFBOARD)


def test_set_mode_px4_encoding_is_read_as_px4():
    v = _vehicle("in air")
    out = v.send(v.gcs.set_mode_encode(1, AP, 6 << 16))
    assert any("PX4 OFFBOARD" in m.text for m in out if m.get_type() == "STATUSTEXT")


def test_refusal_names_the_mode_as_read():
    v = _vehicle("disarmed")
    result, texts = v.command(SET_MODE, AP, 6, 0)
    assert result != R.MAV_RESULT_ACCEPTED and "ArduCopter RTL" in texts[0]
    v = _vehicle("in air")
    result, texts = v.command(SET_MODE, ARMED, 3, 0)
    assert result == R.MAV_RESULT_DENIED and "PX4 POSCTL" in texts[0]
