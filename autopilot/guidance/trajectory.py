"""Smooth time-parameterised trajectory segments for the navigator (design §5, §2.5).

The flatness controller (§2.5) feeds x_r..x_r^(4) straight into its virtual input, so
every segment here returns, per axis, the value and its 1st..4th time derivatives, and
every join between segments is continuous up to the 4th derivative (snap) whenever both
sides are at rest, and up to the 3rd/4th derivative at a braking join (see
:func:`brake_segment`). Nothing ever steps.

Building blocks:

* :class:`Poly1D` - a polynomial in normalised time s = t/T on [0, T] (Horner, pure floats).
* :func:`smooth_profile` - a 1-D rest-to-rest motion over a distance: velocity ramps up
  as v_c S7(t/T_a), cruises at v_c, ramps down. S7(s) = 35s^4 - 84s^5 + 70s^6 - 20s^7
  has zero 1st..3rd derivatives at both ends, so acceleration, jerk and snap are zero
  at every piece boundary (snap is continuous). T_a and v_c are chosen in closed form
  from speed, acceleration and jerk limits; short moves never reach the cruise speed.
* :class:`LineSegment`, :class:`SpiralSegment` (circle arc with linear climb, angle
  following a smooth profile: the angular rate ramps in and out smoothly),
  :class:`BrakeSegment` (from any moving state to rest), :class:`HoldSegment`, and
  :class:`Heading` (the yaw channel, independent of the position segments).

A segment evaluates as ``sample(t) -> (x5, y5, z5)`` with ``t`` relative to its start,
clamped to [0, duration_s] (after the end it holds its final, resting state).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from marscoax_base.frames import wrap_pi

State5 = tuple[float, float, float, float, float]
Sample = tuple[State5, State5, State5]

# Peak |S7'| (at s = 1/2) and peak |S7''| (at s = 1/2 -+ 1/sqrt(20)), used to turn
# acceleration and jerk limits into ramp durations. tests/unit/test_trajectory.py
# checks both against a dense sampling.
S7_PEAK_D1 = 35.0 / 16.0
S7_PEAK_D2 = 33.6 / math.sqrt(20.0)
S7_PEAK_D3 = 52.5  # peak |S7'''| (at s = 1/2)

class Poly1D:
    """p(t) = sum_k c_k (t/T)^k on [0, T]; ``eval`` returns (p, p', p'', p''', p'''')."""

    __slots__ = ("duration_s", "_inv_t", "_chains")

    def __init__(self, coeffs_s: Sequence[float], duration_s: float) -> None:
        if duration_s <= 0.0:
            raise ValueError("Poly1D needs a positive duration")
        self.duration_s = float(duration_s)
        self._inv_t = 1.0 / self.duration_s
        c = [float(v) for v in coeffs_s]
        chains = []
        scale = 1.0
        for _ in range(5):
            # Highest power first for Horner; d/dt = (1/T) d/ds.
            chains.append((tuple(reversed(c)) if c else (0.0,), scale))
            c = [k * c[k] for k in range(1, len(c))]
            scale *= self._inv_t
        self._chains = tuple(chains)

    def eval(self, t_s: float) -> State5:
        s = t_s * self._inv_t
        if s < 0.0:
            s = 0.0
        elif s > 1.0:
            s = 1.0
        out = []
        for coeffs, scale in self._chains:
            acc = 0.0
            for cf in coeffs:
                acc = acc * s + cf
            out.append(acc * scale)
        return (out[0], out[1], out[2], out[3], out[4])

    def eval_grid(self, t_s: np.ndarray, orders: Sequence[int] = (0, 1, 2, 3, 4)) -> list[np.ndarray]:
        """Vectorised :meth:`eval` of the derivative ``orders`` at the times ``t_s``; for
        planning checks, not the control loop."""
        s = np.clip(t_s * self._inv_t, 0.0, 1.0)
        return [np.polyval(self._chains[k][0], s) * self._chains[k][1] for k in orders]


class Profile1D:
    """Consecutive :class:`Poly1D` pieces; holds the last piece's end state afterwards."""

    __slots__ = ("duration_s", "_pieces", "_final")

    def __init__(self, pieces: Sequence[Poly1D], final_value: float = 0.0) -> None:
        starts = []
        t0 = 0.0
        for p in pieces:
            starts.append((t0, t0 + p.duration_s, p))
            t0 += p.duration_s
        self._pieces = tuple(starts)
        self.duration_s = t0
        self._final: State5 = pieces[-1].eval(pieces[-1].duration_s) if pieces else (
            float(final_value), 0.0, 0.0, 0.0, 0.0)

    def eval(self, t_s: float) -> State5:
        for t0, t1, piece in self._pieces:
            if t_s < t1:
                return piece.eval(t_s - t0)
        return self._final


@dataclass(frozen=True, slots=True)
class AxisLimits:
    """Speed, acceleration, jerk and snap limits of one motion (m/s ... m/s^4, or rad-based).

    Without a snap limit short moves would get ever higher snap (it grows like d^(-1/3) on a
    jerk-limited move of length d), which the flatness controller feeds straight into v (2.5).
    """

    speed: float
    accel: float
    jerk: float
    snap: float = math.inf


def _ramp_s(v: float, limits: AxisLimits) -> float:
    """Duration of an S7 velocity ramp between rest and ``v`` under the accel, jerk and snap
    limits (peak a = v S7_PEAK_D1 / T_a, peak j = v S7_PEAK_D2 / T_a^2, peak snap =
    v S7_PEAK_D3 / T_a^3)."""
    return max(S7_PEAK_D1 * v / limits.accel, math.sqrt(S7_PEAK_D2 * v / limits.jerk),
               (S7_PEAK_D3 * v / limits.snap) ** (1.0 / 3.0))


def _ramp_down(d_end: float, v_c: float, t_a: float) -> Poly1D:
    """The S7 ramp from ``v_c`` to rest ending at ``d_end``: velocity v_c (1 - S7(s)),
    position d_end - v_c T_a / 2 + v_c T_a (s - integral of S7)."""
    k = v_c * t_a
    return Poly1D((d_end - 0.5 * k, k, 0.0, 0.0, 0.0, -7.0 * k, 14.0 * k, -10.0 * k, 2.5 * k), t_a)


def smooth_profile(distance: float, limits: AxisLimits) -> Profile1D:
    """Rest-to-rest motion from 0 to ``distance`` (>= 0) under ``limits``.

    Velocity v(t) = v_c S7(t/T_a) on the ramp up, v_c while cruising, v_c (1 - S7) on
    the ramp down, so |v| <= speed, |a| <= accel and |j| <= jerk by construction
    (:func:`_ramp_s`), ramp distance v_c T_a / 2 each. If the distance is too short to
    reach ``speed`` the cruise speed drops to the largest v_c for which the two ramps fit
    (closed form per limit).
    """
    d = float(distance)
    if d <= 1e-12:
        return Profile1D((), 0.0)
    v_lim, a_lim, j_lim, s_lim = limits.speed, limits.accel, limits.jerk, limits.snap
    if v_lim <= 0.0 or a_lim <= 0.0 or j_lim <= 0.0 or s_lim <= 0.0:
        raise ValueError(f"limits must be positive: {limits}")
    v_c = v_lim
    t_a = _ramp_s(v_c, limits)
    if v_c * t_a > d:
        v_c = min(math.sqrt(d * a_lim / S7_PEAK_D1), (d * d * j_lim / S7_PEAK_D2) ** (1.0 / 3.0),
                  d ** 0.75 * (s_lim / S7_PEAK_D3) ** 0.25)
        # With this v_c the binding limit's ramp covers exactly d (the other fits), so
        # T_a = ramp_s(v_c) = d / v_c; use the latter so the ramps meet exactly at d/2.
        t_a = d / v_c
    d_ramp = 0.5 * v_c * t_a
    # Position on the ramp up: v_c T_a * integral of S7 = v_c T_a (7s^5 - 14s^6 + 10s^7 - 2.5s^8).
    k = v_c * t_a
    up = Poly1D((0.0, 0.0, 0.0, 0.0, 0.0, 7.0 * k, -14.0 * k, 10.0 * k, -2.5 * k), t_a)
    pieces = [up]
    t_c = (d - 2.0 * d_ramp) / v_c
    if t_c > 1e-9:
        pieces.append(Poly1D((d_ramp, v_c * t_c), t_c))
    pieces.append(_ramp_down(d, v_c, t_a))
    return Profile1D(pieces)


# Inverse of the end-condition matrix of c4..c7 (rows: p, p', p'', p''' at s = 1).
_END_INV: tuple[tuple[float, ...], ...] = tuple(
    tuple(float(v) for v in row) for row in np.linalg.inv(np.array(
        [[1.0, 1.0, 1.0, 1.0], [4.0, 5.0, 6.0, 7.0], [12.0, 20.0, 30.0, 42.0],
         [24.0, 60.0, 120.0, 210.0]])))


