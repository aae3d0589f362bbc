"""Gust models: values, determinism, statistics."""

from __future__ import annotations

import math

import numpy as np

from sitl.gusts import NoGust, SinusoidalGust, StochasticMarsGust


def test_sinusoidal_h3_values() -> None:
    g = SinusoidalGust()
    assert g.accel_enu_mps2(2.0) == (2 * math.sin(1.2), 2 * math.sin(1.0), 2 * math.sin(0.8))
    assert NoGust().accel_enu_mps2(5.0) == (0.0, 0.0, 0.0)


def test_stochastic_is_a_deterministic_function_of_time() -> None:
    a, b = StochasticMarsGust(seed=7), StochasticMarsGust(seed=7)
    ts = [0.0, 0.0005, 13.37, 100.001, 40.96, 41.0]
    va = [a.accel_enu_mps2(t) for t in ts]
    vb = [b.accel_enu_mps2(t) for t in reversed(ts)][::-1]  # other evaluation order
    assert va == vb
    c = StochasticMarsGust(seed=8)
    assert c.accel_enu_mps2(13.37) != va[2]


def test_stochastic_statistics_and_continuity() -> None:
    g = StochasticMarsGust(seed=1)
    t = np.arange(0.0, 2000.0, 0.05)
    v = np.array([g.accel_enu_mps2(float(x)) for x in t])
    assert np.all(np.abs(v.mean(axis=0)) < 0.15)
    assert np.allclose(v.std(axis=0), g.sigma_enu_mps2, rtol=0.15)
    # continuous across grid points and chunk boundaries
    edge = g.chunk_len * g.grid_dt_s
    for t0 in (0.3, edge):
        d0 = np.array(g.accel_enu_mps2(t0 - 1e-9))
        d1 = np.array(g.accel_enu_mps2(t0 + 1e-9))
        assert np.all(np.abs(d1 - d0) < 1e-6)
    # low-pass: successive 1 ms samples change by far less than sigma
    dv = np.diff(np.array([g.accel_enu_mps2(5.0 + 1e-3 * i) for i in range(1000)]), axis=0)
    assert np.max(np.abs(dv)) < 0.05
