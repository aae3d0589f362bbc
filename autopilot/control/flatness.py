"""Differential-flatness maps of the Mars coaxial UAV (design §3.1, §2.3).

With T = tau_z + g_m > 0 and the lumped disturbances w = k v + d, (A1) gives

    x'' - w_x = T a_x,   y'' - w_y = T a_y,   (a_x, a_y) = H(psi) q,
    q = (tan theta, tan phi / cos theta),  H = [[c psi, s psi], [s psi, -c psi]],

and (C1, corrected) x^(4) = T a_x'' + 2 T' a_x' + T'' a_x + w_x'' (same for y), with
tau_1 = a_x'', tau_2 = -a_y''. The attitude follows from the flat outputs by (C2,
corrected: the denominator is T). Pure floats and ``math``; called once per control step.
"""

from __future__ import annotations

from math import asin, atan, cos, sin, sqrt, tan


def q_and_rate(phi: float, theta: float, phi_d: float, theta_d: float
               ) -> tuple[float, float, float, float]:
    """q = (tan theta, tan phi sec theta) and its time derivative."""
    tth = tan(theta)
    sec_th = 1.0 / cos(theta)
    tph = tan(phi)
    sec2_ph = 1.0 + tph * tph
    q0 = tth
    q1 = tph * sec_th
    q0d = (1.0 + tth * tth) * theta_d
    q1d = sec2_ph * sec_th * phi_d + tph * sec_th * tth * theta_d
    return q0, q1, q0d, q1d


def a_xy_rate(phi: float, theta: float, psi: float, phi_d: float, theta_d: float, psi_d: float
              ) -> tuple[float, float, float, float]:
    """(a_x, a_y, a_x', a_y') with a' = H q' + H' q psi'."""
    q0, q1, q0d, q1d = q_and_rate(phi, theta, phi_d, theta_d)
    c = cos(psi)
    s = sin(psi)
    ax = c * q0 + s * q1
    ay = s * q0 - c * q1
    # H' = [[-s, c], [c, s]]
    axd = c * q0d + s * q1d + (-s * q0 + c * q1) * psi_d
    ayd = s * q0d - c * q1d + (c * q0 + s * q1) * psi_d
    return ax, ay, axd, ayd


def _r_terms(phi: float, theta: float, phi_d: float, theta_d: float
             ) -> tuple[float, float, float]:
    """r0, r1 of §2.3 and the theta''-coefficient of q1'' (tan phi sec theta tan theta)."""
    tth = tan(theta)
    sec_th = 1.0 / cos(theta)
    sec2_th = 1.0 + tth * tth
    tph = tan(phi)
    sec2_ph = 1.0 + tph * tph
    r0 = 2.0 * sec2_th * tth * theta_d * theta_d
    r1 = (2.0 * sec2_ph * tph * sec_th * phi_d * phi_d
          + 2.0 * sec2_ph * sec_th * tth * phi_d * theta_d
          + tph * sec_th * (tth * tth + sec2_th) * theta_d * theta_d)
    return r0, r1, tph * sec_th * tth


def a_xy_accel(phi: float, theta: float, psi: float, phi_d: float, theta_d: float, psi_d: float,
               phi_dd: float, theta_dd: float, psi_dd: float) -> tuple[float, float]:
    """Forward map: (a_x'', a_y'') for given Euler angles, rates and accelerations.

    a'' = H q'' + 2 H' q' psi' - H q psi'^2 + H' q psi''.
    """
    q0, q1, q0d, q1d = q_and_rate(phi, theta, phi_d, theta_d)
    r0, r1, coupling = _r_terms(phi, theta, phi_d, theta_d)
    sec2_th = 1.0 + tan(theta) ** 2
    sec_th = 1.0 / cos(theta)
    sec2_ph = 1.0 + tan(phi) ** 2
    q0dd = sec2_th * theta_dd + r0
    q1dd = sec2_ph * sec_th * phi_dd + coupling * theta_dd + r1
    c = cos(psi)
    s = sin(psi)
    w2 = psi_d * psi_d
    # H q'' - H q psi'^2 + H'(2 q' psi' + q psi'')
    g0 = q0dd - q0 * w2
    g1 = q1dd - q1 * w2
    h0 = 2.0 * q0d * psi_d + q0 * psi_dd
    h1 = 2.0 * q1d * psi_d + q1 * psi_dd
    return (c * g0 + s * g1 - s * h0 + c * h1, s * g0 - c * g1 + c * h0 + s * h1)


def invert_accel(ax_dd: float, ay_dd: float, phi: float, theta: float, psi: float,
                 phi_d: float, theta_d: float, psi_d: float, psi_dd: float) -> tuple[float, float]:
    """§2.3: the Euler accelerations (phi'', theta'') that realise a'' = (ax_dd, ay_dd).

    q''_des = H (a''_des - H' q psi'' - 2 H' q' psi') + psi'^2 q,
    theta'' = (q0''_des - r0) cos^2 theta,
    phi''   = (q1''_des - r1 - tan phi sec theta tan theta theta'') cos^2 phi cos theta.
    The Jacobian determinant sec^2 phi sec^3 theta never vanishes for |phi|, |theta| < 90 deg.
    """
    q0, q1, q0d, q1d = q_and_rate(phi, theta, phi_d, theta_d)
    r0, r1, coupling = _r_terms(phi, theta, phi_d, theta_d)
    c = cos(psi)
    s = sin(psi)
    h0 = 2.0 * q0d * psi_d + q0 * psi_dd
    h1 = 2.0 * q1d * psi_d + q1 * psi_dd
    # b = a''_des - H' h, H' = [[-s, c], [c, s]]
    b0 = ax_dd - (-s * h0 + c * h1)
    b1 = ay_dd - (c * h0 + s * h1)
    w2 = psi_d * psi_d
    q0dd = c * b0 + s * b1 + w2 * q0
    q1dd = s * b0 - c * b1 + w2 * q1
    cth = cos(theta)
    cph = cos(phi)
    theta_dd = (q0dd - r0) * cth * cth
    phi_dd = (q1dd - r1 - coupling * theta_dd) * cph * cph * cth
    return phi_dd, theta_dd


def attitude_from_flat(ax_net: float, ay_net: float, thrust: float, psi: float
                       ) -> tuple[float, float]:
    """(C2), corrected: (phi, theta) from (x'' - w_x, y'' - w_y), T and psi.

    theta = atan((ax c psi + ay s psi) / T), phi = asin((ax s psi - ay c psi) / |(ax, ay, T)|).
    """
    c = cos(psi)
    s = sin(psi)
    theta = atan((ax_net * c + ay_net * s) / thrust)
    norm = sqrt(ax_net * ax_net + ay_net * ay_net + thrust * thrust)
    phi = asin((ax_net * s - ay_net * c) / norm)
    return phi, theta


def thrust_to_u1(thrust: float, phi: float, theta: float) -> float:
    """u1 = T / (cos theta cos phi) (from z'' = -g + c theta c phi u1 + w_z)."""
    return thrust / (cos(theta) * cos(phi))
