"""The setpoint shaper (docs/guided.md §2): steps in, a reference the flatness chain can fly out.

Bounds at every step over random jumps (Hypothesis), convergence to the last setpoint, no
overshoot of a small step, the latency the docs quote, yaw the short way round, continuity
from the state it was reset to, and the tilt share of the acceleration limit.
"""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.guidance.setpoint_shaper import (
    BRAKE_SHARE,
    G_MARS_MPS2,
    TILT_SHARE,
    Setpoint,
    SetpointShaper,
    ShaperLimits,
)

DT = 0.004
LIM = ShaperLimits.of(1.0, 5.0, 1.0, 1.0, 0.5, 0.5, 0.5, 65.0)
TOL = 1.05   # v and a may pass their saturation by the inner stages' lag: measured ≤ 2.3 %


def _norm2(v5x, v5y, k):
    return math.hypot(v5x[k], v5y[k])


def _run(sh: SetpointShaper, seconds: float, check=None) -> None:
    for _ in range(int(round(seconds / DT))):
        sh.step(DT)
        if check is not None:
            check(sh.reference(0.0))


def test_small_step_is_monotone_with_the_documented_latency():
    """In the linear regime p/p_sp = ω⁴/(s+ω)⁴: 50 % at 3.672/ω, 90 % at 6.681/ω, no overshoot."""
    w = LIM.omega_h_radps
    sh = SetpointShaper(LIM)
    sh.set_target(Setpoint(pos_enu_m=(0.2, 0.0, 0.0)))
    xs = []
    _run(sh, 8.0, lambda r: xs.append(r.x_m[0]))
    assert all(b >= a - 1e-15 for a, b in zip(xs, xs[1:], strict=False))
    assert max(xs) <= 0.2 + 1e-12
    t50 = next(i for i, x in enumerate(xs) if x >= 0.1) * DT
    t90 = next(i for i, x in enumerate(xs) if x >= 0.18) * DT
    assert abs(t50 - 3.672 / w) < 0.02 and abs(t90 - 6.681 / w) < 0.02


def test_large_step_cruises_at_the_speed_limit_and_stops_without_overshoot():
    sh = SetpointShaper(LIM)
    sh.set_target(Setpoint(pos_enu_m=(10.0, 0.0, 3.0)))
    peak = {"v": 0.0, "a": 0.0, "x": -math.inf, "vz": 0.0}

    def check(r):
        peak["v"] = max(peak["v"], abs(r.x_m[1]))
        peak["a"] = max(peak["a"], abs(r.x_m[2]))
        peak["x"] = max(peak["x"], r.x_m[0])
        peak["vz"] = max(peak["vz"], abs(r.z_m[1]))

    _run(sh, 20.0, check)
    assert 0.98 <= peak["v"] <= TOL * LIM.speed_h_mps
    assert peak["a"] <= TOL * LIM.accel_h_mps2
    assert peak["x"] <= 10.0 + 1e-9
    assert peak["vz"] <= TOL * LIM.speed_z_mps
    assert math.dist(sh.pos_enu_m, (10.0, 0.0, 3.0)) < 1e-6


_coord = st.floats(-10.0, 10.0)
_setpoint = st.builds(
    lambda p, v, a, yaw, rate, kind: Setpoint(
        pos_enu_m=p if kind in ("p", "pv", "pva") else None,
        vel_enu_mps=v if kind in ("v", "pv", "pva") else None,
        acc_enu_mps2=a if kind in ("pva", "a") else None,
        yaw_rad=yaw if rate is None else None, yaw_rate_radps=rate),
    st.tuples(_coord, _coord, st.floats(0.0, 10.0)),
    st.tuples(st.floats(-8.0, 8.0), st.floats(-8.0, 8.0), st.floats(-3.0, 3.0)),
    st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), st.floats(-2.0, 2.0)),
    st.floats(-10.0, 10.0), st.one_of(st.none(), st.floats(-2.0, 2.0)),
    st.sampled_from(["p", "v", "pv", "pva", "a"]))


@settings(max_examples=12, deadline=None)
@given(st.lists(st.tuples(_setpoint, st.floats(0.02, 2.0)), min_size=1, max_size=5),
       st.tuples(_coord, _coord, st.floats(0.5, 10.0)), st.floats(-math.pi, math.pi))
