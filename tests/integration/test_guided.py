"""Guided flight with clients nobody here wrote (issue 18, docs/guided.md), one flight, in lockstep
and again in real time x4:

MAVSDK-Python (Offboard: a 3 m square with every corner within 0.3 m, a velocity leg, a clean
Offboard.stop(); Action.goto_location and Action.hold), then pymavlink on the same vehicle (50 Hz
SET_POSITION_TARGET_LOCAL_NED with random jumps: the tilt stays inside the envelope; the stream
stops: the failsafe STATUSTEXT arrives within OFFB_LOSS_T + one stream period).
"""

from __future__ import annotations

import json
import math
import os
import random
import time

import pytest

from marscoax_base.geo import JEZERO_HOME, enu_to_geo
from marscoax_base.wire import api_port, ground_port
from tests.integration.harness import free_instances, processes, wait_until

pytestmark = pytest.mark.slow
CORNER_TOL_M = 0.3
STREAM_HZ = 50.0
OFFB_LOSS_T_S = 1.0
MAX_TILT_DEG = 65.0   # the mission preset's envelope (docs/envelope.md)


def _summary(log: str) -> dict:
    line = [ln for ln in log.splitlines() if "] summary " in ln][-1]
    return json.loads(line.split("] summary ", 1)[1])


def _mavsdk_part(inst: int, report: dict) -> None:
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.offboard.offboard import Offboard, PositionNedYaw, VelocityNedYaw
    from mavsdk.plugins.param.param import Param
    from mavsdk.plugins.telemetry.telemetry import FlightMode, Telemetry

    sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://0.0.0.0:{api_port(inst)}")
        system = sdk.first_autopilot(15.0)
        assert system is not None
        telem, action, off = Telemetry(system), Action(system), Offboard(system)
        param = Param(system)
        param.set_param_float("MIS_SPEED", 2.0)  # shorter legs in sim time
        param.set_param_float("MIS_CLIMB_SPD", 1.0)
        wait_until(lambda: telem.health().is_armable, 15.0, "is_armable")
        action.set_takeoff_altitude(2.0)
        action.arm()
        action.takeoff()

        def pv():
            return telem.position_velocity_ned()

        wait_until(lambda: -pv().position.down_m > 1.9, 30.0, "takeoff to 2 m")
        report["t_airborne_s"] = time.monotonic()
        off.set_position_ned(PositionNedYaw(0.0, 0.0, -2.0, 0.0))
        off.start()  # raises OffboardError unless ACCEPTED
        wait_until(lambda: telem.flight_mode() == FlightMode.OFFBOARD, 5.0, "HEARTBEAT reports OFFBOARD")
        errors = []
        for n, e in ((0.0, 3.0), (3.0, 3.0), (3.0, 0.0), (0.0, 0.0)):
            off.set_position_ned(PositionNedYaw(n, e, -2.0, 0.0))

            def settled(n=n, e=e):
                p, v = pv().position, pv().velocity
                return (math.hypot(p.north_m - n, p.east_m - e) < CORNER_TOL_M
                        and math.hypot(v.north_m_s, v.east_m_s) < 0.05)

            wait_until(settled, 30.0, f"corner N{n} E{e}")
            p = pv().position
            errors.append(math.hypot(p.north_m - n, p.east_m - e, p.down_m + 2.0))
        report["corner_errors_m"] = errors
        report["t_square_s"] = time.monotonic()
        assert max(errors) < CORNER_TOL_M
        off.set_velocity_ned(VelocityNedYaw(0.0, 0.5, 0.0, 0.0))  # east at 0.5 m/s
        wait_until(lambda: abs(pv().velocity.east_m_s - 0.5) < 0.02 and abs(pv().velocity.north_m_s) < 0.02,
                   20.0, "velocity leg at 0.5 m/s east")
        off.stop()  # raises unless ACCEPTED: PX4's stop = hold
        wait_until(lambda: telem.flight_mode() == FlightMode.HOLD, 5.0, "HOLD after Offboard.stop")
        assert not off.is_active()
        g = enu_to_geo((-2.0, 2.0, 0.0), JEZERO_HOME)
        action.goto_location(g.lat_deg, g.lon_deg, JEZERO_HOME.alt_m + 3.0, 0.0)

        def at_goal():
            p, v = pv().position, pv().velocity
            return math.hypot(p.north_m - 2.0, p.east_m + 2.0, p.down_m + 3.0) < 0.1 and abs(v.north_m_s) < 0.02

        wait_until(at_goal, 40.0, "goto_location reached")
        report["t_goto_s"] = time.monotonic()
        assert telem.flight_mode() == FlightMode.HOLD
        action.hold()  # raises unless ACCEPTED
        assert telem.flight_mode() == FlightMode.HOLD
    finally:
        sdk.destroy()


