"""Flight envelope of the flat chain: tilt and thrust limits that hold (design §3.9, docs/envelope.md).

Three pieces, pure floats, called once per control step by the flatness controller:

* :func:`thrust_priority` - altitude-priority thrust (PX4 style): the vertical thrust T is
  capped at sqrt(U1_MAX^2 - (m U1_MAX)^2) so a margin m of horizontal authority always
  remains, and the horizontal part gets what is left: |a| <= sqrt(U1_MAX^2 - T^2) / T.
* :func:`tilt_barrier` - the tilt bound on the flat chain. With q = (tan theta, tan phi / cos theta)
  and a = H(psi) q (§2.2), |a|^2 = (1 - c^2 phi c^2 theta) / (c^2 phi c^2 theta), so
  |a| = tan(tilt), tilt = acos(cos phi cos theta): the tilt limit is the disc |a| <= tan T.
  a is a double integrator driven by a'' = (tau_1, -tau_2), which the inversion (§2.3)
  realises exactly, so a second-order control barrier h = r_max - |a|,
  h'' + 2 w h' + w^2 h >= 0, bounds the radial part of a'' and keeps h >= 0 (and pulls
  back, critically damped, when r_max shrinks below |a|).
* ``command_filter_*`` - a constrained command filter (Farrell et al. 2009) on the
  horizontal reference: a 4th-order chain x_f whose acceleration stays inside the disc of
  reachable accelerations (centred at the estimated lumped disturbance w_hat, radius
  (1 - margin) T tan T_eff). The position law tracks x_f (the compensated error
  eps = x_f - p); what the barrier removes from the command is fed back into x_f, so the
  sliding variable never integrates a saturation and nothing winds up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from marscoax_base.numeric import norm2

Vec2 = tuple[float, float]


@dataclass(frozen=True, slots=True)
class EnvelopeGains:
    """Gains of the envelope (docs/envelope.md). All rad/s or 1/s unless stated.

    barrier_omega: w of the tilt barrier (critically damped pull-back).
    accel_frac: |a''| <= accel_frac U23_MAX (the inversion then stays inside U23_MAX).
    kp, kv: the filter's position / velocity loops (s^2 + kv s + kv kp, double pole at -2).
    omega_a, zeta_a: the filter's acceleration lag (a_f follows the clipped a_d).
    accel_margin: fraction of the reachable horizontal acceleration kept in reserve for the
    tracking law (the filter asks at most (1 - margin) of it).
    brake_frac: fraction of that acceleration, less |w_hat|, the filter plans to brake with
    (sqrt law), never below min_brake_mps2.
    kp_z, kv_z: the altitude filter's loops (same double pole at -2).
    v_return_mps, vz_return_mps: the filters' return speed to the reference (beyond its own).
    """

    barrier_omega: float = 15.0
    accel_frac: float = 0.5
    kp: float = 1.0
    kv: float = 4.0
    omega_a: float = 10.0
    zeta_a: float = 0.9
    accel_margin: float = 0.05
    brake_frac: float = 0.5
    min_brake_mps2: float = 0.05
    kp_z: float = 1.0
    v_return_mps: float = 1.5
    vz_return_mps: float = 1.0
    kv_z: float = 4.0


def _clip_norm(x: float, y: float, r: float) -> tuple[float, float, bool]:
    n = norm2(x, y)
    if n <= r:
        return x, y, False
    s = r / n if n > 0.0 else 0.0
    return x * s, y * s, True


def thrust_priority(thrust_dem: float, u1_max: float, xy_margin: float, xy_demand: float = math.inf
                    ) -> tuple[float, float]:
    """(T, r_max): vertical thrust first, horizontal what remains (PX4 MPC_THR_XY_MARG).

    The horizontal thrust kept in reserve is min(xy_demand, m U1_MAX) (nothing is reserved
    when nothing horizontal is asked), T = min(thrust_dem, sqrt(U1_MAX^2 - reserve^2));
    r_max = tan of the largest tilt at which u1 = T / cos(tilt) <= U1_MAX, i.e.
    sqrt(U1_MAX^2 - T^2) / T. ``thrust_dem`` <= 0 gives r_max = inf (the tilt limit alone applies).
    """
    m = min(max(xy_margin, 0.0), 0.99)
    reserve = min(max(xy_demand, 0.0), m * u1_max)
    t_cap = math.sqrt(u1_max * u1_max - reserve * reserve)
    t = min(thrust_dem, t_cap)
    if t <= 0.0:
        return t, math.inf
    rem = u1_max * u1_max - t * t
    return t, math.sqrt(rem) / t if rem > 0.0 else 0.0


def tilt_barrier(a: Vec2, a_d: Vec2, a_dd: Vec2, r_max: float, omega: float,
                 a_dd_max: float = math.inf) -> tuple[Vec2, bool]:
    """Radially limit a'' so |a| <= r_max stays invariant: returns (a'', active).

    |a''| is first limited to ``a_dd_max`` (a fraction of U23_MAX, so the inversion's
    phi'', theta'' are not clipped afterwards and the a'' applied is the a'' shaped here).

    h = r_max - |a|, h' = -n.a', h'' = -n.a'' - |a'_perp|^2 / |a| (n = a / |a|); the
    condition h'' + 2 w h' + w^2 h >= 0 reads n.a'' <= w^2 h - 2 w n.a' - |a'_perp|^2 / |a|.
    Only the radial component is cut, the tangential one (turning the tilt direction) is kept.
    The curvature term uses max(|a|, r_max / 2): |a'_perp|^2 / |a| is singular at the centre,
    where a passing close to level with any tilt rate made it cut a'' hard, far from the edge
    (a double integrator from a = 0 at a' = (0, 0.83) under a'' = (0.016, -18.9) was thrown
    sideways and left a disc of radius 1 by 0.04); from half the disc outwards it is exact.
    """
    ddx, ddy, big = _clip_norm(a_dd[0], a_dd[1], a_dd_max)
    a_dd = (ddx, ddy)
    r = norm2(a[0], a[1])
    if r < 1e-9 or not math.isfinite(r_max):
        return a_dd, big
    nx, ny = a[0] / r, a[1] / r
    rd = nx * a_d[0] + ny * a_d[1]
    perp2 = max(a_d[0] * a_d[0] + a_d[1] * a_d[1] - rd * rd, 0.0)
    bound = omega * omega * (r_max - r) - 2.0 * omega * rd - perp2 / max(r, 0.5 * r_max)
    radial = nx * a_dd[0] + ny * a_dd[1]
    if radial <= bound:
        return a_dd, big
    cut = radial - bound
    return (a_dd[0] - cut * nx, a_dd[1] - cut * ny), True


# ---------------------------------------------------------------- command filters
# Pure functions on state tuples (floats in, tuples out): the controller's step function calls them,
# and so does its compiled form (docs/campaigns.md).
#
# Horizontal command filter for the flat outputs (x, y), 4th order. Per step (reference
# r = (r0..r4) per axis):
#   e = r0 - p_f; v_d = r1 + e min(kp, sqrt(2 b A / |e|))   (sqrt braking, b = brake_frac)
#   a_d = r2 + kv (v_d - v_f);  a_d - w_hat clipped to the disc of radius A = (1 - margin) R
#   s_f = ff4 + w_a^2 (a_d - a_f) + 2 zeta w_a (ff3 - j_f)  (= x_f^(4))
# with the reference's own r3, r4 as feed-forward ff3, ff4 while a_d is not clipped (so an
# already feasible reference passes through unchanged: x_f = x_r is invariant), none while
# it is. ``command_filter_advance`` integrates with s_f + delta, delta = the x^(4) the barrier removed.
#
# State: p_f, v_f, a_f, j_f, each (x, y), then s_f (x, y), the clipped flag (0/1, index
# CF_CLIPPED) and the demand |a_d - w_hat| the filter asked before clipping (CF_DEMAND).
CF_CLIPPED = 10
CF_DEMAND = 11


def command_filter_gains(g: EnvelopeGains) -> tuple[float, float, float, float, float, float, float, float]:
    """The gains ``command_filter_output`` takes."""
    return (g.kp, g.kv, g.omega_a, g.zeta_a, g.accel_margin, g.brake_frac, g.min_brake_mps2, g.v_return_mps)


def command_filter_reset(pos: Vec2, vel: Vec2) -> tuple[float, ...]:
    return (pos[0], pos[1], vel[0], vel[1], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def command_filter_align(st: tuple[float, ...], rx: tuple[float, ...], ry: tuple[float, ...]) -> tuple[float, ...]:
    """Start the filter on the reference itself (the first step of a flight)."""
    return (rx[0], ry[0], rx[1], ry[1], rx[2], ry[2], rx[3], ry[3], st[8], st[9], st[10], st[11])


def command_filter_output(st: tuple[float, ...], rx: tuple[float, ...], ry: tuple[float, ...], w_hat: Vec2,
                          r_accel: float, gains: tuple[float, ...]
                          ) -> tuple[tuple[float, ...], tuple[float, float, float, float, float],
                                     tuple[float, float, float, float, float]]:
    """(new state, x_f, y_f): the filtered references, each (p, p', p'', p''', p'''') at this step."""
    kp, kv, omega_a, zeta_a, accel_margin, brake_frac, min_brake, v_return = gains
    p0, p1, v0, v1, a0, a1, j0, j1 = st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7]
    ex, ey = rx[0] - p0, ry[0] - p1
    e = norm2(ex, ey)
    acc = max((1.0 - accel_margin) * r_accel, 0.0)
    k = kp
    if e > 1e-12 and acc < math.inf:
        # brake with what the disturbance leaves of the reachable acceleration
        brake = max(brake_frac * (acc - norm2(w_hat[0], w_hat[1])), min_brake)
        k = min(k, math.sqrt(2.0 * brake / e))
    # the way back is flown no faster than v_return: past it the airframe's + k v drag
    # (design §2.1) eats the margin the disturbance left
    cvx, cvy, _ = _clip_norm(k * ex, k * ey, v_return)
    vdx, vdy = rx[1] + cvx, ry[1] + cvy
    adx, ady = rx[2] + kv * (vdx - v0), ry[2] + kv * (vdy - v1)
    demand = norm2(adx - w_hat[0], ady - w_hat[1])
    cx, cy, clipped = _clip_norm(adx - w_hat[0], ady - w_hat[1], acc)
    if clipped:
        adx, ady = w_hat[0] + cx, w_hat[1] + cy
        f3x = f3y = f4x = f4y = 0.0
    else:
        f3x, f3y, f4x, f4y = rx[3], ry[3], rx[4], ry[4]
    c2, c1 = omega_a * omega_a, 2.0 * zeta_a * omega_a
    sx = f4x + c2 * (adx - a0) + c1 * (f3x - j0)
    sy = f4y + c2 * (ady - a1) + c1 * (f3y - j1)
    new = (p0, p1, v0, v1, a0, a1, j0, j1, sx, sy, 1.0 if clipped else 0.0, demand)
    return new, (p0, v0, a0, j0, sx), (p1, v1, a1, j1, sy)


def command_filter_advance(st: tuple[float, ...], dt_s: float, delta: Vec2) -> tuple[float, ...]:
    """Integrate one step (semi-implicit Euler) with x_f^(4) = s_f + delta."""
    j0 = st[6] + dt_s * (st[8] + delta[0])
    a0 = st[4] + dt_s * j0
    v0 = st[2] + dt_s * a0
    p0 = st[0] + dt_s * v0
    j1 = st[7] + dt_s * (st[9] + delta[1])
    a1 = st[5] + dt_s * j1
    v1 = st[3] + dt_s * a1
    p1 = st[1] + dt_s * v1
    return (p0, p1, v0, v1, a0, a1, j0, j1, st[8], st[9], st[10], st[11])


def command_filter_offset(st: tuple[float, ...], rx: tuple[float, ...], ry: tuple[float, ...]) -> float:
    """|x_r - x_f| in the plane (the part of the error the envelope accepted)."""
    return norm2(rx[0] - st[0], ry[0] - st[1])


# Altitude command filter for z (2nd order, E4 needs z_r, z_r', z_r''):
#   a_d = r2 + kv (r1 + k e - v_f), e = r0 - z_f (k = kp, sqrt braking near the limit),
# clipped to [a_lo, a_hi] = the vertical accelerations the thrust range allows with the
# estimated disturbance; ``altitude_filter_advance`` integrates z_f'' = a_d + delta, delta = the
# thrust the limits removed (so E4's errors do not integrate the saturation).
#
# State: z_f, v_f, a_f, the clipped flag (AF_CLIPPED) and the clipped-high flag (AF_CLIPPED_HIGH:
# asked for more climb than the thrust allows), 0/1.
AF_CLIPPED = 3
AF_CLIPPED_HIGH = 4


def altitude_filter_gains(g: EnvelopeGains) -> tuple[float, float, float, float, float]:
    """The gains ``altitude_filter_output`` takes."""
    return (g.kp_z, g.kv_z, g.vz_return_mps, g.brake_frac, g.min_brake_mps2)


def altitude_filter_reset(z: float, vz: float) -> tuple[float, float, float, float, float]:
    return (z, vz, 0.0, 0.0, 0.0)


def altitude_filter_align(st: tuple[float, ...], rz: tuple[float, ...]) -> tuple[float, float, float, float, float]:
    return (rz[0], rz[1], st[2], st[3], st[4])


def altitude_filter_output(st: tuple[float, ...], rz: tuple[float, ...], a_lo: float, a_hi: float,
                           gains: tuple[float, ...]
                           ) -> tuple[tuple[float, float, float, float, float], tuple[float, float, float]]:
    """(new state, (z_f, z_f', z_f''))."""
    kp_z, kv_z, vz_return, brake_frac, min_brake = gains
    p, v = st[0], st[1]
    e = rz[0] - p
    # approaching from below brakes downwards (a_lo), from above upwards (a_hi)
    brake = max(brake_frac * (-a_lo if e > 0.0 else a_hi), min_brake)
    k = kp_z
    if abs(e) > 1e-12:
        k = min(k, math.sqrt(2.0 * brake / abs(e)))
    a_d = rz[2] + kv_z * (rz[1] + min(max(k * e, -vz_return), vz_return) - v)
    lo, hi = a_lo, max(a_hi, a_lo)
    clipped = not lo <= a_d <= hi
    clipped_high = a_d > hi
    a = min(max(a_d, lo), hi) if clipped else a_d
    return (p, v, a, 1.0 if clipped else 0.0, 1.0 if clipped_high else 0.0), (p, v, a)


def altitude_filter_advance(st: tuple[float, ...], dt_s: float, delta: float
                            ) -> tuple[float, float, float, float, float]:
    """Integrate one step: z_f'' = a_f + delta."""
    v = st[1] + dt_s * (st[2] + delta)
    p = st[0] + dt_s * v
    return (p, v, st[2], st[3], st[4])
