"""Flight envelope (issue 15, docs/envelope.md): the tilt bound holds on the in-process
co-simulation, a thrust-saturated H.3 that diverges without the envelope stays bounded and
recovers with it, and a 3 s saturation does not wind the tracking law up."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from autopilot.control import envelope as env
from autopilot.control.controller import ControllerConfig
from autopilot.guidance.reference import CircleReference, H3Reference
from gcs_tools.research.cosim import CosimConfig, run_cosim
from sitl.gusts import NoGust, SinusoidalGust, StochasticMarsGust


def tilt_deg(res) -> np.ndarray:
    e = res.euler_rad
    return np.degrees(np.arccos(np.clip(np.cos(e[:, 0]) * np.cos(e[:, 1]), -1.0, 1.0)))


def track_err_m(res) -> np.ndarray:
    return np.linalg.norm(res.pos_enu_m - res.ref_enu_m, axis=1)


@dataclass(frozen=True)
class ScaledSine:
    """The paper's gust shape with another amplitude and frequencies (m/s^2, rad/s)."""

    amp: tuple[float, float, float]
    w: tuple[float, float, float]

    def accel_enu_mps2(self, t_s: float) -> tuple[float, float, float]:
        return tuple(a * math.sin(w * t_s) for a, w in zip(self.amp, self.w, strict=True))  # type: ignore[return-value]


