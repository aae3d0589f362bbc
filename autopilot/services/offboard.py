"""Offboard setpoints at the MAVLink boundary, pure: SET_POSITION_TARGET_* -> ENU setpoints,
the stream's rate and loss (docs/guided.md §3).

:func:`decode_setpoint` turns one SET_POSITION_TARGET_LOCAL_NED or SET_POSITION_TARGET_GLOBAL_INT
into a :class:`~autopilot.guidance.setpoint_shaper.Setpoint` in ENU (design §1: NED exists only
here), or a refusal reason. ``type_mask`` bits (common.xml POSITION_TARGET_TYPEMASK): 1/2/4 ignore
x/y/z, 8/16/32 vx/vy/vz, 64/128/256 ax/ay/az, 512 acceleration as force, 1024 yaw, 2048 yaw rate.
A group (position, velocity, acceleration) is used when any of its three bits is clear; an
ignored axis of a used group keeps the reference's position (absolute frames), has no offset
(relative frames), or is 0 (velocity, acceleration).
PX4's setpoint-type bits (0x1000 takeoff ... 0x4000 idle) and force setpoints are refused.

Frames: LOCAL_NED (origin = home); LOCAL_OFFSET_NED (position relative to the vehicle,
velocity NED); BODY_NED, BODY_OFFSET_NED, BODY_FRD (relative to the vehicle and rotated by its
heading: x forward, y right, z down; yaw relative to the heading), as ArduPilot and MAVProxy's
``guided forward`` use them and as MAVSDK's ``set_velocity_body`` sends; GLOBAL_INT /
GLOBAL (AMSL altitude), GLOBAL_RELATIVE_ALT(_INT) (above home); terrain frames are refused (no
terrain model). Yaw is a NED heading (0 north, clockwise), ψ = π/2 − yaw; a yaw rate r_ned is
ψ̇ = −r_ned.

:class:`OffboardStream` keeps the arrival times (wall clock, like the ground link's other
timeouts: design §5.3) of accepted setpoints: PX4's rule is that offboard may be entered only
while setpoints stream at ≥ 2 Hz, and that losing them for OFFB_LOSS_T (PX4's COM_OF_LOSS_T)
is a failsafe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.guidance.setpoint_shaper import Setpoint
from autopilot.param_registry import INT32, Binding, ParamSpec
from autopilot.records import Vec3
from marscoax_base.frames import wrap_pi
from marscoax_base.geo import GeoPoint, geo_to_enu

MIN_RATE_HZ = 2.0   # PX4: offboard only while setpoints stream at least this fast
FORCE_BIT = 512
YAW_BIT = 1024
YAW_RATE_BIT = 2048
TYPE_BITS = 0xF000  # PX4's takeoff / land / loiter / idle setpoint types
LOCAL_FRAMES = frozenset({mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                          mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED,
                          mavlink.MAV_FRAME_BODY_FRD})
BODY_FRAMES = frozenset({mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD})
GLOBAL_AMSL = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})
GLOBAL_RELATIVE = frozenset({mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})


@dataclass(frozen=True, slots=True)
class OffboardConfig:
    """The offboard failsafe (docs/parameters.md: OFFB_*)."""

    loss_timeout_s: float = 1.0
    loss_action: int = 1             # after the hold: 1 stay in hold, 2 rtl, 3 land


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("OFFB_LOSS_T", OffboardConfig().loss_timeout_s, 0.1, 60.0, "s",
              "Offboard setpoints silent this long -> failsafe hold, then OFFB_LOSS_ACT after as long again "
              "(PX4 COM_OF_LOSS_T)", field="loss_timeout_s"),
    ParamSpec("OFFB_LOSS_ACT", OffboardConfig().loss_action, 1, 3, "enum",
              "Offboard-loss action after the hold: 1 stay in hold, 2 rtl, 3 land", INT32, "loss_action"),
)
BINDING = Binding.of(OffboardConfig, PARAMS)


@dataclass(frozen=True, slots=True)
class RawSetpoint:
    """What arrived (for the log): the ENU setpoint and the wire's frame and type_mask."""

    setpoint: Setpoint
    frame: int
    type_mask: int


def _ned_to_enu(v: tuple[float, float, float]) -> Vec3:
    return (v[1], v[0], -v[2])


