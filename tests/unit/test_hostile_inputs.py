"""Issue 13 (vehicle side): well-formed but hostile ground input must not bring the vehicle down.

Every test here names the finding it covers and failed on the code before the fix (said in
each docstring). Messages go through real pymavlink framing (packed by a ground codec,
parsed by the vehicle's), the services are the real pure state machines, and the ground
link of the peer-table test is a real UDP socket.
"""

from __future__ import annotations

import math
import os

import pytest

from autopilot.control.controller import ControllerConfig, FlatnessController
from autopilot.guidance.mission import (
    Cmd,
    Frame,
    MissionLimits,
    MissionResult,
    flight_items,
    item_at_enu,
    validate_item,
)
from autopilot.guidance.navigator import FlightMode, Navigator, NavigatorConfig
from autopilot.io import links
from autopilot.io.links import GroundLink
from autopilot.records import MissionItem, Reference, VehicleState
from autopilot.services import commander as commander_mod
from autopilot.services.commander import Commander
from autopilot.services.mission_protocol import MissionProtocol
from autopilot.services.supervisor import Supervisor
from marscoax_base.geo import JEZERO_HOME

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

SYSID, COMPID = 1, 1
GCS = ("127.0.0.1", 14550)
ACCEPTED, FAILED = mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_FAILED


def _wire(msg, src_sys: int = 255, src_comp: int = 190):
    """``msg`` packed by a ground codec and parsed back as the vehicle receives it."""
    gcs = mavlink2.MAVLink(None, src_sys, src_comp)
    out = mavlink2.MAVLink(None, 0, 0).parse_buffer(msg.pack(gcs))
    assert out is not None and len(out) == 1
    return out[0]


_ENC = mavlink2.MAVLink(None, 255, 190)


def _cmd(command: int, *p: float, confirmation: int = 0, src=(255, 190)):
    p7 = (list(p) + [0.0] * 7)[:7]
    return _wire(_ENC.command_long_encode(SYSID, COMPID, command, confirmation, *p7), *src)


# ------------------------------------------------------------------ finding 1: peer table
def test_peer_table_bounded_keeps_targets_trusted_and_established_peers():
    """Finding 1: a flood of fresh source addresses is held to a fixed table; the configured
    targets, a signed (trusted) peer and a ground station that has sent twice keep getting
    telemetry, and the fan-out tuple is cached (the same object until membership changes).
    Old code: every address became a peer (10,000 destinations, a quadratic rebuild per
    broadcast) and ``heard`` had no trust/time arguments."""
    targets = [("127.0.0.1", 14550), ("127.0.0.1", 14541)]
    link = GroundLink(("127.0.0.1", 0), targets, SYSID, COMPID)
    try:
        now = 100.0
        link.heard(("127.0.0.1", 14550), False, now)          # a target never takes a slot
        link.heard(("10.0.0.1", 5000), True, now)             # signed peer
        gcs = ("10.0.0.2", 6000)
        link.heard(gcs, False, now)
        link.heard(gcs, False, now + 0.1)                     # established
        for i in range(10_000):                               # 10,000 fresh one-frame senders
            link.heard((f"10.1.{i // 250}.{i % 250}", 40000 + i % 20000), False, now + 0.2)
        dest = link.destinations(now + 0.3)
        table = link.peers
        assert len(table) <= table.capacity + table.trusted_capacity
        assert len(dest) <= len(targets) + table.capacity + table.trusted_capacity
        assert dest[:2] == tuple(targets)
        assert ("10.0.0.1", 5000) in dest and gcs in dest
        assert table.evicted >= 10_000 - table.capacity
        assert link.destinations(now + 0.4) is dest           # cached: O(1) per broadcast
        # expiry frees the slots; the trusted peer is never evicted, only expires
        late = now + table.expiry_s + 2.0
        assert link.destinations(late) == tuple(targets)
    finally:
        link.close()