def _to_rest_coeffs(p0: float, v0: float, a0: float, j0: float, p1: float, duration_s: float
                    ) -> list[float]:
    """Coefficients (in s = t/T) of the 7th-order polynomial matching (p, v, a, j) = (p0,
    v0, a0, j0) at s = 0 and (p1, 0, 0, 0) at s = 1."""
    t = duration_s
    c0, c1, c2, c3 = p0, v0 * t, a0 * t * t / 2.0, j0 * t ** 3 / 6.0
    # Remaining c4..c7 from the four end conditions p(1)=p1, p'(1)=p''(1)=p'''(1)=0.
    rhs = (p1 - (c0 + c1 + c2 + c3), -(c1 + 2 * c2 + 3 * c3), -(2 * c2 + 6 * c3), -6 * c3)
    tail = [sum(m * r for m, r in zip(row, rhs, strict=True)) for row in _END_INV]
    return [c0, c1, c2, c3, *tail]


def to_rest_poly(state: Sequence[float], p1: float, duration_s: float) -> Poly1D:
    """7th-order move from a moving ``state`` = (p, v, a, j, ...) to rest at ``p1``
    (continuous up to the 3rd derivative at the start). Used for heading changes."""
    p0, v0, a0, j0 = (float(v) for v in state[:4])
    return Poly1D(_to_rest_coeffs(p0, v0, a0, j0, p1, duration_s), duration_s)


