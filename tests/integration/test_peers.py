"""Ground stations nobody here wrote, against the real two-process stack (lockstep).

MAVSDK-Python (MissionRaw round trip of every mission, Action.arm, start, progress to the end,
telemetry position) and MAVProxy (wp load, arm throttle, mode AUTO, wp list) from PyPI.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from gcs_tools.client.plan_files import load_mission_file
from marscoax_base.geo import JEZERO_HOME, GeoPoint, geo_to_enu
from marscoax_base.wire import api_port
from tests.integration.harness import free_instances, processes, run_mavproxy, wait_until

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
MISSIONS = sorted((ROOT / "missions").glob("*.plan"))


def _start_stack(procs, inst: int, *ap_extra: str) -> None:
    procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--gust", "paper"])
    procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh", *ap_extra])


def test_mavsdk_round_trips_every_mission_and_flies_the_demo_mission():
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw
    from mavsdk.plugins.telemetry.telemetry import Telemetry

    (inst,) = free_instances(1)
    with processes() as procs:
        _start_stack(procs, inst)
        sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection(f"udpin://0.0.0.0:{api_port(inst)}")
            system = sdk.first_autopilot(15.0)
            assert system is not None
            raw = MissionRaw(system)
            for plan in MISSIONS:
                items = raw.import_qgroundcontrol_mission(str(plan)).mission_items
                raw.upload_mission(items)
                back = raw.download_mission()
                assert [(m.seq, m.frame, m.command, m.x, m.y, m.z) for m in back] == \
                    [(m.seq, m.frame, m.command, m.x, m.y, m.z) for m in items], plan.name
                assert [m.param1 for m in back] == pytest.approx([m.param1 for m in items], nan_ok=True)
            plan = ROOT / "missions" / "takeoff_spiral_cruise_land.plan"
            items = raw.import_qgroundcontrol_mission(str(plan)).mission_items
            raw.upload_mission(items)
            telem = Telemetry(system)
            wait_until(lambda: math.isfinite(telem.position().latitude_deg), 10.0,
                       "a position from GLOBAL_POSITION_INT")
            pos = telem.position()
            assert abs(pos.latitude_deg - JEZERO_HOME.lat_deg) < 1e-4
            assert abs(pos.longitude_deg - JEZERO_HOME.lon_deg) < 1e-4
            wait_until(lambda: telem.health().is_armable, 10.0, "is_armable")
            Action(system).arm()
            raw.start_mission()
            wait_until(lambda: telem.in_air(), 20.0, "in air")
            total = len(items)
            wait_until(lambda: raw.mission_progress().current >= total - 1, 120.0, "mission progress to the end")
            wait_until(lambda: not telem.armed(), 60.0, "disarm after landing")
            pos = telem.position()
            e, n, _u = geo_to_enu(GeoPoint(pos.latitude_deg, pos.longitude_deg, 0.0))
            assert math.hypot(e, n) < 0.5  # landed back at home (the mission's touchdown)
            assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.2)
        finally:
            sdk.destroy()


def test_mavproxy_loads_arms_starts_and_lists_the_mission(tmp_path):
    (inst,) = free_instances(1)
    wp = ROOT / "missions" / "takeoff_spiral_cruise_land.waypoints"
    _home, items = load_mission_file(wp)
    with processes(tmp_path) as procs:
        _start_stack(procs, inst)
        out = run_mavproxy(f"udpin:127.0.0.1:{api_port(inst)}", tmp_path,
                           [(f"wp load {wp}", 4.0), ("arm throttle", 2.0), ("mode AUTO", 15.0), ("wp list", 4.0)])
        ap_log = procs.log("autopilot")
        assert f"mission accepted: {len(items)} items" in ap_log, out
        assert "armed" in ap_log
        assert "mode MISSION" in ap_log or "mode TAKEOFF" in ap_log, ap_log[-3000:]
        assert f"Saved {len(items) + 1} waypoints" in out  # the home line + every item came back
        assert "fence breach" not in out  # MAVProxy's fence module reads SYS_STATUS health bits
        assert "Traceback" not in ap_log
