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


def test_table_computes_only_the_points_it_needs_to_the_bit() -> None:
    """StochasticMarsGust.table (the compiled flight's) leaves the last chunk's unneeded points out
    (NaN); every point it has is the Python path's (``_chunk``) value to the bit."""
    for seed, duration in ((0, 51.0), (3, 13.0), (11, 40.95)):
        g = StochasticMarsGust(seed=seed)
        tab = g.table(duration)
        need = round(duration / g.grid_dt_s) + 1  # grid points 0..need are read for t <= duration
        flat = np.concatenate([tab[c, :, :g.chunk_len] for c in range(tab.shape[0])], axis=1)
        assert np.isnan(flat[:, need + 2:]).all() or flat.shape[1] <= need + 2
        for c in range(tab.shape[0]):
            lists = g._chunk(c)
            n = min(g.chunk_len + 1, need + 2 - c * g.chunk_len)
            for a in range(3):
                assert np.array_equal(tab[c, a, :n], np.asarray(lists[a][:n]))
