"""Mission items: validation refusal paths (exact MAV_MISSION_RESULT codes), positions, home line."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.guidance.mission import (
    Cmd,
    Frame,
    MissionLimits,
    MissionResult,
    first_flight_seq,
    flight_items,
    is_home_line,
    item_at_enu,
    item_position_enu,
    uses_current_position,
    validate_item,
    validate_mission,
)
from autopilot.records import MissionItem
from marscoax_base.geo import JEZERO_HOME, GeoPoint, enu_to_geo, to_e7

LIMITS = MissionLimits()
HOME = JEZERO_HOME
NAN = math.nan


def wp(seq: int, east: float, north: float, up: float, **kw) -> MissionItem:
    item = item_at_enu(seq, Cmd.NAV_WAYPOINT, (east, north, up), HOME, (0.0, 0.0, 0.0, NAN))
    return dataclasses.replace(item, **kw)


def base_mission() -> list[MissionItem]:
    takeoff = item_at_enu(0, Cmd.NAV_TAKEOFF, (0.0, 0.0, 1.0), HOME, (0.0, 0.0, 0.0, NAN))
    speed = MissionItem(1, Frame.MISSION, Cmd.DO_CHANGE_SPEED, 1.0, 0.7, -1.0, 0.0)
    spiral = item_at_enu(3, Cmd.NAV_LOITER_TURNS, (0.0, 0.0, 4.0), HOME, (0.8, 0.0, -3.0, NAN))
    loiter = item_at_enu(4, Cmd.NAV_LOITER_TIME, (3.0, 3.0, 4.0), HOME, (2.0, 0.0, 0.0, NAN))
    delay = MissionItem(5, Frame.MISSION, Cmd.NAV_DELAY, 1.5, -1.0, -1.0, -1.0)
    land = item_at_enu(6, Cmd.NAV_LAND, (0.0, 0.0, 0.0), HOME, (0.0, 0.0, 0.0, NAN))
    rtl = MissionItem(7, Frame.MISSION, Cmd.NAV_RETURN_TO_LAUNCH)
    return [takeoff, speed, wp(2, 3.0, 0.0, 1.0), spiral, loiter, delay, land, rtl]


def test_constants_match_the_mavlink_common_dialect() -> None:
    for r in MissionResult:
        assert getattr(mavlink2, f"MAV_MISSION_{r.name}") == r
    for c in Cmd:
        assert getattr(mavlink2, f"MAV_CMD_{c.name}") == c
    for f in Frame:
        assert getattr(mavlink2, f"MAV_FRAME_{f.name}") == f


def test_base_mission_is_accepted() -> None:
    res = validate_mission(base_mission(), LIMITS, HOME)
    assert res.ok and res.result == 0 and res.seq is None


def _mutate(index: int, **changes) -> list[MissionItem]:
    items = base_mission()
    items[index] = dataclasses.replace(items[index], **changes)
    return items


REFUSALS = [
    # (description, index, changes, expected result)
    ("unsupported command", 2, {"command": 183}, MissionResult.UNSUPPORTED),
    ("fence mission_type", 2, {"mission_type": 1}, MissionResult.UNSUPPORTED),
    ("LOCAL_ENU frame", 2, {"frame": 4}, MissionResult.UNSUPPORTED_FRAME),
    ("MISSION frame on a waypoint", 2, {"frame": Frame.MISSION}, MissionResult.UNSUPPORTED_FRAME),
    ("body frame on a speed change", 1, {"frame": 8}, MissionResult.UNSUPPORTED_FRAME),
    ("waypoint negative hold", 2, {"param1": -1.0}, MissionResult.INVALID_PARAM1),
    ("waypoint negative acceptance", 2, {"param2": -0.5}, MissionResult.INVALID_PARAM2),
    ("waypoint infinite yaw", 2, {"param4": math.inf}, MissionResult.INVALID_PARAM4),
    ("spiral turns NaN", 3, {"param1": NAN}, MissionResult.INVALID_PARAM1),
    ("spiral zero turns", 3, {"param1": 0.0}, MissionResult.INVALID_PARAM1),
    ("spiral too many turns", 3, {"param1": LIMITS.max_loiter_turns + 1}, MissionResult.INVALID_PARAM1),
    ("spiral radius NaN", 3, {"param3": NAN}, MissionResult.INVALID_PARAM3),
    ("spiral radius too big", 3, {"param3": -(LIMITS.max_loiter_radius_m + 1)}, MissionResult.INVALID_PARAM3),
    ("spiral xtrack inf", 3, {"param4": -math.inf}, MissionResult.INVALID_PARAM4),
    ("loiter time NaN", 4, {"param1": NAN}, MissionResult.INVALID_PARAM1),
    ("loiter time negative", 4, {"param1": -2.0}, MissionResult.INVALID_PARAM1),
    ("loiter radius too big", 4, {"param3": 51.0}, MissionResult.INVALID_PARAM3),
    ("speed type 7", 1, {"param1": 7.0}, MissionResult.INVALID_PARAM1),
    ("speed NaN", 1, {"param2": NAN}, MissionResult.INVALID_PARAM2),
    ("speed zero", 1, {"param2": 0.0}, MissionResult.INVALID_PARAM2),
    ("speed above the limit", 1, {"param2": LIMITS.max_speed_mps + 0.5}, MissionResult.INVALID_PARAM2),
    ("delay time of day", 5, {"param1": -1.0}, MissionResult.INVALID_PARAM1),
    ("delay NaN", 5, {"param1": NAN}, MissionResult.INVALID_PARAM1),
    ("takeoff yaw inf", 0, {"param4": math.inf}, MissionResult.INVALID_PARAM4),
    ("takeoff to 0 m", 0, {"z": 0.0}, MissionResult.INVALID_PARAM7),
    ("takeoff altitude NaN", 0, {"z": NAN}, MissionResult.INVALID_PARAM7),
    ("waypoint altitude NaN", 2, {"z": NAN}, MissionResult.INVALID_PARAM7),
    ("waypoint above max altitude", 2, {"z": LIMITS.max_alt_m + 0.1}, MissionResult.INVALID_PARAM7),
    ("waypoint below home", 2, {"z": -0.5}, MissionResult.INVALID_PARAM7),
    ("spiral to too high", 3, {"z": 30.0}, MissionResult.INVALID_PARAM7),
    ("latitude beyond the pole", 2, {"x": 91 * 10**7}, MissionResult.INVALID_PARAM5_X),
    ("longitude beyond 180", 2, {"y": -181 * 10**7}, MissionResult.INVALID_PARAM6_Y),
    ("waypoint too far from home", 2,
     {"x": to_e7(enu_to_geo((0.0, 1200.0, 0.0), HOME).lat_deg)}, MissionResult.INVALID),
    ("landing too far from home", 6,
     {"y": to_e7(enu_to_geo((1500.0, 0.0, 0.0), HOME).lon_deg)}, MissionResult.INVALID),
]


@pytest.mark.parametrize(("what", "index", "changes", "expected"), REFUSALS, ids=[r[0] for r in REFUSALS])
def test_refusals_give_the_exact_result_code_and_seq(what, index, changes, expected) -> None:
    items = _mutate(index, **changes)
    res = validate_mission(items, LIMITS, HOME)
    assert res.result == expected, res
    assert res.seq == index
    assert f"item {index}" in res.reason
    assert validate_item(items[index], LIMITS, HOME).result == expected


def test_sequence_numbers_must_be_consecutive_from_zero() -> None:
    items = base_mission()
    items[4] = dataclasses.replace(items[4], seq=7)
    res = validate_mission(items, LIMITS, HOME)
    assert res.result == MissionResult.INVALID_SEQUENCE and res.seq == 4
    shifted = [dataclasses.replace(it, seq=it.seq + 1) for it in base_mission()]
    assert validate_mission(shifted, LIMITS, HOME).result == MissionResult.INVALID_SEQUENCE


def test_too_many_items_is_no_space() -> None:
    small = MissionLimits(max_items=4)
    res = validate_mission(base_mission(), small, HOME)
    assert res.result == MissionResult.NO_SPACE and res.seq is None
    assert validate_mission(base_mission()[:4], small, HOME).ok


@pytest.mark.parametrize("changes", [
    {"param4": NAN}, {"param4": 90.0}, {"param1": NAN}, {"param2": NAN}, {"param3": 12.0},
    {"frame": Frame.GLOBAL_RELATIVE_ALT_INT}, {"frame": Frame.GLOBAL_TERRAIN_ALT},
    {"frame": Frame.GLOBAL_TERRAIN_ALT_INT}, {"z": LIMITS.max_alt_m},
])
def test_accepted_waypoint_variants(changes) -> None:
    assert validate_mission(_mutate(2, **changes), LIMITS, HOME).ok


@pytest.mark.parametrize("speed", [-1.0, -2.0, 0.1, 10.0])
def test_speed_change_special_values(speed: float) -> None:
    assert validate_mission(_mutate(1, param2=speed), LIMITS, HOME).ok


def test_absolute_frames_measure_altitude_from_the_home_datum() -> None:
    home = GeoPoint(HOME.lat_deg, HOME.lon_deg, alt_m=-2500.0)  # Jezero is ~2.5 km below datum
    item = item_at_enu(0, Cmd.NAV_WAYPOINT, (1.0, 2.0, 5.0), home, frame=Frame.GLOBAL_INT)
    assert item.z == pytest.approx(-2495.0)
    assert validate_item(item, LIMITS, home).ok
    # The same z read against a home at datum 0 is 2495 m underground.
    assert validate_item(item, LIMITS, HOME).result == MissionResult.INVALID_PARAM7


@pytest.mark.parametrize("frame", [Frame.GLOBAL, Frame.GLOBAL_INT, Frame.GLOBAL_RELATIVE_ALT,
                                   Frame.GLOBAL_RELATIVE_ALT_INT, Frame.GLOBAL_TERRAIN_ALT,
                                   Frame.GLOBAL_TERRAIN_ALT_INT, Frame.LOCAL_NED])
def test_item_position_round_trips_through_every_frame(frame: Frame) -> None:
    home = GeoPoint(HOME.lat_deg, HOME.lon_deg, alt_m=12.5)
    pos = (-37.25, 81.5, 6.75)
    item = item_at_enu(0, Cmd.NAV_WAYPOINT, pos, home, frame=frame)
    got = item_position_enu(item, home)
    tol = 6e-3 if frame != Frame.LOCAL_NED else 1e-4  # degE7 is ~6 mm on Mars
    assert got == pytest.approx(pos, abs=tol)


def test_local_ned_item_is_north_east_down() -> None:
    item = MissionItem(0, Frame.LOCAL_NED, Cmd.NAV_WAYPOINT, x=20000, y=-10000, z=-3.0)
    assert item_position_enu(item, HOME) == pytest.approx((-1.0, 2.0, 3.0))


def test_positions_the_vehicle_chooses_are_nan() -> None:
    rtl = MissionItem(0, Frame.MISSION, Cmd.NAV_RETURN_TO_LAUNCH)
    assert all(math.isnan(v) for v in item_position_enu(rtl, HOME))
    here = MissionItem(0, Frame.GLOBAL_RELATIVE_ALT, Cmd.NAV_TAKEOFF, param4=NAN, z=2.0)
    assert uses_current_position(here)
    e, n, u = item_position_enu(here, HOME)
    assert math.isnan(e) and math.isnan(n) and u == 2.0
    assert validate_item(here, LIMITS, HOME).ok
    # Far from (0, 0) deg, a zero x/y on a waypoint is a real place - and too far away.
    zero_wp = MissionItem(0, Frame.GLOBAL_RELATIVE_ALT, Cmd.NAV_WAYPOINT, z=2.0)
    assert validate_item(zero_wp, LIMITS, HOME).result == MissionResult.INVALID


def home_line(lat_e7: int = to_e7(HOME.lat_deg), lon_e7: int = to_e7(HOME.lon_deg)) -> MissionItem:
    return MissionItem(0, Frame.GLOBAL, Cmd.NAV_WAYPOINT, x=lat_e7, y=lon_e7, z=0.0, current=1)


def test_home_line_rule() -> None:
    line = home_line()
    assert is_home_line(line)
    assert not is_home_line(dataclasses.replace(line, current=0))
    assert not is_home_line(dataclasses.replace(line, frame=Frame.GLOBAL_RELATIVE_ALT))
    assert not is_home_line(dataclasses.replace(line, seq=1))
    assert not is_home_line(dataclasses.replace(line, command=Cmd.NAV_TAKEOFF))


def test_flight_items_skip_the_home_line_and_keep_seq() -> None:
    items = [home_line()] + [dataclasses.replace(it, seq=it.seq + 1) for it in base_mission()]
    assert validate_mission(items, LIMITS, HOME).ok
    flown = flight_items(items)
    assert [it.seq for it in flown] == list(range(1, len(items)))
    assert flown[0].command == Cmd.NAV_TAKEOFF
    assert first_flight_seq(items) == 1
    assert first_flight_seq(base_mission()) == 0
    assert flight_items(base_mission()) == base_mission()


def test_home_line_is_not_distance_limited_but_must_be_a_place() -> None:
    far = home_line(lat_e7=to_e7(-45.0), lon_e7=to_e7(10.0))  # planned elsewhere: skipped anyway
    assert validate_item(far, LIMITS, HOME).ok
    bad = home_line(lat_e7=95 * 10**7)
    assert validate_item(bad, LIMITS, HOME).result == MissionResult.INVALID_PARAM5_X


floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                   st.sampled_from([0.0, -1.0, -2.0, 1.0, 3.0, 0.8, 25.0]))
items_strategy = st.builds(
    MissionItem,
    seq=st.integers(0, 3),
    frame=st.sampled_from([0, 1, 2, 3, 4, 5, 6, 7, 8, 10, 11, 255]),
    command=st.sampled_from([16, 17, 18, 19, 20, 21, 22, 93, 178, 183, 0, 65535]),
    param1=floats, param2=floats, param3=floats, param4=floats,
    x=st.one_of(st.integers(-2**31, 2**31 - 1), st.sampled_from([0, to_e7(HOME.lat_deg)])),
    y=st.one_of(st.integers(-2**31, 2**31 - 1), st.sampled_from([0, to_e7(HOME.lon_deg)])),
    z=floats, current=st.integers(0, 1), autocontinue=st.integers(0, 1),
    mission_type=st.sampled_from([0, 0, 0, 1, 2, 255]),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(items_strategy, max_size=6))
def test_validator_never_raises_and_returns_a_mav_mission_result(items) -> None:
    res = validate_mission(items, LIMITS, HOME)
    assert res.result in {int(r) for r in MissionResult}
    assert res.ok == (res.result == MissionResult.ACCEPTED)
    if not res.ok and res.seq is not None:
        assert 0 <= res.seq < len(items)
    for item in items:
        assert validate_item(item, LIMITS, HOME).result in {int(r) for r in MissionResult}
        item_position_enu(item, HOME)
