"""Navigation faults on the real stack (issue 14, README "Navigation"), kept short: a few sim
seconds in lockstep. Featureless terrain at take-off: the estimator never gets a visual fix, so
arming is refused with the reason, and SYS_STATUS shows vision present but unhealthy; the ground
sees ESTIMATOR_STATUS without the horizontal-position flags."""

from __future__ import annotations

import json
import math
import re
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.records import MissionItem
from gcs_tools.client.connection import connect
from gcs_tools.client.mission_client import MissionClient
from gcs_tools.commands.vehicle_cli import MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_NAV_TAKEOFF, command_long
from marscoax_base.geo import JEZERO_HOME, enu_to_geo, to_e7
from marscoax_base.wire import ground_port
from tests.integration.harness import free_instances, processes

VISION = mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
ESTIMATOR_POS_HORIZ_REL = 8
ESTIMATOR_CONST_POS_MODE = 128
REL_ALT = mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LAND = mavlink2.MAV_CMD_NAV_WAYPOINT, mavlink2.MAV_CMD_NAV_LAND
MAV_CMD_MISSION_START = mavlink2.MAV_CMD_MISSION_START


def _first(conn, kind: str, timeout_s: float = 5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == conn.target_system and m.get_srcComponent() == 1:
            return m
    raise AssertionError(f"no {kind} within {timeout_s:g} s")


def test_featureless_takeoff_refuses_arming_with_the_reason(tmp_path):
    (inst,) = free_instances(1)
    with processes(tmp_path) as procs:
        # no visual fix for the whole run; the sim stops by itself after 30 sim s
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--vio-featureless", "0,1000",
                             "--duration-s", "60"])
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh",
                                  "--state-source", "estimate"])
        conn = connect(f"udpout:127.0.0.1:{ground_port(inst)}", 15.0)
        # the first request may come before any sensor data ("waiting for sensor data"): ask
        # again until the refusal names the missing visual fix; never may it be accepted
        deadline = time.monotonic() + 20.0
        while True:
            reply = command_long(conn, MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
            assert reply.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, reply
            if any("visual fix" in t for t in reply.texts):
                break
            assert time.monotonic() < deadline, reply.texts
            time.sleep(0.2)
        status = _first(conn, "SYS_STATUS")
        assert status.onboard_control_sensors_present & VISION
        assert not status.onboard_control_sensors_health & VISION
        est = _first(conn, "ESTIMATOR_STATUS")
        assert not est.flags & ESTIMATOR_POS_HORIZ_REL


def _texts_until(conn, pred, timeout_s: float, seen: dict[str, list[int]] | None = None) -> list[str]:
    """STATUSTEXTs until ``pred`` holds for one; ``seen`` collects ESTIMATOR_STATUS flags and the
    SYS_STATUS vision health bit meanwhile."""
    texts: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=["STATUSTEXT", "ESTIMATOR_STATUS", "SYS_STATUS"], blocking=True, timeout=0.2)
        if m is None or m.get_srcSystem() != conn.target_system:
            continue
        if m.get_type() == "ESTIMATOR_STATUS" and seen is not None:
            seen.setdefault("flags", []).append(int(m.flags))
        elif m.get_type() == "SYS_STATUS" and seen is not None:
            seen.setdefault("vision_health", []).append(int(m.onboard_control_sensors_health & VISION))
        elif m.get_type() == "STATUSTEXT":
            texts.append(str(m.text))
            if pred(texts[-1]):
                return texts
    raise AssertionError(f"not seen within {timeout_s:g} s; got {texts}")