def rest_to_rest_duration(distance: float, limits: AxisLimits) -> float:
    """Shortest T for which the plain S7 position move p0 + D S7(t/T) respects limits."""
    d = abs(distance)
    if d <= 1e-12:
        return 0.0
    return max(S7_PEAK_D1 * d / limits.speed, math.sqrt(S7_PEAK_D2 * d / limits.accel))


def _speed_change_poly(state: State5, v1: float, duration_s: float) -> Poly1D:
    """Position whose velocity is the 7th-order polynomial taking (v, a, j, snap) of
    ``state`` to (v1, 0, 0, 0): continuous up to snap at both ends."""
    p0, v0, a0, j0, s0 = state
    t = duration_s
    vc = _to_rest_coeffs(v0, a0, j0, s0, v1, t)  # velocity poly in s, reaching v1 with zero derivatives
    # Position = p0 + T * integral of v(s) ds.
    return Poly1D([p0] + [t * c / (k + 1) for k, c in enumerate(vc)], t)


def _brake_poly(state: State5, duration_s: float) -> Poly1D:
    """Position whose velocity goes from that of ``state`` to rest (continuous up to snap)."""
    return _speed_change_poly(state, 0.0, duration_s)


@dataclass(frozen=True, slots=True)
class MotionLimits:
    """Horizontal (norm of x, y) and vertical limits of the reference."""

    horizontal: AxisLimits
    vertical: AxisLimits


class HoldSegment:
    """The reference at rest at ``pos`` for ``duration_s`` (math.inf = until replaced)."""

    __slots__ = ("duration_s", "end_pos", "_sample")

    def __init__(self, pos: tuple[float, float, float], duration_s: float = math.inf) -> None:
        self.duration_s = float(duration_s)
        self.end_pos = (float(pos[0]), float(pos[1]), float(pos[2]))
        self._sample: Sample = tuple((p, 0.0, 0.0, 0.0, 0.0) for p in self.end_pos)  # type: ignore[assignment]

    def sample(self, t_s: float) -> Sample:
        return self._sample


def _path_limits(direction: tuple[float, float, float], limits: MotionLimits) -> AxisLimits:
    """Path limits along a unit ``direction``: the largest that keep the horizontal and
    vertical components inside their own limits."""
    uh = math.hypot(direction[0], direction[1])
    uz = abs(direction[2])
    h, v = limits.horizontal, limits.vertical

    def lim(h_val: float, v_val: float) -> float:
        return min(h_val / uh if uh > 1e-12 else math.inf, v_val / uz if uz > 1e-12 else math.inf)

    return AxisLimits(lim(h.speed, v.speed), lim(h.accel, v.accel), lim(h.jerk, v.jerk), lim(h.snap, v.snap))


