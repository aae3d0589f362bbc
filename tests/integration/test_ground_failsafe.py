"""Ground-link loss failsafe on the real stack: a silent ground station makes the vehicle hold,
then land (FS_GCS_ACTION = 3) with STATUSTEXTs; a returning ground station does not resume the
mission. Also: every command gets exactly one COMMAND_ACK, and a parameter write takes effect."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from autopilot.services.vehicle_status import FlightMode, mode_from_custom_mode
from gcs_tools.client.connection import connect
from gcs_tools.client.mission_client import MissionClient
from gcs_tools.client.plan_files import load_mission_file
from gcs_tools.commands.vehicle_cli import command_long
from marscoax_base.wire import ground_port
from tests.integration.harness import free_instances, processes

# The two real-time flights below fly on the truth: their subject is the ground-link failsafe,
# and a real-time x4 flight on the estimate under the suite's own load once lost its visual fix
# and landed on "estimator diverged" before the ground link was cut (README "Navigation",
# Limits: the estimate in real time). The lockstep flights fly the default (the estimate).
REALTIME_AP = ["--state-source", "truth"]

pytestmark = [pytest.mark.slow, pytest.mark.exclusive]  # wall-clock timing: runs alone (tests/conftest.py)
ROOT = Path(__file__).resolve().parents[2]


def _set_param(conn, name: str, value: float, ptype: int = 9) -> float:
    conn.mav.param_set_send(conn.target_system, 1, name.encode(), value, ptype)
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if m is not None and m.param_id == name:
            return m.param_value
    raise AssertionError(f"no PARAM_VALUE for {name}")


def _collect(conn, seconds: float, heartbeat: bool) -> tuple[list[str], list[int]]:
    texts, modes = [], []
    end = time.monotonic() + seconds
    next_hb = 0.0
    while time.monotonic() < end:
        if heartbeat and time.monotonic() >= next_hb:
            conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            next_hb = time.monotonic() + 0.5
        m = conn.recv_match(type=["STATUSTEXT", "HEARTBEAT"], blocking=True, timeout=0.1)
        if m is None or m.get_srcSystem() != conn.target_system or m.get_srcComponent() != 1:
            continue
        if m.get_type() == "STATUSTEXT":
            texts.append(str(m.text))
        else:
            modes.append(m.custom_mode)
    return texts, modes


def test_ground_link_loss_holds_then_lands_and_does_not_resume(tmp_path):
    (inst,) = free_instances(1)
    _home, items = load_mission_file(ROOT / "missions" / "takeoff_spiral_cruise_land.plan")
    with processes(tmp_path) as procs:
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--realtime", "--speed", "4"])
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh", *REALTIME_AP])
        conn = connect(f"udpout:127.0.0.1:{ground_port(inst)}", 15.0)
        assert _set_param(conn, "FS_GCS_TIMEOUT", 1.0) == pytest.approx(1.0)
        # a bad value is refused: the vehicle answers with the value it keeps
        assert _set_param(conn, "FS_GCS_TIMEOUT", -5.0) == pytest.approx(1.0)
        MissionClient(conn).upload(items)
        _collect(conn, 1.0, heartbeat=True)
        assert command_long(conn, 400, (1.0,)).accepted
        assert command_long(conn, 300, (0.0, 0.0)).accepted
        texts, _ = _collect(conn, 6.0, heartbeat=True)      # 24 s of flight at x4: well into the mission
        assert not any("failsafe" in t for t in texts)
        texts, modes = _collect(conn, 4.0, heartbeat=False)  # ground station silent
        joined = " | ".join(texts)
        assert "failsafe: ground link lost" in joined and "holding" in joined, joined
        assert "still lost, RTL" in joined, joined            # FS_GCS_ACTION default 2 = RTL
        assert mode_from_custom_mode(modes[-1]) in (FlightMode.RTL, FlightMode.LAND, FlightMode.IDLE)
        texts, modes = _collect(conn, 3.0, heartbeat=True)   # back: no silent resume
        assert any("ground link regained" in t for t in texts), texts
        assert all(mode_from_custom_mode(m) is not FlightMode.MISSION for m in modes)
        conn.close()


def test_every_command_gets_exactly_one_ack(tmp_path):
    (inst,) = free_instances(1)
    with processes(tmp_path) as procs:
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst)])
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh"])
        conn = connect(f"udpout:127.0.0.1:{ground_port(inst)}", 15.0)
        time.sleep(1.5)
        sent = [(400, (1.0,)), (400, (0.0,)), (21, ()), (31000, ()), (512, (242.0,)), (410, ()),
                (511, (30.0, 200000.0)), (300, ())]
        for cmd, params in sent:
            p = list(params) + [0.0] * (7 - len(params))
            conn.mav.command_long_send(conn.target_system, 1, cmd, 0, *p)
        acks: dict[int, int] = {}
        results: dict[int, int] = {}
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if m is not None:
                acks[m.command] = acks.get(m.command, 0) + 1
                results.setdefault(m.command, m.result)
        assert acks == {400: 2, 21: 1, 31000: 1, 512: 1, 410: 1, 511: 1, 300: 1}
        assert results[31000] == 3     # MAV_RESULT_UNSUPPORTED
        assert results[21] == 4        # land while on the ground: FAILED
        assert results[300] == 4       # no mission uploaded: FAILED
        conn.close()


def test_kill9_of_the_ground_tool_mid_flight_triggers_the_failsafe(tmp_path):
    """`marscoax fly` killed with SIGKILL mid-mission: the autopilot notices the silent ground
    station within FS_GCS_TIMEOUT, holds, returns home and lands; nothing hangs."""
    import signal
    import subprocess
    import sys

    (inst,) = free_instances(1)
    with processes(tmp_path) as procs:
        procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--realtime", "--speed", "4"])
        procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--no-zenoh", *REALTIME_AP])
        conn = connect(f"udpout:127.0.0.1:{ground_port(inst)}", 15.0)
        assert _set_param(conn, "FS_GCS_TIMEOUT", 1.0) == pytest.approx(1.0)
        conn.close()
        fly = subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", "fly", "--instance", str(inst),
                                "--no-progress", str(ROOT / "missions" / "takeoff_spiral_cruise_land.plan")],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
        try:
            deadline = time.monotonic() + 30.0
            while "mode MISSION" not in procs.log("autopilot") and time.monotonic() < deadline:
                time.sleep(0.2)
            assert "mode MISSION" in procs.log("autopilot"), procs.log("autopilot")
            time.sleep(3.0)              # 12 s of flight at x4
            t_kill = time.monotonic()
            os.killpg(fly.pid, signal.SIGKILL)
            fly.wait(5)
            log = ""
            while time.monotonic() - t_kill < 15.0:
                log = procs.log("autopilot")
                if "failsafe: ground link lost" in log and "still lost, RTL" in log:
                    break
                time.sleep(0.1)
            noticed_s = time.monotonic() - t_kill
        finally:
            if fly.poll() is None:
                fly.kill()
        assert "failsafe: ground link lost" in log and "holding" in log, log[-2000:]
        assert "still lost, RTL" in log, log[-2000:]
        assert noticed_s < 5.0           # FS_GCS_TIMEOUT 1 s, action after 2 s, 5 ms service period
        assert "Traceback" not in log
