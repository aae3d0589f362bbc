"""Mission items: supported commands and frames, validation, positions (design §5 "Missions").

Pure module (stdlib only): the MAVLink numbers it needs are defined here once and checked
against pymavlink's common dialect by ``tests/unit/test_mission_validation.py``.

Semantics of the supported commands (this stack's documented meaning, multirotor style):

* NAV_WAYPOINT (16): fly to (x, y, z); p1 hold time s (NaN = 0), p2 acceptance radius m
  (NaN = navigator default), p4 yaw deg (NaN = keep heading).
* NAV_LOITER_TURNS (18) - the *spiral*: p1 turns (> 0), p3 radius m (0 = the navigator's
  default, else |p3| >= MIN_LOITER_RADIUS_M: a smaller circle is refused), (x, y) the centre,
  z the final altitude. The vehicle starts on the circle at its bearing from the centre and
  climbs (or descends) linearly from its altitude at entry to z over the p1 turns. p3 > 0
  turns clockwise seen from above (MAVLink's convention), p3 < 0 counter-clockwise (the
  positive sense of ENU, as in the paper's H.3 spiral x = 3 cos 0.4t, y = 3 sin 0.4t).
* NAV_LOITER_TIME (19): hold at (x, y, z) for p1 s.
* NAV_RETURN_TO_LAUNCH (20): back to home and land; no parameters.
* NAV_LAND (21): land at (x, y); x = y = 0 means "where the vehicle is"; p4 yaw deg.
* NAV_TAKEOFF (22): climb to z (> 0); x = y = 0 means "straight up from here"; p4 yaw deg.
* NAV_DELAY (93): wait p1 s (>= 0) where the vehicle is (time-of-day form, p1 = -1, refused).
* DO_CHANGE_SPEED (178): p1 speed type 0..3 (air, ground, climb, descent), p2 speed m/s
  (> 0, or -1 = unchanged, -2 = default).

Frames: global 0 (MAV_FRAME_GLOBAL: z on the same datum as home's altitude), 3 and 6 (z above
home), 10 and 11 (z above terrain; flat terrain, so = above home), 5 (like 0); x/y always as
degE7 (the MISSION_ITEM_INT scaling, design §5). Local 1 (LOCAL_NED: x north, y east in m x 1e4,
z down in m). Frame 2 (MAV_FRAME_MISSION) only for commands without a position.

Planned-home rule (MAVProxy's ``wp load`` uploads a WPL file's line 0, the planned home, as
seq 0): an item is a *home line* iff seq == 0, command == NAV_WAYPOINT, frame == 0 (absolute
altitude, what every WPL writer uses for line 0) and current == 1. QGC, MAVSDK and our
``gcs_tools`` never produce that combination for a real item (they use frames 3/6 or
current = 0), so a home line is kept in the stored mission (download returns it unchanged),
validated only for a sane latitude/longitude, and skipped when flying (:func:`flight_items`).
A user who really wants a first waypoint in frame 0 sets current = 0, and a download gives it
back with current = 0 (never 1, even while it is the current item), so a round trip is lossless.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from autopilot.param_registry import Binding, ParamSpec
from autopilot.records import MissionItem
from marscoax_base.geo import GeoPoint, enu_to_geo, geo_to_enu, to_e7


class MissionResult(IntEnum):
    """MAV_MISSION_RESULT (MAVLink common)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class Cmd(IntEnum):
    """The MAV_CMD values this stack flies."""

    NAV_WAYPOINT = 16
    NAV_LOITER_TURNS = 18
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    NAV_DELAY = 93
    DO_CHANGE_SPEED = 178


class Frame(IntEnum):
    """The MAV_FRAME values accepted in mission items."""

    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_TERRAIN_ALT_INT = 11


MAV_MISSION_TYPE_MISSION = 0
SUPPORTED_COMMANDS = frozenset(int(c) for c in Cmd)
#: Commands whose x/y/z are a position (x/y scaled as degE7 in global frames).
POSITIONAL_COMMANDS = frozenset({Cmd.NAV_WAYPOINT, Cmd.NAV_LOITER_TURNS, Cmd.NAV_LOITER_TIME,
                                 Cmd.NAV_LAND, Cmd.NAV_TAKEOFF})
GLOBAL_FRAMES = frozenset({Frame.GLOBAL, Frame.GLOBAL_RELATIVE_ALT, Frame.GLOBAL_INT,
                           Frame.GLOBAL_RELATIVE_ALT_INT, Frame.GLOBAL_TERRAIN_ALT,
                           Frame.GLOBAL_TERRAIN_ALT_INT})
