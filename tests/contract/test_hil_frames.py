"""Contract: the sim's HIL encoder and the autopilot's decoder invert each other through real
pymavlink framing, and the NED/FRD mapping of design §1 is the rotation it claims to be."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.mavlink.hil_decode import euler_zyx_from_quat, state_from_odometry
from sitl.hil_encode import body_rates_flu, ned_euler_from_enu, odometry_fields, quat_from_euler_zyx


def _rot_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def _random_state(rng: random.Random) -> list[float]:
    return ([rng.uniform(-50, 50) for _ in range(3)] + [rng.uniform(-5, 5) for _ in range(3)]
            + [rng.uniform(-1.3, 1.3), rng.uniform(-1.3, 1.3), rng.uniform(-3.1, 3.1)]
            + [rng.uniform(-2, 2) for _ in range(3)])


def test_ned_mapping_is_the_frame_change_of_the_enu_rotation():
    """R_ned_frd = T R_enu_flu F with T = ENU->NED, F = FRD->FLU: its ZYX angles are those of design §1."""
    t_enu_ned = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    f_frd_flu = np.diag([1, -1, -1])
    rng = random.Random(1)
    for _ in range(200):
        phi, theta, psi = rng.uniform(-1.4, 1.4), rng.uniform(-1.4, 1.4), rng.uniform(-3.1, 3.1)
        r_ned = t_enu_ned @ _rot_zyx(phi, theta, psi) @ f_frd_flu
        assert np.allclose(r_ned, _rot_zyx(*ned_euler_from_enu(phi, theta, psi)), atol=1e-12)


def test_thrust_direction_matches_A1():
    """The body z axis of R(phi, theta, psi) is the thrust direction printed in (A1)."""
    phi, theta, psi = 0.3, -0.2, 1.1
    bz = _rot_zyx(phi, theta, psi)[:, 2]
    a1 = (math.cos(psi) * math.sin(theta) * math.cos(phi) + math.sin(psi) * math.sin(phi),
          math.sin(psi) * math.sin(theta) * math.cos(phi) - math.cos(psi) * math.sin(phi),
          math.cos(theta) * math.cos(phi))
    assert np.allclose(bz, a1, atol=1e-12)


def test_quaternion_round_trip():
    rng = random.Random(2)
    for _ in range(500):
        e = (rng.uniform(-3.1, 3.1), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1))
        back = euler_zyx_from_quat(*quat_from_euler_zyx(*e))
        assert back == pytest.approx(e, abs=1e-9)


def test_body_rates_match_rotation_derivative():
    """omega_body^ = R^T dR/dt, computed numerically, equals body_rates_flu."""
    phi, theta, psi, dphi, dtheta, dpsi = 0.2, -0.4, 0.7, 0.5, -0.3, 0.9
    h = 1e-6
    r0 = _rot_zyx(phi, theta, psi)
    r1 = _rot_zyx(phi + h * dphi, theta + h * dtheta, psi + h * dpsi)
    w = r0.T @ (r1 - r0) / h
    p, q, r = body_rates_flu(phi, theta, dphi, dtheta, dpsi)
    assert (w[2, 1], w[0, 2], w[1, 0]) == pytest.approx((p, q, r), abs=1e-5)


def test_odometry_round_trip_through_real_mavlink_framing():
    sim = mavlink2.MAVLink(None, srcSystem=1, srcComponent=200)
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = random.Random(3)
    for k in range(300):
        state = _random_state(rng)
        raw = sim.odometry_encode(**odometry_fields(state, 4000 * k)).pack(sim)
        msgs = ap.parse_buffer(raw)
        assert msgs is not None and len(msgs) == 1
        decoded = state_from_odometry(msgs[0])
        assert decoded.t_s == k / 250
        got = decoded.pos_enu_m + decoded.vel_enu_mps + decoded.euler_rad + decoded.euler_rate_radps
        # float32 on the wire: relative 6e-8, angles through a unit quaternion ~1e-6 rad
        assert got[:6] == pytest.approx(state[:6], rel=1e-6, abs=1e-5)
        assert got[6:9] == pytest.approx(state[6:9], abs=2e-6)
        assert got[9:] == pytest.approx(state[9:], rel=1e-5, abs=2e-5)
