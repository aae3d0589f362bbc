"""Frames and angle conventions (design §1): the one definition the stack's code uses.

Internally everything is ENU (x east, y north, z up) with the paper's A1 Euler angles
(phi, theta, psi) of the FLU body, R = Rz(psi) Ry(theta) Rx(phi), psi = 0 facing east.
MAVLink speaks NED / FRD: pos_ned = (y, x, -z), roll = phi, pitch = -theta,
yaw = wrap(pi/2 - psi), body rates FRD = (p, -q, -r) of the FLU rates (p, q, r).

Deliberately NOT used by the HIL wire pair: the simulator's encoder (``sitl/hil_encode.py``)
and the autopilot's decoder (``autopilot/mavlink/hil_decode.py``) carry their own, independent
implementations, so that ``tests/contract/test_hil_frames.py`` checking one against the other
can catch a convention error in either; everything else takes the conventions from here.

**Tilt** (the one definition the project uses, everywhere it says "tilt"): the angle between the
body z axis (the rotors' thrust axis) and world up, ``acos(cos φ cos θ)`` for the A1 Euler
angles (yaw does not tilt). It is at least max(|φ|, |θ|) and is the quantity a tilt limit
(MAX_TILT_DEG) is meant to bound.
"""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]
TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """``angle_rad`` wrapped to [-pi, pi); NaN for a non-finite angle.

    ``math.remainder`` is exact (an angle already inside the range comes back unchanged, to the
    bit, where ``(a + pi) % 2pi - pi`` would round a small angle to a multiple of ulp(pi)); only
    its +pi is moved to -pi to make the range half-open.
    """
    if not math.isfinite(angle_rad):
        return math.nan
    r = math.remainder(angle_rad, TWO_PI)
    return r - TWO_PI if r >= math.pi else r


def enu_to_ned(v: Vec3) -> Vec3:
    """(east, north, up) -> (north, east, down); the same swap maps NED back to ENU."""
    return (v[1], v[0], -v[2])


ned_to_enu = enu_to_ned


def flu_to_frd(v: Vec3) -> Vec3:
    """Body (forward, left, up) -> (forward, right, down); its own inverse."""
    return (v[0], -v[1], -v[2])


frd_to_flu = flu_to_frd


def euler_ned_from_enu(euler_rad: Vec3) -> Vec3:
    """A1 (phi, theta, psi) of the FLU body in ENU -> MAVLink (roll, pitch, yaw) of FRD in NED."""
    phi, theta, psi = euler_rad
    return (phi, -theta, wrap_pi(0.5 * math.pi - psi))


def euler_enu_from_ned(euler_ned_rad: Vec3) -> Vec3:
    """MAVLink (roll, pitch, yaw) of FRD in NED -> A1 (phi, theta, psi); the inverse of the above."""
    roll, pitch, yaw = euler_ned_rad
    return (roll, -pitch, wrap_pi(0.5 * math.pi - yaw))


def body_rates_flu(euler_rad: Vec3, euler_rate_radps: Vec3) -> Vec3:
    """A1 Euler-angle rates -> FLU body rates (p, q, r) in rad/s (ZYX kinematics)."""
    phi, theta, _ = euler_rad
    dphi, dtheta, dpsi = euler_rate_radps
    sphi, cphi = math.sin(phi), math.cos(phi)
    stheta, ctheta = math.sin(theta), math.cos(theta)
    return (dphi - stheta * dpsi, cphi * dtheta + sphi * ctheta * dpsi, -sphi * dtheta + cphi * ctheta * dpsi)


def quat_from_euler_zyx(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Hamilton quaternion (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll), any frame pair."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def euler_zyx_from_quat(w: float, x: float, y: float, z: float) -> Vec3:
    """(roll, pitch, yaw) of a Hamilton quaternion (normalised first), R = Rz Ry Rx; NaNs for
    a zero or non-finite quaternion. Pitch is clamped at +-90 deg against rounding."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        return (math.nan, math.nan, math.nan)
    w, x, y, z = w / n, x / n, y / n, z / n
    return (math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
            math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def tilt_rad(phi_rad: float, theta_rad: float) -> float:
    """Tilt [rad] of the body z axis from world up: acos(cos φ cos θ), in [0, π]."""
    c = math.cos(phi_rad) * math.cos(theta_rad)
    return math.acos(max(-1.0, min(1.0, c)))