POSITION_FRAMES = GLOBAL_FRAMES | {Frame.LOCAL_NED}
LOCAL_SCALE = 1e4  # MISSION_ITEM_INT local x/y: metres x 1e4 (MAVLink mission spec)
#: Smallest spiral radius flown; a NAV_LOITER_TURNS p3 with 0 < |p3| below it is refused
#: (INVALID_PARAM3) and the navigator never flies a smaller circle (p3 = 0: its default).
MIN_LOITER_RADIUS_M = 0.5
E7 = 1e7


@dataclass(frozen=True, slots=True)
class MissionLimits:
    """What the vehicle accepts (Ingenuity flew up to 24 m high, 704 m in one flight, 10 m/s)."""

    max_alt_m: float = 25.0
    max_distance_m: float = 1000.0
    max_speed_mps: float = 10.0
    max_loiter_radius_m: float = 50.0
    min_loiter_radius_m: float = MIN_LOITER_RADIUS_M
    max_loiter_turns: float = 20.0
    max_items: int = 500


# Parameters (docs/parameters.md) that set the vehicle's MissionLimits; a change applies to the
# next item uploaded (a mission already stored was checked against the limits of its upload).
_UPLOAD = "next mission upload (and commands at once)"
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_MAX_ALT", 50.0, 1.0, 1000.0, "m", "Highest altitude above home a mission/command may ask",
              field="max_alt_m", effect=_UPLOAD),
    ParamSpec("MIS_MAX_DIST", 500.0, 1.0, 10000.0, "m",
              "Farthest horizontal distance from home of an item or a go-to target",
              field="max_distance_m", effect="next mission upload (go-to commands at once)"),
    ParamSpec("MIS_MAX_SPEED", 5.0, 0.1, 50.0, "m/s", "Highest horizontal speed a mission/command may ask",
              field="max_speed_mps", effect="at once (navigator, commands); next mission upload"),
)
BINDING = Binding.of(MissionLimits, PARAMS)


@dataclass(frozen=True, slots=True)
class ValidationResult:
    """Outcome of a check: ``result`` is a MAV_MISSION_RESULT, ``seq`` the offending item."""

    result: int
    reason: str = ""
    seq: int | None = None

    @property
    def ok(self) -> bool:
        return self.result == MissionResult.ACCEPTED


ACCEPTED = ValidationResult(MissionResult.ACCEPTED, "accepted")


def command_has_position(command: int) -> bool:
    """True when the command's x/y/z carry a position (scaled per frame)."""
    return command in POSITIONAL_COMMANDS


def could_be_home_line(item: MissionItem) -> bool:
    """Seq 0, NAV_WAYPOINT, frame 0: the shape of a home line, whatever ``current`` says."""
    return item.seq == 0 and item.command == Cmd.NAV_WAYPOINT and item.frame == Frame.GLOBAL


def legacy_xy(item: MissionItem) -> tuple[float, float]:
    """x, y as legacy MISSION_ITEM (float) carries them: degrees for global frames, metres for
    MAV_FRAME_LOCAL_NED, the raw value otherwise (MISSION_ITEM_INT's scaled ints undone)."""
    if command_has_position(item.command) and item.frame in GLOBAL_FRAMES:
        return item.x / E7, item.y / E7
    if command_has_position(item.command) and item.frame == 1:
        return item.x / LOCAL_SCALE, item.y / LOCAL_SCALE
    return float(item.x), float(item.y)


def is_home_line(item: MissionItem) -> bool:
    """The planned-home rule of the module docstring (a WPL line 0 uploaded as seq 0)."""
    return could_be_home_line(item) and item.current == 1


def flight_items(items: Sequence[MissionItem]) -> list[MissionItem]:
    """The items to fly: all but a leading home line; ``seq`` values are kept as stored."""
    return [it for it in items if not is_home_line(it)]


def first_flight_seq(items: Sequence[MissionItem]) -> int:
    """Seq of the first item to fly (0 for an empty mission)."""
    fl = flight_items(items)
    return fl[0].seq if fl else 0


def alt_above_home_m(item: MissionItem, home: GeoPoint) -> float:
    """Altitude of the item's z above home (flat terrain for the terrain frames)."""
    if item.frame in (Frame.GLOBAL, Frame.GLOBAL_INT):
        return float(item.z) - home.alt_m
    if item.frame == Frame.LOCAL_NED:
        return -float(item.z)
    return float(item.z)


def uses_current_position(item: MissionItem) -> bool:
    """TAKEOFF / LAND with x = y = 0 in a global frame mean "at the vehicle's position"."""
    return (item.command in (Cmd.NAV_TAKEOFF, Cmd.NAV_LAND) and item.frame in GLOBAL_FRAMES
            and item.x == 0 and item.y == 0)


