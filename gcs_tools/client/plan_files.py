"""QGC ``.plan`` JSON and ``QGC WPL 110`` ``.waypoints`` <-> (planned home, mission items).

Formats as design §9 describes them (QGroundControl's writers):

* ``.plan``: ``mission.plannedHomePosition = [lat, lon, alt]`` and ``mission.items`` of
  ``SimpleItem`` with ``params`` always 7 entries, NaN written as ``null``; ``doJumpId`` =
  seq + 1. Only SimpleItems are supported (QGC's survey/corridor ComplexItems are refused).
* ``.waypoints``: the header ``QGC WPL 110``, then one tab-separated line per item
  ``INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE``; line 0 is the planned
  home (frame 0, NAV_WAYPOINT, current 1), lines 1.. the items. pymavlink's ``mavwp`` reads it.
  (A file whose line 0 is not such a line has no home: see :func:`waypoints_from_text`.)

Both loaders return the same thing: ``(home GeoPoint, items with seq 0..n-1)``, the items being
what our ``gcs_tools`` upload (seq 0 = first real item, design §5). A mission downloaded from a
vehicle that holds a home line at seq 0 (uploaded by MAVProxy's ``wp load``) is saved with that
line as the file's home. Params 5/6 are degrees for positional items in global frames, metres
in the local frame, and the raw integer otherwise (as MAVProxy converts them).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from autopilot.guidance.mission import E7, GLOBAL_FRAMES, LOCAL_SCALE, Cmd, Frame, command_has_position, is_home_line
from autopilot.records import MissionItem
from gcs_tools.client.connection import GcsError
from gcs_tools.client.mission_client import MAX_WIRE_ITEMS, check_upload
from marscoax_base.geo import JEZERO_HOME, GeoPoint

WPL_HEADER = "QGC WPL 110"
MAV_TYPE_COAXIAL = 3
MAX_FILE_BYTES = 16 * 2**20  # a 65535-item plan is ~20 MB of indented JSON; ours are < 20 KB


class PlanFileError(GcsError):
    """A mission file that cannot be read or written."""


def _scale(item_frame: int, command: int) -> float | None:
    """Factor between file params 5/6 and MissionItem x/y (None = raw integer)."""
    if command_has_position(command) and item_frame in GLOBAL_FRAMES:
        return E7
    if command_has_position(command) and item_frame == Frame.LOCAL_NED:
        return LOCAL_SCALE
    return None


def _xy_to_file(item: MissionItem) -> tuple[float, float]:
    s = _scale(item.frame, item.command)
    return (float(item.x), float(item.y)) if s is None else (item.x / s, item.y / s)


def _xy_from_file(frame: int, command: int, p5: float, p6: float) -> tuple[int, int]:
    # NaN in a position means "not given" (QGC writes it for e.g. a takeoff "here") -> 0,
    # which is this stack's "at the vehicle's position" (autopilot.guidance.mission).
    s = _scale(frame, command) or 1.0
    x = int(round(p5 * s)) if math.isfinite(p5) else 0
    y = int(round(p6 * s)) if math.isfinite(p6) else 0
    return x, y


def split_planned_home(items: Sequence[MissionItem]) -> tuple[GeoPoint | None, list[MissionItem]]:
    """Separate a leading home line: (its GeoPoint or None, the other items renumbered 0..)."""
    home = None
    rest = list(items)
    if rest and is_home_line(rest[0]):
        h = rest.pop(0)
        home = GeoPoint(h.x / E7, h.y / E7, float(h.z))
    return home, [_with_seq(it, i) for i, it in enumerate(rest)]


def _with_seq(item: MissionItem, seq: int) -> MissionItem:
    return dataclasses.replace(item, seq=seq)


def _prepare(home: GeoPoint, items: Sequence[MissionItem]) -> tuple[GeoPoint, list[MissionItem]]:
    line_home, rest = split_planned_home(items)
    return (line_home or home), rest


# ------------------------------------------------------------------ .plan
def _json_num(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def plan_to_dict(home: GeoPoint, items: Sequence[MissionItem], cruise_speed_mps: float = 0.7,
                 hover_speed_mps: float = 0.7) -> dict[str, Any]:
    """The QGC plan document for ``home`` and ``items``."""
    home, items = _prepare(home, items)
    out = []
    for it in items:
        p5, p6 = _xy_to_file(it)
        params = [_json_num(v) for v in (it.param1, it.param2, it.param3, it.param4, p5, p6, it.z)]
        out.append({"type": "SimpleItem", "autoContinue": bool(it.autocontinue), "command": it.command,
                    "doJumpId": it.seq + 1, "frame": it.frame, "params": params})
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "firmwareType": 0, "vehicleType": MAV_TYPE_COAXIAL,
                        "cruiseSpeed": cruise_speed_mps, "hoverSpeed": hover_speed_mps,
                        "plannedHomePosition": [home.lat_deg, home.lon_deg, home.alt_m],
                        "items": out},
            "geoFence": {"version": 2, "circles": [], "polygons": []},
            "rallyPoints": {"version": 2, "points": []}}


def _home(lat: float, lon: float, alt: float) -> GeoPoint:
    if not (abs(lat) <= 90.0 and abs(lon) <= 180.0 and math.isfinite(alt)):
        raise PlanFileError(f"planned home ({lat!r}, {lon!r}, {alt!r}) is not a position")
    return GeoPoint(lat, lon, alt)


def plan_from_dict(doc: dict[str, Any]) -> tuple[GeoPoint, list[MissionItem]]:
    """Parse a QGC plan document (SimpleItems only); anything else raises PlanFileError."""
    try:
        if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
            kind = doc.get("fileType") if isinstance(doc, dict) else type(doc).__name__
            raise PlanFileError(f"not a QGC plan (fileType={kind!r})")
        mission = doc["mission"]
        lat, lon, alt = (float(v) for v in mission["plannedHomePosition"][:3])
        items = []
        if not isinstance(mission["items"], list):
            raise PlanFileError("mission.items is not a list")
        if len(mission["items"]) > MAX_WIRE_ITEMS:
            raise PlanFileError(f"{len(mission['items'])} items: MAVLink missions hold at most {MAX_WIRE_ITEMS}")
        for seq, raw in enumerate(mission["items"]):
            if not isinstance(raw, dict):
                raise PlanFileError(f"item {seq}: not an object")
            if raw.get("type") != "SimpleItem":
                raise PlanFileError(f"item {seq}: type {raw.get('type')!r} unsupported (SimpleItem only)")
            if not isinstance(raw["params"], list):
                raise PlanFileError(f"item {seq}: params is not a list")
            params = [_num(v) for v in raw["params"]]
            if len(params) != 7:
                raise PlanFileError(f"item {seq}: {len(params)} params, 7 expected")
            frame, command = int(raw["frame"]), int(raw["command"])
            x, y = _xy_from_file(frame, command, params[4], params[5])
            items.append(MissionItem(seq=seq, frame=frame, command=command, param1=params[0],
                                     param2=params[1], param3=params[2], param4=params[3], x=x, y=y,
                                     z=params[6], autocontinue=int(bool(raw.get("autoContinue", True)))))
    except (KeyError, TypeError, ValueError, OverflowError, AttributeError) as exc:
        if isinstance(exc, PlanFileError):
            raise
        raise PlanFileError(f"malformed plan: {exc!r}"[:200]) from None
    return _home(lat, lon, alt), items


def save_plan(path: str | Path, home: GeoPoint, items: Sequence[MissionItem], **speeds: float) -> None:
    text = json.dumps(plan_to_dict(home, items, **speeds), indent=4, allow_nan=False)
    Path(path).write_text(text + "\n")


def _read_text(path: str | Path) -> str:
    """The file as text: at most MAX_FILE_BYTES, UTF-8 (a binary file is refused, not raised)."""
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise PlanFileError(f"{path}: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise PlanFileError(f"{path}: larger than {MAX_FILE_BYTES} bytes, not a mission file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise PlanFileError(f"{path}: not a text file (byte {exc.start} is not UTF-8)") from None


def _plan_text(path: str | Path, text: str) -> tuple[GeoPoint, list[MissionItem]]:
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise PlanFileError(f"{path}: not JSON ({str(exc)[:120]})") from None
    return plan_from_dict(doc)


def load_plan(path: str | Path) -> tuple[GeoPoint, list[MissionItem]]:
    return _plan_text(path, _read_text(path))


# -------------------------------------------------------------- .waypoints
def _fmt(v: float) -> str:
    return repr(float(v))  # shortest text that reads back to the same double; "nan" for NaN


def _fmt_xy(item: MissionItem, v: float) -> str:
    s = _scale(item.frame, item.command)
    if s == E7:
        return f"{v:.7f}"
    if s == LOCAL_SCALE:
        return f"{v:.4f}"
    return str(int(v))


def waypoints_to_text(home: GeoPoint, items: Sequence[MissionItem]) -> str:
    """``QGC WPL 110`` text: line 0 the planned home, then the items."""
    home, items = _prepare(home, items)
    lines = [WPL_HEADER,
             "\t".join(["0", "1", str(int(Frame.GLOBAL)), str(int(Cmd.NAV_WAYPOINT)), "0", "0", "0", "0",
                        f"{home.lat_deg:.7f}", f"{home.lon_deg:.7f}", _fmt(home.alt_m), "1"])]
    for it in items:
        p5, p6 = _xy_to_file(it)
        lines.append("\t".join([str(it.seq + 1), str(it.current), str(it.frame), str(it.command),
                                _fmt(it.param1), _fmt(it.param2), _fmt(it.param3), _fmt(it.param4),
                                _fmt_xy(it, p5), _fmt_xy(it, p6), _fmt(it.z), str(it.autocontinue)]))
    return "\n".join(lines) + "\n"


def waypoints_from_text(text: str, default_home: GeoPoint = JEZERO_HOME) -> tuple[GeoPoint, list[MissionItem]]:
    """Parse ``QGC WPL 110`` text (whitespace-separated like mavwp; '#' comment lines skipped).

    Line 0 is the planned home when it is a NAV_WAYPOINT in frame 0 (what QGC, Mission Planner
    and MAVProxy write). Otherwise the file has no home line - e.g. MAVProxy's ``wp save`` of a
    vehicle that stores none - and every line is an item, with ``default_home`` returned.
    """
    lines = [ln.strip() for ln in text.splitlines()]
    if not lines or lines[0] != WPL_HEADER:
        raise PlanFileError(f"not a {WPL_HEADER} file (header {lines[0] if lines else ''!r})")
    rows = [ln.split() for ln in lines[1:] if ln and not ln.startswith("#")]
    if not rows:
        raise PlanFileError("no home line")
    if len(rows) > MAX_WIRE_ITEMS + 1:  # + the home line; refused before parsing them all
        raise PlanFileError(f"{len(rows)} lines: MAVLink missions hold at most {MAX_WIRE_ITEMS} items")
    home: GeoPoint | None = None
    items: list[MissionItem] = []
    for n, a in enumerate(rows):
        if len(a) != 12:
            raise PlanFileError(f"line {n + 1}: {len(a)} fields, 12 expected")
        try:
            index, current, frame, command = (int(v) for v in a[:4])
            p = [float(v) for v in a[4:11]]
            autocontinue = int(a[11])
        except ValueError as exc:
            raise PlanFileError(f"line {n + 1}: {exc}") from exc
        if index != n:
            raise PlanFileError(f"line {n + 1}: index {index}, expected {n}")
        if n == 0 and command == Cmd.NAV_WAYPOINT and frame == Frame.GLOBAL:
            home = _home(p[4], p[5], p[6])
            continue
        x, y = _xy_from_file(frame, command, p[4], p[5])
        items.append(MissionItem(seq=len(items), frame=frame, command=command, param1=p[0],
                                 param2=p[1], param3=p[2], param4=p[3], x=x, y=y, z=p[6],
                                 current=current, autocontinue=autocontinue))
    return (home or default_home), items


def save_waypoints(path: str | Path, home: GeoPoint, items: Sequence[MissionItem]) -> None:
    Path(path).write_text(waypoints_to_text(home, items))


def load_waypoints(path: str | Path) -> tuple[GeoPoint, list[MissionItem]]:
    return waypoints_from_text(_read_text(path))


# ----------------------------------------------------------------- either
def load_mission_file(path: str | Path) -> tuple[GeoPoint, list[MissionItem]]:
    """Load a ``.plan`` or a ``.waypoints``/``.txt`` (WPL) file, by content, and check it for
    upload (``mission_client.check_upload`` against the file's planned home): every problem is
    a PlanFileError naming it, found before anything is sent."""
    text = _read_text(path)
    home, items = _plan_text(path, text) if text.lstrip().startswith("{") else waypoints_from_text(text)
    problem = check_upload(items, home)
    if problem is not None:
        raise PlanFileError(f"{path}: {problem}")
    return home, items


def save_mission_file(path: str | Path, home: GeoPoint, items: Sequence[MissionItem]) -> None:
    """Save as ``.plan`` JSON when the name ends in .plan, else as WPL 110."""
    if str(path).endswith(".plan"):
        save_plan(path, home, items)
    else:
        save_waypoints(path, home, items)
