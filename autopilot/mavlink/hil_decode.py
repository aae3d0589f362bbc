"""Autopilot side of the HIL wire: MAVLink truth (NED/FRD) -> VehicleState (ENU, A1 Euler angles).

The inverse of the sim's encoder, written independently (design §1): ENU = (y_ned, x_ned, -z_ned),
phi = roll, theta = -pitch, psi = wrap(pi/2 - yaw); FLU body rates (p, -q_frd, -r_frd) are
turned into Euler-angle rates with the ZYX kinematic matrix. The conversions here are kept apart
from marscoax_base.frames on purpose (the contract test checks this decoder against the sim's
independent encoder; a shared definition would check a function against itself).
"""

from __future__ import annotations

import math
from typing import Any

from autopilot.records import VehicleState
from marscoax_base.wire import SIM_LOCKSTEP_BIT


def sim_is_lockstep(heartbeat: Any) -> bool:
    """Whether the simulator's HEARTBEAT says it runs lockstep (sim time waits for us)."""
    return bool(int(heartbeat.custom_mode) & SIM_LOCKSTEP_BIT)


def euler_zyx_from_quat(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a unit Hamilton quaternion, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        return (math.nan, math.nan, math.nan)
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, s)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def euler_rates_from_body(phi: float, theta: float, p: float, q: float, r: float) -> tuple[float, float, float]:
    """ZYX Euler-angle rates from FLU body rates; singular only at |theta| = 90 deg."""
    sphi, cphi = math.sin(phi), math.cos(phi)
    ctheta = math.cos(theta)
    t = q * sphi + r * cphi
    return (p + t * math.tan(theta), q * cphi - r * sphi, t / ctheta)


def state_from_odometry(msg: Any) -> VehicleState:
    """Decode an ODOMETRY message (frame LOCAL_NED, twist in LOCAL_NED) into the paper's state."""
    w, qx, qy, qz = msg.q
    pos, vel, euler, rates = decode_odometry(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, w, qx, qy, qz,
                                             msg.rollspeed, msg.pitchspeed, msg.yawspeed)
    return VehicleState(t_s=msg.time_usec / 1e6, pos_enu_m=pos, vel_enu_mps=vel, euler_rad=euler,
                        euler_rate_radps=rates)


def decode_odometry(x: float, y: float, z: float, vx: float, vy: float, vz: float, w: float, qx: float,
                    qy: float, qz: float, rollspeed: float, pitchspeed: float, yawspeed: float
                    ) -> tuple[tuple[float, float, float], ...]:
    """ODOMETRY's float fields -> (pos ENU, vel ENU, (phi, theta, psi), Euler-angle rates), a pure
    function (the campaign's compiled flight calls it too)."""
    roll, pitch, yaw = euler_zyx_from_quat(w, qx, qy, qz)
    phi, theta = roll, -pitch
    psi = math.pi / 2.0 - yaw
    psi = (psi + math.pi) % (2.0 * math.pi) - math.pi
    p, q, r = rollspeed, -pitchspeed, -yawspeed
    dphi, dtheta, dpsi = euler_rates_from_body(phi, theta, p, q, r)
    return (y, x, -z), (vy, vx, -vz), (phi, theta, psi), (dphi, dtheta, dpsi)
