"""marscoax_base.frames and marscoax_base.numeric: the one definition of the conventions."""

from __future__ import annotations

import math
import random

import pytest

from marscoax_base import frames as fr
from marscoax_base.numeric import INT16_MAX, INT16_MIN, INT32_MAX, clamp_i16, clamp_i32


def test_wrap_is_half_open_and_exact_inside_the_range() -> None:
    assert fr.wrap_pi(math.pi) == -math.pi and fr.wrap_pi(-math.pi) == -math.pi
    assert fr.wrap_pi(3 * math.pi) == -math.pi
    # an angle already in range comes back to the bit (the (a + pi) % 2pi - pi formula lost 1e-20)
    for a in (1e-20, -3e-17, 0.1, -2.5, math.pi - 1e-15):
        assert fr.wrap_pi(a) == a
    rng = random.Random(3)
    for _ in range(1000):
        a = rng.uniform(-50.0, 50.0)
        w = fr.wrap_pi(a)
        assert -math.pi <= w < math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12)
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-12)
    assert all(math.isnan(fr.wrap_pi(v)) for v in (math.nan, math.inf, -math.inf))


def test_wrap_equals_the_remainder_the_controller_used() -> None:
    # the yaw laws used math.remainder(e, 2 pi): the same bits except at exactly +pi
    rng = random.Random(5)
    for _ in range(1000):
        a = rng.uniform(-20.0, 20.0)
        assert fr.wrap_pi(a) == math.remainder(a, 2.0 * math.pi)


@pytest.mark.parametrize("euler", [(0.1, -0.2, 0.3), (-1.0, 0.5, 3.0), (0.0, 0.0, -math.pi / 2)])
def test_euler_and_quaternion_round_trip_through_ned(euler: tuple[float, float, float]) -> None:
    ned = fr.euler_ned_from_enu(euler)
    back = fr.euler_enu_from_ned(fr.euler_zyx_from_quat(*fr.quat_from_euler_zyx(*ned)))
    assert back[0] == pytest.approx(euler[0]) and back[1] == pytest.approx(euler[1])
    assert fr.wrap_pi(back[2] - euler[2]) == pytest.approx(0.0, abs=1e-12)
    q = fr.quat_from_euler_zyx(*euler)
    assert sum(v * v for v in q) == pytest.approx(1.0)
    assert all(math.isnan(v) for v in fr.euler_zyx_from_quat(0.0, 0.0, 0.0, 0.0))


def test_frame_swaps() -> None:
    assert fr.enu_to_ned((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert fr.ned_to_enu(fr.enu_to_ned((1.0, 2.0, 3.0))) == (1.0, 2.0, 3.0)
    assert fr.flu_to_frd((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)
    # level yaw rate: FLU r = psi', FRD yaw rate = -psi'
    assert fr.flu_to_frd(fr.body_rates_flu((0.0, 0.0, 0.0), (0.0, 0.0, 0.7))) == (0.0, -0.0, -0.7)


def test_integer_clamps_saturate_and_never_raise() -> None:
    assert clamp_i16(1.6) == 2 and clamp_i16(-40000.0) == INT16_MIN and clamp_i16(1e9) == INT16_MAX
    assert clamp_i16(math.nan) == 0 and clamp_i16(math.inf) == INT16_MAX and clamp_i16(-math.inf) == INT16_MIN
    assert clamp_i32(1e12) == INT32_MAX and clamp_i32(-1e12) == -INT32_MAX and clamp_i32(math.nan) == 0