def test_vision_outage_in_flight_dead_reckons_then_lands_vertically(tmp_path):
    """Take-off to 1 m on the estimate in calm air; from sim t = 6 s the camera sees no features:
    WARNING (dead-reckoning), FS_NAV_NOAID_S (set to 1 s) later CRITICAL and a vertical landing,
    then the touchdown 'landed at' where it lost vision (within 0.25 m by its own estimate). Under
    the paper's 2 m/s^2 gusts the dead-reckoned landing point depends on the seed (README "Limits")."""
    (inst,) = free_instances(1)
    with processes(tmp_path) as procs:
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--vio-featureless", "6,1000",
                             "--gust", "none", "--duration-s", "40"])
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh",
                                  "--state-source", "estimate"])
        conn = connect(f"udpout:127.0.0.1:{ground_port(inst)}", 15.0)
        conn.mav.param_set_send(conn.target_system, 1, b"FS_NAV_NOAID_S", 1.0, 9)
        # ESTIMATOR_STATUS and SYS_STATUS at 50 Hz wall, as a ground station may ask: at their
        # default 1 Hz the lockstep flight's 6 s with vision can pass between two (it did, unloaded)
        for msg_id in (mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS, mavlink2.MAVLINK_MSG_ID_SYS_STATUS):
            ack = command_long(conn, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), 20000.0))
            assert ack.result == mavlink2.MAV_RESULT_ACCEPTED, ack
        deadline = time.monotonic() + 20.0
        while command_long(conn, MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)).result != mavlink2.MAV_RESULT_ACCEPTED:
            assert time.monotonic() < deadline, "never armed (estimate not converged?)"
            time.sleep(0.05)
        reply = command_long(conn, MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, 1.0))
        assert reply.result == mavlink2.MAV_RESULT_ACCEPTED, reply
        seen: dict[str, list[int]] = {}
        texts = _texts_until(conn, lambda t: t.startswith("landed at"), 60.0, seen)
    warn = next(i for i, t in enumerate(texts) if t.startswith("vision lost: dead-reckoning"))
    crit = next(i for i, t in enumerate(texts) if "failsafe: no visual fix" in t)
    assert warn < crit < len(texts) - 1, texts
    east, north = (float(v[1:]) for v in texts[-1].split()[2:4])
    assert math.hypot(east, north) < 0.25, texts[-1]
    # the ground saw it: first horizontal position fused, then dead-reckoning (CONST_POS_MODE), and
    # the vision bit healthy, then unhealthy
    flags = seen["flags"]
    fused = next(i for i, f in enumerate(flags) if f & ESTIMATOR_POS_HORIZ_REL)
    assert any(f & ESTIMATOR_CONST_POS_MODE and not f & ESTIMATOR_POS_HORIZ_REL for f in flags[fused:]), flags
    health = seen["vision_health"]
    assert VISION in health and health[-1] == 0, health


# ----------------------------------------------------------------------------------------------
# The lockstep fault flights (issue 14, README "Navigation"): short flights on the
# estimate, scored on the simulator's truth (the sim's exit line: fastest touchdown, final
# position; the autopilot's summary: max tilt and the estimation errors, both from the truth the
# autopilot keeps for scoring only, design §10). Lockstep with a fixed seed: each is reproducible.

SIM_STOP = re.compile(r"stopped at t=([\d.]+)s .* max_touchdown_mps=([\d.]+) truth_enu=([-\d.]+),([-\d.]+),([-\d.]+)")


def _item(seq: int, command: int, e: float, n: float, up: float) -> MissionItem:
    g = enu_to_geo((e, n, 0.0), JEZERO_HOME)
    return MissionItem(seq, REL_ALT, command, 0.0, 0.0, 0.0, math.nan, to_e7(g.lat_deg), to_e7(g.lon_deg), up)


def _flight(tmp_path, sim_args: list[str], fly, params: dict[str, float] | None = None,
            timeout_s: float = 90.0) -> tuple[dict, dict, list[str]]:
    """Start sim (``sim_args``) and autopilot on the estimate,
    set ``params``, arm once the estimate has converged, run ``fly(conn)`` (take-off, mission...),
    then collect STATUSTEXTs until the vehicle disarms after its touchdown. Returns (the sim's exit
    figures, the autopilot's summary, the texts)."""
    (inst,) = free_instances(1)
    summary_path = tmp_path / "summary.json"
    with processes(tmp_path) as procs:
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--seed", "0", "--gust", "none", *sim_args])
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh",
                                  "--state-source", "estimate", "--summary", str(summary_path)])
        conn = connect(f"udpout:127.0.0.1:{ground_port(inst)}", 15.0)
        for name, value in (params or {}).items():
            conn.mav.param_set_send(conn.target_system, 1, name.encode(), value, 9)
        deadline = time.monotonic() + 20.0
        while command_long(conn, MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)).result != mavlink2.MAV_RESULT_ACCEPTED:
            assert time.monotonic() < deadline, "never armed (estimate not converged?)"
            time.sleep(0.05)
        fly(conn)
        texts: list[str] = []
        deadline, next_hb = time.monotonic() + timeout_s, 0.0
        while not texts or not texts[-1].startswith("landed at"):   # the disarm LND_DISARM_S after touchdown
            assert time.monotonic() < deadline, f"no landing within {timeout_s:g} s; got {texts}"
            if time.monotonic() >= next_hb:   # a ground station that stays a peer (PEER_EXPIRY_S)
                conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb = time.monotonic() + 0.5
            m = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
            if m is not None and m.get_srcSystem() == conn.target_system:
                texts.append(str(m.text))
        procs.stop_all()   # disarmed on the ground: sim time stands still (lockstep), the truth is final
        m = SIM_STOP.search(procs.log("sitl"))
        assert m is not None, procs.log("sitl")[-2000:]
        sim_out = {"t_s": float(m[1]), "max_touchdown_mps": float(m[2]),
                   "truth_enu_m": (float(m[3]), float(m[4]), float(m[5]))}
        summary = json.loads(summary_path.read_text())
    return sim_out, summary, texts