def test_random_jumps_keep_every_derivative_bounded_and_end_at_the_setpoint(jumps, final, yaw):
    sh = SetpointShaper(LIM, (1.0, 0, 0, 0, 0), (-2.0, 0, 0, 0, 0), (1.0, 0, 0), (0.3, 0, 0))
    prev = [sh.reference(0.0)]

    def check(r):
        p = prev[0]
        vmax = LIM.max_speed_h_mps
        assert _norm2(r.x_m, r.y_m, 1) <= TOL * vmax
        assert _norm2(r.x_m, r.y_m, 2) <= TOL * LIM.accel_h_mps2
        assert _norm2(r.x_m, r.y_m, 3) <= LIM.jerk_h_mps3 * (1 + 1e-9)
        assert _norm2(r.x_m, r.y_m, 4) <= LIM.snap_h_mps4 * (1 + 1e-9)
        assert abs(r.z_m[1]) <= LIM.speed_z_mps * (1 + 1e-9)
        assert abs(r.z_m[2]) <= LIM.accel_z_mps2 * (1 + 1e-9)
        assert abs(r.psi_rad[1]) <= LIM.yaw_rate_radps * (1 + 1e-9)
        assert abs(r.psi_rad[2]) <= LIM.yaw_accel_radps2 * (1 + 1e-9)
        # continuity: position, velocity, acceleration and jerk never step
        for k, bound in ((0, TOL * vmax), (1, TOL * LIM.accel_h_mps2), (2, LIM.jerk_h_mps3), (3, LIM.snap_h_mps4)):
            assert abs(r.x_m[k] - p.x_m[k]) <= bound * DT * 1.001 + 1e-12
            assert abs(r.y_m[k] - p.y_m[k]) <= bound * DT * 1.001 + 1e-12
        assert abs(r.z_m[0] - p.z_m[0]) <= LIM.speed_z_mps * DT * 1.001 + 1e-12
        assert abs(r.psi_rad[0] - p.psi_rad[0]) <= LIM.yaw_rate_radps * DT * 1.001 + 1e-12
        prev[0] = r

    for sp, hold_s in jumps:
        sh.set_target(sp)
        _run(sh, hold_s, check)
    sh.set_target(Setpoint(pos_enu_m=final, yaw_rad=yaw))
    # from anywhere within ~60 m at up to 5 m/s: braking, then the trip at 1 m/s, then the tail
    start, r0 = sh.pos_enu_m, sh.reference(0.0)
    v0 = _norm2(r0.x_m, r0.y_m, 1)
    a_b = BRAKE_SHARE * LIM.accel_h_mps2
    brake_m = v0 * v0 / (2.0 * a_b)   # it may first run on this far the wrong way, then come back
    trip_s = ((math.dist(start[:2], final[:2]) + 2.0 * brake_m) / LIM.speed_h_mps + v0 / a_b
              + (abs(start[2] - final[2]) + LIM.speed_z_mps) / LIM.speed_z_mps)
    _run(sh, trip_s + 15.0, check)
    r = sh.reference(0.0)
    assert math.dist(sh.pos_enu_m, final) < 1e-3
    assert _norm2(r.x_m, r.y_m, 1) < 1e-3 and abs(r.z_m[1]) < 1e-3
    assert abs(math.remainder(r.psi_rad[0] - yaw, 2 * math.pi)) < 1e-3


def test_velocity_setpoint_is_flown_and_capped():
    sh = SetpointShaper(LIM)
    sh.set_target(Setpoint(vel_enu_mps=(0.5, -0.5, 0.2)))
    _run(sh, 10.0)
    r = sh.reference(0.0)
    assert abs(r.x_m[1] - 0.5) < 1e-6 and abs(r.y_m[1] + 0.5) < 1e-6 and abs(r.z_m[1] - 0.2) < 1e-6
    sh.set_target(Setpoint(vel_enu_mps=(30.0, 40.0, 5.0)))
    _run(sh, 15.0)
    r = sh.reference(0.0)
    assert abs(math.hypot(r.x_m[1], r.y_m[1]) - LIM.max_speed_h_mps) < 1e-6
    assert abs(r.x_m[1] / r.y_m[1] - 0.75) < 1e-6   # the direction is kept
    assert abs(r.z_m[1] - LIM.speed_z_mps) < 1e-9


def test_yaw_turns_the_short_way_and_stays_continuous():
    sh = SetpointShaper(LIM, psi3=(math.pi - 0.1, 0.0, 0.0))
    sh.set_target(Setpoint(pos_enu_m=(0.0, 0.0, 0.0), yaw_rad=-math.pi + 0.1))
    psis = []
    _run(sh, 6.0, lambda r: psis.append(r.psi_rad[0]))
    assert abs(psis[-1] - (math.pi + 0.1)) < 1e-4       # unwrapped: +0.2 rad, not -6.08
    assert max(abs(b - a) for a, b in zip(psis, psis[1:], strict=False)) < 0.01


def test_yaw_rate_setpoint():
    sh = SetpointShaper(LIM)
    sh.set_target(Setpoint(pos_enu_m=(0.0, 0.0, 0.0), yaw_rate_radps=0.3))
    _run(sh, 5.0)
    assert abs(sh.reference(0.0).psi_rad[1] - 0.3) < 1e-9


def test_reset_continues_from_a_moving_reference():
    x5, y5, z3, psi3 = (1.0, 0.8, -0.2, 0.1, 0.0), (2.0, -0.3, 0.1, 0.0, 0.0), (1.5, 0.2, 0.0), (0.4, 0.1, 0.0)
    sh = SetpointShaper(LIM, x5, y5, z3, psi3)
    r = sh.reference(0.0)
    assert r.x_m[:4] == x5[:4] and r.y_m[:4] == y5[:4] and r.z_m[:2] == z3[:2] and r.psi_rad[:2] == psi3[:2]
    sh.step(DT)
    r = sh.reference(0.0)
    assert abs(r.x_m[0] - (1.0 + 0.8 * DT)) < 1e-4 and abs(r.x_m[1] - 0.8) < 0.01


def test_tilt_limit_caps_the_shaped_acceleration():
    lim = ShaperLimits.of(1.0, 5.0, 1.0, 1.0, 0.5, 0.5, 0.5, 8.0)
    cap = TILT_SHARE * G_MARS_MPS2 * math.tan(math.radians(8.0))
    assert lim.accel_h_mps2 == cap < 1.0
    sh = SetpointShaper(lim)
    sh.set_target(Setpoint(pos_enu_m=(-20.0, 15.0, 0.0)))
    peak = [0.0]
    _run(sh, 10.0, lambda r: peak.__setitem__(0, max(peak[0], _norm2(r.x_m, r.y_m, 2))))
    assert peak[0] <= TOL * cap
    # the level-thrust tilt this asks for stays below half the limit
    assert math.degrees(math.atan(peak[0] / G_MARS_MPS2)) < 0.55 * 8.0
