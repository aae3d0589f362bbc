"""The EKF's cost design (design §10) keeps what the filter computes: a fused set equals the
sequential scalar updates, the accumulated covariance equals the every-sample one to second order,
reading the covariance changes nothing, and a fix after a gap re-anchors the visual frame."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from autopilot.estimation.ekf import ITH, Ekf, EkfParams, N, _recursion, _straight_recursion
from autopilot.estimation.navigation import NavConfig, NavigationSource
from sitl.nav_sensors import NavSensorConfig
from sitl.plant import hover_state
from sitl.vio import VioParams
from tests.unit.test_navigation import _stream


def _filter(seed: int = 1) -> Ekf:
    rng = np.random.default_rng(seed)
    ekf = Ekf(EkfParams())
    ekf.initialise(0, (0.1, -0.2, 1.5), (0.3, 0.1, -0.05), (0.1, -0.05, 0.4), (0.0, 0.0, 3.71))
    a = rng.standard_normal((N, N)) * 0.05
    ekf.P = a @ a.T + np.eye(N) * 1e-4   # correlated, as after a flight
    return ekf


def _sequential(P: np.ndarray, rows: list, gate2: float) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """The textbook recursion, one scalar at a time on the full N x N covariance."""
    P = P.copy()
    dx = np.zeros(N)
    ratios = []
    for h_pairs, y, r in rows:
        h = np.zeros(N)
        for i, c in h_pairs:
            h[i] = c
        ph = P @ h
        s = float(h @ ph) + r
        yc = y - float(h @ dx)
        ratios.append(yc * yc / (gate2 * s))
        if ratios[-1] > 1.0:
            continue
        k = ph / s
        dx = dx + k * yc
        P = P - np.outer(k, ph)
    return P, dx, ratios


def test_a_fused_set_equals_the_sequential_scalar_updates_with_its_gating():
    ekf = _filter()
    yaw = ekf.yaw_row()
    rows = [(((0, 1.0),), 0.02, 1e-4), (((1, 1.0),), -5.0, 1e-4),   # the second is gated out
            (((3, 1.0),), 0.01, 4e-4), (((4, 1.0),), -0.02, 4e-4), (yaw, 0.003, 2.5e-5),
            (((2, 0.9), (ITH, 0.1)), 0.01, 9e-4)]
    P_ref, dx, ratios_ref = _sequential(ekf.P, rows, ekf.p.gate_sigma ** 2)
    pos0, vel0, ba0 = list(ekf.pos), list(ekf.vel), list(ekf.ba)
    ratios = ekf.fuse(rows)
    assert ratios[1] > 1.0 and all(r <= 1.0 for i, r in enumerate(ratios) if i != 1)
    assert np.allclose(ratios, ratios_ref, rtol=1e-9)
    assert np.allclose(ekf.P, P_ref, rtol=1e-9, atol=1e-15)
    assert np.allclose([p - q for p, q in zip(ekf.pos, pos0, strict=True)], dx[0:3], atol=1e-12)
    assert np.allclose([p - q for p, q in zip(ekf.vel, vel0, strict=True)], dx[3:6], atol=1e-12)
    assert np.allclose([p - q for p, q in zip(ekf.ba, ba0, strict=True)], dx[9:12], atol=1e-12)


def test_the_unrolled_recursion_equals_the_loop_bit_for_bit():
    """Ekf.fuse runs a set through the unrolled recursion while every row is accepted and through
    the loop otherwise: the two must give the same floats (and the unrolled one None at a rejection)."""
    rng = np.random.default_rng(3)
    unrolled = rejected = 0
    for _ in range(400):
        m = int(rng.integers(1, 7))
        a = rng.standard_normal((m, m + 2)) * 0.1
        M = (a @ a.T).tolist()
        rows = [((), float(rng.standard_normal() * (0.5 if rng.random() < 0.3 else 0.02)),
                 float(rng.random() * 1e-2 + 1e-4)) for _ in range(m)]
        loop = _recursion(M, rows, 25.0)
        straight = _straight_recursion(m)(M, rows, 25.0)
        if straight is None:
            rejected += 1
            assert any(not r <= 1.0 for r in loop[0])
        else:
            unrolled += 1
            assert straight == loop
    assert unrolled > 100 and rejected > 20


def test_a_copy_of_the_filter_evolves_as_the_filter():
    """The filter keeps views (F's entries, P's diagonal) and caches: a deep copy must rebuild them."""
    import copy

    ekf = _filter()
    twin = copy.deepcopy(ekf)
    for e in (ekf, twin):
        for k in range(1, 30):
            e.predict(k * 4000, (0.1, -0.2, 3.8), (0.01, 0.02, -0.03))
        e.fuse([(((0, 1.0),), 0.01, 1e-4), (e.yaw_row(), 0.002, 2.5e-5)])
    assert np.array_equal(ekf.P, twin.P) and ekf.pos == twin.pos and ekf.q == twin.q


def _fly(cov_period_s: float, read_every_step: bool = False) -> Ekf:
    """One second of a tilted, turning, accelerating IMU stream at 250 Hz."""
    ekf = Ekf(EkfParams(cov_period_s=cov_period_s))
    ekf.initialise(0, (0.0, 0.0, 2.0), (0.5, 0.0, 0.0), (0.2, -0.1, 0.3), (0.0, 0.0, 3.71))
    for k in range(1, 251):
        t = k * 0.004
        ekf.predict(k * 4000, (0.8 * math.sin(3 * t), -0.5, 3.9 + 0.3 * math.cos(2 * t)),
                    (0.4 * math.cos(4 * t), 0.3, -0.2 + 0.1 * t))
        if read_every_step:
            ekf.sd()
            ekf.P.diagonal().tolist()
    ekf.flush()
    return ekf


def test_the_accumulated_covariance_equals_the_every_sample_one_to_second_order():
    every, acc = _fly(0.004), _fly(0.02)
    assert every.cov_propagations == 250 and acc.cov_propagations == 50
    assert every.pos == acc.pos and every.q == acc.q   # the nominal state is the same every sample
    d = np.sqrt(np.diag(every.P))
    # relative to the standard deviations: the two differ by higher-order terms of a 20 ms interval
    # (without the interval's second-order position terms, dp/dtheta or dp/db_a, it is 5e-3 to 7e-3)
    assert np.max(np.abs(acc.P - every.P) / np.outer(d, d)) < 2e-4   # measured 1.5e-5


def test_reading_the_covariance_changes_nothing():
    quiet, read = _fly(0.02), _fly(0.02, read_every_step=True)
    assert np.array_equal(quiet.P, read.P) and quiet.cov_propagations == read.cov_propagations


def test_a_fix_after_a_featureless_gap_reanchors_the_visual_frame():
    """Hover; the camera has no fix from 2 s to 4 s. The first fix after the gap must not move the
    estimate (its frame is re-anchored, README "Navigation"), while the laser and IMU went on."""
    cfg = replace(NavSensorConfig(), vio=replace(VioParams(), featureless_s=((2.0, 2.0),)))
    state = hover_state((1.0, 2.0, 1.0))
    nav = NavigationSource(NavConfig())
    resets = None
    for k, msgs in enumerate(_stream(4, 1300, state, cfg)):
        for m in msgs:
            if m.get_type() == "ODOMETRY" and k * 0.004 > 4.0 and m.quality:
                m.x += 0.3   # the camera's new base image: its frame 0.3 m north of the old one
                if resets is None:   # the first fix after the gap must not move the estimate
                    resets = nav.counters.vision_resets
                    before = nav.estimate(k * 0.004)
                    nav.on_message(m)
                    after = nav.estimate(k * 0.004)
                    assert nav.counters.vision_resets == resets + 1
                    assert abs(after.pos_enu_m[1] - before.pos_enu_m[1]) < 0.01, (before, after)
                    continue
            nav.on_message(m)
    est = nav.estimate(5.2)
    assert resets is not None and nav.vision_ok and nav.counters.vision_rejected == 0
    assert abs(est.pos_enu_m[1] - 2.0) < 0.05   # the frame moved, the estimate did not follow it
