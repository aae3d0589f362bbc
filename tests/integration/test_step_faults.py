"""Issue 13 finding 3: the control loop cannot die.

An exception injected in each layer — navigation (the reference / navigator), control (the
flatness controller) and a ground service (the commander) — is caught at the step boundary,
counted, reported (CRITICAL STATUSTEXT received by a real ground socket, a traceback in the
process log), answered with the controller's documented safe command (received on a real
socket at the simulator's HIL address) and a failsafe: hold, then land after FAULT_HOLD_S.
The autopilot runs in process with its real UDP links; the ODOMETRY frames are real
pymavlink frames. On the old code every injected exception escaped ``control_step`` /
``service_ground`` (the process died airborne), so each test here failed.
"""

from __future__ import annotations

import io
import math
import os
import socket
import time

import pytest

from autopilot.ap_config import AutopilotConfig
from autopilot.app import Autopilot
from autopilot.guidance.navigator import FlightMode
from autopilot.services import supervisor
from tests.integration.harness import free_instances

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

PERIOD_US = 4000
FAULT_HOLD_S = getattr(supervisor, "FAULT_HOLD_S", 2.0)


class Rig:
    """An in-process autopilot (paper h3, no Zenoh) with a fake simulator socket and a GCS socket."""

    def __init__(self) -> None:
        (self.inst,) = free_instances(1)
        self.sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sim.bind(("127.0.0.1", 4560 + self.inst))
        self.sim.settimeout(1.0)
        self.gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs.bind(("127.0.0.1", 14550))
        self.gcs.setblocking(False)
        self.log = io.StringIO()
        self.ap = Autopilot(AutopilotConfig(instance=self.inst, paper="h3", zenoh=False), log=self.log)
        self.sim_codec = mavlink2.MAVLink(None, self.inst + 1, 200)
        self.parser = mavlink2.MAVLink(None, 0, 0)
        self.t_us = 0

    def close(self) -> None:
        self.ap.hil.close()
        self.ap.ground.close()
        self.sim.close()
        self.gcs.close()

    def step(self) -> tuple[float, float, float, float]:
        """One ODOMETRY at the reference's position (a vehicle that tracks perfectly, level)."""
        ap = self.ap
        ref_pos = ap.state.pos_enu_m if ap.state is not None else (3.0, 0.0, 0.0)
        if ap.paper_ref is not None and ap.t_us > 0:
            r = ap.paper_ref.sample(self.t_us / 1e6)
            ref_pos = (r.x_m[0], r.y_m[0], r.z_m[0])
        e, n, u = ref_pos
        raw = self.sim_codec.odometry_encode(self.t_us, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_NED,
                                             n, e, -u, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                             [math.nan] * 21, [math.nan] * 21).pack(self.sim_codec)
        (msg,) = mavlink2.MAVLink(None, 0, 0).parse_buffer(raw)
        ap.control_step(msg)
        self.t_us += PERIOD_US
        while True:  # the sim socket also gets the autopilot's HEARTBEATs
            act = self.parser.parse_buffer(self.sim.recv(512))[0]
            if act.get_type() == "HIL_ACTUATOR_CONTROLS":
                assert act.time_usec == self.t_us - PERIOD_US
                return tuple(act.controls[:4])

    def steps(self, n: int) -> list[tuple[float, ...]]:
        return [self.step() for _ in range(n)]

    def critical_texts(self) -> list[str]:
        self.ap.service_ground(time.monotonic())
        out = []
        time.sleep(0.05)
        while True:
            try:
                data = self.gcs.recv(2048)
            except BlockingIOError:
                return out
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "STATUSTEXT" and m.severity == mavlink2.MAV_SEVERITY_CRITICAL:
                    out.append(m.text)


@pytest.fixture
def rig():
    r = Rig()
    try:
        yield r
    finally:
        r.close()


def _once(real, exc: Exception):
    calls = {"n": 0}

    def wrapper(*a, **k):
        calls["n"] += 1
        if calls["n"] == 1:
            raise exc
        return real(*a, **k)
    return wrapper


def _assert_failsafe(rig: Rig, where: str, u: tuple[float, ...], safe_command: bool = True) -> None:
    ap = rig.ap
    assert all(math.isfinite(v) for v in u)
    if safe_command:  # the step that raised flies the level-hover safe command
        assert u[0] == pytest.approx(3.71, rel=0.02) and abs(u[1]) < 1.0 and abs(u[2]) < 1.0
    texts = rig.critical_texts()
    assert any(f"in {where}" in t and "internal error" in t for t in texts), texts
    assert f"CRITICAL internal error #1 in {where}" in rig.log.getvalue()
    assert "Traceback" in rig.log.getvalue()
    assert ap.sup.navigator.mode == FlightMode.HOLD and ap.armed
    assert ap.sup.status.failsafe == f"internal error in {where}"
    rig.steps(int((FAULT_HOLD_S + 0.2) * 1e6 / PERIOD_US))
    assert ap.sup.navigator.mode == FlightMode.LAND
    assert any("landing" in t for t in rig.critical_texts())


def test_exception_in_control_gives_safe_command_hold_then_land(rig):
    rig.steps(250)  # 1 s of the paper flight
    ap = rig.ap
    ap.controller.update = _once(ap.controller.update, ZeroDivisionError("float division by zero"))
    u = rig.step()
    assert ap.stats.step_errors == 1 and ap.summary()["step_errors"] == 1
    _assert_failsafe(rig, "control", u)


def test_exception_in_navigation_gives_safe_command_hold_then_land(rig):
    rig.steps(250)
    ap = rig.ap
    ap.reference = _once(ap.reference, ValueError("radius must be positive"))
    u = rig.step()
    assert ap.stats.step_errors == 1
    _assert_failsafe(rig, "navigation", u)


def test_navigator_failing_every_step_never_ends_the_loop(rig):
    """The navigator raising on every step (after the failsafe took over): every step still
    answers the safe command, errors are counted, CRITICAL texts are rate-limited."""
    rig.steps(250)
    ap = rig.ap
    ap.reference = _once(ap.reference, ValueError("boom"))
    rig.step()

    def broken(*a, **k):
        raise RuntimeError("navigator broken")
    ap.sup.navigator.update = broken
    us = rig.steps(500)  # 2 s
    assert ap.stats.step_errors == 501
    assert all(u[0] == pytest.approx(3.71, rel=0.02) for u in us)
    texts = rig.critical_texts()
    assert 1 <= len([t for t in texts if "internal error" in t]) <= 4


def test_exception_in_a_ground_service_is_caught_and_fails_safe(rig):
    rig.steps(250)
    ap = rig.ap
    ap.sup.commander.handle = _once(ap.sup.commander.handle, KeyError("boom"))
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        mav = mavlink2.MAVLink(None, 255, 190)
        cmd = mav.command_long_encode(rig.inst + 1, 1, mavlink2.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
        client.sendto(cmd.pack(mav), ("127.0.0.1", 18570 + rig.inst))
        time.sleep(0.05)
        ap.service_ground(time.monotonic())
    finally:
        client.close()
    assert ap.stats.service_errors == 1
    assert ap.paper_ref is None  # the paper flight gave way to the failsafe
    u = rig.step()  # the control step itself is fine: it flies the failsafe's hold
    _assert_failsafe(rig, "service", u, safe_command=False)
