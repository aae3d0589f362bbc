"""Backstepping laws on their ideal chains (§2.5, E4, F1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.backstepping import AltitudeLaw, YawLaw, altitude_tau, position_gains, position_v, yaw_u4


def test_position_gain_vector_from_table_h2() -> None:
    k, m4 = position_gains(0.5, 1.0, 2.0, 5.0)
    # e2 = c1 e1 + eps2, e3 = (c1 c2 + 1) eps1 + (c1 + c2) eps2 + eps3, e4 = c3 e3 + e2 + e3'
    assert m4 == pytest.approx((3.5, 5.5, 3.5, 1.0))
    assert k == pytest.approx((19.0, 32.5, 24.0, 8.5))
    roots = np.roots([1.0, k[3], k[2], k[1], k[0]])
    assert np.all(roots.real < 0)


def _fly_chain(ref_fn, p5: float, t_end: float, dt: float = 1e-3) -> float:  # type: ignore[no-untyped-def]
    k, m4 = position_gains(0.5, 1.0, 2.0, 5.0)
    p = [1.5, -0.3, 0.2, 0.0]
    worst_late = 0.0
    for i in range(int(t_end / dt)):
        t = i * dt
        r = ref_fn(t)
        v, _s = position_v(r, p[0], p[1], p[2], p[3], p5, k, m4, 5.0, 0.6)
        if t > 0.8 * t_end:
            worst_late = max(worst_late, abs(r[0] - p[0]))
        # RK2 on x'''' = v + p5 with v held (the law's input), exact p5_hat = p5
        a = [p[1], p[2], p[3], v + p5]
        mid = [p[j] + 0.5 * dt * a[j] for j in range(4)]
        b = [mid[1], mid[2], mid[3], v + p5]
        p = [p[j] + dt * b[j] for j in range(4)]
    return worst_late


def test_position_law_drives_error_to_zero_on_ideal_chain() -> None:
    assert _fly_chain(lambda t: (0.0, 0.0, 0.0, 0.0, 0.0), 0.8, 30.0) < 1e-4
    w = 0.4
    sine = lambda t: (3 * math.cos(w * t), -3 * w * math.sin(w * t), -3 * w * w * math.cos(w * t),  # noqa: E731
                      3 * w ** 3 * math.sin(w * t), 3 * w ** 4 * math.cos(w * t))
    assert _fly_chain(sine, -0.5, 30.0) < 1e-4


def test_altitude_law_lyapunov_decreases() -> None:
    law = AltitudeLaw()
    z, vz, w, dt = 0.0, 0.5, 0.3, 1e-4
    ref = (1.0, 0.0, 0.0)
    vs = []
    for _ in range(int(8.0 / dt)):
        tau, e1, e2 = altitude_tau(law, ref, z, vz, w)
        vs.append(0.5 * (e1 * e1 + e2 * e2))
        acc = tau + w
        z, vz = z + dt * vz + 0.5 * dt * dt * acc, vz + dt * acc
    vs_a = np.array(vs)
    assert vs_a[-1] < 1e-8 * vs_a[0]
    assert np.all(np.diff(vs_a) <= 1e-12)  # V' = -c e1^2 - k e2^2 - k_s |e2|^1.5 <= 0


def test_yaw_law_converges_and_takes_the_short_way() -> None:
    law = YawLaw()
    u4, e1, _ = yaw_u4(law, (math.pi - 0.1, 0.0, 0.0), -math.pi + 0.1, 0.0, 0.05)
    assert e1 == pytest.approx(-0.2)
    assert u4 < 0.0
    psi, r, dt, k_psi = 1.0, 0.0, 1e-3, 0.05
    for _ in range(40000):
        u4, _, _ = yaw_u4(law, (0.0, 0.0, 0.0), psi, r, k_psi)
        r += dt * (u4 + k_psi * r)
        psi += dt * r
    assert abs(psi) < 1e-3