class LineSegment:
    """Straight rest-to-rest move from ``start`` to ``end`` along :func:`smooth_profile`.

    The path speed limits are the largest that keep the horizontal and vertical
    components inside their own limits (a 45 deg climb uses both partially).
    :meth:`retimed` re-plans the rest of a move under new limits from its state at a time.
    """

    __slots__ = ("duration_s", "end_pos", "_start", "_dir", "_dist", "_profile", "_rest")

    def __init__(self, start: tuple[float, float, float], end: tuple[float, float, float],
                 limits: MotionLimits) -> None:
        dx, dy, dz = (end[0] - start[0], end[1] - start[1], end[2] - start[2])
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        self._start = (float(start[0]), float(start[1]), float(start[2]))
        self.end_pos = (float(end[0]), float(end[1]), float(end[2]))
        self._rest: Sample = tuple((p, 0.0, 0.0, 0.0, 0.0) for p in self.end_pos)  # type: ignore[assignment]
        self._dist = dist
        if dist <= 1e-9:
            self._dir = (0.0, 0.0, 0.0)
            self._profile = Profile1D((), 0.0)
            self.duration_s = 0.0
            return
        self._dir = (dx / dist, dy / dist, dz / dist)
        self._profile = smooth_profile(dist, _path_limits(self._dir, limits))
        self.duration_s = self._profile.duration_s

    @property
    def start_pos(self) -> tuple[float, float, float]:
        return self._start

    def retimed(self, t_s: float, limits: MotionLimits) -> LineSegment | None:
        """The rest of this move from its state at ``t_s`` under ``limits``, as a segment that
        starts at that state (continuous up to snap): the path speed goes smoothly to the
        new cruise speed (7th-order velocity polynomial, duration fitted to the limits as
        :class:`BrakeSegment` does), cruises, and ramps down to rest at the same end. None
        when the move is over or the rest is too short for it (the caller keeps this one)."""
        if t_s >= self.duration_s or self._dist <= 1e-9:
            return None
        path = _path_limits(self._dir, limits)
        st = self._profile.eval(t_s)
        v1 = path.speed
        t_a = _ramp_s(v1, path)
        d_ramp = 0.5 * v1 * t_a
        ok = (max(path.accel, abs(st[2])), max(path.jerk, abs(st[3])),
              max(path.snap if math.isfinite(path.snap) else path.jerk ** 2 / path.accel, abs(st[4])))

        def ratio(polys: tuple[Poly1D, ...], t: float) -> float:
            d = polys[0].eval_grid(_check_grid(t), (1, 2, 3, 4))
            if float(d[0].min()) < -1e-9:
                return math.inf  # never backwards along the path
            return max(float(np.abs(d[k + 1]).max()) / ok[k] for k in range(3))

        t0 = max(0.2, 1.5 * abs(v1 - st[1]) / path.accel, math.sqrt(abs(st[2]) / path.jerk))
        (change,), t_ch = _fit_duration(lambda t: (_speed_change_poly(st, v1, t),), t0, ratio)
        if not math.isfinite(ratio((change,), t_ch)):
            return None
        d_change = change.eval(t_ch)[0]
        t_c = (self._dist - d_ramp - d_change) / v1
        if t_c < 0.0:
            return None
        pieces = [change] + ([Poly1D((d_change, v1 * t_c), t_c)] if t_c > 1e-9 else [])
        pieces.append(_ramp_down(self._dist, v1, t_a))
        seg = object.__new__(LineSegment)
        seg._start, seg.end_pos, seg._rest, seg._dist, seg._dir = (self._start, self.end_pos, self._rest,
                                                                   self._dist, self._dir)
        seg._profile = Profile1D(pieces)
        seg.duration_s = seg._profile.duration_s
        return seg

    def sample(self, t_s: float) -> Sample:
        if t_s >= self.duration_s:
            return self._rest  # exactly the end point (no rounding residue on the ground)
        s0, s1, s2, s3, s4 = self._profile.eval(t_s)
        (x, y, z), (ux, uy, uz) = self._start, self._dir
        return ((x + ux * s0, ux * s1, ux * s2, ux * s3, ux * s4),
                (y + uy * s0, uy * s1, uy * s2, uy * s3, uy * s4),
                (z + uz * s0, uz * s1, uz * s2, uz * s3, uz * s4))