def test_peer_table_full_of_established_refuses_newcomers_and_never_evicts_trusted():
    """Finding 1: when every shared slot holds a peer that sent twice, newcomers are refused
    (counted) instead of displacing a working ground station; trusted peers have their own
    slots. Old code: no table (fails at import of PeerTable)."""
    table = links.PeerTable(capacity=4, trusted_capacity=2, expiry_s=10.0)
    for i in range(4):
        table.heard(("10.0.0.9", i), 0.0)
        table.heard(("10.0.0.9", i), 0.1)
    for i in range(100):
        table.heard(("10.9.9.9", i), 0.2)
    for i in range(2):
        table.heard(("10.0.0.7", i), 0.3, trusted=True)
    table.heard(("10.0.0.7", 99), 0.4, trusted=True)        # trusted slots full: not added
    peers = table.peers(0.5)
    assert set(peers) == {("10.0.0.9", i) for i in range(4)} | {("10.0.0.7", 0), ("10.0.0.7", 1)}
    assert table.refused == 101 and table.evicted == 0


def test_a_ground_station_pushed_out_by_a_flood_is_established_by_its_second_frame():
    """Finding 1: 500 fresh addresses a second churn the probationary slots faster than a
    ground station's 1 Hz heartbeat; the table remembers evicted addresses, so the station's
    second heartbeat establishes it and it then stays. Old code: no table."""
    table = links.PeerTable(capacity=16, expiry_s=10.0)
    gcs = ("10.0.0.2", 6000)
    flood = iter((f"10.9.{i // 250}.{i % 250}", i) for i in range(100_000))
    for second in range(5):
        table.heard(gcs, float(second))
        for k in range(500):
            table.heard(next(flood), second + k / 500.0)
        if second >= 1:
            assert gcs in table.peers(second + 0.999), second
    assert table.counts()["established"] == 1


