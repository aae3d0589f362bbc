"""Telemetry contract: stream intervals (set / disable / default / legacy data streams) and the
encoders' bits, modes and ENU -> NED conversions (design §1), decoded as a GCS sees them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.records import VehicleState
from autopilot.services.telemetry import StreamScheduler, TelemetryEncoder
from autopilot.services.vehicle_status import (
    FlightMode,
    LinkCounters,
    SensorHealth,
    VehicleStatus,
    mode_from_custom_mode,
)
from marscoax_base.geo import JEZERO_HOME, MARS_MEAN_RADIUS_M, GeoPoint

HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT
ATT = mavlink.MAVLINK_MSG_ID_ATTITUDE
HUD = mavlink.MAVLINK_MSG_ID_VFR_HUD
HOME = mavlink.MAVLINK_MSG_ID_HOME_POSITION
SYS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
GPI = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT


def count(sched: StreamScheduler, t0: float, t1: float, dt: float = 0.001) -> dict[int, int]:
    n: dict[int, int] = {}
    for k in range(int(round((t1 - t0) / dt))):
        for mid in sched.due(t0 + k * dt):
            n[mid] = n.get(mid, 0) + 1
    return n


def test_default_rates():
    n = count(StreamScheduler(), 0.0, 10.0)
    assert n[HB] == 10 and n[SYS] == 10
    assert n[ATT] == 100 and n[GPI] == 100
    assert n[HUD] == 40
    assert n[HOME] == 5


def test_set_disable_and_default():
    s = StreamScheduler()
    assert s.set_interval(ATT, 50_000)
    assert s.interval_us(ATT) == 50_000
    assert count(s, 0.0, 2.0)[ATT] == 40
    assert s.set_interval(ATT, -1)
    assert s.interval_us(ATT) == -1
    assert ATT not in count(s, 2.0, 4.0)
    assert s.set_interval(ATT, 0)
    assert s.interval_us(ATT) == 100_000
    assert count(s, 4.0, 6.0)[ATT] == 20
    assert not s.set_interval(12345, 1000)
    assert s.interval_us(12345) == 0


def test_new_defaults_keep_rates_a_ground_station_set():
    """TEL_* parameters change defaults only: a SET_MESSAGE_INTERVAL rate stays (old code
    rebuilt the scheduler on every TEL_* change and lost it), a disabled stream stays off,
    interval 0 returns to the new default."""
    s = StreamScheduler()
    assert s.set_interval(ATT, 20_000) and s.set_interval(HUD, -1)
    s.set_defaults({ATT: 0.5, HUD: 0.5, GPI: 0.5})
    assert (s.interval_us(ATT), s.interval_us(HUD), s.interval_us(GPI)) == (20_000, -1, 500_000)
    assert count(s, 0.0, 2.0)[ATT] == 100 and HUD not in count(s, 2.0, 4.0)
    assert s.set_interval(ATT, 0) and s.interval_us(ATT) == 500_000


def test_no_catch_up_burst_after_a_gap():
    s = StreamScheduler()
    s.due(0.0)
    assert s.due(5.0).count(ATT) == 1  # five seconds late: one message, not fifty
    assert ATT not in s.due(5.05)


def test_legacy_data_streams():
    s = StreamScheduler()
    assert s.request_data_stream(mavlink.MAV_DATA_STREAM_EXTRA1, 4, True) == [ATT]
    assert count(s, 0.0, 5.0)[ATT] == 20
    s.request_data_stream(mavlink.MAV_DATA_STREAM_ALL, 0, False)
    n = count(s, 5.0, 7.0)
    assert set(n) == {HB, HOME}  # HEARTBEAT is never a data stream; HOME_POSITION neither
    assert s.request_data_stream(mavlink.MAV_DATA_STREAM_RC_CHANNELS, 5, True) == []


class Gcs:
    def __init__(self) -> None:
        self.veh = mavlink.MAVLink(None, 1, 1)
        self.rx = mavlink.MAVLink(None, 255, 190)
        self.enc = TelemetryEncoder(self.veh)

    def __call__(self, msg):
        (out,) = self.rx.parse_buffer(msg.pack(self.veh))
        return out


@pytest.fixture
def gcs() -> Gcs:
    return Gcs()


def state(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), t=1.5):
    return VehicleState(t, pos, vel, euler, rates)


def healthy(**kw) -> VehicleStatus:
    base = dict(sensors=SensorHealth.all_healthy(), home=JEZERO_HOME)
    base.update(kw)
    return VehicleStatus(**base)


@pytest.mark.parametrize("mode, sub", [(FlightMode.IDLE, 1), (FlightMode.TAKEOFF, 2), (FlightMode.HOLD, 3),
                                       (FlightMode.MISSION, 4), (FlightMode.RTL, 5), (FlightMode.LAND, 6)])
def test_heartbeat_modes_px4_style(gcs, mode, sub):
    hb = gcs(gcs.enc.heartbeat(healthy(mode=mode, armed=True)))
    assert hb.type == mavlink.MAV_TYPE_COAXIAL and hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
    assert hb.custom_mode == (4 << 16) + (sub << 24)  # PX4: main AUTO in byte 2, sub mode in byte 3
    assert mode_from_custom_mode(hb.custom_mode) is mode
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    auto = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED)
    assert auto == (mode is not FlightMode.IDLE)
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED


def test_heartbeat_system_status(gcs):
    assert gcs(gcs.enc.heartbeat(VehicleStatus())).system_status == mavlink.MAV_STATE_BOOT
    assert gcs(gcs.enc.heartbeat(healthy())).system_status == mavlink.MAV_STATE_STANDBY
    assert gcs(gcs.enc.heartbeat(healthy(armed=True))).system_status == mavlink.MAV_STATE_ACTIVE
    assert gcs(gcs.enc.heartbeat(healthy(failsafe="x"))).system_status == mavlink.MAV_STATE_CRITICAL
    disarmed = gcs(gcs.enc.heartbeat(healthy()))
    assert not disarmed.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_sys_status_bits_and_link_counters(gcs):
    gps = mavlink.MAV_SYS_STATUS_SENSOR_GPS
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    ok = gcs(gcs.enc.sys_status(healthy()))
    for bit in (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG, mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
                gps, prearm):
        assert ok.onboard_control_sensors_present & bit
        assert ok.onboard_control_sensors_enabled & bit
        assert ok.onboard_control_sensors_health & bit
    fence = mavlink.MAV_SYS_STATUS_GEOFENCE  # no fence: absent, and never "breached"
    assert not ok.onboard_control_sensors_present & fence and not ok.onboard_control_sensors_enabled & fence
    assert ok.onboard_control_sensors_health & fence
    no_gps = gcs(gcs.enc.sys_status(healthy(sensors=SensorHealth(True, True, True, True, False))))
    assert no_gps.onboard_control_sensors_present & gps and not no_gps.onboard_control_sensors_health & gps
    assert not no_gps.onboard_control_sensors_health & prearm  # MAVSDK: is_armable False
    no_home = gcs(gcs.enc.sys_status(healthy(home=None)))
    assert not no_home.onboard_control_sensors_health & prearm
    link = gcs(gcs.enc.sys_status(healthy(link=LinkCounters(rx_packets=990, rx_dropped=10, rx_errors=3))))
    assert link.drop_rate_comm == 100  # 1 % in c%
    assert link.errors_comm == 3
    assert link.voltage_battery == 65535 and link.battery_remaining == -1


def test_local_position_ned(gcs):
    m = gcs(gcs.enc.local_position_ned(healthy(state=state(pos=(1.0, 2.0, 3.0), vel=(4.0, 5.0, 6.0)))))
    assert (m.x, m.y, m.z) == (2.0, 1.0, -3.0)
    assert (m.vx, m.vy, m.vz) == (5.0, 4.0, -6.0)
    assert m.time_boot_ms == 1500


def _rot_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    cf, sf, ct, st, cp, sp = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                              math.cos(psi), math.sin(psi))
    rz = np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]])
    ry = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    rx = np.array([[1, 0, 0], [0, cf, -sf], [0, sf, cf]])
    return rz @ ry @ rx


def test_attitude_ned_and_body_rates_against_rotation_matrices(gcs):
    euler = np.array([0.2, -0.3, 2.5])
    rates = np.array([0.4, -0.7, 1.1])
    m = gcs(gcs.enc.attitude(healthy(state=state(euler=tuple(euler), rates=tuple(rates)))))
    assert m.roll == pytest.approx(0.2, abs=1e-6)
    assert m.pitch == pytest.approx(0.3, abs=1e-6)
    assert m.yaw == pytest.approx(math.pi / 2 - 2.5, abs=1e-6)
    # FLU body rates from R^T dR/dt (finite differences), then FRD = (p, -q, -r).
    h = 1e-6
    r0 = _rot_zyx(*euler)
    dr = (_rot_zyx(*(euler + h * rates)) - _rot_zyx(*(euler - h * rates))) / (2 * h)
    w = r0.T @ dr
    p, q, r = w[2, 1], w[0, 2], w[1, 0]
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx((p, -q, -r), abs=1e-5)


def test_yaw_is_wrapped(gcs):
    m = gcs(gcs.enc.attitude(healthy(state=state(euler=(0.0, 0.0, -2.0)))))
    assert -math.pi <= m.yaw < math.pi
    assert m.yaw == pytest.approx(math.pi / 2 + 2.0 - 2 * math.pi, abs=1e-6)


def test_global_position_int(gcs):
    st = state(pos=(100.0, 50.0, 5.0), vel=(1.0, 2.0, -0.5), euler=(0.0, 0.0, 0.0))
    m = gcs(gcs.enc.global_position_int(healthy(state=st)))
    dlat = math.degrees(50.0 / MARS_MEAN_RADIUS_M)
    dlon = math.degrees(100.0 / (MARS_MEAN_RADIUS_M * math.cos(math.radians(JEZERO_HOME.lat_deg))))
    assert m.lat == round((JEZERO_HOME.lat_deg + dlat) * 1e7)
    assert m.lon == round((JEZERO_HOME.lon_deg + dlon) * 1e7)
    assert m.relative_alt == 5000 and m.alt == 5000
    assert (m.vx, m.vy, m.vz) == (200, 100, 50)  # cm/s north, east, down
    assert m.hdg == 9000  # psi = 0 faces east
    north = gcs(gcs.enc.global_position_int(healthy(state=state(euler=(0.0, 0.0, math.pi / 2))))).hdg
    assert north in (0, 35999)


def test_home_position(gcs):
    assert gcs.enc.home_position(VehicleStatus()) is None
    assert gcs.enc.encode(HOME, VehicleStatus()) is None
    home = GeoPoint(JEZERO_HOME.lat_deg + math.degrees(10.0 / MARS_MEAN_RADIUS_M), JEZERO_HOME.lon_deg, 1.0)
    m = gcs(gcs.enc.home_position(healthy(home=home)))
    assert m.latitude == round(home.lat_deg * 1e7) and m.longitude == round(home.lon_deg * 1e7)
    assert m.altitude == 1000
    assert (m.x, m.y, m.z) == pytest.approx((10.0, 0.0, -1.0), abs=1e-3)


def test_extended_sys_state_and_mission_current(gcs):
    m = gcs(gcs.enc.extended_sys_state(healthy(landed_state=mavlink.MAV_LANDED_STATE_IN_AIR)))
    assert m.vtol_state == mavlink.MAV_VTOL_STATE_UNDEFINED
    assert m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    none = gcs(gcs.enc.mission_current(healthy()))
    assert none.total == 65535 and none.mission_state == mavlink.MISSION_STATE_NO_MISSION
    active = gcs(gcs.enc.mission_current(healthy(mode=FlightMode.MISSION, mission_seq=2, mission_total=6)))
    assert (active.seq, active.total, active.mission_state, active.mission_mode) == (2, 6, 3, 1)


def test_vfr_hud(gcs):
    st = state(pos=(0.0, 0.0, 2.0), vel=(3.0, 4.0, 0.5), euler=(0.0, 0.0, math.pi))
    m = gcs(gcs.enc.vfr_hud(healthy(state=st, throttle_pct=42.4)))
    assert m.groundspeed == pytest.approx(5.0) and m.climb == pytest.approx(0.5)
    assert m.heading == 270 and m.throttle == 42 and m.alt == pytest.approx(2.0)


def test_autopilot_version_claims_only_what_is_true(gcs):
    """The vehicle's claims are the ORed ``CAPABILITIES`` each service declares beside its code
    (one decision: MISSION_FLOAT because mission_protocol serves legacy MISSION_ITEM)."""
    from autopilot.services import commander, mission_protocol, params, supervisor

    assert supervisor.CAPABILITIES == (commander.CAPABILITIES | mission_protocol.CAPABILITIES
                                       | params.CAPABILITIES | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
    m = gcs(TelemetryEncoder(gcs.veh, capabilities=supervisor.CAPABILITIES).autopilot_version())
    caps = m.capabilities
    for bit in (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT, mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT,
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE):
        assert caps & bit
    for bit in (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET, mavlink.MAV_PROTOCOL_CAPABILITY_FTP):
        assert not caps & bit
    assert m.uid & 0xFF == 1
    assert gcs(gcs.enc.autopilot_version()).capabilities == mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2


def test_statustext_short_and_chunked(gcs):
    (one,) = [gcs(m) for m in gcs.enc.statustext("Takeoff refused: arm first", mavlink.MAV_SEVERITY_WARNING)]
    assert (one.id, one.chunk_seq, one.severity, one.text) == (0, 0, 4, "Takeoff refused: arm first")
    text = "".join(chr(ord("a") + i % 26) for i in range(120))
    parts = [gcs(m) for m in gcs.enc.statustext(text)]
    assert [p.chunk_seq for p in parts] == [0, 1, 2]
    assert len({p.id for p in parts}) == 1 and parts[0].id != 0
    assert "".join(p.text for p in parts) == text
    exact = [gcs(m) for m in gcs.enc.statustext("x" * 100)]
    assert [p.text for p in exact] == ["x" * 50, "x" * 50, ""]  # the last chunk carries the NUL
    assert exact[0].id != parts[0].id
