"""Parameters on the real two-process stack (lockstep): a PARAM_SET mid-mission changes the
cruise speed of the leg being flown, a TEL_* change keeps the rate a ground station set with
SET_MESSAGE_INTERVAL, CTRL_RATE_HZ reports the simulator's rate and refuses writes, and the
vehicle disarms LND_DISARM_S after its touchdown (docs/parameters.md)."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.records import MissionItem
from gcs_tools.client.connection import connect
from gcs_tools.client.mission_client import MissionClient
from gcs_tools.commands.param_cli import decode_value, read_param, set_param
from gcs_tools.commands.vehicle_cli import command_long
from marscoax_base.geo import JEZERO_HOME, enu_to_geo, to_e7
from tests.integration.harness import free_instances, processes, wait_line

pytestmark = pytest.mark.slow
REL_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def _item(seq: int, command: int, e: float, n: float, up: float) -> MissionItem:
    g = enu_to_geo((e, n, 0.0), JEZERO_HOME)
    return MissionItem(seq, REL_ALT, command, 0.0, 0.0, 0.0, math.nan, to_e7(g.lat_deg), to_e7(g.lon_deg), up)


def _count(conn, mtype: str, seconds: float) -> int:
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        m = conn.recv_match(type=mtype, blocking=True, timeout=0.05)
        if m is not None and m.get_srcSystem() == conn.target_system:
            n += 1
    return n


def test_parameters_reach_a_lockstep_flight(tmp_path):
    (inst,) = free_instances(1)
    with processes(tmp_path) as procs:
        for name, extra in (("sitl", ()), ("autopilot", ("--no-zenoh",))):  # sitl defaults to lockstep
            procs.start(name, ["-m", name, "--instance", str(inst), *extra])
        wait_line(procs, "autopilot", "simulator link up", 30.0)  # two frames seen: the rate is measured
        conn = connect(f"udpout:127.0.0.1:{18570 + inst}", 15.0)
        m = read_param(conn, "CTRL_RATE_HZ")
        assert decode_value(m.param_value, int(m.param_type)) == 250  # measured from the sim's frames
        with pytest.raises(Exception, match="read-only"):
            set_param(conn, "CTRL_RATE_HZ", 500)

        assert command_long(conn, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mavlink.MAVLINK_MSG_ID_ATTITUDE,
                                                                         50_000)).accepted
        assert set_param(conn, "TEL_ATT_HZ", 1.0) == 1.0
        n_att = _count(conn, "ATTITUDE", 2.0)
        assert n_att >= 30, f"{n_att} ATTITUDE in 2 s: the 20 Hz the ground station set was lost"

        items = [_item(0, mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 2.0),
                 _item(1, mavlink.MAV_CMD_NAV_WAYPOINT, 40.0, 0.0, 2.0),
                 _item(2, mavlink.MAV_CMD_NAV_LAND, 40.0, 0.0, 0.0)]
        MissionClient(conn).upload(items)
        assert command_long(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)).accepted
        assert command_long(conn, mavlink.MAV_CMD_MISSION_START, (0.0, 0.0)).accepted
        track: list[tuple[float, float]] = []   # (sim time s, east m) from LOCAL_POSITION_NED
        changed, disarmed = False, False
        deadline = time.monotonic() + 240.0
        next_hb = 0.0
        while time.monotonic() < deadline and not disarmed:
            if time.monotonic() >= next_hb:  # a ground station that stays a telemetry peer
                conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb = time.monotonic() + 0.5
            m = conn.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"], blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != conn.target_system or m.get_srcComponent() != 1:
                continue
            if m.get_type() == "HEARTBEAT":
                disarmed = changed and not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                continue
            track.append((m.time_boot_ms / 1e3, m.y))
            if not changed and m.y > 4.0:
                assert set_param(conn, "MIS_SPEED", 2.0) == 2.0
                changed = True
        assert changed and disarmed, procs.log("autopilot")[-2000:]

        t_set = next(t for t, e in track if e > 4.0)

        def mean_speed(t0: float, t1: float) -> float:
            (ta, xa), (tb, xb) = (next(p for p in track if p[0] >= t) for t in (t0, t1))
            return (xb - xa) / (tb - ta)

        before, after = mean_speed(t_set - 1.5, t_set), mean_speed(t_set + 4.0, t_set + 10.0)
        print(f"mean ground speed 1.5 s before MIS_SPEED 2: {before:.3f} m/s; 4..10 s after: {after:.3f} m/s; "
              f"track {[(round(t, 1), round(e, 2)) for t, e in track[::10]]}")
        assert before == pytest.approx(1.0, abs=0.2)    # cruising at MIS_SPEED 1 (the paper gains lag a little)
        assert after == pytest.approx(2.0, abs=0.15)    # the same leg, re-timed to 2 m/s
        log = procs.log("autopilot")
        assert "landed at" in log and "Traceback" not in log
        conn.close()
