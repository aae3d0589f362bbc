"""What a mission plans, seen from the ground: its duration (for an ETA) and its touchdown.

``planned_duration_s`` flies the autopilot's own navigator (design §10) over the items with a
vehicle that tracks the reference exactly, so the ETA comes from the same speed and
acceleration limits and item semantics the vehicle uses (with default MIS_* parameters;
a vehicle that lags takes longer, which the ETA shows as it progresses).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from autopilot.guidance.mission import flight_items, item_position_enu
from autopilot.guidance.navigator import MissionFinished, Navigator, NavigatorConfig, TouchedDown
from autopilot.records import MissionItem
from marscoax_base.geo import GeoPoint

PLAN_STEP_S = 0.05


def planned_duration_s(items: Sequence[MissionItem], home: GeoPoint, limit_s: float = 3600.0) -> float | None:
    """Seconds from mission start to touchdown (or mission end) for a perfectly tracking
    vehicle; None when the plan does not end within ``limit_s`` (e.g. it ends hovering)."""
    nav = Navigator(NavigatorConfig(), home)
    pos = (0.0, 0.0, 0.0)
    vel = (0.0, 0.0, 0.0)
    nav.update(0.0, pos, vel)
    nav.start_mission(list(items), 0.0, pos)
    t = 0.0
    while t < limit_s:
        t += PLAN_STEP_S
        ref = nav.update(t, pos, vel)
        pos = (ref.x_m[0], ref.y_m[0], ref.z_m[0])
        vel = (ref.x_m[1], ref.y_m[1], ref.z_m[1])
        if any(isinstance(e, MissionFinished | TouchedDown) for e in nav.pop_events()):
            return t
    return None


def planned_touchdown_enu(items: list[MissionItem], home: GeoPoint) -> tuple[float, float] | None:
    """Where the mission means to land: its last NAV_LAND position, home for RTL, else None."""
    for it in reversed(flight_items(items)):
        if it.command == 21:
            x, y, _z = item_position_enu(it, home)
            return (x, y) if math.isfinite(x) and math.isfinite(y) else None
        if it.command == 20:
            return (0.0, 0.0)
    return None