def item_position_enu(item: MissionItem, home: GeoPoint) -> tuple[float, float, float]:
    """ENU position (m, relative to ``home``, z = altitude above home) of a mission item.

    Components the item leaves to the vehicle are NaN: x, y of a TAKEOFF/LAND with
    x = y = 0 ("here"), and all three for commands without a position (RTL, DELAY,
    DO_CHANGE_SPEED). For NAV_LOITER_TURNS this is the spiral's centre and final altitude.
    """
    nan = math.nan
    if not command_has_position(item.command) or item.frame not in POSITION_FRAMES:
        return (nan, nan, nan)
    z = alt_above_home_m(item, home)
    if item.frame == Frame.LOCAL_NED:
        return (item.y / LOCAL_SCALE, item.x / LOCAL_SCALE, z)
    if uses_current_position(item):
        return (nan, nan, z)
    east, north, _ = geo_to_enu(GeoPoint(item.x / E7, item.y / E7, home.alt_m), home)
    return (east, north, z)


def item_at_enu(seq: int, command: int, pos_enu_m: tuple[float, float, float], home: GeoPoint,
                params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
                frame: int = Frame.GLOBAL_RELATIVE_ALT, autocontinue: int = 1) -> MissionItem:
    """A positional item at ``pos_enu_m`` (inverse of :func:`item_position_enu`).

    Global frames quantise x/y to degE7, about 6 mm on Mars (1e-7 deg x 3389.5 km).
    """
    east, north, up = pos_enu_m
    if frame == Frame.LOCAL_NED:
        x, y, z = int(round(north * LOCAL_SCALE)), int(round(east * LOCAL_SCALE)), -up
    elif frame in GLOBAL_FRAMES:
        geo = enu_to_geo((east, north, 0.0), home)
        x, y = to_e7(geo.lat_deg), to_e7(geo.lon_deg)
        z = up + home.alt_m if frame in (Frame.GLOBAL, Frame.GLOBAL_INT) else up
    else:
        raise ValueError(f"frame {frame} has no position")
    return MissionItem(seq=seq, frame=int(frame), command=int(command), param1=params[0],
                       param2=params[1], param3=params[2], param4=params[3], x=x, y=y, z=z,
                       autocontinue=autocontinue)


def _bad(code: MissionResult, seq: int, reason: str) -> ValidationResult:
    return ValidationResult(int(code), f"item {seq}: {reason}", seq)


_PARAM_CODES = (MissionResult.INVALID_PARAM1, MissionResult.INVALID_PARAM2,
                MissionResult.INVALID_PARAM3, MissionResult.INVALID_PARAM4)


def _check_params(item: MissionItem) -> ValidationResult | None:
    """Per-command checks of p1..p4 (a NaN only where the command has a default)."""
    p = (item.param1, item.param2, item.param3, item.param4)
    s, c = item.seq, item.command

    def need(i: int, ok: bool, what: str) -> ValidationResult | None:
        # ``ok`` is evaluated by the caller; NaN compares False, so NaN fails "needed" checks.
        return None if ok else _bad(_PARAM_CODES[i], s, f"param{i + 1}={p[i]!r}: {what}")

    def optional(i: int, ok: bool, what: str) -> ValidationResult | None:
        return None if (math.isnan(p[i]) or ok) else need(i, False, what)

    checks: list[ValidationResult | None] = []
    if c == Cmd.NAV_WAYPOINT:
        checks = [optional(0, 0.0 <= p[0] < 3600.0, "hold time must be 0..3600 s"),
                  optional(1, 0.0 <= p[1] < 1000.0, "acceptance radius must be >= 0 m"),
                  optional(3, math.isfinite(p[3]), "yaw must be finite or NaN")]
    elif c == Cmd.NAV_LOITER_TURNS:
        checks = [need(0, 0.0 < p[0], "turns must be > 0"), None,
                  need(2, math.isfinite(p[2]), "spiral radius is needed"),
                  optional(3, math.isfinite(p[3]), "xtrack must be finite or NaN")]
    elif c == Cmd.NAV_LOITER_TIME:
        checks = [need(0, 0.0 <= p[0] < 86400.0, "loiter time must be 0..86400 s")]
    elif c == Cmd.NAV_LAND or c == Cmd.NAV_TAKEOFF:
        checks = [optional(3, math.isfinite(p[3]), "yaw must be finite or NaN")]
    elif c == Cmd.NAV_DELAY:
        checks = [need(0, 0.0 <= p[0] < 86400.0, "delay must be 0..86400 s (time of day unsupported)")]
    elif c == Cmd.DO_CHANGE_SPEED:
        checks = [need(0, p[0] in (0.0, 1.0, 2.0, 3.0), "speed type must be 0..3"),
                  need(1, p[1] > 0.0 or p[1] in (-1.0, -2.0), "speed must be > 0, -1 or -2")]
    return next((r for r in checks if r is not None), None)


