"""What the ground link reports about the vehicle, and how modes look on the wire (design §5).

`VehicleStatus` is the one record the ground-station services read: the commander checks
preconditions against it, the telemetry encoder turns it into HEARTBEAT, SYS_STATUS,
EXTENDED_SYS_STATE, positions... The app owns the instance and fills it every step.

Modes on the wire
-----------------
MAV_AUTOPILOT_GENERIC has no standard mode numbers, and MAVSDK decodes a generic autopilot's
``custom_mode`` the PX4 way, so HEARTBEAT carries PX4's encoding: ``custom_mode = main << 16 |
sub << 24`` (PX4's ``px4_custom_mode`` union: 2 reserved bytes, main mode, sub mode), with
``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` always set in ``base_mode``.

===========  ======================  ====  ===  ===========================  ==================
FlightMode   PX4 name                main  sub  custom_mode                  MAVSDK FlightMode
===========  ======================  ====  ===  ===========================  ==================
IDLE         AUTO.READY              4     1    0x01040000 = 17039360        Ready
TAKEOFF      AUTO.TAKEOFF            4     2    0x02040000 = 33816576        Takeoff
HOLD         AUTO.LOITER             4     3    0x03040000 = 50593792        Hold
MISSION      AUTO.MISSION            4     4    0x04040000 = 67371008        Mission
RTL          AUTO.RTL                4     5    0x05040000 = 84148224        ReturnToLaunch
LAND         AUTO.LAND               4     6    0x06040000 = 100925440       Land
OFFBOARD     OFFBOARD                6     0    0x00060000 = 393216          Offboard
===========  ======================  ====  ===  ===========================  ==================

``base_mode`` is honest about what runs: CUSTOM_MODE_ENABLED always; SAFETY_ARMED when armed;
AUTO_ENABLED | GUIDED_ENABLED | STABILIZE_ENABLED in every flying mode (the stack flies only
autonomously, closes the attitude loop and takes goto-style targets); IDLE sets none of them
(no controller output). There is never a MANUAL_INPUT bit: no stick input exists. HIL_ENABLED
is set only when ``hil_enabled`` says so (the app decides whether a HIL-driven SITL counts).
MAVProxy labels a generic autopilot's custom modes with ArduCopter names, so its display is
meaningless for this stack; MAVSDK and QGC (PX4 decoding off for generic) are what to trust.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from autopilot.guidance.navigator import FlightMode
from autopilot.records import VehicleState
from marscoax_base.geo import JEZERO_HOME, GeoPoint

# PX4 main modes (px4_custom_mode.h) that appear on our wire or in DO_SET_MODE decoding.
PX4_MAIN_MODE_POSCTL = 3
PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_OFFBOARD = 6
# PX4 AUTO sub modes.
PX4_AUTO_READY = 1
PX4_AUTO_TAKEOFF = 2
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5
PX4_AUTO_LAND = 6


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's 32-bit custom_mode: byte 2 = main mode, byte 3 = sub mode."""
    return (int(main_mode) & 0xFF) << 16 | (int(sub_mode) & 0xFF) << 24