def _takeoff(alt_m: float):
    def fly(conn) -> None:
        reply = command_long(conn, MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, alt_m))
        assert reply.result == mavlink2.MAV_RESULT_ACCEPTED, reply
    return fly


def _mission(items: list[MissionItem]):
    def fly(conn) -> None:
        MissionClient(conn).upload(items)
        assert command_long(conn, MAV_CMD_MISSION_START, (0.0, 0.0)).accepted
    return fly


def _leg(east_m: float, alt_m: float) -> list[MissionItem]:
    """Take off to ``alt_m``, fly ``east_m`` east at MIS_SPEED (1 m/s), land there."""
    return [_item(0, MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, alt_m), _item(1, MAV_CMD_NAV_WAYPOINT, east_m, 0.0, alt_m),
            _item(2, MAV_CMD_NAV_LAND, east_m, 0.0, 0.0)]


@pytest.mark.slow
def test_flight6_wrong_timestamps_on_a_leg_stay_level_and_land_on_target(tmp_path):
    """Ingenuity flight 6: one frame lost at sim t = 7 s (the leg east has begun), every later
    stamp one frame (33 ms) old. The filter fuses each frame against the state at its (wrong)
    stamp; the error that makes is the velocity times 33 ms (3 cm at 1 m/s, inside the gate).
    Calm air. Stated bounds: tilt below 20 deg (the flight-6 swings exceeded it), touchdown within
    0.3 m of the planned point by the truth and slower than 0.6 m/s, no failsafe. Measured: 15.5
    deg (the braking at the waypoint: 16.0 on the same leg without the fault in an earlier
    session), 0.03 m."""
    sim, summary, texts = _flight(tmp_path, ["--vio-timestamp-fault", "7", "--duration-s", "60"],
                                  _mission(_leg(5.0, 2.0)))
    print("flight6", sim, {k: summary[k] for k in ("max_tilt_deg", "est_horiz_max_m", "est_vert_max_m")})
    assert summary["touchdowns"] == 1 and summary["nav"]["counters"]["vision_stamp_rejected"] == 0
    assert summary["max_tilt_deg"] < 20.0, summary["max_tilt_deg"]
    east, north, up = sim["truth_enu_m"]
    assert math.hypot(east - 5.0, north) < 0.3, sim
    assert up < 0.01 and sim["max_touchdown_mps"] < 0.6, sim
    assert not any("failsafe" in t for t in texts), texts


@pytest.mark.slow
def test_ten_second_vision_outage_at_3m_dead_reckons_then_lands_slowly(tmp_path):
    """Hover at 3 m in calm air; featureless ground from sim t = 12 s for 10 s: WARNING
    (dead-reckoning), FS_NAV_NOAID_S (5 s, the default) later CRITICAL and a vertical landing on
    the laser's height; vision returns 2-3 s before the touchdown and re-anchors the visual frame
    on the estimate (design §10). Stated bounds: touchdown no faster than 0.6 m/s (1.5 x
    MIS_DESC_SPD), within 0.5 m of the take-off point by the truth (the dead-reckoned drift stays:
    measured 0.39 m), tilt below 20 deg (measured 13.2). Before the two fixes of design §10 this flight tilted to
    58 deg: the laser's tilt terms went unstable in dead-reckoning, then the drift was fused as
    one 0.35 m step when vision returned."""
    sim, summary, texts = _flight(tmp_path, ["--vio-featureless", "12,10", "--duration-s", "60"], _takeoff(3.0))
    print("outage", sim, {k: summary[k] for k in ("max_tilt_deg", "est_horiz_max_m", "est_vert_max_m")})
    warn = next(i for i, t in enumerate(texts) if t.startswith("vision lost: dead-reckoning"))
    crit = next(i for i, t in enumerate(texts) if "failsafe: no visual fix" in t)
    assert warn < crit < len(texts) - 1, texts
    assert summary["touchdowns"] == 1
    assert sim["max_touchdown_mps"] < 0.6, sim
    east, north, _up = sim["truth_enu_m"]
    assert math.hypot(east, north) < 0.5, sim
    assert summary["max_tilt_deg"] < 20.0, summary["max_tilt_deg"]