def _frd_to_enu(v: tuple[float, float, float], psi: float) -> Vec3:
    """Body (forward, right, down) at ENU heading ψ -> ENU: forward = (cos ψ, sin ψ),
    right = (sin ψ, −cos ψ)."""
    c, s = math.cos(psi), math.sin(psi)
    return (v[0] * c + v[1] * s, v[0] * s - v[1] * c, -v[2])


def _finite3(v: tuple[float, float, float]) -> bool:
    return all(isinstance(a, (int, float)) and math.isfinite(a) for a in v)


def decode_setpoint(msg: Any, here_enu_m: Vec3, psi_rad: float, hold_enu_m: Vec3, home: GeoPoint
                    ) -> RawSetpoint | str:
    """One SET_POSITION_TARGET_* -> its ENU setpoint, or why it is refused (module docstring).
    ``here_enu_m``/``psi_rad``: the vehicle (offsets and body frames); ``hold_enu_m``: the
    reference position an ignored position axis keeps."""
    kind = msg.get_type()
    mask = int(msg.type_mask)
    frame = int(msg.coordinate_frame)
    if mask & TYPE_BITS:
        return f"type_mask 0x{mask & TYPE_BITS:x} (PX4 takeoff/land/loiter/idle setpoint) unsupported"
    use_pos = (mask & 7) != 7
    use_vel = (mask & 56) != 56
    use_acc = (mask & 448) != 448
    if use_acc and mask & FORCE_BIT:
        return "force setpoints unsupported"
    if not (use_pos or use_vel or use_acc):
        return "type_mask ignores position, velocity and acceleration"
    body = frame in BODY_FRAMES
    if kind == "SET_POSITION_TARGET_LOCAL_NED":
        if frame not in LOCAL_FRAMES:
            return f"frame {frame} unsupported for local setpoints"
        p_wire = (float(msg.x), float(msg.y), float(msg.z))
    else:
        if frame not in GLOBAL_AMSL and frame not in GLOBAL_RELATIVE:
            return f"frame {frame} unsupported for global setpoints (no terrain model)"
        p_wire = (float(msg.lat_int), float(msg.lon_int), float(msg.alt))
    v_wire = (float(msg.vx), float(msg.vy), float(msg.vz))
    a_wire = (float(msg.afx), float(msg.afy), float(msg.afz))
    for used, v, what in ((use_pos, p_wire, "position"), (use_vel, v_wire, "velocity"),
                          (use_acc, a_wire, "acceleration")):
        if used and not _finite3(v):
            return f"non-finite {what}"

    def rotate(v: tuple[float, float, float]) -> Vec3:
        return _frd_to_enu(v, psi_rad) if body else _ned_to_enu(v)

    pos: Vec3 | None = None
    if use_pos:
        ign = [(mask >> k) & 1 for k in range(3)]
        if frame in GLOBAL_AMSL or frame in GLOBAL_RELATIVE:
            alt = p_wire[2] - (home.alt_m if frame in GLOBAL_AMSL else 0.0)
            e, n, _u = geo_to_enu(GeoPoint(p_wire[0] * 1e-7, p_wire[1] * 1e-7, 0.0), home)
            pos = (e, n, alt)
            ign_enu = (ign[1], ign[0], ign[2])  # lat is north (ENU y), lon east (x)
        elif frame == mavlink.MAV_FRAME_LOCAL_NED:
            pos = _ned_to_enu(p_wire)
            ign_enu = (ign[1], ign[0], ign[2])
        else:  # relative to the vehicle: an ignored axis is no offset
            d = rotate(tuple(0.0 if ign[k] else p_wire[k] for k in range(3)))  # type: ignore[arg-type]
            pos = (here_enu_m[0] + d[0], here_enu_m[1] + d[1], here_enu_m[2] + d[2])
            ign_enu = (0, 0, 0)
        if any(ign_enu):  # an absolute setpoint's ignored axis keeps the reference there
            pos = (hold_enu_m[0] if ign_enu[0] else pos[0], hold_enu_m[1] if ign_enu[1] else pos[1],
                   hold_enu_m[2] if ign_enu[2] else pos[2])
    vel = rotate(tuple(0.0 if (mask >> (3 + k)) & 1 else v_wire[k] for k in range(3))) if use_vel else None  # type: ignore[arg-type]
    acc = rotate(tuple(0.0 if (mask >> (6 + k)) & 1 else a_wire[k] for k in range(3))) if use_acc else None  # type: ignore[arg-type]
    yaw: float | None = None
    rate: float | None = None
    if not mask & YAW_BIT and math.isfinite(msg.yaw):
        yaw = wrap_pi(psi_rad - float(msg.yaw)) if body else wrap_pi(math.pi / 2.0 - float(msg.yaw))
    elif not mask & YAW_RATE_BIT and math.isfinite(msg.yaw_rate):
        rate = -float(msg.yaw_rate)
    return RawSetpoint(Setpoint(pos, vel, acc, yaw, rate), frame, mask)


