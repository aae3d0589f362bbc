"""Flat-output references of the paper's experiments (H.3, H.5), design §3.8.

Each ``sample(t_s)`` returns a :class:`autopilot.records.Reference` with x, y up to the
4th derivative and z, psi up to the 2nd, from the piecewise analytic derivatives
(the impulses at the H.3 position jumps are ignored, as design §3.8 prescribes).
"""

from __future__ import annotations

from dataclasses import dataclass
from math import cos, pi, sin

from autopilot.records import Reference, Vec3

FOUR_PI = 4.0 * pi


def s_curve(t_s: float, t0_s: float, tf_s: float) -> tuple[float, float, float, float, float]:
    """H.3's quintic S(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = min((t - t0)/T_f, 1),
    and its 1st..4th time derivatives (zero once tau = 1)."""
    tau = (t_s - t0_s) / tf_s
    if tau >= 1.0:
        return (1.0, 0.0, 0.0, 0.0, 0.0)
    if tau <= 0.0:
        return (0.0, 0.0, 0.0, 0.0, 0.0)
    t2 = tau * tau
    t3 = t2 * tau
    s = t3 * (10.0 - 15.0 * tau + 6.0 * t2)
    d1 = 30.0 * t2 * (1.0 - 2.0 * tau + t2) / tf_s
    d2 = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2) / tf_s ** 2
    d3 = 60.0 * (1.0 - 6.0 * tau + 6.0 * t2) / tf_s ** 3
    d4 = 360.0 * (2.0 * tau - 1.0) / tf_s ** 4
    return (s, d1, d2, d3, d4)


def _cos_chain(a: float, w: float, t: float) -> tuple[float, float, float, float, float]:
    c = cos(w * t)
    s = sin(w * t)
    return (a * c, -a * w * s, -a * w * w * c, a * w ** 3 * s, a * w ** 4 * c)


def _sin_chain(a: float, w: float, t: float) -> tuple[float, float, float, float, float]:
    c = cos(w * t)
    s = sin(w * t)
    return (a * s, a * w * c, -a * w * w * s, -a * w ** 3 * c, a * w ** 4 * s)


@dataclass(frozen=True, slots=True)
class H3Reference:
    """H.3 takeoff-spiral-cruise-land, exactly as printed (m, s).

    Segments are (a, b] except the first [0, 4 pi]. Position jumps at t = 4 pi
    (x: 0.927 -> 3, y: -2.853 -> 0) and t = 20 (y: 2.230 -> 3). The landing uses the
    printed constants 4.1416 - 3.1416 S(tau), so z steps by 7.3e-6 m at t = 40 (the
    cruise altitude is 0.25 * 4 pi + 1 = 4.14159...) and lands exactly at 1 m.
    After t = 50 the final point is held.
    """

    duration_s: float = 50.0
    landing_time_s: float = 10.0

    @property
    def start_position_enu_m(self) -> Vec3:
        return (3.0, 0.0, 1.0)

    def sample(self, t_s: float) -> Reference:
        t = t_s
        zero = (0.0, 0.0, 0.0, 0.0, 0.0)
        if t <= FOUR_PI:
            x = _cos_chain(3.0, 0.4, t)
            y = _sin_chain(3.0, 0.4, t)
            z = (0.25 * t + 1.0, 0.25, 0.0)
        elif t <= 20.0:
            x = (3.0, *zero[1:])
            y = (0.3 * (t - FOUR_PI), 0.3, 0.0, 0.0, 0.0)
            z = (0.25 * FOUR_PI + 1.0, 0.0, 0.0)
        elif t <= 30.0:
            x = (0.7 * (t - 20.0) + 3.0, 0.7, 0.0, 0.0, 0.0)
            y = (3.0, *zero[1:])
            z = (0.25 * FOUR_PI + 1.0, 0.0, 0.0)
        elif t <= 40.0:
            x = (10.0, *zero[1:])
            y = (3.0 - 0.3 * (t - 30.0), -0.3, 0.0, 0.0, 0.0)
            z = (0.25 * FOUR_PI + 1.0, 0.0, 0.0)
        else:
            sc = s_curve(t, 40.0, self.landing_time_s)
            x = (10.0 - 10.0 * sc[0], -10.0 * sc[1], -10.0 * sc[2], -10.0 * sc[3], -10.0 * sc[4])
            y = zero
            z = (4.1416 - 3.1416 * sc[0], -3.1416 * sc[1], -3.1416 * sc[2])
        return Reference(t_s, x, y, z, (0.0, 0.0, 0.0))


@dataclass(frozen=True, slots=True)
class CircleReference:
    """H.5: x = r cos(w t), y = r sin(w t), z = z0 (r = 3 m, w = 0.4 rad/s, z0 = 1 m)."""

    radius_m: float = 3.0
    rate_radps: float = 0.4
    altitude_m: float = 1.0
    duration_s: float = 50.0

    @property
    def start_position_enu_m(self) -> Vec3:
        return (self.radius_m, 0.0, self.altitude_m)

    def sample(self, t_s: float) -> Reference:
        return Reference(t_s, _cos_chain(self.radius_m, self.rate_radps, t_s),
                         _sin_chain(self.radius_m, self.rate_radps, t_s),
                         (self.altitude_m, 0.0, 0.0), (0.0, 0.0, 0.0))
