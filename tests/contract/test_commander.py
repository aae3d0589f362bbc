"""Command protocol contract: every path's exact MAV_RESULT, exactly one COMMAND_ACK per command,
a STATUSTEXT for each refusal, and DO_SET_MODE as MAVSDK and MAVProxy send it (design §9).

Incoming commands are built with a GCS-side codec MAVLink(None, 255, 190), put on the wire and
decoded by the vehicle side; replies are decoded again by the GCS side.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.services.commander import (
    ARM_FORCE_MAGIC,
    Arm,
    ChangeSpeed,
    Commander,
    CommanderConfig,
    Disarm,
    GetHomePosition,
    GetMessageInterval,
    Land,
    RequestMessage,
    ReturnToLaunch,
    SetMessageInterval,
    SetMissionCurrent,
    SetMode,
    StartMission,
    Takeoff,
)
from autopilot.services.vehicle_status import FlightMode, SensorHealth, VehicleStatus
from marscoax_base.geo import JEZERO_HOME

NAN = math.nan
ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR


class Wire:
    """GCS codec -> bytes -> vehicle codec, and back for the replies."""

    def __init__(self) -> None:
        self.gcs = mavlink.MAVLink(None, 255, 190)
        self.gcs_rx = mavlink.MAVLink(None, 255, 190)
        self.veh = mavlink.MAVLink(None, 1, 1)
        self.veh_rx = mavlink.MAVLink(None, 1, 1)

    def to_vehicle(self, msg):
        out = self.veh_rx.parse_buffer(msg.pack(self.gcs))
        assert out is not None and len(out) == 1
        return out[0]

    def to_gcs(self, msg):
        out = self.gcs_rx.parse_buffer(msg.pack(self.veh))
        assert out is not None and len(out) == 1
        return out[0]


@pytest.fixture
def wire() -> Wire:
    return Wire()


@pytest.fixture
def cmdr(wire: Wire) -> Commander:
    return Commander(wire.veh, CommanderConfig(default_takeoff_alt_m=2.5, max_alt_m=30.0, max_speed_mps=4.0))


def ready(**kw) -> VehicleStatus:
    """Healthy, home set, disarmed on the ground, a 5-item mission uploaded."""
    base = dict(sensors=SensorHealth.all_healthy(), home=JEZERO_HOME, mission_total=5)
    base.update(kw)
    return VehicleStatus(**base)


def flying(**kw) -> VehicleStatus:
    return ready(armed=True, landed_state=IN_AIR, mode=FlightMode.MISSION, **kw)


def long_cmd(wire: Wire, command: int, *params: float, confirmation: int = 0, ts: int = 1, tc: int = 1):
    p = list(params) + [0.0] * (7 - len(params))
    return wire.to_vehicle(wire.gcs.command_long_encode(ts, tc, command, confirmation, *p))


def run(cmdr: Commander, wire: Wire, msg, status: VehicleStatus, now_s: float = 0.0):
    """Handle and check the invariants every answered command must satisfy."""
    out = cmdr.handle(msg, status, now_s)
    decoded = [wire.to_gcs(m) for m in out.messages]
    acks = [m for m in decoded if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1, [m.get_type() for m in decoded]
    ack = acks[0]
    assert decoded[-1] is ack  # reasons first, then the ack
    assert ack.command == msg.command and ack.result == out.result
    assert (ack.target_system, ack.target_component) == (255, 190)
    texts = [m.text for m in decoded if m.get_type() == "STATUSTEXT"]
    if out.result != mavlink.MAV_RESULT_ACCEPTED:
        assert texts, "every refusal explains itself"
        assert out.action is None
    return out, texts


ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


# ------------------------------------------------------------------ arming
def test_arm_accepted_when_ready(cmdr, wire):
    out, texts = run(cmdr, wire, long_cmd(wire, ARM, 1), ready())
    assert out.result == mavlink.MAV_RESULT_ACCEPTED
    assert out.action == Arm(force=False)
    assert texts == []


@pytest.mark.parametrize("status, result, words", [
    (ready(home=None), mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "home"),
    (ready(sensors=SensorHealth()), mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "sensor"),
    (ready(sensors=SensorHealth(True, True, True, True, False)), mavlink.MAV_RESULT_FAILED, "gps"),
    (ready(failsafe="hil link lost"), mavlink.MAV_RESULT_FAILED, "failsafe"),
    (ready(landed_state=IN_AIR), mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "landed"),
])
def test_arm_refusals(cmdr, wire, status, result, words):
    out, texts = run(cmdr, wire, long_cmd(wire, ARM, 1), status)
    assert out.result == result
    assert any(words in t for t in texts), texts


def test_force_arm_skips_checks_but_warns(cmdr, wire):
    out, texts = run(cmdr, wire, long_cmd(wire, ARM, 1, ARM_FORCE_MAGIC), ready(home=None))
    assert out.result == mavlink.MAV_RESULT_ACCEPTED
    assert out.action == Arm(force=True)
    assert any("forced" in t for t in texts)


def test_arm_bad_param1_denied(cmdr, wire):
    out, _ = run(cmdr, wire, long_cmd(wire, ARM, 2), ready())
    assert out.result == mavlink.MAV_RESULT_DENIED


def test_arm_when_armed_is_accepted_without_action(cmdr, wire):
    out, _ = run(cmdr, wire, long_cmd(wire, ARM, 1), ready(armed=True))
    assert out.result == mavlink.MAV_RESULT_ACCEPTED and out.action is None


def test_disarm_in_flight_refused_unless_forced(cmdr, wire):
    out, texts = run(cmdr, wire, long_cmd(wire, ARM, 0), flying())
    assert out.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    out, _ = run(cmdr, wire, long_cmd(wire, ARM, 0, ARM_FORCE_MAGIC), flying())
    assert out.result == mavlink.MAV_RESULT_ACCEPTED and out.action == Disarm(force=True)
    out, _ = run(cmdr, wire, long_cmd(wire, ARM, 0), ready(armed=True))
    assert out.action == Disarm(force=False)


# ------------------------------------------------------------------ targeting
def test_commands_for_others_are_ignored(cmdr, wire):
    for ts, tc in ((2, 1), (1, 2), (1, 190)):
        out = cmdr.handle(long_cmd(wire, ARM, 1, ts=ts, tc=tc), ready(), 0.0)
        assert out.result is None and out.messages == [] and out.action is None


@pytest.mark.parametrize("ts, tc", [(1, 1), (1, 0), (0, 0), (0, 1)])
def test_broadcast_and_our_component_are_served(cmdr, wire, ts, tc):
    out, _ = run(cmdr, wire, long_cmd(wire, ARM, 1, ts=ts, tc=tc), ready())
    assert out.action == Arm(force=False)


def test_unknown_command_unsupported(cmdr, wire):
    out, texts = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1), ready())
    assert out.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert "519" in texts[0]


# ------------------------------------------------------------------ takeoff / land / rtl
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF


def test_takeoff_as_mavsdk_sends_it(cmdr, wire):
    msg = long_cmd(wire, TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, 2.0)
    out, _ = run(cmdr, wire, msg, ready(armed=True))
    assert out.action == Takeoff(alt_m=2.0)


def test_takeoff_nan_altitude_uses_default(cmdr, wire):
    out, _ = run(cmdr, wire, long_cmd(wire, TAKEOFF, *[NAN] * 7), ready(armed=True))
    assert out.action == Takeoff(alt_m=2.5)


@pytest.mark.parametrize("status, alt, result", [
    (ready(armed=True), 31.0, mavlink.MAV_RESULT_DENIED),
    (ready(armed=True), -1.0, mavlink.MAV_RESULT_DENIED),
    (ready(), 2.0, mavlink.MAV_RESULT_FAILED),
    (flying(), 2.0, mavlink.MAV_RESULT_FAILED),
    (ready(armed=True, failsafe="gcs lost"), 2.0, mavlink.MAV_RESULT_FAILED),
])
def test_takeoff_refusals(cmdr, wire, status, alt, result):
    out, _ = run(cmdr, wire, long_cmd(wire, TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, alt), status)
    assert out.result == result


def test_takeoff_command_int_frames(cmdr, wire):
    rel = wire.to_vehicle(wire.gcs.command_int_encode(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, TAKEOFF,
                                                      0, 0, NAN, NAN, NAN, NAN, 0, 0, 3.0))
    out, _ = run(cmdr, wire, rel, ready(armed=True))
    assert out.action == Takeoff(alt_m=3.0)
    local = wire.to_vehicle(wire.gcs.command_int_encode(1, 1, mavlink.MAV_FRAME_LOCAL_NED, TAKEOFF,
                                                        0, 0, NAN, NAN, NAN, NAN, 0, 0, 3.0))
    out, _ = run(cmdr, wire, local, ready(armed=True))
    assert out.result == mavlink.MAV_RESULT_DENIED


def test_land_and_rtl(cmdr, wire):
    out, _ = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_NAV_LAND, *[NAN] * 7), flying())
    assert out.action == Land()
    out, _ = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_NAV_LAND, *[NAN] * 7), ready(armed=True))
    assert out.result == mavlink.MAV_RESULT_FAILED
    out, _ = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH), flying())
    assert out.action == ReturnToLaunch()
    out, _ = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH), ready())
    assert out.result == mavlink.MAV_RESULT_FAILED


# ------------------------------------------------------------------ missions and modes
START = mavlink.MAV_CMD_MISSION_START


def test_mission_start(cmdr, wire):
    out, _ = run(cmdr, wire, long_cmd(wire, START, 0, 0), ready(armed=True))
    assert out.action == StartMission(first=0, last=None)
    out, _ = run(cmdr, wire, long_cmd(wire, START, 1, 3), ready(armed=True))
    assert out.action == StartMission(first=1, last=3)


@pytest.mark.parametrize("status, first, result", [
    (ready(armed=True, mission_total=0), 0, mavlink.MAV_RESULT_FAILED),
    (ready(), 0, mavlink.MAV_RESULT_FAILED),
    (ready(armed=True), 5, mavlink.MAV_RESULT_DENIED),
])
def test_mission_start_refusals(cmdr, wire, status, first, result):
    out, _ = run(cmdr, wire, long_cmd(wire, START, first, 0), status)
    assert out.result == result


SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


@pytest.mark.parametrize("params, status, expected", [
    ((CUSTOM, 4, 4), ready(armed=True), StartMission(None, None)),  # MAVSDK MissionRaw.start_mission
    ((CUSTOM, 3, 0), ready(armed=True), StartMission(None, None)),  # MAVProxy `mode AUTO`
    ((CUSTOM, 4, 3), flying(), SetMode(FlightMode.HOLD)),           # MAVSDK Action.hold
    ((CUSTOM, 5, 0), flying(), SetMode(FlightMode.HOLD)),           # MAVProxy `mode LOITER`
    ((CUSTOM, 4, 0), flying(), SetMode(FlightMode.HOLD)),           # MAVProxy `mode GUIDED`
    ((CUSTOM, 4, 5), flying(), ReturnToLaunch()),
    ((CUSTOM, 6, 0), flying(), ReturnToLaunch()),                   # MAVProxy `mode RTL`
    ((CUSTOM, 21, 0), flying(), ReturnToLaunch()),                  # MAVProxy `mode SMART_RTL`
    ((CUSTOM | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 4, 5), flying(), ReturnToLaunch()),  # MAVSDK armed
    ((CUSTOM, 4, 6), flying(), Land()),
    ((CUSTOM, 9, 0), flying(), Land()),                             # MAVProxy `mode LAND`
    ((CUSTOM | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 4, 4), ready(armed=True), StartMission(None, None)),
    ((CUSTOM, 4, 2), ready(armed=True), Takeoff(alt_m=2.5)),
])
def test_do_set_mode_mappings(cmdr, wire, params, status, expected):
    out, _ = run(cmdr, wire, long_cmd(wire, SET_MODE, *params), status)
    assert out.result == mavlink.MAV_RESULT_ACCEPTED
    assert out.action == expected


ARMED = CUSTOM | mavlink.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.mark.parametrize("params", [(CUSTOM, 0, 0), (CUSTOM, 1, 0), (CUSTOM, 4, 8), (0, 4, 4),
                                    (mavlink.MAV_MODE_AUTO_ARMED, 0, 0),
                                    (ARMED, 3, 0),   # PX4 POSCTL (MAVSDK ManualControl): not ArduCopter AUTO
                                    (ARMED, 5, 0),   # PX4 ACRO: not ArduCopter LOITER
                                    (ARMED, 1, 0), (ARMED, 2, 0), (ARMED, 7, 0), (ARMED, 4, 1), (ARMED, 4, 0),
                                    (ARMED, 3, 1),   # PX4 POSCTL.ORBIT
                                    (CUSTOM, 7, 0),  # ArduCopter CIRCLE
                                    (CUSTOM, 2.5, 0), (CUSTOM, NAN, 0)])
def test_do_set_mode_unmapped_denied(cmdr, wire, params):
    out, texts = run(cmdr, wire, long_cmd(wire, SET_MODE, *params), flying())
    assert out.result == mavlink.MAV_RESULT_DENIED
    assert "Mode" in texts[0]


def test_do_set_mode_mission_shares_start_checks(cmdr, wire):
    out, _ = run(cmdr, wire, long_cmd(wire, SET_MODE, CUSTOM, 4, 4), ready())
    assert out.result == mavlink.MAV_RESULT_FAILED  # not armed
    out, _ = run(cmdr, wire, long_cmd(wire, SET_MODE, CUSTOM, 3, 0), ready(armed=True, mission_total=0))
    assert out.result == mavlink.MAV_RESULT_FAILED  # no mission


def test_set_mission_current(cmdr, wire):
    cmd = mavlink.MAV_CMD_DO_SET_MISSION_CURRENT
    out, _ = run(cmdr, wire, long_cmd(wire, cmd, 3), flying())
    assert out.action == SetMissionCurrent(3)
    out, _ = run(cmdr, wire, long_cmd(wire, cmd, 5), flying())
    assert out.result == mavlink.MAV_RESULT_DENIED
    out, _ = run(cmdr, wire, long_cmd(wire, cmd, 0), flying(mission_total=0))
    assert out.result == mavlink.MAV_RESULT_FAILED


@pytest.mark.parametrize("params, result, action", [
    ((1, 2.0, -1), mavlink.MAV_RESULT_ACCEPTED, ChangeSpeed(2.0)),
    ((0, 3.5, -1), mavlink.MAV_RESULT_ACCEPTED, ChangeSpeed(3.5)),
    ((1, -2.0, -1), mavlink.MAV_RESULT_ACCEPTED, ChangeSpeed(None)),
    ((1, -1.0, -1), mavlink.MAV_RESULT_ACCEPTED, None),
    ((1, 4.5, -1), mavlink.MAV_RESULT_DENIED, None),
    ((1, NAN, -1), mavlink.MAV_RESULT_DENIED, None),
    ((2, 1.0, -1), mavlink.MAV_RESULT_DENIED, None),
])
def test_change_speed(cmdr, wire, params, result, action):
    out, _ = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_DO_CHANGE_SPEED, *params), flying())
    assert out.result == result and out.action == action


# ------------------------------------------------------------------ information requests
def test_home_requests(cmdr, wire):
    out, _ = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_GET_HOME_POSITION), ready())
    assert out.action == GetHomePosition()
    out, _ = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_GET_HOME_POSITION), ready(home=None))
    assert out.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    req = long_cmd(wire, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    out, _ = run(cmdr, wire, req, ready(home=None))
    assert out.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def test_request_message(cmdr, wire):
    req = long_cmd(wire, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    out, _ = run(cmdr, wire, req, ready())
    assert isinstance(out.action, RequestMessage)
    assert out.action.msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
    assert len(out.action.params) == 6
    out, _ = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_REQUEST_MESSAGE, 9999), ready())
    assert out.result == mavlink.MAV_RESULT_DENIED


def test_autopilot_capabilities_request(cmdr, wire):
    out, _ = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1), ready())
    assert out.action == RequestMessage(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, ())


@pytest.mark.parametrize("interval, result", [(50_000, 0), (0, 0), (-1, 0), (-5, 2), (NAN, 2)])
def test_set_message_interval(cmdr, wire, interval, result):
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    out, _ = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, interval), ready())
    assert out.result == result
    if result == 0:
        assert out.action == SetMessageInterval(att, int(interval))


def test_message_interval_of_unknown_message_denied(cmdr, wire):
    out, _ = run(cmdr, wire, long_cmd(wire, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 1000), ready())
    assert out.result == mavlink.MAV_RESULT_DENIED
    get = long_cmd(wire, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_VFR_HUD)
    out, _ = run(cmdr, wire, get, ready())
    assert out.action == GetMessageInterval(mavlink.MAVLINK_MSG_ID_VFR_HUD)


# ------------------------------------------------------------------ retransmissions
def test_retransmission_is_acked_again_without_second_action(cmdr, wire):
    first, _ = run(cmdr, wire, long_cmd(wire, ARM, 1, confirmation=0), ready(), now_s=10.0)
    assert first.action == Arm(False)
    # The ack was lost; the GCS retries with confirmation 1. The vehicle meanwhile armed.
    again, _ = run(cmdr, wire, long_cmd(wire, ARM, 1, confirmation=1), ready(armed=True), now_s=10.5)
    assert again.duplicate and again.action is None
    assert again.result == first.result


def test_refused_retransmission_keeps_its_result(cmdr, wire):
    first, _ = run(cmdr, wire, long_cmd(wire, START, 0, 0), ready(), now_s=1.0)
    assert first.result == mavlink.MAV_RESULT_FAILED
    again = cmdr.handle(long_cmd(wire, START, 0, 0, confirmation=1), ready(armed=True), 1.2)
    assert again.duplicate and again.result == mavlink.MAV_RESULT_FAILED and again.action is None
    assert [m.get_type() for m in again.messages] == ["COMMAND_ACK"]


def test_not_a_duplicate_when_late_new_or_different(cmdr, wire):
    run(cmdr, wire, long_cmd(wire, START, 0, 0), ready(armed=True), now_s=0.0)
    late, _ = run(cmdr, wire, long_cmd(wire, START, 0, 0, confirmation=1), ready(armed=True), now_s=10.0)
    assert not late.duplicate and late.action == StartMission(0, None)
    fresh, _ = run(cmdr, wire, long_cmd(wire, START, 0, 0, confirmation=0), ready(armed=True), now_s=10.1)
    assert not fresh.duplicate and fresh.action == StartMission(0, None)
    other, _ = run(cmdr, wire, long_cmd(wire, START, 2, 0, confirmation=1), ready(armed=True), now_s=10.2)
    assert not other.duplicate and other.action == StartMission(2, None)


# ------------------------------------------------------------------ the CLIs over real UDP
class FakeVehicle:
    """A UDP endpoint that serves Commander and ParamProtocol like the app would (one thread)."""

    def __init__(self, status: VehicleStatus) -> None:
        import socket
        import threading

        from autopilot.services.params import ParamProtocol
        from autopilot.services.supervisor import vehicle_registry

        self.status = status
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.01)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, 1, 1)
        self.rx = mavlink.MAVLink(None, 1, 1)
        self.commander = Commander(self.mav)
        self.params = ParamProtocol(self.mav, vehicle_registry(), encoder=self.commander.encoder)
        self.actions: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> FakeVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _loop(self) -> None:
        import time

        peer = None
        t0 = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic() - t0
            out = []
            try:
                data, peer = self.sock.recvfrom(65535)
                for msg in self.rx.parse_buffer(data) or []:
                    if msg.get_type() == "HEARTBEAT":
                        out.append(self.commander.encoder.heartbeat(self.status))
                    res = self.commander.handle(msg, self.status, now)
                    out += res.messages
                    if res.action is not None:
                        self.actions.append(res.action)
                        if isinstance(res.action, Arm):
                            self.status.armed = True
                        if isinstance(res.action, Disarm):
                            self.status.armed = False
                    out += self.params.handle(msg, now)
            except OSError:
                pass
            out += self.params.tick(now)
            if peer is not None:
                for m in out:
                    self.sock.sendto(m.pack(self.mav), peer)


def cli(argv: list[str]) -> int:
    from gcs_tools.cli import main

    return main(argv)


def test_cli_arm_start_and_refusal(capsys):
    with FakeVehicle(ready(home=None)) as veh:
        url = f"udpout:127.0.0.1:{veh.port}"
        assert cli(["arm", "--connect", url, "--timeout", "3"]) == 1
        err = capsys.readouterr().err
        assert "MAV_RESULT_TEMPORARILY_REJECTED" in err and "home" in err
        veh.status.home = JEZERO_HOME
        assert cli(["start", "--connect", url]) == 1
        assert "MAV_RESULT_FAILED" in capsys.readouterr().err  # not armed yet
        assert cli(["arm", "--connect", url]) == 0
        assert cli(["start", "--connect", url]) == 0
        assert "mission started" in capsys.readouterr().out
        assert veh.actions == [Arm(False), StartMission(0, None)]
        veh.status.landed_state = IN_AIR
        assert cli(["arm", "--disarm", "--connect", url]) == 1
        assert cli(["arm", "--disarm", "--force", "--connect", url]) == 0
        assert veh.actions[-1] == Disarm(True)


def test_cli_without_heartbeat_names_the_url(capsys):
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # a port that never answers
    url = f"udpout:127.0.0.1:{s.getsockname()[1]}"
    try:
        assert cli(["arm", "--connect", url, "--timeout", "0.5"]) == 1
    finally:
        s.close()
    err = capsys.readouterr().err
    assert url in err and "heartbeat" in err