def check_limits(raw: RawSetpoint, max_alt_m: float, max_distance_m: float) -> RawSetpoint | str:
    """A position setpoint inside the limits commands get (MIS_MAX_ALT above home, MIS_MAX_DIST
    from it, never below the ground), or why not: the vehicle keeps its previous target."""
    p = raw.setpoint.pos_enu_m
    if p is None:
        return raw
    if p[2] < 0.0:
        return f"position {p[2]:.1f} m is below the ground"
    if p[2] > max_alt_m:
        return f"position {p[2]:.1f} m above MIS_MAX_ALT {max_alt_m:g} m"
    if math.hypot(p[0], p[1]) > max_distance_m:
        return f"position {math.hypot(p[0], p[1]):.0f} m from home beyond MIS_MAX_DIST {max_distance_m:g} m"
    return raw


class OffboardStream:
    """Arrival times of accepted setpoints (wall clock) and the latest one."""

    __slots__ = ("latest", "last_s", "prev_s", "accepted", "rejected")

    def __init__(self) -> None:
        self.latest: RawSetpoint | None = None
        self.last_s: float | None = None
        self.prev_s: float | None = None
        self.accepted = 0
        self.rejected = 0

    def note(self, raw: RawSetpoint, now_s: float) -> None:
        self.latest = raw
        self.prev_s, self.last_s = self.last_s, now_s
        self.accepted += 1

    def streaming(self, now_s: float) -> bool:
        """At least MIN_RATE_HZ now, judged as PX4 does by the age of the newest setpoint: it
        is at most 1/MIN_RATE_HZ old. (MAVSDK's Offboard.start() follows its first
        set_position_ned at once, then streams at 20 Hz: requiring two setpoints before
        the switch would refuse the documented MAVSDK sequence.)"""
        return self.last_s is not None and now_s - self.last_s <= 1.0 / MIN_RATE_HZ

    def silent_s(self, now_s: float) -> float:
        return math.inf if self.last_s is None else now_s - self.last_s


# The log record of offboard flight (docs/guided.md §3): the raw setpoint as received (ENU, NaN =
# not given, with the wire's frame and type_mask) and the shaped reference, every control step.
SETPOINT_TOPIC = "setpoint"
SETPOINT_FIELDS: tuple[str, ...] = (
    "raw_frame", "raw_type_mask",
    "raw_x_m", "raw_y_m", "raw_z_m", "raw_vx_mps", "raw_vy_mps", "raw_vz_mps",
    "raw_ax_mps2", "raw_ay_mps2", "raw_az_mps2", "raw_psi_rad", "raw_psi_rate_radps",
    "x_m", "vx_mps", "ax_mps2", "jx_mps3", "sx_mps4", "y_m", "vy_mps", "ay_mps2", "jy_mps3", "sy_mps4",
    "z_m", "vz_mps", "az_mps2", "psi_rad", "psi_rate_radps", "psi_acc_radps2",
)
_NAN3 = (math.nan, math.nan, math.nan)


def setpoint_values(raw: RawSetpoint | None, target: Setpoint, shaped: Any) -> tuple[float, ...]:
    """One SETPOINT_FIELDS record: ``raw`` as received (None: the shaper's own hold target),
    ``shaped`` a :class:`~autopilot.records.Reference`."""
    sp = raw.setpoint if raw is not None else target
    frame = float(raw.frame) if raw is not None else math.nan
    mask = float(raw.type_mask) if raw is not None else math.nan
    nan = math.nan
    return (frame, mask, *(sp.pos_enu_m or _NAN3), *(sp.vel_enu_mps or _NAN3), *(sp.acc_enu_mps2 or _NAN3),
            sp.yaw_rad if sp.yaw_rad is not None else nan,
            sp.yaw_rate_radps if sp.yaw_rate_radps is not None else nan,
            *shaped.x_m, *shaped.y_m, *shaped.z_m, *shaped.psi_rad)