@dataclass(frozen=True)
class Pulse:
    """A constant horizontal gust between t0 and t1 (m/s^2)."""

    t0_s: float = 10.0
    t1_s: float = 13.0
    ax_mps2: float = 3.0

    def accel_enu_mps2(self, t_s: float) -> tuple[float, float, float]:
        return (self.ax_mps2, 0.0, 0.0) if self.t0_s <= t_s < self.t1_s else (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PaperGustUntil:
    """The paper's gust until ``until_s``, calm afterwards (the demand falls)."""

    until_s: float = 30.0

    def accel_enu_mps2(self, t_s: float) -> tuple[float, float, float]:
        return SinusoidalGust().accel_enu_mps2(t_s) if t_s < self.until_s else (0.0, 0.0, 0.0)


# ------------------------------------------------------------------- pure pieces
def test_tilt_is_the_norm_of_a():
    """|a| = tan(tilt), tilt = acos(cos phi cos theta): the disc the barrier keeps a in."""
    from autopilot.control.flatness import a_xy_rate

    for phi, theta, psi in ((0.3, -0.5, 1.0), (-1.1, 0.2, -2.5), (0.7, 0.7, 0.0)):
        ax, ay, _, _ = a_xy_rate(phi, theta, psi, 0.0, 0.0, 0.0)
        assert math.hypot(ax, ay) == pytest.approx(math.tan(math.acos(math.cos(phi) * math.cos(theta))))


@given(st.floats(0.1, 2.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-40.0, 40.0),
       st.floats(-40.0, 40.0))
@example(1.0, 0.0, 0.832, 0.016, -18.9)  # found by this property: the curvature term's singularity at a = 0
@settings(max_examples=60, deadline=None)
def test_barrier_keeps_a_double_integrator_in_the_disc(r_max, v0x, v0y, ux, uy):
    """a'' = the barrier's output, integrated at 250 Hz from inside the disc, never leaves it by
    more than the discretisation (1e-2 of tan), for constant requests up to 40 % of its authority
    (100). Known limit (found by this property over |u| <= 200): a request near the authority
    builds a rate the authority cannot brake at the far edge (r_max 0.5, v0 = (3, 0), u = (-79, 0.5):
    0.17 outside the disc); the controller's requests are bounded by U23_MAX (docs/envelope.md)."""
    a, ad = [0.0, 0.0], [v0x, v0y]
    worst = 0.0
    for _ in range(750):
        (ux2, uy2), _ = env.tilt_barrier((a[0], a[1]), (ad[0], ad[1]), (ux, uy), r_max, 15.0, 100.0)
        ad[0] += 0.004 * ux2
        ad[1] += 0.004 * uy2
        a[0] += 0.004 * ad[0]
        a[1] += 0.004 * ad[1]
        worst = max(worst, math.hypot(a[0], a[1]) - r_max)
    # an initial rate of 3/s toward the edge is braked at w = 15: overshoot below 1 %
    assert worst < 0.01 * max(r_max, 1.0) + 0.2 * math.hypot(v0x, v0y) / 15.0


def test_barrier_does_not_act_near_the_centre_of_the_disc():
    """a passing close to level with a tilt rate: far from the edge, nothing to cut (the
    curvature term |a'_perp|^2 / |a| alone asked for a cut of ~1e4 here before)."""
    for a in ((1e-4, 0.0), (0.0, -3e-3), (2e-5, 2e-5)):
        out, active = env.tilt_barrier(a, (0.0, 1.0), (0.5, -2.0), 1.0, 15.0, 100.0)
        assert not active and out == (0.5, -2.0)
    # at the edge it still cuts the outward part
    out, active = env.tilt_barrier((0.99, 0.0), (1.0, 0.0), (10.0, 3.0), 1.0, 15.0, 100.0)
    assert active and out[0] < 10.0 and out[1] == pytest.approx(3.0)


def test_thrust_priority_keeps_vertical_first():
    t, r = env.thrust_priority(8.0, 5.5, 0.3, xy_demand=10.0)
    assert t == pytest.approx(5.5 * math.sqrt(1 - 0.09))           # capped, margin kept
    assert r == pytest.approx(math.sqrt(5.5 ** 2 - t ** 2) / t)
    t0, r0 = env.thrust_priority(8.0, 5.5, 0.3, xy_demand=0.0)      # nothing horizontal asked
    assert t0 == pytest.approx(5.5) and r0 == 0.0
    t1, r1 = env.thrust_priority(3.71, 20.0, 0.3, xy_demand=1.0)    # hover, lots of headroom
    assert t1 == 3.71 and math.degrees(math.atan(r1)) > 75.0


# --------------------------------------------------------- the bound in flight
@given(radius=st.floats(1.0, 4.0), rate=st.floats(0.2, 0.6), tilt=st.floats(20.0, 60.0),
       amp=st.tuples(st.floats(0.0, 2.5), st.floats(0.0, 2.5), st.floats(0.0, 2.0)),
       w=st.tuples(st.floats(0.2, 1.0), st.floats(0.2, 1.0), st.floats(0.2, 1.0)),
       stochastic=st.booleans(), seed=st.integers(0, 1000))
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_tilt_bound_holds_over_references_and_gusts(radius, rate, tilt, amp, w, stochastic, seed):
    """Documented ranges (docs/envelope.md): circles r 1-4 m at 0.2-0.6 rad/s, MAX_TILT_DEG
    20-60, sinusoidal gusts up to 2.5 m/s^2 per horizontal axis (2 vertical) or the stochastic
    Mars gust at 1.5x its default sigma; preset 'mission' with that tilt, 12 s at 1 kHz/250 Hz."""
    gust = (StochasticMarsGust(seed=seed, sigma_enu_mps2=(1.5, 1.5, 0.75)) if stochastic
            else ScaledSine(amp, w))
    cfg = replace(ControllerConfig.preset("mission"), max_tilt_deg=tilt)
    res = run_cosim(CosimConfig(controller=cfg, gust=gust, keep_records=False, duration_s=12.0),
                    CircleReference(radius_m=radius, rate_radps=rate))
    assert np.isfinite(res.pos_enu_m).all() and np.isfinite(res.u).all()
    assert res.fault_count == 0
    assert tilt_deg(res).max() <= tilt + 1.0


@pytest.mark.parametrize("ref", ["h3", "h5"])
def test_paper_flights_hold_35_degrees(ref):
    """H.3 / H.5 with the paper's gust at MAX_TILT_DEG 35 (the unconstrained flights tilt to
    ~62 deg): the bound holds; the price is tracking (docs/envelope.md table)."""
    reference = H3Reference() if ref == "h3" else CircleReference()
    cfg = replace(ControllerConfig.preset("mission"), max_tilt_deg=35.0)
    res = run_cosim(CosimConfig(controller=cfg, keep_records=False), reference)
    assert tilt_deg(res).max() <= 36.0
    assert res.fault_count == 0 and np.isfinite(res.pos_enu_m).all()


# ------------------------------------------------------- thrust saturation
def test_thrust_saturated_h3_diverges_without_envelope_and_recovers_with_it():
    """U1_MAX = 5.5 m/s^2 < g + 2 m/s^2: the paper's vertical gust alone asks more than the
    rotor has. Without the envelope (main's controller, preset 'paper') the flight diverges
    (km away, tilt past 90 deg, faults); with it the vehicle sinks and drifts while the gust
    lasts, never faults, and once the gust stops (t = 30 s) tracks again."""
    ref = H3Reference()
    off = replace(ControllerConfig.preset("paper"), u1_max_mps2=5.5)
    on = replace(off, envelope="on")
    r_off = run_cosim(CosimConfig(controller=off, gust=PaperGustUntil(), keep_records=False, duration_s=60.0), ref)
    r_on = run_cosim(CosimConfig(controller=on, gust=PaperGustUntil(), keep_records=False, duration_s=60.0), ref)
    assert track_err_m(r_off).max() > 1000.0 or r_off.fault_count > 0      # diverges without it
    e_on = track_err_m(r_on)
    assert np.isfinite(r_on.pos_enu_m).all() and r_on.fault_count == 0
    assert r_on.u[:, 0].max() <= 5.5 + 1e-9
    assert r_on.saturated_steps > 500                                      # counted
    assert e_on.max() < 40.0                                               # bounded (measured 22 m)
    assert e_on[50 * 250:].max() < 0.3                                     # recovered (measured 0.06 m)


# ------------------------------------------------------------- anti-windup
def test_three_second_saturation_does_not_wind_up():
    """H.5 without gust, preset 'mission' at 35 deg; a 3 m/s^2 gust from t = 10 to 13 s is more
    than tan 35 * 3.71 = 2.6 m/s^2, so the tilt sits on its limit and the vehicle is blown off.
    The filters carry the saturation (compensated error), so afterwards the tracking error
    returns to its unsaturated envelope (twice the no-pulse error + 2 cm) within 15 s of the
    pulse's end (measured: 12.1 s, peak error 11.5 m) and stays there."""
    cfg = replace(ControllerConfig.preset("mission"), max_tilt_deg=35.0)
    base = run_cosim(CosimConfig(controller=cfg, gust=NoGust(), keep_records=False, duration_s=40.0),
                     CircleReference())
    pulse = run_cosim(CosimConfig(controller=cfg, gust=Pulse(), duration_s=40.0), CircleReference())
    envelope_m = 2.0 * track_err_m(base)[5 * 250:].max() + 0.02
    e = track_err_m(pulse)
    assert pulse.record("sat_tilt").sum() > 250 and tilt_deg(pulse).max() > 34.5   # really saturated
    assert e.max() > 5.0
    assert e[28 * 250:].max() < envelope_m
    assert tilt_deg(pulse).max() <= 36.0