# ------------------------------------------------------------------ finding 5: bounded caches
def test_commander_recent_commands_bounded_in_size_and_age():
    """Finding 5: 20,000 COMMAND_LONGs from distinct (sysid, compid, command) keep at most
    RECENT_MAX entries, none older than the duplicate window, and retransmission detection
    still answers a repeat of the newest. Old code: the dict kept all 20,000 for ever."""
    c = Commander(mavlink2.MAVLink(None, SYSID, COMPID))
    from autopilot.services.vehicle_status import VehicleStatus

    st = VehicleStatus()
    for i in range(20_000):
        msg = _cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 1e9 + i % 7, confirmation=1,
                   src=(1 + i % 250, 1 + (i // 250) % 250))
        c.handle(msg, st, now_s=i * 1e-4)
        assert len(c._recent) <= getattr(commander_mod, "RECENT_MAX", 64)
    last = _cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 1e9 + 19_999 % 7, confirmation=2,
                src=(1 + 19_999 % 250, 1 + (19_999 // 250) % 250))
    assert c.handle(last, st, now_s=2.0).duplicate
    c.handle(_cmd(mavlink2.MAV_CMD_REQUEST_MESSAGE, 1.0, confirmation=1), st, now_s=100.0)
    assert len(c._recent) == 1  # everything older than the 3 s window is gone


# ------------------------------------------------------------------ finding 2: loiter radius
@pytest.mark.parametrize("radius_m", [1e-17, 0.04, -0.3])
def test_tiny_loiter_radius_is_refused_with_invalid_param3(radius_m):
    """Finding 2: a NAV_LOITER_TURNS radius 0 < |p3| < MIN_LOITER_RADIUS_M is refused with
    MAV_MISSION_INVALID_PARAM3. Old code: accepted (and the navigator later raised)."""
    item = item_at_enu(1, Cmd.NAV_LOITER_TURNS, (0.0, 0.0, 2.0), JEZERO_HOME, (1.0, 0.0, radius_m, 0.0))
    res = validate_item(item, MissionLimits(), JEZERO_HOME)
    assert res.result == MissionResult.INVALID_PARAM3 and "below" in res.reason


def test_navigator_clamps_a_degenerate_spiral_instead_of_raising():
    """Finding 2: the navigator flies a spiral whose radius slipped past validation (1e-17 m,
    and 0.04 m entered from its centre) on its minimum circle. Old code: ValueError 'radius
    must be positive' from _spiral_legs."""
    for radius_m, start in ((1e-17, (3.0, 0.0, 2.0)), (0.04, (0.0, 0.0, 2.0)), (0.04, (0.03, 0.0, 2.0))):
        nav = Navigator(NavigatorConfig(), JEZERO_HOME)
        item = item_at_enu(0, Cmd.NAV_LOITER_TURNS, (0.0, 0.0, 2.0), JEZERO_HOME, (1.0, 0.0, radius_m, 0.0))
        nav.start_mission([item], 0.0, start)
        pos = start
        for k in range(1, 4000):
            ref = nav.update(k * 0.02, pos, (0.0, 0.0, 0.0))
            assert all(math.isfinite(v) for v in ref.x_m + ref.y_m + ref.z_m)
            pos = (ref.x_m[0], ref.y_m[0], ref.z_m[0])
        assert nav.mode == FlightMode.HOLD  # the spiral was flown to its end


# ------------------------------------------------------------------ finding 3: thrust floor
def test_u1_min_zero_with_aggressive_altitude_gain_gives_a_finite_command():
    """Finding 3: U1_MIN = 0 with ALT_KSZ = 100 (both in range) clipped the thrust to exactly 0
    and ``a'' = v / T`` raised ZeroDivisionError (old code). The controller clamps the thrust
    floor to U1_FLOOR_MPS2 > 0, so the command is finite."""
    from autopilot.control import controller

    floor = getattr(controller, "U1_FLOOR_MPS2", 0.01)
    for changes in ({"k_sz": 100.0}, {"c_z1": 100.0, "k_z_gain": 100.0}):
        ctrl = FlatnessController(ControllerConfig(u1_min_mps2=0.0, **changes))
        state = VehicleState(0.0, (0.5, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        ctrl.reset(state)
        ref = Reference(0.0, (0.0, 0.0, 0.0, 0.0, 0.0), (0.0,) * 5, (0.0, -1.0, 0.0))
        u = ctrl.update(state, ref, 0.004)
        assert all(math.isfinite(v) for v in u)
        assert u[0] >= floor * 0.999


# ------------------------------------------------------------------ finding 8: home line
def test_first_frame0_waypoint_round_trips_without_becoming_the_home_line():
    """Finding 8: a first NAV_WAYPOINT in frame 0 with current = 0 downloads with current = 0
    (it is the current item, but current = 1 would make it a home line on re-upload), so a
    download/upload round trip keeps every item. Old code: it came back with current = 1 and
    the re-upload flew one item fewer."""
    first = item_at_enu(0, Cmd.NAV_WAYPOINT, (1.0, 0.0, 2.0), JEZERO_HOME, frame=Frame.GLOBAL)
    second = item_at_enu(1, Cmd.NAV_WAYPOINT, (2.0, 0.0, 2.0), JEZERO_HOME)
    proto = MissionProtocol(SYSID, COMPID, MissionLimits(), lambda: JEZERO_HOME)
    gcs = mavlink2.MAVLink(None, 255, 190)

    def upload(items: list[MissionItem]) -> None:
        out = proto.handle(_wire(gcs.mission_count_encode(SYSID, COMPID, len(items), 0)), 0.0, GCS)
        for it in items:
            msg = gcs.mission_item_int_encode(SYSID, COMPID, it.seq, it.frame, it.command, it.current,
                                              it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                                              it.x, it.y, it.z, 0)
            out = proto.handle(_wire(msg), 0.0, GCS)
        assert out[0].get_type() == "MISSION_ACK" and out[0].type == 0

    upload([first, second])
    assert len(flight_items(proto.items)) == 2 and proto.current_seq == 0
    back = []
    for seq in range(2):
        (m,) = proto.handle(_wire(gcs.mission_request_int_encode(SYSID, COMPID, seq, 0)), 0.0, GCS)
        back.append(MissionItem(seq=m.seq, frame=m.frame, command=m.command, param1=m.param1,
                                param2=m.param2, param3=m.param3, param4=m.param4, x=m.x, y=m.y,
                                z=m.z, current=m.current, autocontinue=m.autocontinue))
    assert back[0].current == 0
    upload(back)
    assert len(flight_items(proto.items)) == 2


# ------------------------------------------------------------------ findings 4 and 7: supervisor
class Vehicle:
    """A Supervisor fed with a vehicle that follows its reference exactly (sim time)."""

    def __init__(self) -> None:
        self.sup = Supervisor(SYSID, COMPID, ControllerConfig.preset("paper"), "paper",
                              on_controller_config=lambda c: None, say=lambda text, sev=0: None)
        self.t_s = 0.0
        self.pos = (0.0, 0.0, 0.0)
        self.gcs = mavlink2.MAVLink(None, 255, 190)
        self.sent: list = []
        self.step(0.1)
        self.sup.on_hil_sensor(0.0, gps=True)
        self.sup.on_hil_sensor(0.0, gps=False)
        self.sup.tick(0.0, hil_alive=True)

    def step(self, duration_s: float, dt_s: float = 0.02) -> None:
        for _ in range(int(round(duration_s / dt_s))):
            self.t_s += dt_s
            phase = self.sup.step(VehicleState(self.t_s, self.pos, (0.0, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3), 3.71)
            if phase.reference is not None:
                r = phase.reference
                self.pos = (r.x_m[0], r.y_m[0], r.z_m[0])
            self.sent += [m for m, _ in self.sup.drain()]

    def send(self, msg) -> list:
        self.sup.handle_ground(_wire(msg), 0.0, GCS)
        out = [m for m, _ in self.sup.drain()]
        self.sent += out
        return out

    def command(self, command: int, *p: float) -> int:
        out = self.send(self.gcs.command_long_encode(SYSID, COMPID, command, 0, *((list(p) + [0.0] * 7)[:7])))
        acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
        return acks[-1].result

    def upload(self, items: list[MissionItem]) -> int:
        out = self.send(self.gcs.mission_count_encode(SYSID, COMPID, len(items), 0))
        for it in items:
            out = self.send(self.gcs.mission_item_int_encode(
                SYSID, COMPID, it.seq, it.frame, it.command, 0, 1, it.param1, it.param2, it.param3,
                it.param4, it.x, it.y, it.z, 0))
        return next(m.type for m in out if m.get_type() == "MISSION_ACK")

    def mission_current(self):
        return [m for m in self.sent if m.get_type() == "MISSION_CURRENT"][-1]


def _mission(points: list[tuple[float, float, float]]) -> list[MissionItem]:
    items = [MissionItem(seq=0, frame=Frame.GLOBAL_RELATIVE_ALT, command=Cmd.NAV_TAKEOFF, z=2.0)]
    items += [item_at_enu(i + 1, Cmd.NAV_WAYPOINT, p, JEZERO_HOME, (0.0, 0.0, 0.0, math.nan))
              for i, p in enumerate(points)]
    return items


def test_limits_are_checked_again_at_arming_and_mission_start():
    """Finding 7: lowering MIS_MAX_ALT below a stored mission's altitude makes arming and
    mission start fail (FAILED with the reason); raising it again clears the refusal. Old
    code: both ACCEPTED and the mission flew at 4 m with the limit at 2 m."""
    v = Vehicle()
    assert v.upload(_mission([(0.0, 1.0, 4.0)])) == 0
    v.send(v.gcs.param_set_encode(SYSID, COMPID, b"RTL_ALT", 2.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    v.send(v.gcs.param_set_encode(SYSID, COMPID, b"MIS_MAX_ALT", 2.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert v.sup.registry.get("MIS_MAX_ALT") == 2.0
    assert v.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == FAILED
    texts = [m.text for m in v.sent if m.get_type() == "STATUSTEXT"]
    assert any("mission" in t and "altitude" in t for t in texts), texts
    assert v.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == ACCEPTED  # forced
    assert v.command(mavlink2.MAV_CMD_MISSION_START, 0, 0) == FAILED
    assert v.sup.navigator.mode == FlightMode.IDLE
    v.send(v.gcs.param_set_encode(SYSID, COMPID, b"MIS_MAX_ALT", 5.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert v.command(mavlink2.MAV_CMD_MISSION_START, 0, 0) == ACCEPTED


def test_mission_uploaded_in_flight_is_flown_and_clear_in_flight_is_refused():
    """Finding 4: a new mission uploaded while one is flown replaces it at once (from its first
    item) and MISSION_CURRENT always names the item the navigator flies, out of the new
    total; MISSION_CLEAR_ALL while a mission is flown is refused (MAV_MISSION_ERROR, the
    mission is kept) and accepted once the vehicle holds. Old code: the new mission was
    ACKed but the old one kept flying (MISSION_CURRENT 11-15 of 8) and a clear was ACKed
    while the cleared items were still flown."""
    v = Vehicle()
    old = _mission([(float(i), 0.0, 2.0) for i in range(1, 16)])          # 16 items
    assert v.upload(old) == 0
    assert v.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert v.command(mavlink2.MAV_CMD_MISSION_START, 0, 0) == ACCEPTED
    v.step(25.0)
    assert v.sup.navigator.mode == FlightMode.MISSION and (v.sup.navigator.current_seq or 0) >= 3
    new = _mission([(-1.0, float(i), 2.5) for i in range(1, 8)])          # 8 items, elsewhere
    assert v.upload(new) == 0
    v.step(0.1)
    for _ in range(40):
        nav_seq = v.sup.navigator.current_seq
        mc = v.mission_current()
        assert mc.total == 8 and mc.seq == nav_seq, (mc, nav_seq)
        v.step(1.0)
        if v.sup.navigator.mode != FlightMode.MISSION:
            break
    assert v.pos[0] == pytest.approx(-1.0, abs=0.35)   # flew the new mission's points
    assert v.sup.navigator.mode == FlightMode.HOLD  # finished: an upload now is only stored
    # a clear while flying a mission is refused and changes nothing
    assert v.upload(_mission([(0.0, 1.0, 2.0), (0.0, 2.0, 2.0), (0.0, 3.0, 2.0)] * 4)) == 0
    assert v.sup.navigator.mode == FlightMode.HOLD
    assert v.command(mavlink2.MAV_CMD_MISSION_START, 0, 0) == ACCEPTED
    v.step(3.0)
    assert v.sup.navigator.mode == FlightMode.MISSION
    out = v.send(v.gcs.mission_clear_all_encode(SYSID, COMPID, 0))
    ack = next(m for m in out if m.get_type() == "MISSION_ACK")
    assert ack.type == MissionResult.ERROR and len(v.sup.mission.items) == 13
    out = v.send(v.gcs.mission_count_encode(SYSID, COMPID, 0, 0))  # the other way to clear
    assert next(m for m in out if m.get_type() == "MISSION_ACK").type == MissionResult.ERROR
    # hold: nothing is flown, so the clear is accepted and MISSION_CURRENT shows no mission
    assert v.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 4, 3) == ACCEPTED
    v.step(0.5)
    out = v.send(v.gcs.mission_clear_all_encode(SYSID, COMPID, 0))
    assert next(m for m in out if m.get_type() == "MISSION_ACK").type == 0
    assert v.mission_current().total == 65535 and v.sup.navigator.mode == FlightMode.HOLD


def test_unsigned_stranger_heartbeat_does_not_hold_off_the_ground_link_failsafe():
    """Finding 1 (signing on, what an unsigned stranger may still cause): its HEARTBEAT is in
    the unsigned read-only set, so it is decoded and its sender gets answers to reads and a
    bounded share of telemetry, but it does not count as the ground station's heartbeat:
    the ground-link failsafe still fires when the signed GCS goes silent. Old code:
    ``handle_ground`` had no notion of trust (TypeError here), and any unsigned heartbeat
    kept the failsafe away."""
    v = Vehicle()
    v.send(v.gcs.param_set_encode(SYSID, COMPID, b"FS_GCS_TIMEOUT", 1.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert v.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
    assert v.command(mavlink2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == ACCEPTED
    v.step(2.0)
    hb = v.gcs.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    v.sup.handle_ground(_wire(hb), 10.0, GCS, trusted=True)        # the signed GCS, then silence
    for k in range(1, 31):                                         # a stranger, unsigned, 10 Hz
        now = 10.0 + 0.1 * k
        v.sup.handle_ground(_wire(hb), now, ("10.6.6.6", 666), trusted=False)
        v.sup.tick(now, hil_alive=True)
    assert v.sup.status.failsafe == "ground link lost"
    assert v.sup.ignored_unsigned_heartbeats == 30