@pytest.mark.slow
def test_flight53_vision_out_of_sync_lands_at_once(tmp_path):
    """Ingenuity flight 53: hover at 3 m in calm air; from sim t = 12 s every camera frame is
    stamped 0.5 s off the IMU clock (outside the filter's 0.25 s memory). The estimator tells it
    from a lost camera after NavConfig.desync_frames frames in a row (~0.2 s) and the vehicle lands
    vertically at once, CRITICAL, without FS_NAV_NOAID_S (5 s) of dead-reckoning first. Stated
    bounds: that failsafe and no other, the sim stops (disarmed) within 13 s of the fault (the 3 m
    descent plus LND_DISARM_S; waiting for FS_NAV_NOAID_S would add 5 s), touchdown slower than
    0.6 m/s, within 0.5 m of the take-off point by the truth, tilt below 20 deg. Measured: disarmed
    at sim t = 23.5 s, 0.01 m/s, 0.30 m (the dead-reckoned descent), 3.7 deg."""
    sim, summary, texts = _flight(tmp_path, ["--vio-desync", "12", "--duration-s", "60"], _takeoff(3.0))
    print("flight53", sim, {k: summary[k] for k in ("max_tilt_deg", "est_horiz_max_m", "est_vert_max_m")},
          summary["nav"]["counters"])
    fails = [t for t in texts if "failsafe" in t]
    assert len(fails) == 1 and "visual odometry out of sync with the IMU" in fails[0], texts
    assert summary["nav"]["counters"]["vision_stamp_rejected"] >= 5
    assert summary["touchdowns"] == 1
    assert sim["t_s"] < 12.0 + 13.0, sim
    assert sim["max_touchdown_mps"] < 0.6, sim
    east, north, _up = sim["truth_enu_m"]
    assert math.hypot(east, north) < 0.5, sim
    assert summary["max_tilt_deg"] < 20.0, summary["max_tilt_deg"]


@pytest.mark.slow
def test_sand_ripples_and_laser_dropouts_keep_the_altitude_error_bounded(tmp_path):
    """Ingenuity flight 9: a leg over sand ripples (10 cm amplitude, 1.5 m wavelength) that the
    filter's flat-ground laser model reads as height changes, with 30 % of the laser samples lost
    (seeded), calm air. Stated bounds: the estimate's vertical error stays below 0.2 m (twice the
    ripple amplitude: the flat-ground model alone can be off by one amplitude), no rangefinder
    failsafe (the gaps are far shorter than FS_NAV_RNG_S), the mission lands within 0.3 m of its
    point, and the tilt stays inside the envelope (MAX_TILT_DEG 65). Measured: vertical error up
    to 0.123 m, tilt 14.8 deg. Without the output predictor (EkfParams.output_tau_s) each laser
    update's ripple-height correction reached the controller as a step and the paper's controller,
    chasing it, tilted to 53 deg (laser ignored beyond 30 deg of tilt) or 64.9 deg (fused up to
    70): the flight-9 oscillation, README "Navigation".
    Before the laser's below-minimum readings were fused in the air, a variant of this flight (the
    tilt barrier's fix) touched down unseen and its estimate climbed to 8.9 m on the ground."""
    sim, summary, texts = _flight(tmp_path, ["--ripple-amplitude-m", "0.1", "--range-dropout-prob", "0.3",
                                             "--duration-s", "60"],
                                  _mission(_leg(5.0, 2.0)))
    print("ripples", sim, {k: summary[k] for k in ("max_tilt_deg", "est_horiz_max_m", "est_vert_max_m",
                                                   "est_vert_rms_m")}, summary["nav"]["counters"])
    assert summary["touchdowns"] == 1
    assert summary["nav"]["counters"]["range"] < 0.8 * 50 * sim["t_s"]   # the dropouts happened
    assert summary["est_vert_max_m"] < 0.2, summary["est_vert_max_m"]
    assert summary["max_tilt_deg"] < 65.5, summary["max_tilt_deg"]
    assert not any("failsafe" in t for t in texts), texts
    east, north, _up = sim["truth_enu_m"]
    assert math.hypot(east - 5.0, north) < 0.3, sim


@pytest.mark.slow
def test_laser_outage_in_a_hover_lands_vertically_on_the_imu_height(tmp_path):
    """Hover at 2 m in calm air; the laser answers nothing from sim t = 10 s on: FS_NAV_RNG_S
    (1 s) later CRITICAL and a vertical landing whose height is the IMU's and the filter's alone
    (vision still fused horizontally). Stated bounds: touchdown slower than 0.6 m/s, within 0.3 m
    of the take-off point by the truth, tilt below 20 deg. Measured: 0.34 m/s, the estimate ends
    a few cm low, so the landing detector cuts the thrust that far above the ground and it drops."""
    sim, summary, texts = _flight(tmp_path, ["--range-outage", "10,1000", "--duration-s", "60"], _takeoff(2.0))
    print("laser", sim, {k: summary[k] for k in ("max_tilt_deg", "est_vert_max_m")})
    assert any("failsafe: rangefinder lost" in t for t in texts), texts
    assert summary["touchdowns"] == 1
    assert sim["max_touchdown_mps"] < 0.6, sim
    east, north, _up = sim["truth_enu_m"]
    assert math.hypot(east, north) < 0.3, sim
    assert summary["max_tilt_deg"] < 20.0, summary["max_tilt_deg"]