def _check_limits(item: MissionItem, limits: MissionLimits, home: GeoPoint) -> ValidationResult | None:
    """Ranges against ``limits`` (altitude, distance, radius, turns, speed)."""
    s, c = item.seq, item.command
    if c == Cmd.NAV_LOITER_TURNS:
        if item.param1 > limits.max_loiter_turns:
            return _bad(MissionResult.INVALID_PARAM1, s,
                        f"{item.param1:g} turns exceed {limits.max_loiter_turns:g}")
    if c == Cmd.NAV_LOITER_TURNS and 0.0 < abs(item.param3) < limits.min_loiter_radius_m:
        return _bad(MissionResult.INVALID_PARAM3, s,
                    f"radius {item.param3:g} m below {limits.min_loiter_radius_m:g} m (0 = default radius)")
    if c in (Cmd.NAV_LOITER_TURNS, Cmd.NAV_LOITER_TIME) and math.isfinite(item.param3):
        if abs(item.param3) > limits.max_loiter_radius_m:
            return _bad(MissionResult.INVALID_PARAM3, s,
                        f"radius {item.param3:g} m exceeds {limits.max_loiter_radius_m:g} m")
    if c == Cmd.DO_CHANGE_SPEED and item.param2 > limits.max_speed_mps:
        return _bad(MissionResult.INVALID_PARAM2, s,
                    f"speed {item.param2:g} m/s exceeds {limits.max_speed_mps:g} m/s")
    if not command_has_position(c):
        return None
    if c != Cmd.NAV_LAND:  # a landing's z is the ground, whatever the file says
        if not math.isfinite(item.z):
            return _bad(MissionResult.INVALID_PARAM7, s, f"altitude {item.z!r} is needed")
        alt = alt_above_home_m(item, home)
        low = 0.0 if c != Cmd.NAV_TAKEOFF else 1e-3
        if not (low <= alt <= limits.max_alt_m):
            return _bad(MissionResult.INVALID_PARAM7, s,
                        f"altitude {alt:.2f} m above home outside {low:g}..{limits.max_alt_m:g} m")
    if item.frame in GLOBAL_FRAMES:
        if abs(item.x) > 90 * E7:
            return _bad(MissionResult.INVALID_PARAM5_X, s, f"latitude {item.x / E7:g} deg")
        if abs(item.y) > 180 * E7:
            return _bad(MissionResult.INVALID_PARAM6_Y, s, f"longitude {item.y / E7:g} deg")
    east, north, _ = item_position_enu(item, home)
    if math.isfinite(east) and math.hypot(east, north) > limits.max_distance_m:
        return _bad(MissionResult.INVALID, s, f"{math.hypot(east, north):.0f} m from home exceeds "
                    f"{limits.max_distance_m:g} m")
    return None


def validate_item(item: MissionItem, limits: MissionLimits, home: GeoPoint) -> ValidationResult:
    """Check one item on its own (command, frame, parameters, limits)."""
    s = item.seq
    if item.mission_type != MAV_MISSION_TYPE_MISSION:
        return _bad(MissionResult.UNSUPPORTED, s, f"mission_type {item.mission_type} unsupported")
    if is_home_line(item):
        if abs(item.x) > 90 * E7 or abs(item.y) > 180 * E7:
            return _bad(MissionResult.INVALID_PARAM5_X, s, "home line latitude/longitude out of range")
        return ACCEPTED
    if item.command not in SUPPORTED_COMMANDS:
        return _bad(MissionResult.UNSUPPORTED, s, f"command {item.command} unsupported")
    frames = POSITION_FRAMES if command_has_position(item.command) else POSITION_FRAMES | {Frame.MISSION}
    if item.frame not in frames:
        return _bad(MissionResult.UNSUPPORTED_FRAME, s,
                    f"frame {item.frame} unsupported for command {item.command}")
    bad = _check_params(item) or _check_limits(item, limits, home)
    return bad if bad is not None else ACCEPTED


def validate_mission(items: Sequence[MissionItem], limits: MissionLimits,
                     home: GeoPoint) -> ValidationResult:
    """Check a whole mission: size, seq numbering 0..n-1, then every item (first failure wins)."""
    if len(items) > limits.max_items:
        return ValidationResult(int(MissionResult.NO_SPACE),
                                f"{len(items)} items exceed the limit of {limits.max_items}", None)
    for index, item in enumerate(items):
        if item.seq != index:
            return ValidationResult(int(MissionResult.INVALID_SEQUENCE),
                                    f"item at index {index} has seq {item.seq}", index)
    for item in items:
        res = validate_item(item, limits, home)
        if not res.ok:
            return res
    return ACCEPTED
