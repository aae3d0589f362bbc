"""Navigation faults on the real stack (issue 14, README "Navigation"), kept short: a few sim
seconds in lockstep. Featureless terrain at take-off: the estimator never gets a visual fix, so
arming is refused with the reason, and SYS_STATUS shows vision present but unhealthy; the ground
sees ESTIMATOR_STATUS without the horizontal-position flags."""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tools.client.connection import connect
from gcs_tools.commands.vehicle_cli import MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_NAV_TAKEOFF, command_long
from marscoax_base.wire import ground_port
from tests.integration.harness import free_instances, processes

VISION = mavlink2.MAV_SYS_STATUS_SENSOR_VISION_POSITION
ESTIMATOR_POS_HORIZ_REL = 8
ESTIMATOR_CONST_POS_MODE = 128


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
                             "--duration-s", "30"])
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh",
                                  "--state-source", "estimate"])
        conn = connect(f"udpout:127.0.0.1:{ground_port(inst)}", 15.0)
        reply = command_long(conn, MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
        assert reply.result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, reply
        assert any("visual fix" in t for t in reply.texts), reply.texts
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
    """Take-off to 1 m on the estimate; from sim t = 6 s the camera sees no features: WARNING
    (dead-reckoning), FS_NAV_NOAID_S (set to 1 s) later CRITICAL and a vertical landing, then the
    touchdown 'landed at' where it lost vision (within 0.25 m by its own estimate)."""
    (inst,) = free_instances(1)
    with processes(tmp_path) as procs:
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--vio-featureless", "6,1000",
                             "--duration-s", "40"])
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh",
                                  "--state-source", "estimate"])
        conn = connect(f"udpout:127.0.0.1:{ground_port(inst)}", 15.0)
        conn.mav.param_set_send(conn.target_system, 1, b"FS_NAV_NOAID_S", 1.0, 9)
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
