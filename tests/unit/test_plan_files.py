"""QGC .plan and WPL 110 files: round trips, mavwp compatibility, the missions in missions/."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import runpy
from pathlib import Path

import pytest

from autopilot.guidance.mission import Cmd, Frame, MissionLimits, flight_items, item_position_enu, validate_mission
from autopilot.records import MissionItem
from gcs_tools.client.plan_files import (
    PlanFileError,
    load_mission_file,
    load_plan,
    load_waypoints,
    plan_from_dict,
    plan_to_dict,
    save_mission_file,
    save_plan,
    save_waypoints,
    split_planned_home,
    waypoints_from_text,
    waypoints_to_text,
)
from marscoax_base.geo import JEZERO_HOME, GeoPoint, to_e7

os.environ.setdefault("MAVLINK20", "1")

MISSIONS_DIR = Path(__file__).resolve().parents[2] / "missions"
NAMES = sorted(p.stem for p in MISSIONS_DIR.glob("*.plan"))
NAN = math.nan


def key(item: MissionItem) -> tuple:
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v
                 for v in dataclasses.astuple(item))


def keys(items) -> list[tuple]:
    return [key(it) for it in items]


def test_the_four_missions_are_there() -> None:
    assert {"takeoff_spiral_cruise_land", "circle"} <= set(NAMES) and len(NAMES) >= 4
    for name in NAMES:
        assert (MISSIONS_DIR / f"{name}.waypoints").exists()


@pytest.mark.parametrize("name", NAMES)
def test_plan_and_waypoints_hold_the_same_mission(name: str) -> None:
    home_p, items_p = load_plan(MISSIONS_DIR / f"{name}.plan")
    home_w, items_w = load_waypoints(MISSIONS_DIR / f"{name}.waypoints")
    assert home_p == home_w == JEZERO_HOME
    assert keys(items_p) == keys(items_w)
    assert validate_mission(items_p, MissionLimits(), home_p).ok


@pytest.mark.parametrize("name", NAMES)
def test_round_trip_through_both_formats(name: str, tmp_path: Path) -> None:
    home, items = load_mission_file(MISSIONS_DIR / f"{name}.plan")
    save_plan(tmp_path / "a.plan", home, items)
    save_waypoints(tmp_path / "a.waypoints", home, items)
    for path in (tmp_path / "a.plan", tmp_path / "a.waypoints"):
        h2, it2 = load_mission_file(path)
        assert h2 == home and keys(it2) == keys(items)
    # saving what was loaded gives the same bytes
    assert (tmp_path / "a.plan").read_text() == (MISSIONS_DIR / f"{name}.plan").read_text()
    assert (tmp_path / "a.waypoints").read_text() == (MISSIONS_DIR / f"{name}.waypoints").read_text()


def test_checked_in_files_match_the_generator(tmp_path: Path) -> None:
    gen = runpy.run_path(str(MISSIONS_DIR / "make_missions.py"), run_name="make_missions")
    written = gen["write_all"](tmp_path)
    assert sorted(p.name for p in written) == sorted(
        p.name for p in MISSIONS_DIR.iterdir() if p.suffix in (".plan", ".waypoints"))
    for p in written:
        assert p.read_text() == (MISSIONS_DIR / p.name).read_text(), f"{p.name}: run make_missions.py"


@pytest.mark.parametrize("name", NAMES)
def test_mavwp_loads_our_waypoints(name: str) -> None:
    from pymavlink import mavwp

    loader = mavwp.MAVWPLoader()
    path = MISSIONS_DIR / f"{name}.waypoints"
    home, items = load_waypoints(path)
    assert loader.load(str(path)) == len(items) + 1
    w0 = loader.wp(0)
    assert (w0.seq, w0.current, w0.frame, w0.command) == (0, 1, 0, 16)
    assert (w0.x, w0.y, w0.z) == pytest.approx((home.lat_deg, home.lon_deg, home.alt_m))
    for it in items:
        w = loader.wp(it.seq + 1)
        assert (w.seq, w.frame, w.command, w.autocontinue) == (it.seq + 1, it.frame, it.command,
                                                               it.autocontinue)
        for a, b in zip((w.param1, w.param2, w.param3, w.param4, w.z),
                        (it.param1, it.param2, it.param3, it.param4, it.z), strict=True):
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-6, abs=1e-6)
        scale = 1e7 if it.command in (16, 18, 19, 21, 22) else 1.0
        assert w.x * scale == pytest.approx(it.x, abs=0.5) and w.y * scale == pytest.approx(it.y, abs=0.5)


def test_mavwp_saved_file_reads_back(tmp_path: Path) -> None:
    from pymavlink import mavwp

    loader = mavwp.MAVWPLoader()
    loader.load(str(MISSIONS_DIR / "circle.waypoints"))
    text_path = tmp_path / "mavwp.waypoints"
    loader.save(str(text_path))  # mavwp's own writer: %f, six decimals
    home, items = load_waypoints(text_path)
    _, ours = load_waypoints(MISSIONS_DIR / "circle.waypoints")
    assert [it.command for it in items] == [it.command for it in ours]
    for a, b in zip(items, ours, strict=True):
        assert abs(a.x - b.x) <= 10 and abs(a.y - b.y) <= 10  # 1e-6 deg rounding of %f


def test_plan_json_follows_qgc_layout() -> None:
    doc = json.loads((MISSIONS_DIR / "takeoff_spiral_cruise_land.plan").read_text(),
                     parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    m = doc["mission"]
    assert m["version"] == 2 and m["firmwareType"] == 0 and m["vehicleType"] == 3
    assert m["plannedHomePosition"] == [JEZERO_HOME.lat_deg, JEZERO_HOME.lon_deg, 0.0]
    assert doc["geoFence"] == {"version": 2, "circles": [], "polygons": []}
    assert doc["rallyPoints"] == {"version": 2, "points": []}
    for i, raw in enumerate(m["items"]):
        assert raw["type"] == "SimpleItem" and raw["doJumpId"] == i + 1
        assert len(raw["params"]) == 7
    takeoff = m["items"][0]
    assert takeoff["command"] == 22 and takeoff["params"][3] is None  # NaN yaw -> null


def test_h3_mission_matches_the_paper_profile() -> None:
    home, items = load_plan(MISSIONS_DIR / "takeoff_spiral_cruise_land.plan")
    nav = [it for it in flight_items(items) if it.command != Cmd.DO_CHANGE_SPEED]
    assert nav[0].command == Cmd.NAV_TAKEOFF and nav[0].z == 1.0
    assert item_position_enu(nav[1], home) == pytest.approx((3.0, 0.0, 1.0), abs=6e-3)
    spiral = nav[2]
    assert spiral.command == Cmd.NAV_LOITER_TURNS
    assert spiral.param1 == pytest.approx(0.4 * 4 * math.pi / (2 * math.pi))  # 0.8 turns
    assert spiral.param3 == -3.0  # counter-clockwise like x = 3 cos 0.4t, y = 3 sin 0.4t
    assert item_position_enu(spiral, home) == pytest.approx((0.0, 0.0, 1 + math.pi), abs=6e-3)
    legs = [c for it in nav[3:8] for c in item_position_enu(it, home)]
    z = 1 + math.pi
    assert legs == pytest.approx([3, 0, z, 3, 0.3 * (20 - 4 * math.pi), z, 3, 3, z, 10, 3, z,
                                  10, 0, z], abs=6e-3)
    assert item_position_enu(nav[8], home) == pytest.approx((0, 0, 1), abs=6e-3)
    assert nav[-1].command == Cmd.NAV_LAND
    assert item_position_enu(nav[-1], home)[:2] == pytest.approx((0, 0), abs=6e-3)
    speeds = [it.param2 for it in items if it.command == Cmd.DO_CHANGE_SPEED]
    assert 0.7 in speeds and max(speeds) <= 2.0


def test_nan_and_null_round_trip_in_memory() -> None:
    items = [MissionItem(0, Frame.GLOBAL_RELATIVE_ALT, Cmd.NAV_WAYPOINT, NAN, 1.5, NAN, -45.0,
                         x=to_e7(18.4448), y=to_e7(77.4507), z=3.25)]
    doc = plan_to_dict(JEZERO_HOME, items)
    assert doc["mission"]["items"][0]["params"][:4] == [None, 1.5, None, -45.0]
    assert keys(plan_from_dict(json.loads(json.dumps(doc, allow_nan=False)))[1]) == keys(items)
    text = waypoints_to_text(JEZERO_HOME, items)
    assert "\tnan\t1.5\tnan\t-45.0\t" in text
    assert keys(waypoints_from_text(text)[1]) == keys(items)


def test_null_position_in_a_plan_means_here() -> None:
    doc = plan_to_dict(JEZERO_HOME, [MissionItem(0, Frame.GLOBAL_RELATIVE_ALT, Cmd.NAV_TAKEOFF, z=2.0)])
    doc["mission"]["items"][0]["params"][4:6] = [None, None]
    _, items = plan_from_dict(doc)
    assert (items[0].x, items[0].y) == (0, 0)
    assert math.isnan(item_position_enu(items[0], JEZERO_HOME)[0])


def test_a_downloaded_home_line_becomes_the_file_home(tmp_path: Path) -> None:
    planned = GeoPoint(18.45, 77.45, 0.0)
    line = MissionItem(0, Frame.GLOBAL, Cmd.NAV_WAYPOINT, x=to_e7(planned.lat_deg),
                       y=to_e7(planned.lon_deg), z=0.0, current=1)
    _, items = load_plan(MISSIONS_DIR / "circle.plan")
    vehicle = [line] + [dataclasses.replace(it, seq=it.seq + 1) for it in items]
    home, rest = split_planned_home(vehicle)
    assert home == planned and keys(rest) == keys(items)
    for name in ("d.plan", "d.waypoints"):
        save_mission_file(tmp_path / name, JEZERO_HOME, vehicle)
        h2, it2 = load_mission_file(tmp_path / name)
        assert h2 == planned and keys(it2) == keys(items)


def test_a_wpl_file_without_a_home_line_keeps_every_line() -> None:
    # What MAVProxy's `wp save` writes for a vehicle that holds no home line: line 0 = takeoff.
    text = ("QGC WPL 110\n0\t1\t3\t22\t0\t0\t0\tnan\t18.4447\t77.4508\t2.0\t1\n"
            "1\t0\t3\t21\t0\t0\t0\tnan\t18.4447\t77.4508\t0.0\t1\n")
    other = GeoPoint(1.0, 2.0, 3.0)
    home, items = waypoints_from_text(text, default_home=other)
    assert home == other
    assert [(it.seq, it.command, it.current) for it in items] == [(0, 22, 1), (1, 21, 0)]


@pytest.mark.parametrize("text", [
    "QGC WPL 100\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n",
    "QGC WPL 110\n",
    "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\n",
    "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n2\t0\t3\t16\t0\t0\t0\t0\t1\t2\t3\t1\n",
    "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\tabc\t2\t3\t1\n",
])
def test_bad_waypoints_files_are_refused(text: str) -> None:
    with pytest.raises(PlanFileError):
        waypoints_from_text(text)


def test_bad_plans_are_refused() -> None:
    doc = plan_to_dict(JEZERO_HOME, [MissionItem(0, Frame.GLOBAL_RELATIVE_ALT, Cmd.NAV_TAKEOFF, z=2.0)])
    complex_doc = json.loads(json.dumps(doc))
    complex_doc["mission"]["items"][0] = {"type": "ComplexItem", "complexItemType": "survey"}
    short = json.loads(json.dumps(doc))
    short["mission"]["items"][0]["params"] = [0, 0, 0]
    for bad in (complex_doc, short, {"fileType": "Fence"}, {"fileType": "Plan"}):
        with pytest.raises(PlanFileError):
            plan_from_dict(bad)
