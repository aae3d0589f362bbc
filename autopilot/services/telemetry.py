"""Telemetry streams of the ground link: which message is due when, and how each is built
from a `VehicleStatus` (design §1 frames, §3 wire). Pure: no sockets, no clocks.

* `StreamScheduler` keeps one interval per streamed message (SET_MESSAGE_INTERVAL semantics:
  0 = back to the default, -1 = disabled; legacy REQUEST_DATA_STREAM groups are mapped onto
  the same table) and answers ``due(now_s)``.
* `TelemetryEncoder` builds HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, ATTITUDE,
  LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD, MISSION_CURRENT, HOME_POSITION,
  AUTOPILOT_VERSION, MISSION_ITEM_REACHED, MESSAGE_INTERVAL and (chunked) STATUSTEXT.

ENU -> NED happens here and only here on the ground side, with the conventions of
marscoax_base.frames (design §1): pos_ned = (y, x, -z), vel likewise; roll = phi, pitch = -theta,
yaw = wrap(pi/2 - psi); body rates: the A1 Euler rates through the ZYX kinematics to FLU, then FRD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.param_registry import Binding, ParamSpec
from autopilot.services.vehicle_status import FlightMode, VehicleStatus, prearm_failure
from marscoax_base.frames import body_rates_flu, enu_to_ned, euler_ned_from_enu, flu_to_frd
from marscoax_base.geo import enu_to_geo, geo_to_enu, to_e7
from marscoax_base.numeric import UINT16_MAX, clamp_i16
from marscoax_base.wire import encode_statustext

Vec3 = tuple[float, float, float]

# Default stream intervals in seconds (design §5). HOME_POSITION is only built once home is set.
DEFAULT_INTERVALS_S: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 0.25,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    # built only while the estimator runs (VehicleStatus.nav; design §10), as PX4 streams them
    mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: 0.2,
}
STREAMABLE_MESSAGES: frozenset[int] = frozenset(DEFAULT_INTERVALS_S)
REQUESTABLE_MESSAGES: frozenset[int] = STREAMABLE_MESSAGES | {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}

# Legacy REQUEST_DATA_STREAM groups (ArduPilot's grouping, restricted to what we send).
_EXT = (mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
_POS = (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
_NAV = (mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS, mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR)  # ArduPilot: EXTRA3
DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: _EXT,
    mavlink.MAV_DATA_STREAM_POSITION: _POS,
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: _NAV,
    mavlink.MAV_DATA_STREAM_ALL: _EXT + _POS + _NAV + (mavlink.MAVLINK_MSG_ID_ATTITUDE,
                                                       mavlink.MAVLINK_MSG_ID_VFR_HUD),
}

# The capability bit this module makes true. AUTOPILOT_VERSION tells the truth (QGC/MAVSDK pick
# protocols from it): each service declares the bits of the protocol it implements beside that
# code (commander, params, mission_protocol ``CAPABILITIES``) and the supervisor ORs them.
CAPABILITIES = mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2


@dataclass(frozen=True, slots=True)
class TelemetryConfig:
    """Default rates of the streamed messages (Hz, 0 = off): what a stream runs at until a
    ground station sets its own rate (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM)."""

    attitude_rate_hz: float = 10.0
    position_rate_hz: float = 10.0
    hud_rate_hz: float = 4.0

    def intervals_s(self, base: dict[int, float] = DEFAULT_INTERVALS_S) -> dict[int, float]:
        """``base`` with these rates applied (rate 0 -> interval 0 = off)."""
        out = dict(base)
        for hz, ids in ((self.attitude_rate_hz, (mavlink.MAVLINK_MSG_ID_ATTITUDE,)),
                        (self.position_rate_hz, _POS),
                        (self.hud_rate_hz, (mavlink.MAVLINK_MSG_ID_VFR_HUD,))):
            for mid in ids:
                out[mid] = 1.0 / hz if hz > 0 else 0.0
        return out


# Parameters (docs/parameters.md) beside the config they drive (StreamScheduler.set_defaults).
_TEL_EFFECT = "at once, for streams a ground station has not set"
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("TEL_ATT_HZ", TelemetryConfig().attitude_rate_hz, 0, 100, "Hz", "Default ATTITUDE rate (0 = off)",
              field="attitude_rate_hz", effect=_TEL_EFFECT),
    ParamSpec("TEL_POS_HZ", TelemetryConfig().position_rate_hz, 0, 100, "Hz",
              "Default LOCAL_POSITION_NED / GLOBAL_POSITION_INT rate", field="position_rate_hz", effect=_TEL_EFFECT),
    ParamSpec("TEL_HUD_HZ", TelemetryConfig().hud_rate_hz, 0, 100, "Hz", "Default VFR_HUD rate",
              field="hud_rate_hz", effect=_TEL_EFFECT),
)
BINDING = Binding.of(TelemetryConfig, PARAMS)



def _heading_deg(psi_rad: float) -> float:
    """Compass heading in [0, 360) degrees of ENU yaw psi (0 = east)."""
    return math.degrees(math.pi / 2.0 - psi_rad) % 360.0


# ------------------------------------------------------------------ scheduling
@dataclass(slots=True)
class _Stream:
    interval_s: float  # <= 0: disabled
    next_s: float | None = None
    own: bool = False  # a ground station set this rate (a new default leaves it alone)


class StreamScheduler:
    """Per-message intervals and due times.

    ``due(now_s)`` returns the ids whose time has come (first call: all enabled streams) and
    schedules the next send one interval later; after a gap longer than an interval the
    stream restarts from ``now_s`` instead of bursting to catch up. Intervals are clamped
    to ``min_interval_s`` (the fastest the app's loop is expected to send).
    """

    def __init__(self, defaults_s: dict[int, float] | None = None, min_interval_s: float = 0.01) -> None:
        self.defaults_s = dict(DEFAULT_INTERVALS_S if defaults_s is None else defaults_s)
        self.min_interval_s = min_interval_s
        self._streams = {mid: _Stream(iv) for mid, iv in self.defaults_s.items()}

    def set_interval(self, msg_id: int, interval_us: int) -> bool:
        """SET_MESSAGE_INTERVAL semantics: >0 us interval, 0 = default, -1 = disable.
        Returns False (and changes nothing) for a message this scheduler does not stream."""
        stream = self._streams.get(msg_id)
        if stream is None or interval_us < -1:
            return False
        if interval_us == 0:
            stream.interval_s = self.defaults_s[msg_id]
        elif interval_us == -1:
            stream.interval_s = 0.0
        else:
            stream.interval_s = max(self.min_interval_s, interval_us * 1e-6)
        stream.own = interval_us != 0
        stream.next_s = None  # restart the stream now at the new rate
        return True

    def set_defaults(self, defaults_s: dict[int, float]) -> None:
        """New default intervals (TEL_* parameters): streams still at their default change
        now; a rate a ground station set (SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM) stays,
        and an interval_us of 0 later returns it to the new default."""
        for mid, iv in defaults_s.items():
            stream = self._streams.get(mid)
            if stream is None:
                continue
            self.defaults_s[mid] = iv
            if not stream.own and stream.interval_s != iv:
                stream.interval_s = iv
                stream.next_s = None

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL.interval_us: -1 disabled, 0 not available, else microseconds."""
        stream = self._streams.get(msg_id)
        if stream is None:
            return 0
        if stream.interval_s <= 0.0:
            return -1
        return int(round(stream.interval_s * 1e6))

    def request_data_stream(self, stream_id: int, rate_hz: float, start: bool) -> list[int]:
        """Legacy REQUEST_DATA_STREAM: set every message of the group to ``rate_hz`` (stop or
        rate 0 disables them). Returns the message ids changed (empty for unknown groups)."""
        ids = DATA_STREAM_GROUPS.get(stream_id, ())
        for mid in ids:
            if start and rate_hz > 0:
                self.set_interval(mid, max(1, int(round(1e6 / rate_hz))))
            else:
                self.set_interval(mid, -1)
        return list(ids)

    def due(self, now_s: float) -> list[int]:
        out: list[int] = []
        for mid, s in self._streams.items():
            if s.interval_s <= 0.0:
                continue
            if s.next_s is None or now_s >= s.next_s:
                out.append(mid)
                nxt = (now_s if s.next_s is None else s.next_s) + s.interval_s
                s.next_s = nxt if nxt > now_s else now_s + s.interval_s
        return out


# ------------------------------------------------------------------ encoding
class TelemetryEncoder:
    """Builds outgoing messages with this vehicle's codec ``mav`` (MAVLink(None, sysid, 1)).

    ``capabilities``: AUTOPILOT_VERSION bitmask (the vehicle's: every service's
    ``CAPABILITIES``, ORed by the supervisor; default MAVLINK2 only). ``flight_sw_version`` is
    encoded PX4-style (major << 24 | minor << 16 | patch << 8 | 255 = release).
    """

    def __init__(self, mav: Any, *, capabilities: int = CAPABILITIES,
                 flight_sw_version: tuple[int, int, int] = (0, 1, 0), uid: int | None = None) -> None:
        self.mav = mav
        self.capabilities = capabilities
        self.flight_sw_version = flight_sw_version
        self.uid = uid if uid is not None else 0x4D41525300000000 | int(mav.srcSystem)  # "MARS" + sysid
        self._statustext_id = 0

    def encode(self, msg_id: int, status: VehicleStatus) -> Any | None:
        """The message ``msg_id`` for the current status (None if it cannot be built now,
        e.g. HOME_POSITION before home is set, or an id this encoder does not know)."""
        builder = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: self.mission_current,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position_ned,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position_int,
            mavlink.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS: self.estimator_status,
            mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: self.distance_sensor,
        }.get(msg_id)
        if builder is not None:
            return builder(status)
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.autopilot_version()
        return None

    def heartbeat(self, s: VehicleStatus) -> Any:
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_COAXIAL, mavlink.MAV_AUTOPILOT_GENERIC,
                                         s.base_mode(), s.custom_mode(), s.effective_system_status(), 3)

    def sys_status(self, s: VehicleStatus) -> Any:
        """Sensor bits: IMU/mag/baro/GPS health from ``s.sensors``; the control loops are
        present always, enabled when armed, unhealthy under a failsafe; PREARM_CHECK healthy
        when :func:`prearm_failure` finds nothing (MAVSDK's ``is_armable``); GEOFENCE absent
        but healthy (no fence to breach)."""
        sensors = {
            mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO: s.sensors.gyro,
            mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL: s.sensors.accel,
            mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG: s.sensors.mag,
            mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE: s.sensors.baro,
            mavlink.MAV_SYS_STATUS_SENSOR_GPS: s.sensors.gps,
        }
        loops = (mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                 | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                 | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                 | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                 | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                 | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
        present = loops | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        enabled = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        # No geofence (not present, not enabled), hence never breached: MAVProxy's fence module
        # reads the health bit alone and said "fence breach" on our first SYS_STATUS.
        health = mavlink.MAV_SYS_STATUS_GEOFENCE
        nav = s.nav
        if nav is not None:   # the estimator runs: its IMU, laser and vision (SYS_STATUS bits)
            sensors[mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO] = s.sensors.gyro and nav.imu_ok
            sensors[mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL] = s.sensors.accel and nav.imu_ok
            sensors[mavlink.MAV_SYS_STATUS_SENSOR_LASER_POSITION] = nav.laser_ok
            sensors[mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION] = nav.vision_ok
        for bit, ok in sensors.items():
            present |= bit
            enabled |= bit
            if ok:
                health |= bit
        if s.armed:
            enabled |= loops
        if s.failsafe is None:
            health |= loops
        if prearm_failure(s) is None:
            health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        errors = min(UINT16_MAX, s.link.rx_errors)
        return self.mav.sys_status_encode(present, enabled, health, 0, UINT16_MAX, -1, -1,
                                          s.link.drop_rate_cpercent, errors, 0, 0, 0, 0)

    def estimator_status(self, s: VehicleStatus) -> Any | None:
        """ESTIMATOR_STATUS (230) from the estimator's report; None when it does not run."""
        n = s.nav
        if n is None:
            return None
        return self.mav.estimator_status_encode(n.time_usec, n.flags, n.vel_ratio, n.pos_horiz_ratio,
                                                n.pos_vert_ratio, 0.0, n.hagl_ratio, 0.0,
                                                n.pos_horiz_accuracy_m, n.pos_vert_accuracy_m)

    def distance_sensor(self, s: VehicleStatus) -> Any | None:
        """DISTANCE_SENSOR (132): the downward laser's last valid reading, relayed (None without one)."""
        n = s.nav
        if n is None or n.range_cm is None:
            return None
        return self.mav.distance_sensor_encode(self._time_boot_ms(s), n.range_min_cm, n.range_max_cm, n.range_cm,
                                               mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                                               mavlink.MAV_SENSOR_ROTATION_PITCH_270, 255)

    def extended_sys_state(self, s: VehicleStatus) -> Any:
        return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, s.landed_state)

    @staticmethod
    def _time_boot_ms(s: VehicleStatus) -> int:
        return max(0, int(round(s.state.t_s * 1e3))) & 0xFFFFFFFF

    def attitude(self, s: VehicleStatus) -> Any:
        roll, pitch, yaw = euler_ned_from_enu(s.state.euler_rad)
        p, q, r = flu_to_frd(body_rates_flu(s.state.euler_rad, s.state.euler_rate_radps))
        return self.mav.attitude_encode(self._time_boot_ms(s), roll, pitch, yaw, p, q, r)

    def local_position_ned(self, s: VehicleStatus) -> Any:
        x, y, z = enu_to_ned(s.state.pos_enu_m)
        vx, vy, vz = enu_to_ned(s.state.vel_enu_mps)
        return self.mav.local_position_ned_encode(self._time_boot_ms(s), x, y, z, vx, vy, vz)

    def global_position_int(self, s: VehicleStatus) -> Any:
        """lat/lon on the Mars sphere around the ENU origin (marscoax_base.geo); alt = origin
        altitude + up (Mars has no MSL: altitude is relative to the areoid datum of ``origin``);
        relative_alt above home; velocities in cm/s NED; hdg in cdeg."""
        g = enu_to_geo(s.state.pos_enu_m, s.origin)
        home_alt = s.home.alt_m if s.home is not None else s.origin.alt_m
        vn, ve, vd = enu_to_ned(s.state.vel_enu_mps)
        hdg = int(round(_heading_deg(s.state.euler_rad[2]) * 100.0)) % 36000
        return self.mav.global_position_int_encode(
            self._time_boot_ms(s), to_e7(g.lat_deg), to_e7(g.lon_deg), int(round(g.alt_m * 1e3)),
            int(round((g.alt_m - home_alt) * 1e3)), clamp_i16(vn * 100.0), clamp_i16(ve * 100.0),
            clamp_i16(vd * 100.0), hdg)

    def vfr_hud(self, s: VehicleStatus) -> Any:
        """No air-data sensor exists: airspeed is reported equal to ground speed (no wind model
        beyond the gust accelerations of H.5)."""
        ve, vn, vu = s.state.vel_enu_mps
        gs = math.hypot(ve, vn)
        alt = s.origin.alt_m + s.state.pos_enu_m[2]
        heading = int(round(_heading_deg(s.state.euler_rad[2]))) % 360
        throttle = max(0, min(100, int(round(s.throttle_pct))))
        return self.mav.vfr_hud_encode(gs, gs, heading, throttle, alt, vu)

    def mission_current(self, s: VehicleStatus) -> Any:
        total = s.mission_total if s.mission_total > 0 else UINT16_MAX
        mode = 1 if s.mode is FlightMode.MISSION else 2
        return self.mav.mission_current_encode(max(0, s.mission_seq), total,
                                               s.effective_mission_state(), mode)

    def home_position(self, s: VehicleStatus) -> Any | None:
        if s.home is None:
            return None
        x, y, z = enu_to_ned(geo_to_enu(s.home, s.origin))
        return self.mav.home_position_encode(
            to_e7(s.home.lat_deg), to_e7(s.home.lon_deg), int(round(s.home.alt_m * 1e3)),
            x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, max(0, int(round(s.t_s * 1e6))))

    def autopilot_version(self) -> Any:
        major, minor, patch = self.flight_sw_version
        version = (major & 0xFF) << 24 | (minor & 0xFF) << 16 | (patch & 0xFF) << 8 | 0xFF
        return self.mav.autopilot_version_encode(self.capabilities, version, 0, 0, 0, [0] * 8, [0] * 8,
                                                 [0] * 8, 0, 0, self.uid, [0] * 18)

    def mission_item_reached(self, seq: int) -> Any:
        return self.mav.mission_item_reached_encode(seq)

    def message_interval(self, msg_id: int, interval_us: int) -> Any:
        return self.mav.message_interval_encode(msg_id, interval_us)

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> list[Any]:
        """STATUSTEXT(s) for ``text``: one message with id 0 when it fits 50 chars, else chunks
        sharing a fresh non-zero id with chunk_seq 0, 1, ...; the last chunk always holds a
        NUL (an empty chunk is added when the text is a multiple of 50), as the spec requires."""
        msgs, self._statustext_id = encode_statustext(self.mav, severity, text, self._statustext_id)
        return msgs
