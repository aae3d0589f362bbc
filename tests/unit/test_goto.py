"""Go-to and hold (docs/guided.md §4), pure: DO_REPOSITION as MAVSDK's goto_location and MAVProxy's
`guided LAT LON ALT` send it, NAV_LOITER_UNLIM as pymavlink's `set_mode_loiter()` sends it, DO_PAUSE_CONTINUE,
a mission paused by a go-to and continued, and the refusals, with a vehicle that tracks its
reference exactly.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.services.vehicle_status import FlightMode
from marscoax_base.geo import JEZERO_HOME, enu_to_geo, to_e7
from tests.unit.test_supervisor import Vehicle

R = mavlink
REL_INT = R.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def _flying() -> Vehicle:
    v = Vehicle(MIS_CLIMB_SPD=1.0, MIS_SPEED=2.0).ready()
    assert v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == R.MAV_RESULT_ACCEPTED
    assert v.command(R.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)[0] == R.MAV_RESULT_ACCEPTED
    while v.sup.status.mode is not FlightMode.HOLD:
        v.run(0.25)
    return v


def _cmd_int(v: Vehicle, command: int, frame: int, enu, p1=-1.0, p2=1.0, p3=0.0, p4=math.nan):
    g = enu_to_geo((enu[0], enu[1], 0.0), JEZERO_HOME)
    out = v.send(v.gcs.command_int_encode(1, 1, frame, command, 0, 0, p1, p2, p3, p4,
                                          to_e7(g.lat_deg), to_e7(g.lon_deg), enu[2]))
    (ack,) = [m for m in out if m.get_type() == "COMMAND_ACK"]
    return ack.result, [m.text for m in out if m.get_type() == "STATUSTEXT"]


def _until_still(v: Vehicle, limit_s: float = 60.0) -> None:
    """Until the vehicle has not moved for 2 s (a brake leg ends at rest before the go-to leg)."""
    still = 0
    for _ in range(int(limit_s / 0.25)):
        v.run(0.25)
        still = still + 1 if math.hypot(*v.vel) < 1e-6 else 0
        if still >= 8:
            return


def test_reposition_flies_there_and_holds_reporting_hold():
    v = _flying()
    res, _ = _cmd_int(v, R.MAV_CMD_DO_REPOSITION, REL_INT, (10.0, 5.0, 3.0), p4=0.0)  # yaw 0 = north
    assert res == R.MAV_RESULT_ACCEPTED
    v.run(2.0)
    assert v.sup.status.mode is FlightMode.HOLD and math.hypot(*v.vel[:2]) > 0.1
    _until_still(v)
    assert math.dist(v.pos, (10.0, 5.0, 3.0)) < 0.02
    assert abs(v.sup.navigator.update(v.t, v.pos, v.vel).psi_rad[0] - math.pi / 2) < 1e-6
    # MAVSDK goto_location: COMMAND_INT frame GLOBAL (AMSL), speed NaN; p2 = 1 (change mode)
    res, _ = _cmd_int(v, R.MAV_CMD_DO_REPOSITION, R.MAV_FRAME_GLOBAL, (0.0, 0.0, 2.0 + JEZERO_HOME.alt_m),
                      p1=math.nan)
    assert res == R.MAV_RESULT_ACCEPTED
    _until_still(v)
    assert math.dist(v.pos, (0.0, 0.0, 2.0)) < 0.02


def test_reposition_speed_is_flown():
    v = _flying()
    assert _cmd_int(v, R.MAV_CMD_DO_REPOSITION, REL_INT, (30.0, 0.0, 2.0), p1=0.5)[0] == R.MAV_RESULT_ACCEPTED
    v.run(15.0)
    assert max(v.speeds_h(v.t - 5.0)) == pytest.approx(0.5, abs=0.01)


def test_reposition_pauses_a_mission_and_continue_resumes_it():
    v = _flying()
    v.upload([(R.MAV_CMD_NAV_WAYPOINT, (6.0, 0.0, 2.0)), (R.MAV_CMD_NAV_WAYPOINT, (6.0, 6.0, 2.0)),
              (R.MAV_CMD_NAV_LAND, (6.0, 6.0, 0.0))])
    assert v.command(R.MAV_CMD_MISSION_START, 0, 0)[0] == R.MAV_RESULT_ACCEPTED
    v.run(1.0)
    assert v.sup.status.mode is FlightMode.MISSION
    assert _cmd_int(v, R.MAV_CMD_DO_REPOSITION, REL_INT, (0.0, -3.0, 2.0))[0] == R.MAV_RESULT_ACCEPTED
    v.run(0.1)
    assert v.sup.status.mode is FlightMode.HOLD
    assert v.sup.status.effective_mission_state() == R.MISSION_STATE_PAUSED or v.sup.status.mission_seq == 0
    _until_still(v)
    assert math.dist(v.pos, (0.0, -3.0, 2.0)) < 0.02
    assert v.command(R.MAV_CMD_DO_PAUSE_CONTINUE, 1)[0] == R.MAV_RESULT_ACCEPTED
    v.run(0.1)
    assert v.sup.status.mode is FlightMode.MISSION
    for _ in range(200):
        v.run(0.25)
        if not v.sup.status.armed:
            break
    assert not v.sup.status.armed and math.dist(v.pos[:2], (6.0, 6.0)) < 0.05  # finished the mission


def test_loiter_unlim_and_pause():
    v = _flying()
    assert _cmd_int(v, R.MAV_CMD_DO_REPOSITION, REL_INT, (20.0, 0.0, 2.0))[0] == R.MAV_RESULT_ACCEPTED
    v.run(3.0)
    # pymavlink set_mode_loiter(): COMMAND_LONG NAV_LOITER_UNLIM, all zeros: hold here (brake, no jump)
    before = v.pos
    assert v.command(R.MAV_CMD_NAV_LOITER_UNLIM)[0] == R.MAV_RESULT_ACCEPTED
    _until_still(v)
    assert 0.1 < math.dist(v.pos, before) < 6.0 and v.pos[0] < 19.0  # braked from 2 m/s
    # with a position: go there and hold (alt 0 keeps the altitude)
    assert _cmd_int(v, R.MAV_CMD_NAV_LOITER_UNLIM, REL_INT, (2.0, 2.0, 0.0), p1=0, p2=0)[0] == R.MAV_RESULT_ACCEPTED
    _until_still(v)
    assert math.dist(v.pos, (2.0, 2.0, 2.0)) < 0.02
    assert v.command(R.MAV_CMD_DO_PAUSE_CONTINUE, 0)[0] == R.MAV_RESULT_ACCEPTED
    assert v.sup.status.mode is FlightMode.HOLD


@pytest.mark.parametrize("frame, enu, p1, words", [
    (REL_INT, (600.0, 0.0, 2.0), -1.0, "from home"),
    (REL_INT, (1.0, 0.0, 80.0), -1.0, "alt"),
    (REL_INT, (1.0, 0.0, 2.0), 9.0, "m/s"),
    (R.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, (1.0, 0.0, 2.0), -1.0, "frame"),
])
def test_reposition_refusals(frame, enu, p1, words):
    v = _flying()
    res, texts = _cmd_int(v, R.MAV_CMD_DO_REPOSITION, frame, enu, p1=p1)
    assert res == R.MAV_RESULT_DENIED and words in texts[0]
    assert v.sup.status.mode is FlightMode.HOLD


def test_refused_on_the_ground_and_without_a_mission():
    v = Vehicle().ready()
    res, texts = _cmd_int(v, R.MAV_CMD_DO_REPOSITION, REL_INT, (1.0, 0.0, 2.0))
    assert res == R.MAV_RESULT_FAILED and "not flying" in texts[0]
    v = _flying()
    res, texts = v.command(R.MAV_CMD_DO_PAUSE_CONTINUE, 1)
    assert res == R.MAV_RESULT_FAILED and "no paused mission" in texts[0]
    assert v.command(R.MAV_CMD_DO_PAUSE_CONTINUE, 2)[0] == R.MAV_RESULT_DENIED
