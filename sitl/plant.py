"""Rigid-body model (A1) of the Mars coaxial UAV and its fixed-step RK4 integrator.

State: a plain list of 12 floats
``[x, y, z, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot, psi_dot]`` in ENU metres,
m/s, rad and Euler-angle rates rad/s (design §1, §2.1). Inputs u = (u1..u4): u1 in
m/s^2 (thrust per unit mass), u2..u4 in rad/s^2. Pure Python floats and ``math``:
the co-simulation calls this 4000 times per simulated second, and numpy's per-call
overhead on 12-element arrays would dominate. No ground contact (the SITL adds it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from math import cos, sin
from typing import Protocol

from marscoax_base.airframe import AirframeParams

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
             params: AirframeParams, gust: Gust, core: Callable[..., tuple[float, ...]] | None = None
             ) -> list[float]:
    """One classic RK4 step of (A1) from t_s to t_s + dt_s, u held, gust at the stage times
    (t_s, t_s + dt_s/2 twice, t_s + dt_s): ``rk4_core`` with the gust sampled there.

    ``core``: what computes ``rk4_core`` (the SITL's compiled twin, ``marscoax_base.jit.HotPath``;
    the same function to the bit); it gets the state as a tuple."""
    k_x, k_y, k_z, k_phi, k_theta, k_psi = params.effective_damping()
    d0x, d0y, d0z = gust.accel_enu_mps2(t_s)
    dmx, dmy, dmz = gust.accel_enu_mps2(t_s + 0.5 * dt_s)
    d1x, d1y, d1z = gust.accel_enu_mps2(t_s + dt_s)
    return list((core or rk4_core)(tuple(state), u[0], u[1], u[2], u[3], d0x, d0y, d0z, dmx, dmy, dmz,
                                   d1x, d1y, d1z, dt_s, params.g_mps2, k_x, k_y, k_z, k_phi, k_theta, k_psi))


def rk4_core(state: Sequence[float], u1: float, u2: float, u3: float, u4: float,
             d0x: float, d0y: float, d0z: float, dmx: float, dmy: float, dmz: float,
             d1x: float, d1y: float, d1z: float, h: float, g: float, k_x: float, k_y: float, k_z: float,
             k_phi: float, k_theta: float, k_psi: float) -> tuple[float, ...]:
    """The RK4 step of ``rk4_step`` as a pure function: the gust d0 at t, dm at t + h/2, d1 at t + h;
    floats in, a tuple out, so the campaign's compiled flight runs it unchanged (docs/campaigns.md).

    Hand-unrolled (the hot loop of the co-simulation): positions and angles enter A1 only
    through their rates, so each stage needs just the 6 rates and the 3 angles.
    """
    h2 = 0.5 * h
    x, y, z, vx, vy, vz = state[0], state[1], state[2], state[3], state[4], state[5]
    ph, th, ps, pd, qd, rd = state[6], state[7], state[8], state[9], state[10], state[11]
    # angular part is linear and decoupled: rate' = u + k rate
    a_p = u2 + k_phi * pd
    a_q = u3 + k_theta * qd
    a_r = u4 + k_psi * rd
    # stage 1
    cph, sph, cth, sth, cps, sps = cos(ph), sin(ph), cos(th), sin(th), cos(ps), sin(ps)
    ax1 = (cps * sth * cph + sps * sph) * u1 + k_x * vx + d0x
    ay1 = (sps * sth * cph - cps * sph) * u1 + k_y * vy + d0y
    az1 = cth * cph * u1 - g + k_z * vz + d0z
    # stage 2
    vx2, vy2, vz2 = vx + h2 * ax1, vy + h2 * ay1, vz + h2 * az1
    pd2, qd2, rd2 = pd + h2 * a_p, qd + h2 * a_q, rd + h2 * a_r
    ph2, th2, ps2 = ph + h2 * pd, th + h2 * qd, ps + h2 * rd
    a_p2, a_q2, a_r2 = u2 + k_phi * pd2, u3 + k_theta * qd2, u4 + k_psi * rd2
    cph, sph, cth, sth, cps, sps = cos(ph2), sin(ph2), cos(th2), sin(th2), cos(ps2), sin(ps2)
    ax2 = (cps * sth * cph + sps * sph) * u1 + k_x * vx2 + dmx
    ay2 = (sps * sth * cph - cps * sph) * u1 + k_y * vy2 + dmy
    az2 = cth * cph * u1 - g + k_z * vz2 + dmz
    # stage 3
    vx3, vy3, vz3 = vx + h2 * ax2, vy + h2 * ay2, vz + h2 * az2
    pd3, qd3, rd3 = pd + h2 * a_p2, qd + h2 * a_q2, rd + h2 * a_r2
    ph3, th3, ps3 = ph + h2 * pd2, th + h2 * qd2, ps + h2 * rd2
    a_p3, a_q3, a_r3 = u2 + k_phi * pd3, u3 + k_theta * qd3, u4 + k_psi * rd3
    cph, sph, cth, sth, cps, sps = cos(ph3), sin(ph3), cos(th3), sin(th3), cos(ps3), sin(ps3)
    ax3 = (cps * sth * cph + sps * sph) * u1 + k_x * vx3 + dmx
    ay3 = (sps * sth * cph - cps * sph) * u1 + k_y * vy3 + dmy
    az3 = cth * cph * u1 - g + k_z * vz3 + dmz
    # stage 4
    vx4, vy4, vz4 = vx + h * ax3, vy + h * ay3, vz + h * az3
    pd4, qd4, rd4 = pd + h * a_p3, qd + h * a_q3, rd + h * a_r3
    ph4, th4, ps4 = ph + h * pd3, th + h * qd3, ps + h * rd3
    a_p4, a_q4, a_r4 = u2 + k_phi * pd4, u3 + k_theta * qd4, u4 + k_psi * rd4
    cph, sph, cth, sth, cps, sps = cos(ph4), sin(ph4), cos(th4), sin(th4), cos(ps4), sin(ps4)
    ax4 = (cps * sth * cph + sps * sph) * u1 + k_x * vx4 + d1x
    ay4 = (sps * sth * cph - cps * sph) * u1 + k_y * vy4 + d1y
    az4 = cth * cph * u1 - g + k_z * vz4 + d1z
    h6 = h / 6.0
    return (x + h6 * (vx + 2.0 * (vx2 + vx3) + vx4),
            y + h6 * (vy + 2.0 * (vy2 + vy3) + vy4),
            z + h6 * (vz + 2.0 * (vz2 + vz3) + vz4),
            vx + h6 * (ax1 + 2.0 * (ax2 + ax3) + ax4),
            vy + h6 * (ay1 + 2.0 * (ay2 + ay3) + ay4),
            vz + h6 * (az1 + 2.0 * (az2 + az3) + az4),
            ph + h6 * (pd + 2.0 * (pd2 + pd3) + pd4),
            th + h6 * (qd + 2.0 * (qd2 + qd3) + qd4),
            ps + h6 * (rd + 2.0 * (rd2 + rd3) + rd4),
            pd + h6 * (a_p + 2.0 * (a_p2 + a_p3) + a_p4),
            qd + h6 * (a_q + 2.0 * (a_q2 + a_q3) + a_q4),
            rd + h6 * (a_r + 2.0 * (a_r2 + a_r3) + a_r4))


def rk4_step_reference(state: Sequence[float], u: Sequence[float], t_s: float, dt_s: float,
                       params: AirframeParams, gust: Gust) -> list[float]:
    """Textbook RK4 on ``derivative`` (slow; the unrolled ``rk4_step`` is tested against it)."""
    h = dt_s
    d0 = gust.accel_enu_mps2(t_s)
    dm = gust.accel_enu_mps2(t_s + 0.5 * h)
    d1 = gust.accel_enu_mps2(t_s + h)
    a = derivative(state, u, d0, params)
    b = derivative([state[i] + 0.5 * h * a[i] for i in range(12)], u, dm, params)
    c = derivative([state[i] + 0.5 * h * b[i] for i in range(12)], u, dm, params)
    d = derivative([state[i] + h * c[i] for i in range(12)], u, d1, params)
    return [state[i] + h / 6.0 * (a[i] + 2.0 * (b[i] + c[i]) + d[i]) for i in range(12)]


def hover_state(pos_enu_m: Sequence[float], psi_rad: float = 0.0) -> list[float]:
    """At rest at ``pos_enu_m``, level, heading ``psi_rad`` (design §3.8 initial state)."""
    return [float(pos_enu_m[0]), float(pos_enu_m[1]), float(pos_enu_m[2]), 0.0, 0.0, 0.0,
            0.0, 0.0, float(psi_rad), 0.0, 0.0, 0.0]
