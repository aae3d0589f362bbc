"""Sim side of the HIL wire: plant state (ENU, A1 Euler angles) -> MAVLink field values (NED/FRD).

Conventions (design §1): pos_ned = (y, x, -z); roll_ned = phi, pitch_ned = -theta,
yaw_ned = wrap(pi/2 - psi); body rates p_frd = p, q_frd = -q, r_frd = -r, where (p, q, r)
are the FLU body rates obtained from the Euler-angle rates of (A1) by the ZYX kinematics.
The autopilot's decoder (autopilot/mavlink/hil_decode.py) is written independently; the contract
test checks that the two invert each other. That is why this module keeps its own wrap, Euler,
quaternion and body-rate conversions instead of marscoax_base.frames (which everything else
uses): one shared definition would make the contract test check a function against itself.
Integer clamps are not conventions and come from marscoax_base.numeric.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from marscoax_base.geo import GeoPoint, enu_to_geo, to_e7
from marscoax_base.numeric import UINT16_MAX, clamp_i16, clamp_i32

Quat = tuple[float, float, float, float]

# MAV_FRAME_LOCAL_NED: ODOMETRY pose and twist both in the local NED frame.
MAV_FRAME_LOCAL_NED = 1
MAV_ESTIMATOR_TYPE_MOCAP = 6  # truth from the simulator, like a motion-capture system


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def ned_euler_from_enu(phi: float, theta: float, psi: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of the FRD body in NED from the paper's (phi, theta, psi) (design §1)."""
    return (phi, -theta, wrap_pi(0.5 * math.pi - psi))


def quat_from_euler_zyx(roll: float, pitch: float, yaw: float) -> Quat:
    """Hamilton quaternion (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def body_rates_flu(phi: float, theta: float, dphi: float, dtheta: float, dpsi: float) -> tuple[float, float, float]:
    """FLU body rates (p, q, r) in rad/s from ZYX Euler-angle rates."""
    sphi, cphi = math.sin(phi), math.cos(phi)
    stheta, ctheta = math.sin(theta), math.cos(theta)
    return (
        dphi - stheta * dpsi,
        cphi * dtheta + sphi * ctheta * dpsi,
        -sphi * dtheta + cphi * ctheta * dpsi,
    )


def odometry_values(state: Sequence[float]) -> tuple[float, ...]:
    """ODOMETRY's float fields (x, y, z, vx, vy, vz, q[0..3], rollspeed, pitchspeed, yawspeed) of the
    plant state, as a pure function (the campaign's compiled flight calls it too)."""
    x, y, z, vx, vy, vz = state[0], state[1], state[2], state[3], state[4], state[5]
    phi, theta, psi, dphi, dtheta, dpsi = state[6], state[7], state[8], state[9], state[10], state[11]
    roll, pitch, yaw = ned_euler_from_enu(phi, theta, psi)
    qw, qx, qy, qz = quat_from_euler_zyx(roll, pitch, yaw)
    p, qr, r = body_rates_flu(phi, theta, dphi, dtheta, dpsi)
    return (y, x, -z, vy, vx, -vz, qw, qx, qy, qz, p, -qr, -r)


def odometry_fields(state: list[float], time_usec: int) -> dict[str, object]:
    """ODOMETRY (331) field values carrying the full truth state at float32 precision.

    ``state`` is the plant state [x, y, z, vx, vy, vz, phi, theta, psi, dphi, dtheta, dpsi] (ENU).
    """
    x_n, y_n, z_n, vx_n, vy_n, vz_n, qw, qx, qy, qz, p, q, r = odometry_values(state)
    nan21 = [math.nan] + [0.0] * 20  # first element NaN = covariance unknown (MAVLink spec)
    return {
        "time_usec": time_usec,
        "frame_id": MAV_FRAME_LOCAL_NED,
        "child_frame_id": MAV_FRAME_LOCAL_NED,
        "x": x_n, "y": y_n, "z": z_n,
        "q": [qw, qx, qy, qz],
        "vx": vx_n, "vy": vy_n, "vz": vz_n,
        "rollspeed": p, "pitchspeed": q, "yawspeed": r,
        "pose_covariance": nan21,
        "velocity_covariance": nan21,
        "reset_counter": 0,
        "estimator_type": MAV_ESTIMATOR_TYPE_MOCAP,
        "quality": 100,
    }


_NAN21 = (math.nan,) + (0.0,) * 20  # first element NaN = covariance unknown (MAVLink spec)


def odometry_args(state: Sequence[float], time_usec: int) -> tuple[object, ...]:
    """``odometry_fields`` as the message's constructor arguments, in their order (the sim packs
    them without a message object: marscoax_base.mavlink_codec.ValuesPacker, docs/logging.md §6)."""
    x_n, y_n, z_n, vx_n, vy_n, vz_n, qw, qx, qy, qz, p, q, r = odometry_values(state)
    return (time_usec, MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_NED, x_n, y_n, z_n, (qw, qx, qy, qz),
            vx_n, vy_n, vz_n, p, q, r, _NAN21, _NAN21, 0, MAV_ESTIMATOR_TYPE_MOCAP, 100)


def hil_state_quaternion_fields(state: list[float], accel_enu_mps2: tuple[float, float, float],
                                time_usec: int, home: GeoPoint) -> dict[str, object]:
    """HIL_STATE_QUATERNION (115): truth in the standard HIL message (scaled ints, as ground stations expect)."""
    x, y, z, vx, vy, vz, phi, theta, psi, dphi, dtheta, dpsi = state
    q = quat_from_euler_zyx(*ned_euler_from_enu(phi, theta, psi))
    p, qr, r = body_rates_flu(phi, theta, dphi, dtheta, dpsi)
    geo = enu_to_geo((x, y, z), home)
    speed = 100.0 * math.sqrt(vx * vx + vy * vy + vz * vz)
    speed_cmps = int(min(UINT16_MAX, round(speed))) if math.isfinite(speed) else UINT16_MAX
    ax, ay, az = accel_enu_mps2
    return {
        "time_usec": time_usec,
        "attitude_quaternion": list(q),
        "rollspeed": p, "pitchspeed": -qr, "yawspeed": -r,
        "lat": to_e7(geo.lat_deg), "lon": to_e7(geo.lon_deg), "alt": clamp_i32(geo.alt_m * 1000.0),
        "vx": clamp_i16(100.0 * vy), "vy": clamp_i16(100.0 * vx), "vz": clamp_i16(-100.0 * vz),
        "ind_airspeed": speed_cmps, "true_airspeed": speed_cmps,
        # mG, NED, coordinate acceleration (documented: not specific force)
        "xacc": clamp_i16(ay / 9.80665 * 1000.0), "yacc": clamp_i16(ax / 9.80665 * 1000.0),
        "zacc": clamp_i16(-az / 9.80665 * 1000.0),
    }