def _pymavlink_part(inst: int, report: dict) -> None:
    os.environ.setdefault("MAVLINK20", "1")  # as the other tests and gcs_tools.client.connection do
    from pymavlink import mavutil

    mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ground_port(inst)}", source_system=254, source_component=190)
    try:
        mav.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert mav.wait_heartbeat(timeout=5) is not None
        rng = random.Random(18)
        period = 1.0 / STREAM_HZ
        target = (2.0, -2.0, -3.0)  # NED
        t_next = time.monotonic()
        t_switch = t_next + 0.3   # stream first (PX4's rule), then switch
        switched = False
        t_end = t_next + 2.5
        jumps = 0
        t_jump = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            now = time.monotonic()
            if now >= t_jump:  # a random jump of position (and yaw, every setpoint) every 0.25 s (wall)
                target = (rng.uniform(-5, 5), rng.uniform(-5, 5), -rng.uniform(1.0, 4.0))
                t_jump, jumps = now + 0.25, jumps + 1
            mav.mav.set_position_target_local_ned_send(0, inst + 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 2552,
                                                       *target, 0, 0, 0, 0, 0, 0, rng.uniform(-3, 3), 0)
            last_sent = time.monotonic()
            if not switched and now >= t_switch:
                mav.mav.command_long_send(inst + 1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0)
                switched = True
            t_next += period
            while (m := mav.recv_match(blocking=False)) is not None:
                if m.get_type() == "COMMAND_ACK" and m.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
                    assert m.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
                    report["pymavlink_offboard_ack"] = True
            time.sleep(max(0.0, t_next - time.monotonic()))
        assert report.get("pymavlink_offboard_ack"), "no ACCEPTED ack for pymavlink's OFFBOARD"
        report["jumps"] = jumps
        deadline = time.monotonic() + 3.0
        seen = None
        while time.monotonic() < deadline:
            m = mav.recv_match(type="STATUSTEXT", blocking=True, timeout=0.05)
            if m is not None and "offboard setpoints lost" in m.text:
                seen = time.monotonic()
                break
        assert seen is not None, "no offboard-loss failsafe STATUSTEXT"
        report["failsafe_latency_s"] = seen - last_sent
        assert report["failsafe_latency_s"] <= OFFB_LOSS_T_S + period + 0.01
    finally:
        mav.close()


@pytest.mark.parametrize("pace", ["lockstep", pytest.param("realtime_x4", marks=pytest.mark.exclusive)])
def test_mavsdk_offboard_goto_hold_then_pymavlink_jumps_and_stream_loss(pace):
    """The same flight in lockstep and in real time x4 (the issue asks for both; the real-time
    one runs alone, as the suite's other wall-clock tests do: tests/conftest.py)."""
    (inst,) = free_instances(1)
    report: dict = {}
    t0 = time.monotonic()
    pacing = ["--realtime", "--speed", "4"] if pace == "realtime_x4" else []
    with processes() as procs:
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--gust", "none", *pacing])
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh"])
        _mavsdk_part(inst, report)
        _pymavlink_part(inst, report)
        procs.stop_all()
        log = procs.log("autopilot")
        summary = _summary(log)
        report["max_tilt_deg"] = summary["max_tilt_deg"]
        report["sim_s"], report["wall_s"] = summary["sim_s"], time.monotonic() - t0
        for k in [k for k in report if k.startswith("t_")]:
            report[k] -= t0
        print("guided flight:", json.dumps(report))
        assert summary["max_tilt_deg"] <= MAX_TILT_DEG + 0.5
        assert summary["controller_faults"] == 0 and summary["step_errors"] == 0
        assert "mode OFFBOARD" in log and "failsafe: offboard setpoints lost" in log
        assert "setpoint refused" not in log
