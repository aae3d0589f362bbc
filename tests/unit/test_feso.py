"""Extended state observers (2.6, E2, H2)."""

from __future__ import annotations

import math

import pytest

from autopilot.control import feso as fe


def _run_double_integrator(obs: fe.ExtendedStateObserver, t_end: float, dt: float) -> float:
    """x1' = x2, x2' = u + d with u = -x1 - x2 and d(t) of H.2; returns max |d_hat - d| late."""
    x1, x2 = 0.5, 0.0
    obs.reset(x1)
    worst = 0.0
    for k in range(int(t_end / dt)):
        t = k * dt
        d = 0.3 * math.cos(1.5 * t) - 0.5 * math.sin(1.2 * t) + 0.4
        u = -x1 - x2
        obs.update(x1, u, dt)
        # exact-enough plant: semi-implicit Euler at dt / 10
        for _ in range(10):
            x2 += dt / 10 * (u + d)
            x1 += dt / 10 * x2
        if t > 0.6 * t_end:
            worst = max(worst, abs(obs.xhat[2] - d))
    return worst


@pytest.mark.parametrize("kind", fe.KINDS)
def test_h2_observer_tracks_disturbance(kind: str) -> None:
    l_lin, l_frac, alpha = fe.h2_comparison_gains(60.0)
    obs = fe.ExtendedStateObserver(l_lin, l_frac, alpha, kind=kind)
    assert _run_double_integrator(obs, 10.0, 1e-3) < 0.08


def _stable_chain_p5_error(l_frac: tuple[float, ...], dt: float = 4e-3) -> float:
    """x^(4) = v + p5 under v = -(p1 + 4 p2 + 6 p3 + 4 p4), p5 = 0.7: worst |p5_hat - p5| late."""
    obs = fe.ExtendedStateObserver(fe.TABLE_H2_L_LIN, l_frac, 0.5)
    p = [1.0, 0.2, 0.0, 0.0]
    obs.reset(p[0])
    worst = 0.0
    for k in range(int(40.0 / dt)):
        v = -(p[0] + 4 * p[1] + 6 * p[2] + 4 * p[3])
        obs.update(p[0], v, dt)
        p = [p[0] + dt * p[1], p[1] + dt * p[2], p[2] + dt * p[3], p[3] + dt * (v + 0.7)]
        if k * dt > 25.0:
            worst = max(worst, abs(obs.xhat[4] - 0.7))
    return worst


def test_position_observer_on_constant_fourth_order_disturbance() -> None:
    # linear part of Table H2 alone: converges to the disturbance
    assert _stable_chain_p5_error((0.0,) * 5) < 1e-6
    # with Table H2's fractional terms the estimate never settles: a limit cycle,
    # bounded, whose amplitude scales with l_i2^2 (measured 0.21 and 0.0021)
    big = _stable_chain_p5_error(fe.TABLE_H2_L_FRAC)
    small = _stable_chain_p5_error(tuple(0.1 * v for v in fe.TABLE_H2_L_FRAC))
    assert 0.05 < big < 0.5
    assert small < big / 30


def test_table_h2_linear_part_is_hurwitz_but_fractional_limit_is_not() -> None:
    assert fe.is_hurwitz(fe.TABLE_H2_L_LIN)
    roots = fe.characteristic_roots(fe.TABLE_H2_L_LIN)
    assert max(r.real for r in roots) == pytest.approx(-1.1756, abs=1e-3)
    assert not fe.is_hurwitz(fe.TABLE_H2_L_FRAC)  # s^5 + 1.5 s^4 + ... + 5.5: roots 0.62 +- 1.29j
    assert fe.is_hurwitz(fe.TABLE_H3_L_LIN) and fe.is_hurwitz(fe.TABLE_H3_L_FRAC)
    assert fe.h1_position_gains(5.0) == (25.0, 250.0, 1250.0, 3125.0, 3125.0)
    assert all(abs(r + 5.0) < 0.02 for r in fe.characteristic_roots(fe.h1_position_gains(5.0)))
    assert fe.h1_altitude_gains(5.0) == fe.TABLE_H3_L_LIN


def test_fractional_term_dominates_near_zero_error() -> None:
    e = 1e-4
    assert fe.sig(e, 0.5) == pytest.approx(1e-2)
    assert fe.sig(-e, 0.5) == -fe.sig(e, 0.5)
    # Table H2, line 5: 5.5 [e]^0.5 exceeds 3125 e below e = (5.5 / 3125)^2 = 3.1e-6
    assert 5.5 * fe.sig(1e-6, 0.5) > 3125 * 1e-6 > 5.5 * fe.sig(1e-5, 0.5) / 10
    assert fe.fal(0.001, 0.5, 0.01) == pytest.approx(0.001 / 0.1)


def test_set_gains_keeps_state_and_frozen_disturbance_holds() -> None:
    obs = fe.ExtendedStateObserver(fe.TABLE_H3_L_LIN, fe.TABLE_H3_L_FRAC, 0.5)
    obs.reset(2.0, (0.5,))
    assert obs.xhat == (2.0, 0.5, 0.0)
    obs.update(2.1, 1.0, 0.01)
    before = obs.xhat
    obs.set_gains((30.0, 300.0, 1000.0), None, 0.5, kind="leso")
    assert obs.xhat == before and obs.kind == "leso"
    obs.frozen_disturbance = True
    obs.update(2.5, 0.0, 0.01)
    assert obs.xhat[2] == before[2] and obs.xhat[0] != before[0]
    with pytest.raises(ValueError):
        obs.set_gains((1.0, 2.0), None)
    with pytest.raises(ValueError):
        fe.ExtendedStateObserver((1.0, 2.0), kind="bogus")


def test_known_input_enters_last_but_one_line() -> None:
    obs = fe.ExtendedStateObserver((0.0, 0.0, 0.0), None, 0.5, kind="leso")
    obs.reset(0.0)
    obs.update(0.0, 2.0, 0.5)
    assert obs.xhat == (0.0, 1.0, 0.0)
