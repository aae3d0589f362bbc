"""Trajectory primitives: derivatives, limits, rest at both ends, spiral geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.guidance.trajectory import (
    S7_PEAK_D1,
    S7_PEAK_D2,
    S7_PEAK_D3,
    AxisLimits,
    BrakeSegment,
    Heading,
    HoldSegment,
    LineSegment,
    MotionLimits,
    Poly1D,
    SpiralSegment,
    rest_to_rest_duration,
    smooth_profile,
    to_rest_poly,
)

LIMITS = MotionLimits(AxisLimits(1.2, 1.0, 2.0, 4.0), AxisLimits(0.5, 0.5, 1.0, 2.0))


def _assert_derivatives(f, t0: float, t1: float, n: int = 60, rel: float = 2e-4) -> None:
    """Each returned derivative k matches a central difference of derivative k-1."""
    h = 1e-5
    for t in np.linspace(t0 + 2 * h, t1 - 2 * h, n):
        lo, hi, mid = f(t - h), f(t + h), f(t)
        for k in range(1, 5):
            fd = (hi[k - 1] - lo[k - 1]) / (2 * h)
            scale = max(1.0, abs(mid[k]))
            assert abs(fd - mid[k]) <= rel * scale + 1e-6, (t, k, fd, mid[k])


def _axis(seg, i):
    return lambda t: seg.sample(t)[i]


def test_s7_peak_constants_match_dense_sampling():
    s = np.linspace(0.0, 1.0, 200001)
    d1 = 140 * s**3 * (1 - s) ** 3
    d2 = 420 * s**2 * (1 - s) ** 2 * (1 - 2 * s)
    assert abs(d1.max() - S7_PEAK_D1) < 1e-6
    assert abs(np.abs(d2).max() - S7_PEAK_D2) < 1e-6
    d3 = np.gradient(d2, s)
    assert abs(np.abs(d3).max() - S7_PEAK_D3) < 1e-4


def test_poly1d_derivatives_match_finite_differences():
    rng = np.random.default_rng(3)
    p = Poly1D(rng.normal(size=9), 2.5)
    _assert_derivatives(p.eval, 0.0, 2.5)
    # Outside [0, T] the polynomial is clamped to its end values.
    assert p.eval(-1.0) == p.eval(0.0)
    assert p.eval(9.0) == p.eval(2.5)


@settings(max_examples=60, deadline=None)
@given(dist=st.floats(1e-4, 50.0), v=st.floats(0.1, 5.0), a=st.floats(0.1, 3.0), j=st.floats(0.1, 5.0),
       sn=st.floats(0.1, 10.0))
def test_smooth_profile_respects_limits_and_rests_at_both_ends(dist, v, a, j, sn):
    lim = AxisLimits(v, a, j, sn)
    prof = smooth_profile(dist, lim)
    T = prof.duration_s
    ts = np.linspace(0.0, T, 2001)
    vals = np.array([prof.eval(t) for t in ts])
    tol = 1 + 1e-6
    assert np.all(np.abs(vals[:, 1]) <= v * tol)
    assert np.all(np.abs(vals[:, 2]) <= a * tol)
    assert np.all(np.abs(vals[:, 3]) <= j * tol)
    assert np.all(np.abs(vals[:, 4]) <= sn * tol)
    assert np.all(np.diff(vals[:, 0]) >= -1e-12)  # monotonic: no overshoot
    assert prof.eval(0.0) == pytest.approx((0, 0, 0, 0, 0), abs=1e-12)
    end = prof.eval(T)
    assert end[0] == pytest.approx(dist, rel=1e-9)
    assert end[1:] == pytest.approx((0, 0, 0, 0), abs=1e-9)
    # One of the three limits is active (the profile is not needlessly slow).
    assert max(np.abs(vals[:, 1]).max() / v, np.abs(vals[:, 2]).max() / a,
               np.abs(vals[:, 3]).max() / j, np.abs(vals[:, 4]).max() / sn) > 0.98


def test_smooth_profile_is_snap_continuous_across_its_pieces():
    prof = smooth_profile(10.0, AxisLimits(1.0, 1.0, 2.0))
    ta = S7_PEAK_D1 * 1.0 / 1.0
    for tj in (ta, prof.duration_s - ta):  # ramp-up/cruise and cruise/ramp-down joins
        before, after = prof.eval(tj - 1e-9), prof.eval(tj + 1e-9)
        assert before == pytest.approx(after, abs=1e-6)
    _assert_derivatives(prof.eval, 0.0, prof.duration_s)


def test_line_segment_splits_limits_between_horizontal_and_vertical():
    seg = LineSegment((1.0, 2.0, 1.0), (7.0, -2.0, 4.0), LIMITS)
    ts = np.linspace(0.0, seg.duration_s, 3001)
    s = [seg.sample(t) for t in ts]
    vh = max(math.hypot(x[1], y[1]) for x, y, _ in s)
    vz = max(abs(z[1]) for _, _, z in s)
    ah = max(math.hypot(x[2], y[2]) for x, y, _ in s)
    az = max(abs(z[2]) for _, _, z in s)
    assert vh <= 1.2 + 1e-9 and vz <= 0.5 + 1e-9 and ah <= 1.0 + 1e-9 and az <= 0.5 + 1e-9
    assert max(vh / 1.2, vz / 0.5) > 0.99  # the binding speed limit is reached on this long leg
    end = seg.sample(seg.duration_s)
    assert [a[0] for a in end] == pytest.approx([7.0, -2.0, 4.0])
    assert all(a[1:] == pytest.approx((0, 0, 0, 0), abs=1e-9) for a in end)
    for i in range(3):
        _assert_derivatives(_axis(seg, i), 0.0, seg.duration_s)
    assert seg.end_pos == (7.0, -2.0, 4.0)


def test_zero_length_line_is_an_instant_rest():
    seg = LineSegment((1.0, 1.0, 1.0), (1.0, 1.0, 1.0), LIMITS)
    assert seg.duration_s == 0.0
    assert seg.sample(0.3)[2] == (1.0, 0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("sweep", [2 * math.pi * 0.8, -2 * math.pi * 1.5])
def test_spiral_geometry_turns_and_linear_climb(sweep):
    seg = SpiralSegment((0.5, -1.0), 3.0, 0.3, sweep, 1.0, 4.0, LIMITS)
    ts = np.linspace(0.0, seg.duration_s, 4001)
    s = [seg.sample(t) for t in ts]
    r = np.array([math.hypot(x[0] - 0.5, y[0] + 1.0) for x, y, _ in s])
    assert np.allclose(r, 3.0, atol=1e-9)
    ang = np.unwrap([math.atan2(y[0] + 1.0, x[0] - 0.5) for x, y, _ in s])
    swept = ang - ang[0]
    assert swept[-1] == pytest.approx(sweep, abs=1e-6)
    assert ang[0] == pytest.approx(0.3)
    z = np.array([a[2][0] for a in s])
    assert np.allclose(z, 1.0 + 3.0 * swept / sweep, atol=1e-9)  # z linear in the swept angle
    speed = np.array([math.hypot(x[1], y[1]) for x, y, _ in s])
    acc = np.array([math.hypot(x[2], y[2]) for x, y, _ in s])
    assert speed.max() <= 1.2 + 1e-9 and acc.max() <= 1.0 + 1e-6
    jerk = np.array([math.hypot(x[3], y[3]) for x, y, _ in s])
    snap = np.array([math.hypot(x[4], y[4]) for x, y, _ in s])
    assert jerk.max() <= 2.0 * 1.01 and snap.max() <= 4.0 * 1.01  # sampled finer than in the fit
    assert max(abs(a[2][1]) for a in s) <= 0.5 + 1e-9
    for k in (0, -1):  # at rest at both ends, up to the 3rd derivative
        for a in s[k]:
            assert a[1:4] == pytest.approx((0, 0, 0), abs=1e-9)
    for i in range(3):
        _assert_derivatives(_axis(seg, i), 0.0, seg.duration_s, n=80)


def test_spiral_reaches_the_h3_rate_when_limits_allow():
    """H.3: x = 3 cos 0.4t, y = 3 sin 0.4t needs 1.2 m/s tangential, 0.48 m/s^2 centripetal."""
    seg = SpiralSegment((0.0, 0.0), 3.0, 0.0, 1.6 * math.pi, 1.0, 1.0 + math.pi, LIMITS)
    mid = seg.sample(seg.duration_s / 2)
    rate = (mid[0][0] * mid[1][1] - mid[1][0] * mid[0][1]) / 9.0  # (x y' - y x') / r^2
    assert rate == pytest.approx(0.4, rel=1e-6)
    assert mid[2][1] == pytest.approx(0.4 * math.pi / (1.6 * math.pi), rel=1e-6)  # 0.25 m/s as H.3


def test_brake_matches_the_moving_state_and_ends_at_rest():
    state = ((1.0, 1.1, -0.4, 0.3, 0.2), (-2.0, 0.5, 0.2, -0.1, 0.0), (3.0, -0.3, 0.1, 0.05, -0.02))
    seg = BrakeSegment(state, LIMITS)
    start = seg.sample(0.0)
    for a, b in zip(start, state, strict=True):
        assert a == pytest.approx(b, abs=1e-9)  # continuous up to snap
    end = seg.sample(seg.duration_s)
    assert all(a[1:] == pytest.approx((0, 0, 0, 0), abs=1e-9) for a in end)
    assert seg.end_pos == pytest.approx([a[0] for a in end])
    ts = np.linspace(0.0, seg.duration_s, 2001)
    s = [seg.sample(t) for t in ts]
    assert max(math.hypot(x[2], y[2]) for x, y, _ in s) <= 1.0 + 1e-6
    assert max(abs(z[2]) for _, _, z in s) <= 0.5 + 1e-6
    for i in range(3):
        _assert_derivatives(_axis(seg, i), 0.0, seg.duration_s)
    # A stop from 1.2 m/s at 1 m/s^2 takes at least v^2 / (2 a) = 0.72 m, and not absurdly more.
    travelled = math.hypot(seg.end_pos[0] - 1.0, seg.end_pos[1] + 2.0)
    assert 0.6 < travelled < 3.0


def test_brake_from_rest_is_instant():
    state = ((1.0, 0, 0, 0, 0), (2.0, 0, 0, 0, 0), (3.0, 0, 0, 0, 0))
    seg = BrakeSegment(state, LIMITS)
    assert seg.duration_s == 0.0 and seg.end_pos == (1.0, 2.0, 3.0)


def test_to_rest_poly_and_rest_to_rest_duration():
    p = to_rest_poly((0.2, 0.3, -0.1, 0.05), 1.5, 4.0)
    assert p.eval(0.0)[:4] == pytest.approx((0.2, 0.3, -0.1, 0.05))
    assert p.eval(4.0) == pytest.approx((1.5, 0, 0, 0, p.eval(4.0)[4]), abs=1e-9)
    lim = AxisLimits(0.5, 0.5, 1.0)
    T = rest_to_rest_duration(2.0, lim)
    q = to_rest_poly((0.0, 0.0, 0.0, 0.0), 2.0, T)
    vs = [q.eval(t) for t in np.linspace(0, T, 2001)]
    assert max(abs(v[1]) for v in vs) <= 0.5 * (1 + 1e-6)
    assert max(abs(v[2]) for v in vs) <= 0.5 * (1 + 1e-6)
    assert rest_to_rest_duration(0.0, lim) == 0.0


def test_hold_segment_is_constant():
    seg = HoldSegment((1.0, 2.0, 3.0), 5.0)
    assert seg.sample(0.0) == seg.sample(100.0) == ((1.0, 0, 0, 0, 0), (2.0, 0, 0, 0, 0), (3.0, 0, 0, 0, 0))


def test_heading_turns_the_short_way_and_retargets_without_a_step():
    lim = AxisLimits(0.5, 0.5, 1.0)
    h = Heading(lim, psi_rad=3.0)
    h.turn_to(-3.0, 0.0)  # -3.0 is 0.28 rad past +pi: turn positive, unwrapped to 3.28
    mid = h.sample(0.3)
    h.turn_to(1.0, 0.3)  # change of mind while turning
    after = h.sample(0.3)
    assert after[:4] == pytest.approx(mid[:4], abs=1e-9)
    ts = np.linspace(0.3, 30.0, 3001)
    vals = np.array([h.sample(t) for t in ts])
    assert vals[-1, 0] == pytest.approx(1.0) and vals[-1, 1] == 0.0
    assert np.abs(vals[:, 1]).max() <= 0.5 * 1.001 and np.abs(vals[:, 2]).max() <= 0.5 * 1.001
    h2 = Heading(lim, psi_rad=3.0)
    h2.turn_to(-3.0, 0.0)
    assert h2.sample(100.0)[0] == pytest.approx(2 * math.pi - 3.0)