class SpiralSegment:
    """Circle arc of ``radius_m`` about ``centre_xy`` from angle ``start_angle_rad``,
    sweeping ``sweep_rad`` (> 0 counter-clockwise seen from above in ENU, < 0 clockwise),
    altitude linear in the swept angle from ``z0_m`` to ``z1_m`` (design §5: the climb is
    spread evenly over the turns, so it is linear in time while the rate is constant).

    The swept angle follows :func:`smooth_profile`, so the angular rate ramps in from and
    out to rest smoothly; the angular rate is capped by the tangential speed, by the
    centripetal acceleration (``centripetal_share`` of the horizontal limit, the rest is
    left to the ramps, in quadrature) and by the vertical speed of the climb; the ramps are
    then slowed until the sampled Cartesian acceleration, jerk and snap respect the limits.
    """

    __slots__ = ("duration_s", "end_pos", "_c", "_r", "_a0", "_sign", "_z0", "_dz_per_rad",
                 "_profile")

    def __init__(self, centre_xy: tuple[float, float], radius_m: float, start_angle_rad: float,
                 sweep_rad: float, z0_m: float, z1_m: float, limits: MotionLimits,
                 centripetal_share: float = 0.7) -> None:
        if radius_m <= 0.0:
            raise ValueError("radius must be positive")
        self._c = (float(centre_xy[0]), float(centre_xy[1]))
        self._r = float(radius_m)
        self._a0 = float(start_angle_rad)
        self._sign = 1.0 if sweep_rad >= 0.0 else -1.0
        phi = abs(float(sweep_rad))
        self._z0 = float(z0_m)
        self._dz_per_rad = (z1_m - z0_m) / phi if phi > 1e-12 else 0.0
        h, v = limits.horizontal, limits.vertical
        r = self._r
        w_max = min(h.speed / r, math.sqrt(centripetal_share * h.accel / r))
        dz_rate = abs(self._dz_per_rad)
        if dz_rate > 1e-12:
            w_max = min(w_max, v.speed / dz_rate)
        # Tangential (ramp) acceleration gets what the centripetal part leaves, in quadrature.
        a_c = r * w_max * w_max
        alpha = math.sqrt(max(h.accel * h.accel - a_c * a_c, 0.0)) / r
        jerk, snap = h.jerk / r, h.snap / r
        if dz_rate > 1e-12:
            alpha = min(alpha, v.accel / dz_rate)
            jerk = min(jerk, v.jerk / dz_rate)
            snap = min(snap, v.snap / dz_rate)
        # The Cartesian jerk and snap mix the angle's derivatives (e.g. 4 r w w'''), so the
        # ramp limits are shrunk until the sampled Cartesian peaks respect the limits.
        scale = 1.0
        for _ in range(12):
            self._profile = smooth_profile(phi, AxisLimits(w_max, alpha * scale, jerk * scale,
                                                           snap * scale))
            self.duration_s = self._profile.duration_s
            if self._peak_ratio(limits) <= 1.0:
                break
            scale *= 0.85
        end = self.sample(self.duration_s)
        self.end_pos = (end[0][0], end[1][0], end[2][0])

    def _peak_ratio(self, limits: MotionLimits, n: int = 160) -> float:
        h, v = limits.horizontal, limits.vertical
        worst = 0.0
        for i in range(n + 1):
            x, y, z = self.sample(self.duration_s * i / n)
            worst = max(worst, math.hypot(x[2], y[2]) / h.accel, math.hypot(x[3], y[3]) / h.jerk,
                        math.hypot(x[4], y[4]) / h.snap, abs(z[2]) / v.accel, abs(z[3]) / v.jerk,
                        abs(z[4]) / v.snap)
        return worst

    def sample(self, t_s: float) -> Sample:
        f0, f1, f2, f3, f4 = self._profile.eval(t_s)
        sg = self._sign
        th = self._a0 + sg * f0
        w1, w2, w3, w4 = sg * f1, sg * f2, sg * f3, sg * f4
        c, s, r = math.cos(th), math.sin(th), self._r
        w1s = w1 * w1
        # Chain rule for r cos(th(t)), r sin(th(t)) up to the 4th derivative.
        x = (self._c[0] + r * c, -r * s * w1, -r * (c * w1s + s * w2),
             -r * (-s * w1s * w1 + 3.0 * c * w1 * w2 + s * w3),
             -r * (-c * w1s * w1s - 6.0 * s * w1s * w2 + 3.0 * c * w2 * w2 + 4.0 * c * w1 * w3 + s * w4))
        y = (self._c[1] + r * s, r * c * w1, r * (-s * w1s + c * w2),
             r * (-c * w1s * w1 - 3.0 * s * w1 * w2 + c * w3),
             r * (s * w1s * w1s - 6.0 * c * w1s * w2 - 3.0 * s * w2 * w2 - 4.0 * s * w1 * w3 + c * w4))
        k = self._dz_per_rad
        z = (self._z0 + k * f0, k * f1, k * f2, k * f3, k * f4)
        return (x, y, z)


