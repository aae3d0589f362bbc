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
* :class:`CommandFilter` - a constrained command filter (Farrell et al. 2009) on the
  horizontal reference: a 4th-order chain x_f whose acceleration stays inside the disc of
  reachable accelerations (centred at the estimated lumped disturbance w_hat, radius
  (1 - margin) T tan T_eff). The position law tracks x_f (the compensated error
  eps = x_f - p); what the barrier removes from the command is fed back into x_f, so the
  sliding variable never integrates a saturation and nothing winds up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
    n = math.hypot(x, y)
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
    """
    ddx, ddy, big = _clip_norm(a_dd[0], a_dd[1], a_dd_max)
    a_dd = (ddx, ddy)
    r = math.hypot(a[0], a[1])
    if r < 1e-9 or not math.isfinite(r_max):
        return a_dd, big
    nx, ny = a[0] / r, a[1] / r
    rd = nx * a_d[0] + ny * a_d[1]
    perp2 = max(a_d[0] * a_d[0] + a_d[1] * a_d[1] - rd * rd, 0.0)
    bound = omega * omega * (r_max - r) - 2.0 * omega * rd - perp2 / r
    radial = nx * a_dd[0] + ny * a_dd[1]
    if radial <= bound:
        return a_dd, big
    cut = radial - bound
    return (a_dd[0] - cut * nx, a_dd[1] - cut * ny), True


class CommandFilter:
    """Constrained command filter for the horizontal flat outputs (x, y), 4th order.

    State per axis: p_f, v_f, a_f, j_f. Per step (reference r = (r0..r4) per axis):
      e = r0 - p_f; v_d = r1 + e min(kp, sqrt(2 b A / |e|))   (sqrt braking, b = brake_frac)
      a_d = r2 + kv (v_d - v_f);  a_d - w_hat clipped to the disc of radius A = (1 - margin) R
      s_f = ff4 + w_a^2 (a_d - a_f) + 2 zeta w_a (ff3 - j_f)  (= x_f^(4))
    with the reference's own r3, r4 as feed-forward ff3, ff4 while a_d is not clipped (so an
    already feasible reference passes through unchanged: x_f = x_r is invariant), none while
    it is. :meth:`advance` integrates with s_f + delta, delta = the x^(4) the barrier removed.
    """

    def __init__(self, gains: EnvelopeGains | None = None) -> None:
        self.gains = gains or EnvelopeGains()
        self._p = [0.0, 0.0]
        self._v = [0.0, 0.0]
        self._a = [0.0, 0.0]
        self._j = [0.0, 0.0]
        self._s = [0.0, 0.0]
        self.clipped = False
        self.demand = 0.0   # |horizontal thrust acceleration| the filter asked, before clipping

    def reset(self, pos: Vec2, vel: Vec2) -> None:
        self._p = [pos[0], pos[1]]
        self._v = [vel[0], vel[1]]
        self._a = [0.0, 0.0]
        self._j = [0.0, 0.0]
        self._s = [0.0, 0.0]
        self.clipped = False
        self.demand = 0.0

    def align(self, rx: tuple[float, ...], ry: tuple[float, ...]) -> None:
        """Start the filter on the reference itself (the first step of a flight)."""
        self._p = [rx[0], ry[0]]
        self._v = [rx[1], ry[1]]
        self._a = [rx[2], ry[2]]
        self._j = [rx[3], ry[3]]

    def output(self, rx: tuple[float, ...], ry: tuple[float, ...], w_hat: Vec2, r_accel: float
               ) -> tuple[tuple[float, float, float, float, float], tuple[float, float, float, float, float]]:
        """The filtered references (x_f, y_f), each (p, p', p'', p''', p'''') at this step."""
        g = self.gains
        p, v, a, j = self._p, self._v, self._a, self._j
        ex, ey = rx[0] - p[0], ry[0] - p[1]
        e = math.hypot(ex, ey)
        acc = max((1.0 - g.accel_margin) * r_accel, 0.0)
        k = g.kp
        if e > 1e-12 and acc < math.inf:
            # brake with what the disturbance leaves of the reachable acceleration
            brake = max(g.brake_frac * (acc - math.hypot(w_hat[0], w_hat[1])), g.min_brake_mps2)
            k = min(k, math.sqrt(2.0 * brake / e))
        # the way back is flown no faster than v_return: past it the airframe's + k v drag
        # (design §2.1) eats the margin the disturbance left
        cvx, cvy, _ = _clip_norm(k * ex, k * ey, g.v_return_mps)
        vdx, vdy = rx[1] + cvx, ry[1] + cvy
        adx, ady = rx[2] + g.kv * (vdx - v[0]), ry[2] + g.kv * (vdy - v[1])
        self.demand = math.hypot(adx - w_hat[0], ady - w_hat[1])
        cx, cy, clipped = _clip_norm(adx - w_hat[0], ady - w_hat[1], acc)
        if clipped:
            adx, ady = w_hat[0] + cx, w_hat[1] + cy
            f3x = f3y = f4x = f4y = 0.0
        else:
            f3x, f3y, f4x, f4y = rx[3], ry[3], rx[4], ry[4]
        wa = g.omega_a
        c2, c1 = wa * wa, 2.0 * g.zeta_a * wa
        sx = f4x + c2 * (adx - a[0]) + c1 * (f3x - j[0])
        sy = f4y + c2 * (ady - a[1]) + c1 * (f3y - j[1])
        self._s = [sx, sy]
        self.clipped = clipped
        return (p[0], v[0], a[0], j[0], sx), (p[1], v[1], a[1], j[1], sy)

    def advance(self, dt_s: float, delta: Vec2) -> None:
        """Integrate one step (semi-implicit Euler) with x_f^(4) = s_f + delta."""
        for i in (0, 1):
            self._j[i] += dt_s * (self._s[i] + delta[i])
            self._a[i] += dt_s * self._j[i]
            self._v[i] += dt_s * self._a[i]
            self._p[i] += dt_s * self._v[i]

    def offset(self, rx: tuple[float, ...], ry: tuple[float, ...]) -> float:
        """|x_r - x_f| in the plane (the part of the error the envelope accepted)."""
        return math.hypot(rx[0] - self._p[0], ry[0] - self._p[1])


class AltitudeFilter:
    """Constrained command filter for z (2nd order, E4 needs z_r, z_r', z_r'').

    a_d = r2 + kv (r1 + k e - v_f), e = r0 - z_f (k = kp, sqrt braking near the limit),
    clipped to [a_lo, a_hi] = the vertical accelerations the thrust range allows with the
    estimated disturbance; :meth:`advance` integrates z_f'' = a_d + delta, delta = the
    thrust the limits removed (so E4's errors do not integrate the saturation).
    """

    def __init__(self, gains: EnvelopeGains | None = None) -> None:
        self.gains = gains or EnvelopeGains()
        self._p = 0.0
        self._v = 0.0
        self._a = 0.0
        self.clipped = False
        self.clipped_high = False   # asked for more climb than the thrust allows

    def reset(self, z: float, vz: float) -> None:
        self._p, self._v, self._a = z, vz, 0.0
        self.clipped = self.clipped_high = False

    def align(self, rz: tuple[float, ...]) -> None:
        self._p, self._v = rz[0], rz[1]

    def output(self, rz: tuple[float, ...], a_lo: float, a_hi: float) -> tuple[float, float, float]:
        g = self.gains
        e = rz[0] - self._p
        # approaching from below brakes downwards (a_lo), from above upwards (a_hi)
        brake = max(g.brake_frac * (-a_lo if e > 0.0 else a_hi), g.min_brake_mps2)
        k = g.kp_z
        if abs(e) > 1e-12:
            k = min(k, math.sqrt(2.0 * brake / abs(e)))
        a_d = rz[2] + g.kv_z * (rz[1] + min(max(k * e, -g.vz_return_mps), g.vz_return_mps) - self._v)
        lo, hi = a_lo, max(a_hi, a_lo)
        self.clipped = not lo <= a_d <= hi
        self.clipped_high = a_d > hi
        self._a = min(max(a_d, lo), hi) if self.clipped else a_d
        return self._p, self._v, self._a

    def advance(self, dt_s: float, delta: float) -> None:
        self._v += dt_s * (self._a + delta)
        self._p += dt_s * self._v
