"""Rigid-body model (A1) of the Mars coaxial UAV and its fixed-step RK4 integrator.

State: a plain list of 12 floats
``[x, y, z, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot, psi_dot]`` in ENU metres,
m/s, rad and Euler-angle rates rad/s (DESIGN §1, §2.1). Inputs u = (u1..u4): u1 in
m/s^2 (thrust per unit mass), u2..u4 in rad/s^2. Pure Python floats and ``math``:
the co-simulation calls this 4000 times per simulated second, and numpy's per-call
overhead on 12-element arrays would dominate. No ground contact (the SITL adds it).
"""

from __future__ import annotations

from collections.abc import Sequence
from math import cos, sin
from typing import Protocol

from sitl.params import AirframeParams

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi",
               "phi_dot", "theta_dot", "psi_dot")


class Gust(Protocol):
    """A disturbance acceleration field d(t) of A1, in ENU m/s^2."""

    def accel_enu_mps2(self, t_s: float) -> tuple[float, float, float]: ...


def derivative(state: Sequence[float], u: Sequence[float], d_enu_mps2: Sequence[float],
               params: AirframeParams) -> list[float]:
    """Implements (A1): time derivative of ``state`` under input ``u`` and disturbance d."""
    k_x, k_y, k_z, k_phi, k_theta, k_psi = params.effective_damping()
    return _deriv(state, u[0], u[1], u[2], u[3], d_enu_mps2[0], d_enu_mps2[1], d_enu_mps2[2],
                  params.g_mps2, k_x, k_y, k_z, k_phi, k_theta, k_psi)


def _deriv(s: Sequence[float], u1: float, u2: float, u3: float, u4: float,
           dx: float, dy: float, dz: float, g: float, k_x: float, k_y: float, k_z: float,
           k_phi: float, k_theta: float, k_psi: float) -> list[float]:
    vx = s[3]
    vy = s[4]
    vz = s[5]
    cph = cos(s[6])
    sph = sin(s[6])
    cth = cos(s[7])
    sth = sin(s[7])
    cps = cos(s[8])
    sps = sin(s[8])
    p_d = s[9]
    q_d = s[10]
    r_d = s[11]
    return [vx, vy, vz,
            (cps * sth * cph + sps * sph) * u1 + k_x * vx + dx,
            (sps * sth * cph - cps * sph) * u1 + k_y * vy + dy,
            -g + cth * cph * u1 + k_z * vz + dz,
            p_d, q_d, r_d,
            u2 + k_phi * p_d, u3 + k_theta * q_d, u4 + k_psi * r_d]


def rk4_step(state: Sequence[float], u: Sequence[float], t_s: float, dt_s: float,
             params: AirframeParams, gust: Gust) -> list[float]:
    """One classic RK4 step of (A1) from t_s to t_s + dt_s, u held, gust at the stage times."""
    k_x, k_y, k_z, k_phi, k_theta, k_psi = params.effective_damping()
    g = params.g_mps2
    u1, u2, u3, u4 = u[0], u[1], u[2], u[3]
    h = dt_s
    h2 = 0.5 * h
    d0 = gust.accel_enu_mps2(t_s)
    dm = gust.accel_enu_mps2(t_s + h2)
    d1 = gust.accel_enu_mps2(t_s + h)
    a = _deriv(state, u1, u2, u3, u4, d0[0], d0[1], d0[2], g, k_x, k_y, k_z, k_phi, k_theta, k_psi)
    s2 = [state[i] + h2 * a[i] for i in range(12)]
    b = _deriv(s2, u1, u2, u3, u4, dm[0], dm[1], dm[2], g, k_x, k_y, k_z, k_phi, k_theta, k_psi)
    s3 = [state[i] + h2 * b[i] for i in range(12)]
    c = _deriv(s3, u1, u2, u3, u4, dm[0], dm[1], dm[2], g, k_x, k_y, k_z, k_phi, k_theta, k_psi)
    s4 = [state[i] + h * c[i] for i in range(12)]
    d = _deriv(s4, u1, u2, u3, u4, d1[0], d1[1], d1[2], g, k_x, k_y, k_z, k_phi, k_theta, k_psi)
    h6 = h / 6.0
    return [state[i] + h6 * (a[i] + 2.0 * (b[i] + c[i]) + d[i]) for i in range(12)]


def hover_state(pos_enu_m: Sequence[float], psi_rad: float = 0.0) -> list[float]:
    """At rest at ``pos_enu_m``, level, heading ``psi_rad`` (DESIGN §2.7 initial state)."""
    return [float(pos_enu_m[0]), float(pos_enu_m[1]), float(pos_enu_m[2]), 0.0, 0.0, 0.0,
            0.0, 0.0, float(psi_rad), 0.0, 0.0, 0.0]
