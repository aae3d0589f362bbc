"""A mission flown in process: the navigator closes the loop on the co-simulated state.

:class:`MissionReference` is a reference for :func:`gcs_tools.research.cosim.run_cosim`
(which calls ``update(t, pos, vel)`` when a reference has one, and stops when ``done``): the
mission file's items are flown from rest on the ground at home, as the autopilot flies them
after MISSION_START (design §5.4, §10), until the navigator reports the touchdown. No MAVLink,
no processes: the same guidance and controller code, for sweeps and tests.
"""

from __future__ import annotations

import math
from pathlib import Path

from autopilot.guidance.navigator import Navigator, NavigatorConfig, TouchedDown
from autopilot.records import Reference, Vec3
from gcs_tools.client.plan_files import load_mission_file


class MissionReference:
    """Navigator-driven reference for one mission file (``duration_s`` = a time-out)."""

    def __init__(self, path: str | Path, config: NavigatorConfig | None = None,
                 timeout_s: float = 600.0) -> None:
        home, items = load_mission_file(path)
        self.name = Path(path).stem
        self._items = items
        self._nav = Navigator(config or NavigatorConfig(), home)
        self._started = False
        self.duration_s = timeout_s
        self.done = False
        self.touchdown_t_s: float | None = None
        self.touchdown_target_enu_m: Vec3 | None = None
        self.touchdown_pos_enu_m: Vec3 | None = None

    @property
    def start_position_enu_m(self) -> Vec3:
        return (0.0, 0.0, 0.0)

    def update(self, t_s: float, pos_enu_m: Vec3, vel_enu_mps: Vec3) -> Reference:
        if not self._started:
            self._nav.start_mission(self._items, t_s, pos_enu_m)
            self._started = True
        ref = self._nav.update(t_s, pos_enu_m, vel_enu_mps)
        for ev in self._nav.pop_events():
            if isinstance(ev, TouchedDown) and not self.done:
                self.done = True
                self.touchdown_t_s = ev.t_s
                self.touchdown_target_enu_m = ev.pos_enu_m
                self.touchdown_pos_enu_m = pos_enu_m
        return ref

    def sample(self, t_s: float) -> Reference:
        raise TypeError("a mission reference needs the vehicle's state: call update(t, pos, vel)")

    @property
    def touchdown_error_m(self) -> float:
        """Horizontal distance between where the mission lands and where the vehicle touched down."""
        if self.touchdown_pos_enu_m is None or self.touchdown_target_enu_m is None:
            return math.nan
        p, e = self.touchdown_pos_enu_m, self.touchdown_target_enu_m
        return math.hypot(p[0] - e[0], p[1] - e[1])
