"""H.3 and H.5 references: values, jumps, analytic derivatives."""

from __future__ import annotations

import math

import pytest

from autopilot.guidance.reference import CircleReference, H3Reference, s_curve

H3 = H3Reference()


def _fd(f, t: float, h: float = 1e-4) -> float:  # type: ignore[no-untyped-def]
    return (-f(t + 2 * h) + 8 * f(t + h) - 8 * f(t - h) + f(t - 2 * h)) / (12 * h)


def test_h3_key_points_and_jumps() -> None:
    r0 = H3.sample(0.0)
    assert (r0.x_m[0], r0.y_m[0], r0.z_m[0]) == (3.0, 0.0, 1.0) == H3.start_position_enu_m
    assert r0.y_m[1] == pytest.approx(1.2) and r0.z_m[1] == 0.25
    fp = 4 * math.pi
    before, after = H3.sample(fp), H3.sample(fp + 1e-9)
    assert before.x_m[0] == pytest.approx(3 * math.cos(1.6 * math.pi))
    assert after.x_m[0] == 3.0 and after.y_m[0] == pytest.approx(0.0, abs=1e-8)
    assert H3.sample(20.0).y_m[0] == pytest.approx(0.3 * (20 - fp))
    assert H3.sample(20.0 + 1e-9).y_m[0] == 3.0
    for t in (30.0, 40.0):  # continuous there
        a, b = H3.sample(t), H3.sample(t + 1e-9)
        assert abs(a.x_m[0] - b.x_m[0]) < 1e-6 and abs(a.y_m[0] - b.y_m[0]) < 1e-6
        assert abs(a.z_m[0] - b.z_m[0]) < 1e-5
    end = H3.sample(50.0)
    assert (end.x_m[0], end.y_m[0], end.z_m[0]) == (0.0, 0.0, pytest.approx(1.0))
    assert end.x_m[1:] == (0.0, 0.0, 0.0, 0.0) and H3.sample(60.0).x_m[0] == 0.0


@pytest.mark.parametrize("t", [3.0, 15.0, 25.0, 35.0, 43.0, 47.5])
def test_h3_derivatives_match_finite_differences(t: float) -> None:
    ref = H3.sample(t)
    for i in range(4):
        assert ref.x_m[i + 1] == pytest.approx(_fd(lambda s, i=i: H3.sample(s).x_m[i], t), abs=1e-6)
        assert ref.y_m[i + 1] == pytest.approx(_fd(lambda s, i=i: H3.sample(s).y_m[i], t), abs=1e-6)
    for i in range(2):
        assert ref.z_m[i + 1] == pytest.approx(_fd(lambda s, i=i: H3.sample(s).z_m[i], t), abs=1e-6)


def test_s_curve_boundary_conditions() -> None:
    assert s_curve(40.0, 40.0, 10.0)[:4] == (0.0, 0.0, 0.0, 0.0)
    mid = s_curve(45.0, 40.0, 10.0)
    assert mid[0] == pytest.approx(0.5) and mid[1] == pytest.approx(30 * 0.0625 / 10)
    assert s_curve(49.999999, 40.0, 10.0)[1] == pytest.approx(0.0, abs=1e-9)


def test_circle_h5() -> None:
    c = CircleReference()
    r = c.sample(2.0)
    assert (r.x_m[0], r.y_m[0], r.z_m) == (pytest.approx(3 * math.cos(0.8)),
                                           pytest.approx(3 * math.sin(0.8)), (1.0, 0.0, 0.0))
    assert math.hypot(r.x_m[2], r.y_m[2]) == pytest.approx(3 * 0.16)
    assert r.x_m[4] == pytest.approx(3 * 0.4 ** 4 * math.cos(0.8))
