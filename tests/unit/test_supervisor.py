"""The supervisor, pure and without processes: arming checks, mode changes, parameter changes
reaching their consumers, and failsafe transitions. A ground station talks to it in real
pymavlink frames; the vehicle tracks the reference perfectly (the controller is not under test).
"""

from __future__ import annotations

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.control.controller import ControllerConfig
from autopilot.param_registry import INT32, ParamRegistry, ParamSpec, field_value
from autopilot.records import VehicleState
from autopilot.services.supervisor import BINDINGS, VEHICLE_PARAMS, Supervisor
from autopilot.services.vehicle_status import FlightMode
from marscoax_base.geo import JEZERO_HOME, enu_to_geo, to_e7

DT = 0.004
ATT = mavlink.MAVLINK_MSG_ID_ATTITUDE
R = mavlink


def bytewise(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", v))[0]


class Vehicle:
    """A supervisor, a ground station's codec, and a vehicle that flies the reference exactly."""

    def __init__(self, **param_values: float) -> None:
        self.configs: list[ControllerConfig] = []
        self.said: list[str] = []
        self.sup = Supervisor(1, 1, ControllerConfig(), "paper", self.configs.append,
                              lambda text, _sev: self.said.append(text), param_values=param_values)
        self.gcs = mavlink.MAVLink(None, 255, 190)
        self.to_veh = mavlink.MAVLink(None, 1, 1)
        self.to_gcs = mavlink.MAVLink(None, 255, 190)
        self.t = 0.0      # sim time
        self.now = 0.0    # wall time (same pace here)
        self.pos = (0.0, 0.0, 0.0)
        self.vel = (0.0, 0.0, 0.0)
        self.phases: list[tuple[float, bool, tuple[float, ...] | None]] = []

    def send(self, msg) -> list:
        (m,) = self.to_veh.parse_buffer(msg.pack(self.gcs))
        self.sup.handle_ground(m, self.now, "gcs")
        return self.drain()

    def drain(self) -> list:
        out = []
        for m, _dest in self.sup.drain():
            out += self.to_gcs.parse_buffer(m.pack(self.sup.mav)) or []
        return out

    def command(self, cmd: int, *p: float):
        p7 = list(p) + [0.0] * (7 - len(p))
        out = self.send(self.gcs.command_long_encode(1, 1, cmd, 0, *p7))
        (ack,) = [m for m in out if m.get_type() == "COMMAND_ACK"]
        return ack.result, [m.text for m in out if m.get_type() == "STATUSTEXT"]

    def param_set(self, name: str, value: float, ptype: int = mavlink.MAV_PARAM_TYPE_REAL32) -> list:
        return self.send(self.gcs.param_set_encode(1, 1, name.encode(), value, ptype))

    def sensors(self, gps: bool = True) -> None:
        self.sup.on_hil_sensor(self.now, gps=False)
        if gps:
            self.sup.on_hil_sensor(self.now, gps=True)

    def run(self, seconds: float, hil: bool = True, gcs_heartbeat: bool = True) -> None:
        """Control steps at 250 Hz and the wall-clock services every step."""
        for _ in range(int(round(seconds / DT))):
            self.t += DT
            self.now += DT
            if hil:
                self.sensors()
            if gcs_heartbeat and int(self.now / DT) % 250 == 0:
                self.send(self.gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            st = VehicleState(self.t, self.pos, self.vel, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            phase = self.sup.step(st, 3.71)
            ref = phase.reference
            if phase.flying and ref is not None:
                self.pos = (ref.x_m[0], ref.y_m[0], ref.z_m[0])
                self.vel = (ref.x_m[1], ref.y_m[1], ref.z_m[1])
                self.phases.append((self.t, True, (ref.x_m[1], ref.y_m[1], ref.z_m[1])))
            else:
                self.vel = (0.0, 0.0, 0.0)
                self.phases.append((self.t, False, None))
            self.sup.tick(self.now, hil)
            self.drain()

    def ready(self) -> Vehicle:
        self.sensors()
        self.sup.tick(self.now, True)
        self.run(0.1)
        return self

    def upload(self, points_enu: list[tuple[int, tuple[float, float, float]]]) -> None:
        """A mission of (command, (east, north, up)) items, MISSION_ITEM_INT, relative altitude."""
        out = self.send(self.gcs.mission_count_encode(1, 1, len(points_enu), 0))
        while True:
            req = [m for m in out if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK")]
            assert req, [m.get_type() for m in out]
            if req[-1].get_type() == "MISSION_ACK":
                assert req[-1].type == mavlink.MAV_MISSION_ACCEPTED
                return
            seq = req[-1].seq
            command, (e, n, u) = points_enu[seq]
            g = enu_to_geo((e, n, 0.0), JEZERO_HOME)
            out = self.send(self.gcs.mission_item_int_encode(
                1, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1, 0.0, 0.0, 0.0,
                math.nan, to_e7(g.lat_deg), to_e7(g.lon_deg), u, 0))

    def speeds_h(self, since_t: float) -> list[float]:
        return [math.hypot(v[0], v[1]) for t, fly, v in self.phases if fly and v is not None and t > since_t]


# ------------------------------------------------------------------ arming checks
def test_arming_waits_for_sensors_and_gps_and_refuses_under_failsafe():
    v = Vehicle()
    res, text = v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert res == R.MAV_RESULT_TEMPORARILY_REJECTED and "waiting for sensor data" in text[0]
    v.sensors(gps=False)
    v.sup.tick(v.now, True)
    res, text = v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert res == R.MAV_RESULT_FAILED and "gps" in text[0]  # no fix yet, hence no home either
    assert v.sup.status.home is None
    v.sensors(gps=True)
    assert v.sup.status.home == JEZERO_HOME
    v.sup.tick(v.now, False)  # simulator link down after data was seen: failsafe
    assert v.sup.status.failsafe == "simulator link lost"
    res, text = v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert res == R.MAV_RESULT_FAILED and "failsafe" in text[0]
    v.sup.tick(v.now, True)
    assert v.sup.status.failsafe is None
    assert v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == R.MAV_RESULT_ACCEPTED
    assert v.sup.status.armed and "armed" in v.said


# ------------------------------------------------------------------ mode changes
def test_takeoff_hold_land_and_landed_disarm():
    v = Vehicle().ready()
    assert v.command(R.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 2.0)[0] == R.MAV_RESULT_FAILED  # not armed
    v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert v.command(R.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 2.0)[0] == R.MAV_RESULT_ACCEPTED
    v.run(0.1)
    assert v.sup.status.mode is FlightMode.TAKEOFF
    v.run(8.0)
    assert v.pos[2] == pytest.approx(2.0, abs=1e-6)
    assert v.command(R.MAV_CMD_DO_SET_MODE, 1, 5)[0] == R.MAV_RESULT_ACCEPTED  # ArduCopter LOITER -> hold
    v.run(0.1)
    assert v.sup.status.mode is FlightMode.HOLD
    assert v.command(R.MAV_CMD_NAV_LAND)[0] == R.MAV_RESULT_ACCEPTED
    v.run(0.1)
    assert v.sup.status.mode is FlightMode.LAND
    t_land = v.t
    while v.sup.touchdowns == 0 and v.t - t_land < 20.0:
        v.run(0.1)
    t_down = v.t
    assert v.sup.touchdowns == 1 and v.sup.status.armed  # LND_DISARM_S = 2 s: still armed, idle
    assert not v.phases[-1][1]  # zero thrust on the ground
    v.run(1.5)
    assert v.sup.status.armed
    v.run(0.7)
    assert not v.sup.status.armed and any(t.startswith("landed at") for t in v.said)
    assert v.t - t_down == pytest.approx(2.2)


def test_rtl_climbs_to_rtl_alt_and_lands_home():
    v = Vehicle().ready()
    v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    v.command(R.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 1.0)
    v.run(6.0)
    v.param_set("RTL_ALT", 3.0)
    assert v.command(R.MAV_CMD_NAV_RETURN_TO_LAUNCH)[0] == R.MAV_RESULT_ACCEPTED
    top = 0.0
    for _ in range(300):
        v.run(0.1)
        top = max(top, v.pos[2])
        if not v.sup.status.armed:
            break
    assert top == pytest.approx(3.0, abs=1e-3)
    assert not v.sup.status.armed and v.sup.touchdowns == 1


# ------------------------------------------------------------------ parameter changes
def _other_value(spec: ParamSpec, current: float) -> float:
    if spec.ptype == INT32:
        return current + 1 if current + 1 <= spec.max else current - 1
    return min(0.5 * (current + spec.max), current + 1.0) if current < spec.max else 0.5 * (current + spec.min)


def _live_config(v: Vehicle, config: str):
    sup = v.sup
    return {"ControllerConfig": lambda: v.configs[-1], "SupervisorConfig": lambda: sup.config,
            "CommanderConfig": lambda: sup.commander.config, "MissionLimits": lambda: sup.mission.limits,
            "NavigatorConfig": lambda: sup.navigator.config, "TelemetryConfig": None,
            "OffboardConfig": lambda: sup.offboard_config}[config]


@pytest.mark.parametrize("spec", [s for s in VEHICLE_PARAMS if not s.read_only and s.loads is None],
                         ids=lambda s: s.name)
def test_every_parameter_reaches_its_consumer(spec):
    """A PARAM_SET of each parameter changes the live config of every consumer bound to it.
    (Old code: NavigatorConfig got MIS_* only when a navigator was rebuilt, SupervisorConfig did
    not exist: LND_DISARM_S, FS_HIL_TIMEOUT were read by nothing.)"""
    v = Vehicle()
    value = _other_value(spec, v.sup.registry.get(spec.name))
    raw = bytewise(int(value)) if spec.ptype == INT32 else value
    out = v.param_set(spec.name, raw, spec.ptype)
    assert [m.get_type() for m in out] == ["PARAM_VALUE"], [getattr(m, "text", "") for m in out]
    got = v.sup.registry.get(spec.name)
    bound = [(b, path) for b in BINDINGS for name, path in b.fields if name == spec.name]
    assert bound, f"{spec.name} drives no config"
    for b, path in bound:
        live = _live_config(v, b.config)
        if live is None:  # TelemetryConfig: the scheduler's defaults are what it drives
            intervals = v.sup.scheduler.defaults_s
            assert 1.0 / got in intervals.values() or (got == 0 and 0.0 in intervals.values())
            continue
        actual = field_value(live(), path)
        expected = spec.choices[int(got)] if spec.choices else got
        assert actual == (expected if spec.choices else pytest.approx(expected, rel=1e-6)), f"{b.config}.{path}"


def test_preset_reaches_the_controller():
    v = Vehicle()
    v.param_set("CTRL_PRESET", bytewise(2), INT32)
    tuned = ControllerConfig.preset("tuned")
    assert v.configs[-1].pos_l_lin == pytest.approx(tuned.pos_l_lin)


def test_no_declared_parameter_is_dead():
    """Every declared parameter has a subscriber; a parameter nobody reads is reported."""
    v = Vehicle()
    assert v.sup.registry.unconsumed() == []
    dead = ParamSpec("NOBODY_READS", 1.0, 0.0, 2.0, "-", "declared and forgotten")
    reg = ParamRegistry((*VEHICLE_PARAMS, dead))
    reg.subscribe([s.name for s in VEHICLE_PARAMS], lambda _: None)
    assert reg.unconsumed() == ["NOBODY_READS"]


def test_mis_speed_mid_mission_changes_the_cruise_speed():
    """PARAM_SET MIS_SPEED 2 while a 30 m leg is flown at 1 m/s: the leg is re-timed from the
    reference's state and cruises at 2 m/s without a stop or a velocity step (old code: the
    change applied only to the next navigator, built at disarm, so the leg stayed at 1 m/s)."""
    v = Vehicle().ready()
    v.upload([(R.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 2.0)), (R.MAV_CMD_NAV_WAYPOINT, (30.0, 0.0, 2.0)),
              (R.MAV_CMD_NAV_LAND, (30.0, 0.0, 0.0))])
    v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert v.command(R.MAV_CMD_MISSION_START)[0] == R.MAV_RESULT_ACCEPTED
    while v.pos[0] < 5.0:
        v.run(0.1)
    t_set = v.t
    assert max(v.speeds_h(0.0)) == pytest.approx(1.0, abs=1e-6)
    x_set = v.pos[0]
    out = v.param_set("MIS_SPEED", 2.0)
    assert [m.param_id for m in out] == ["MIS_SPEED"]
    while v.pos[0] < 29.0:
        v.run(0.1)
    after = v.speeds_h(t_set)
    assert max(after) == pytest.approx(2.0, abs=1e-6)
    assert min(after[: int(1.0 / DT)]) > 0.9  # no stop while speeding up
    vx = [p[2][0] for p in v.phases if p[1] and p[0] > t_set - 0.1]
    assert max(abs(b - a) for a, b in zip(vx[:-1], vx[1:], strict=True)) < 1.5 * DT  # |a| <= 1 m/s^2: no step
    assert v.sup.navigator.cruise_speed_mps == 2.0 and x_set < 6.0
    for _ in range(400):
        if not v.sup.status.armed:
            break
        v.run(0.1)
    assert v.sup.touchdowns == 1 and v.pos[0] == pytest.approx(30.0, abs=0.01)  # degE7 quantisation


def test_tel_change_keeps_the_ground_stations_message_interval():
    """SET_MESSAGE_INTERVAL ATTITUDE 50 Hz, then PARAM_SET TEL_ATT_HZ 2: ATTITUDE stays at
    50 Hz, GLOBAL_POSITION_INT follows TEL_POS_HZ (old code rebuilt the scheduler on any TEL_*
    change and lost the 50 Hz)."""
    v = Vehicle().ready()
    v.command(R.MAV_CMD_SET_MESSAGE_INTERVAL, ATT, 20_000)
    v.param_set("TEL_ATT_HZ", 2.0)
    v.param_set("TEL_POS_HZ", 1.0)
    assert v.sup.scheduler.interval_us(ATT) == 20_000
    assert v.sup.scheduler.interval_us(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == 1_000_000
    v.command(R.MAV_CMD_SET_MESSAGE_INTERVAL, ATT, 0)
    assert v.sup.scheduler.interval_us(ATT) == 500_000


def test_control_rate_is_measured_and_read_only():
    v = Vehicle()
    assert v.sup.config.control_period_s == pytest.approx(0.004)
    v.sup.note_control_period(0.001)
    (m,) = v.drain()
    assert (m.param_id, struct.unpack("<i", struct.pack("<f", m.param_value))[0]) == ("CTRL_RATE_HZ", 1000)
    assert v.sup.config.control_period_s == pytest.approx(0.001)
    out = v.param_set("CTRL_RATE_HZ", bytewise(250), INT32)
    assert [m.get_type() for m in out] == ["STATUSTEXT", "PARAM_ERROR", "PARAM_VALUE"]
    assert v.sup.registry.get("CTRL_RATE_HZ") == 1000


def test_land_disarm_zero_stays_armed():
    v = Vehicle(LND_DISARM_S=0.0).ready()
    v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    v.command(R.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 1.0)
    v.run(5.0)
    v.command(R.MAV_CMD_NAV_LAND)
    v.run(10.0)
    assert v.sup.touchdowns == 1 and v.sup.status.armed and any("staying armed" in t for t in v.said)
    v.param_set("LND_DISARM_S", 0.5)  # counted from the touchdown, which is long past
    v.run(0.01)
    assert not v.sup.status.armed


# ------------------------------------------------------------------ failsafes
def test_hil_silence_uses_fs_hil_timeout():
    v = Vehicle(FS_HIL_TIMEOUT=0.3)
    assert v.sup.hil_link_alive(10.0, 9.75) and not v.sup.hil_link_alive(10.0, 9.65)
    assert not v.sup.hil_link_alive(10.0, -1.0)
    v.param_set("FS_HIL_TIMEOUT", 2.0)
    assert v.sup.hil_link_alive(10.0, 8.5)
    with pytest.raises(ValueError, match="FS_HIL_TIMEOUT"):
        Vehicle(FS_HIL_TIMEOUT=0.0)


def test_ground_link_loss_holds_then_returns_and_regains():
    v = Vehicle(FS_GCS_TIMEOUT=1.0).ready()
    v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    v.command(R.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 1.0)
    v.run(4.0)
    v.run(1.2, gcs_heartbeat=False)
    assert v.sup.status.failsafe == "ground link lost" and v.sup.status.mode is FlightMode.HOLD
    v.run(1.0, gcs_heartbeat=False)
    assert v.sup.status.mode is FlightMode.RTL
    v.send(v.gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    assert v.sup.status.failsafe is None and v.sup.status.mode is FlightMode.RTL
    v2 = Vehicle(FS_GCS_TIMEOUT=1.0).ready()
    v2.param_set("FS_GCS_ACTION", bytewise(3), INT32)  # land instead, set in flight
    v2.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    v2.command(R.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 1.0)
    v2.run(4.0)
    v2.run(2.2, gcs_heartbeat=False)
    assert v2.sup.status.mode is FlightMode.LAND


def _airborne_at_2m() -> Vehicle:
    v = Vehicle().ready()
    v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert v.command(R.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 2.0)[0] == R.MAV_RESULT_ACCEPTED
    v.run(8.0)
    assert v.pos[2] == pytest.approx(2.0, abs=1e-6)
    return v


def test_vision_lost_dead_reckons_for_fs_nav_noaid_s_then_lands_vertically():
    v = _airborne_at_2m()
    v.param_set("FS_NAV_NOAID_S", 2.0)
    lost_since = v.t
    x0 = v.pos[:2]
    while v.t - lost_since < 1.9:
        v.sup.nav_failsafe(v.t - lost_since, 0.0, False)
        v.run(DT)
    assert v.sup.status.mode is not FlightMode.LAND     # dead-reckoning: still on its mission leg
    assert any(t.startswith("vision lost: dead-reckoning") for t in v.said)
    while v.t - lost_since < 2.1:
        v.sup.nav_failsafe(v.t - lost_since, 0.0, False)
        v.run(DT)
    assert v.sup.status.mode is FlightMode.LAND
    assert v.sup.status.failsafe.startswith("navigation: no visual fix")
    assert any("failsafe: no visual fix" in t for t in v.said)
    while v.sup.touchdowns == 0:
        v.run(0.1)
    assert math.hypot(v.pos[0] - x0[0], v.pos[1] - x0[1]) < 1e-6   # straight down


def test_rangefinder_loss_and_divergence_land():
    for args, text in (((0.0, 1.5, False), "rangefinder lost"), ((0.0, 0.0, True), "estimator diverged"),
                       ((0.2, 0.0, False, True), "out of sync with the IMU")):
        v = _airborne_at_2m()
        v.sup.nav_failsafe(*args)
        v.run(DT)
        assert v.sup.status.mode is FlightMode.LAND and any(text in t for t in v.said)
    quiet = _airborne_at_2m()
    quiet.sup.nav_failsafe(0.1, 0.5, False)   # short gaps: nothing happens
    quiet.run(DT)
    assert quiet.sup.status.mode is not FlightMode.LAND and quiet.sup.status.failsafe is None


def test_paper_mode_says_armed_once_so_the_log_outcome_does_not_claim_no_flight():
    """On main a --paper flight armed silently: `log summary` said 'never armed' of a flown H.3."""
    from gcs_tools.flightlog.log_tools import flight_outcome

    v = Vehicle()
    st = VehicleState(0.0, (3.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    v.sup.paper_step(st)
    out = v.drain()
    v.sup.paper_step(st)
    out += v.drain()
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert texts == ["armed"] and v.sup.status.armed
    assert any(m.get_type() == "HEARTBEAT" and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED for m in out)
    assert flight_outcome([{"text": t} for t in texts]).startswith("NOT landed")