class BrakeSegment:
    """From a moving reference state to rest, all axes stopping together.

    Each axis' velocity follows the 7th-order polynomial from its (v, a, j, snap) to zero,
    so position is continuous up to snap at the start and the segment ends at rest. The
    duration is searched (:func:`_fit_duration`) so that the sampled acceleration, jerk and
    snap stay within the limits (or within the initial values, if the state already exceeds
    them).
    """

    __slots__ = ("duration_s", "end_pos", "_polys", "_rest")

    def __init__(self, state: Sample, limits: MotionLimits) -> None:
        h, v = limits.horizontal, limits.vertical
        sx, sy, sz = state
        self._polys: tuple[Poly1D, ...] = ()
        moving = any(abs(a[k]) > 1e-9 for a in state for k in (1, 2, 3, 4))
        if not moving:
            self.duration_s = 0.0
            self.end_pos = (sx[0], sy[0], sz[0])
            self._rest = state
            return
        vh = math.hypot(sx[1], sy[1])
        ah0 = math.hypot(sx[2], sy[2])
        jh0 = math.hypot(sx[3], sy[3])
        t0 = max(0.2, 1.5 * vh / h.accel, 1.5 * abs(sz[1]) / v.accel,
                 math.sqrt(ah0 / h.jerk), math.sqrt(abs(sz[2]) / v.jerk))
        # Without a snap limit, jerk^2/accel is the scale a cruise profile reaches anyway.
        s_h = h.snap if math.isfinite(h.snap) else h.jerk ** 2 / h.accel
        s_z = v.snap if math.isfinite(v.snap) else v.jerk ** 2 / v.accel
        ok = (max(h.accel, ah0), max(h.jerk, jh0), max(s_h, math.hypot(sx[4], sy[4])),
              max(v.accel, abs(sz[2])), max(v.jerk, abs(sz[3])), max(s_z, abs(sz[4])))

        def ratio(polys: tuple[Poly1D, ...], t: float) -> float:
            x, y, z = (p.eval_grid(_check_grid(t), (2, 3, 4)) for p in polys)
            h_peaks = [float(np.hypot(x[k], y[k]).max()) / ok[k] for k in range(3)]
            z_peaks = [float(np.abs(z[k]).max()) / ok[k + 3] for k in range(3)]
            return max(h_peaks + z_peaks)

        polys, t = _fit_duration(lambda t: tuple(_brake_poly(a, t) for a in state), t0, ratio)
        self._polys = polys
        self.duration_s = t
        ends = [p.eval(t)[0] for p in polys]
        self.end_pos = (ends[0], ends[1], ends[2])
        self._rest = tuple((e, 0.0, 0.0, 0.0, 0.0) for e in ends)  # type: ignore[assignment]

    def sample(self, t_s: float) -> Sample:
        if not self._polys or t_s >= self.duration_s:
            return self._rest
        px, py, pz = self._polys
        return (px.eval(t_s), py.eval(t_s), pz.eval(t_s))


def _check_grid(t_s: float) -> np.ndarray:
    """Where planning checks sample a segment of duration ``t_s``: uniform, plus dense near
    the start, where a matched moving state changes fastest."""
    return t_s * np.concatenate(([1 / 512, 1 / 256, 1 / 128, 1 / 64, 1 / 32], np.arange(1, 97) / 96))