def px4_split_custom_mode(custom_mode: int) -> tuple[int, int]:
    """Inverse of :func:`px4_custom_mode`: (main mode, sub mode)."""
    return ((int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF)


_FLYING_FLAGS = (mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                 | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED)


def mode_custom_mode(mode: FlightMode) -> int:
    """HEARTBEAT.custom_mode of ``mode`` (PX4 AUTO.<sub>, or OFFBOARD; module docstring)."""
    if mode is FlightMode.OFFBOARD:
        return px4_custom_mode(PX4_MAIN_MODE_OFFBOARD, 0)
    return px4_custom_mode(PX4_MAIN_MODE_AUTO, _PX4_SUB[mode])


def mode_base_flags(mode: FlightMode) -> int:
    """MAV_MODE_FLAG bits ``mode`` sets (arming bit excluded)."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode is not FlightMode.IDLE:
        flags |= _FLYING_FLAGS
    return flags


def mode_from_custom_mode(custom_mode: int) -> FlightMode | None:
    """Decode a HEARTBEAT custom_mode of ours (None if it is not one of our modes)."""
    main, sub = px4_split_custom_mode(custom_mode)
    if (main, sub) == (PX4_MAIN_MODE_OFFBOARD, 0):
        return FlightMode.OFFBOARD
    if main != PX4_MAIN_MODE_AUTO:
        return None
    for mode, s in _PX4_SUB.items():
        if s == sub:
            return mode
    return None


_PX4_SUB: dict[FlightMode, int] = {
    FlightMode.IDLE: PX4_AUTO_READY,
    FlightMode.TAKEOFF: PX4_AUTO_TAKEOFF,
    FlightMode.HOLD: PX4_AUTO_LOITER,
    FlightMode.MISSION: PX4_AUTO_MISSION,
    FlightMode.RTL: PX4_AUTO_RTL,
    FlightMode.LAND: PX4_AUTO_LAND,
}


@dataclass(frozen=True, slots=True)
class SensorHealth:
    """Health of the sensors behind SYS_STATUS bits (True = delivering plausible data).

    All False at boot: nothing has been received from the simulator yet.
    """

    gyro: bool = False
    accel: bool = False
    mag: bool = False
    baro: bool = False
    gps: bool = False

    @staticmethod
    def all_healthy() -> SensorHealth:
        return SensorHealth(True, True, True, True, True)

    def first_unhealthy(self) -> str | None:
        for name in ("gyro", "accel", "mag", "baro", "gps"):
            if not getattr(self, name):
                return name
        return None


@dataclass(frozen=True, slots=True)
class LinkCounters:
    """Ground-link receive counters (cumulative since boot) for SYS_STATUS drop rate / errors.

    ``rx_dropped`` = packets missing from MAVLink sequence-number gaps; ``rx_errors`` = packets
    that failed to parse (bad CRC, bad length, unknown message with bad signature...).
    """

    rx_packets: int = 0
    rx_dropped: int = 0
    rx_errors: int = 0

    @property
    def drop_rate_cpercent(self) -> int:
        """SYS_STATUS.drop_rate_comm in c% (0..10000) over everything received so far."""
        total = self.rx_packets + self.rx_dropped
        if total <= 0:
            return 0
        return min(10000, int(round(10000.0 * self.rx_dropped / total)))


@dataclass(slots=True)
class NavStatus:
    """What the ground side reports of the estimator (design §10), as PX4 does: ESTIMATOR_STATUS
    (flags, innovation test ratios: > 1 = rejected, 1-sigma accuracies), the laser's last reading
    (DISTANCE_SENSOR relayed, cm; None = no valid reading) and the health of IMU, laser and vision
    behind SYS_STATUS. None in VehicleStatus when the estimator does not run (truth flown)."""

    time_usec: int = 0
    flags: int = 0
    vel_ratio: float = 0.0
    pos_horiz_ratio: float = 0.0
    pos_vert_ratio: float = 0.0
    hagl_ratio: float = 0.0
    pos_horiz_accuracy_m: float = 0.0
    pos_vert_accuracy_m: float = 0.0
    range_cm: int | None = None
    range_min_cm: int = 10
    range_max_cm: int = 4000
    imu_ok: bool = False
    laser_ok: bool = False
    vision_ok: bool = False


def _zero_state() -> VehicleState:
    z = (0.0, 0.0, 0.0)
    return VehicleState(0.0, z, z, z, z)


@dataclass(slots=True)
class VehicleStatus:
    """Everything the ground-station services need to know about the vehicle.

    ``t_s`` is time since boot (sim time in lockstep). ``state`` is the controller's state in
    ENU / A1 Euler angles (records.VehicleState); NED appears only in the encoders.
    ``origin`` is the ENU origin (design §1: home on the ground); ``home`` is the reported
    home position, None until the app has set it (from the first valid HIL_GPS). ``failsafe``
    holds the active failsafe's reason, None when none is active. ``mission_problem`` is why
    the stored mission fails the limits in force now (re-checked when either changes). ``system_status`` None lets
    :meth:`effective_system_status` derive MAV_STATE. ``mission_state`` None derives
    MISSION_STATE from mode and counts. ``throttle_pct`` = u1 / U1_MAX * 100 (VFR_HUD).
    """

    t_s: float = 0.0
    armed: bool = False
    mode: FlightMode = FlightMode.IDLE
    landed_state: int = mavlink.MAV_LANDED_STATE_ON_GROUND
    system_status: int | None = None
    failsafe: str | None = None
    home: GeoPoint | None = None
    origin: GeoPoint = JEZERO_HOME
    state: VehicleState = field(default_factory=_zero_state)
    sensors: SensorHealth = field(default_factory=SensorHealth)
    link: LinkCounters = field(default_factory=LinkCounters)
    mission_seq: int = 0
    mission_total: int = 0
    mission_state: int | None = None
    mission_problem: str | None = None  # why the stored mission fails today's limits (None: fine)
    throttle_pct: float = 0.0
    hil_enabled: bool = False
    nav_problem: str | None = None   # why the estimate is not ready to fly on (None: ready, or truth flown)
    nav: NavStatus | None = None     # the estimator's report (None: it does not run)
    offboard_streaming: bool = False    # setpoints arriving at >= 2 Hz now (services/offboard.py)

    @property
    def on_ground(self) -> bool:
        return self.landed_state in (mavlink.MAV_LANDED_STATE_ON_GROUND,
                                     mavlink.MAV_LANDED_STATE_UNDEFINED)

    def base_mode(self) -> int:
        """HEARTBEAT.base_mode (module docstring)."""
        flags = mode_base_flags(self.mode)
        if self.armed:
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.hil_enabled:
            flags |= mavlink.MAV_MODE_FLAG_HIL_ENABLED
        return flags

    def custom_mode(self) -> int:
        return mode_custom_mode(self.mode)

    def effective_system_status(self) -> int:
        """MAV_STATE: BOOT until the IMU reports, CRITICAL under a failsafe, ACTIVE when
        armed, STANDBY otherwise (unless the app set ``system_status`` explicitly)."""
        if self.system_status is not None:
            return self.system_status
        if not (self.sensors.gyro and self.sensors.accel):
            return mavlink.MAV_STATE_BOOT
        if self.failsafe is not None:
            return mavlink.MAV_STATE_CRITICAL
        if self.armed:
            return mavlink.MAV_STATE_ACTIVE
        return mavlink.MAV_STATE_STANDBY

    def effective_mission_state(self) -> int:
        if self.mission_state is not None:
            return self.mission_state
        if self.mission_total <= 0:
            return mavlink.MISSION_STATE_NO_MISSION
        if self.mode is FlightMode.MISSION:
            return mavlink.MISSION_STATE_ACTIVE
        if self.mission_seq > 0:
            return mavlink.MISSION_STATE_PAUSED
        return mavlink.MISSION_STATE_NOT_STARTED


def prearm_failure(status: VehicleStatus) -> tuple[int, str] | None:
    """Why the vehicle may not arm now, as (MAV_RESULT, reason) — None when armable.

    Waiting fixes no sensor data yet (boot) or a missing home (first GPS fix pending):
    TEMPORARILY_REJECTED. An unhealthy
    sensor or an active failsafe needs the operator: FAILED (MAV_RESULT's own example).
    The same predicate drives SYS_STATUS's PREARM_CHECK health bit (MAVSDK's is_armable).
    """
    if status.failsafe is not None:
        return (mavlink.MAV_RESULT_FAILED, f"failsafe active: {status.failsafe}")
    if status.sensors == SensorHealth():
        return (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "waiting for sensor data")
    bad = status.sensors.first_unhealthy()
    if bad is not None:
        return (mavlink.MAV_RESULT_FAILED, f"{bad} not healthy")
    if status.home is None:
        return (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "no home position yet")
    if status.nav_problem is not None:
        return (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, status.nav_problem)
    return None
