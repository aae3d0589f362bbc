"""Generate the mission files in missions/ from one definition each (.plan and .waypoints).

Run ``python missions/make_missions.py [OUTDIR]`` after changing a definition; the test
``tests/unit/test_plan_files.py`` regenerates into a temporary directory and compares, so the
checked-in files cannot drift from these definitions.

Positions are written in ENU metres about the home (Jezero, Wright Brothers Field, the ENU
origin) and stored as degE7 in frame 3 (altitude above home), quantised to ~6 mm on Mars.
Items without a position use frame 2 (MAV_FRAME_MISSION), as QGC writes them.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path

from autopilot.guidance.mission import Cmd, Frame, item_at_enu
from autopilot.records import MissionItem
from gcs_tools.client.plan_files import save_plan, save_waypoints
from marscoax_base.geo import JEZERO_HOME, GeoPoint

GROUND_SPEED = 1.0  # DO_CHANGE_SPEED p1: ground speed
CCW = -1.0  # NAV_LOITER_TURNS p3 < 0: counter-clockwise seen from above (+ sense of ENU)
NAN = math.nan


class _Builder:
    """Appends items with consecutive seq numbers."""

    def __init__(self, home: GeoPoint) -> None:
        self.home = home
        self.items: list[MissionItem] = []

    def at(self, command: int, pos_enu_m: tuple[float, float, float],
           params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, NAN)) -> None:
        self.items.append(item_at_enu(len(self.items), command, pos_enu_m, self.home, params))

    def do(self, command: int, params: tuple[float, float, float, float]) -> None:
        self.items.append(MissionItem(seq=len(self.items), frame=int(Frame.MISSION), command=int(command),
                                      param1=params[0], param2=params[1], param3=params[2],
                                      param4=params[3]))

    def speed(self, speed_mps: float) -> None:
        self.do(Cmd.DO_CHANGE_SPEED, (GROUND_SPEED, speed_mps, -1.0, 0.0))


def takeoff_spiral_cruise_land(home: GeoPoint) -> list[MissionItem]:
    """The H.3 profile as mission items.

    H.3: spiral x = 3 cos 0.4t, y = 3 sin 0.4t, z = 1 + 0.25t for 0 <= t <= 4 pi (0.8 turns
    counter-clockwise about the origin, 1.2 m/s along the circle, up to 1 + pi m); then
    (3, 0) -> (3, 2.23) at 0.3 m/s, the step to (3, 3), (3, 3) -> (10, 3) at 0.7 m/s,
    (10, 3) -> (10, 0) at 0.3 m/s, and back to the takeoff point's vicinity at 1 m in 10 s.
    """
    b = _Builder(home)
    z_top = 1.0 + math.pi  # 0.25 m/s x 4 pi s + 1 m
    b.at(Cmd.NAV_TAKEOFF, (0.0, 0.0, 1.0))
    b.speed(0.7)
    b.at(Cmd.NAV_WAYPOINT, (3.0, 0.0, 1.0))  # spiral entry
    b.speed(1.2)  # 0.4 rad/s x 3 m
    turns = 0.4 * 4.0 * math.pi / (2.0 * math.pi)  # 0.8
    b.at(Cmd.NAV_LOITER_TURNS, (0.0, 0.0, z_top), (turns, 0.0, CCW * 3.0, NAN))
    b.speed(0.3)
    b.at(Cmd.NAV_WAYPOINT, (3.0, 0.0, z_top))
    b.at(Cmd.NAV_WAYPOINT, (3.0, 0.3 * (20.0 - 4.0 * math.pi), z_top))
    b.at(Cmd.NAV_WAYPOINT, (3.0, 3.0, z_top))
    b.speed(0.7)
    b.at(Cmd.NAV_WAYPOINT, (10.0, 3.0, z_top))
    b.speed(0.3)
    b.at(Cmd.NAV_WAYPOINT, (10.0, 0.0, z_top))
    b.speed(1.0)
    b.at(Cmd.NAV_WAYPOINT, (0.0, 0.0, 1.0))
    b.at(Cmd.NAV_LAND, (0.0, 0.0, 0.0))
    return b.items


def circle(home: GeoPoint) -> list[MissionItem]:
    """H.5: circle r = 3 m about home at 1 m, 0.4 rad/s (1.2 m/s), three turns, then land."""
    b = _Builder(home)
    b.at(Cmd.NAV_TAKEOFF, (0.0, 0.0, 1.0))
    b.speed(0.7)
    b.at(Cmd.NAV_WAYPOINT, (3.0, 0.0, 1.0))
    b.speed(1.2)
    b.at(Cmd.NAV_LOITER_TURNS, (0.0, 0.0, 1.0), (3.0, 0.0, CCW * 3.0, NAN))
    b.speed(0.7)
    b.at(Cmd.NAV_WAYPOINT, (0.0, 0.0, 1.0))
    b.at(Cmd.NAV_LAND, (0.0, 0.0, 0.0))
    return b.items


def scout_survey(home: GeoPoint) -> list[MissionItem]:
    """A scouting sortie: a 40 m x 20 m lawnmower at 10 m, a 5 s photo hover, return to launch.

    Like Ingenuity's scouting flights for Perseverance (flights 9-12 flew at 10-12 m), at a
    modest 2 m/s.
    """
    b = _Builder(home)
    b.at(Cmd.NAV_TAKEOFF, (0.0, 0.0, 5.0))
    b.at(Cmd.NAV_WAYPOINT, (0.0, 0.0, 10.0))
    b.speed(2.0)
    for east, north in ((10.0, 10.0), (50.0, 10.0), (50.0, 20.0), (10.0, 20.0)):
        b.at(Cmd.NAV_WAYPOINT, (east, north, 10.0))
    b.at(Cmd.NAV_LOITER_TIME, (30.0, 15.0, 8.0), (5.0, 0.0, 0.0, NAN))  # photo stop
    b.do(Cmd.NAV_RETURN_TO_LAUNCH, (0.0, 0.0, 0.0, 0.0))
    return b.items


def airfield_hop(home: GeoPoint) -> list[MissionItem]:
    """A hop to a new airfield 60 m south-west, Ingenuity flight 5 style: climb to 10 m,
    cruise at 2 m/s, hover 4 s over the field (NAV_DELAY) to image it, descend and land there."""
    b = _Builder(home)
    field_enu = (-30.0, -52.0)
    b.at(Cmd.NAV_TAKEOFF, (0.0, 0.0, 10.0))
    b.speed(2.0)
    b.at(Cmd.NAV_WAYPOINT, (field_enu[0], field_enu[1], 10.0))
    b.do(Cmd.NAV_DELAY, (4.0, -1.0, -1.0, -1.0))
    b.speed(0.7)
    b.at(Cmd.NAV_WAYPOINT, (field_enu[0], field_enu[1], 2.0))
    b.at(Cmd.NAV_LAND, (field_enu[0], field_enu[1], 0.0))
    return b.items


MISSIONS: dict[str, Callable[[GeoPoint], list[MissionItem]]] = {
    "takeoff_spiral_cruise_land": takeoff_spiral_cruise_land,
    "circle": circle,
    "scout_survey": scout_survey,
    "airfield_hop": airfield_hop,
}


def write_all(outdir: Path, home: GeoPoint = JEZERO_HOME) -> list[Path]:
    """Write ``<name>.plan`` and ``<name>.waypoints`` for every mission; returns the paths."""
    outdir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, build in MISSIONS.items():
        items = build(home)
        plan, wpl = outdir / f"{name}.plan", outdir / f"{name}.waypoints"
        save_plan(plan, home, items)
        save_waypoints(wpl, home, items)
        paths += [plan, wpl]
    return paths


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent
    for p in write_all(target):
        print(p)