def _fit_duration(build: Callable[[float], tuple[Poly1D, ...]], t0_s: float,
                  ratio: Callable[[tuple[Poly1D, ...], float], float], grow: float = 1.25,
                  tries: int = 30) -> tuple[tuple[Poly1D, ...], float]:
    """Shortest duration from ``t0_s`` on (growing geometrically) whose polynomials keep
    ``ratio`` (peak / limit) <= 1. Matching a moving start makes the peaks grow again for
    long durations (the matched jerk/snap act longer), so once the ratio starts rising the
    best duration seen is taken: bounded work (a few ms at most) and no runaway."""
    best: tuple[float, tuple[Poly1D, ...], float] | None = None
    t = t0_s
    for _ in range(tries):
        polys = build(t)
        r = ratio(polys, t)
        if r <= 1.0 + 1e-6:
            return polys, t
        if best is not None and r > best[0]:
            break
        best = (r, polys, t)
        t *= grow
    assert best is not None
    return best[1], best[2]


class Heading:
    """The yaw reference: at rest, or turning smoothly to a target by the shortest way.

    A turn is an S7 rest-to-rest move (:func:`rest_to_rest_duration`); a new target while
    turning first brakes the turn (:func:`_brake_poly`, continuous up to the 4th
    derivative), then turns from where it stopped. The angle is *unwrapped* (continuous,
    never steps at +-pi)."""

    __slots__ = ("_limits", "_pieces", "_rest")

    def __init__(self, limits: AxisLimits, psi_rad: float = 0.0) -> None:
        self._limits = limits
        self._pieces: list[tuple[float, Poly1D]] = []
        self._rest = float(psi_rad)

    def sample(self, t_s: float) -> State5:
        pieces = self._pieces
        while pieces:
            t0, poly = pieces[0]
            if t_s - t0 < poly.duration_s:
                return poly.eval(t_s - t0)
            self._rest = poly.eval(poly.duration_s)[0]
            pieces.pop(0)
        return (self._rest, 0.0, 0.0, 0.0, 0.0)

    def take_over(self, state: Sequence[float], t_s: float) -> None:
        """Continue from an outside yaw reference (value, rate, acceleration, ...) at ``t_s``:
        brake it to rest smoothly and hold there (leaving offboard, docs/guided.md §2)."""
        cur = tuple(float(v) for v in state) + (0.0,) * (5 - len(state))
        self.turn_to(None, t_s, cur[:5])  # type: ignore[arg-type]

    def turn_to(self, psi_rad: float | None, t_s: float, from_state: State5 | None = None) -> None:
        """Start turning at ``t_s`` from the current (possibly turning) state, or from
        ``from_state``, to ``psi_rad`` (None: stay where the brake ends)."""
        cur = self.sample(t_s) if from_state is None else from_state
        lim = self._limits
        pieces: list[tuple[float, Poly1D]] = []
        start, t = cur[0], t_s
        if any(abs(v) > 1e-12 for v in cur[1:]):
            ok = (max(lim.speed, abs(cur[1])), max(lim.accel, abs(cur[2])))

            def ratio(polys: tuple[Poly1D, ...], dur: float) -> float:
                v1, v2 = polys[0].eval_grid(_check_grid(dur), (1, 2))
                return max(float(np.abs(v1).max()) / ok[0], float(np.abs(v2).max()) / ok[1])

            t_b = max(0.1, 1.5 * abs(cur[1]) / lim.accel)
            (brake,), t_b = _fit_duration(lambda d: (_brake_poly(cur, d),), t_b, ratio)
            pieces.append((t, brake))
            start, t = brake.eval(t_b)[0], t + t_b
        delta = 0.0 if psi_rad is None else wrap_pi(psi_rad - start)
        if abs(delta) > 1e-9:
            dur = rest_to_rest_duration(delta, lim)
            pieces.append((t, to_rest_poly((start, 0.0, 0.0, 0.0), start + delta, dur)))
        self._pieces = pieces
        if not pieces:
            self._rest = start


Segment = HoldSegment | LineSegment | SpiralSegment | BrakeSegment

__all__ = ["AxisLimits", "BrakeSegment", "Heading", "HoldSegment", "LineSegment", "MotionLimits",
           "Poly1D", "Profile1D", "S7_PEAK_D1", "S7_PEAK_D2", "S7_PEAK_D3", "Sample", "Segment",
           "SpiralSegment", "State5", "rest_to_rest_duration", "smooth_profile", "to_rest_poly"]
