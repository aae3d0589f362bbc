"""Flat maps (C1, C2 corrected) and the inversion of §2.3 against finite differences."""

from __future__ import annotations

import math

import pytest

from autopilot.control import flatness as fl
from marscoax_base.airframe import AirframeParams
from sitl.plant import derivative


def traj(t: float) -> tuple[float, float, float]:
    """A smooth attitude history (phi, theta, psi)."""
    return (0.4 * math.sin(0.9 * t + 0.3), -0.5 * math.cos(1.3 * t), 1.5 * math.sin(0.7 * t) + 0.2)


def fd(f, t: float, h: float = 1e-3, order: int = 1) -> float:  # type: ignore[no-untyped-def]
    """5-point central differences (error O(h^4))."""
    if order == 1:
        return (-f(t + 2 * h) + 8 * f(t + h) - 8 * f(t - h) + f(t - 2 * h)) / (12 * h)
    return (-f(t + 2 * h) + 16 * f(t + h) - 30 * f(t) + 16 * f(t - h) - f(t - 2 * h)) / (12 * h * h)


def rates(t: float) -> tuple[float, ...]:
    return tuple(fd(lambda s, i=i: traj(s)[i], t) for i in range(3))


def accels(t: float) -> tuple[float, ...]:
    return tuple(fd(lambda s, i=i: traj(s)[i], t, order=2) for i in range(3))


def a_of(phi: float, theta: float, psi: float) -> tuple[float, float]:
    """(a_x, a_y) = H(psi) q of §2.2, from the live a_xy_rate (angle rates zero)."""
    ax, ay, _, _ = fl.a_xy_rate(phi, theta, psi, 0.0, 0.0, 0.0)
    return ax, ay


def rel(a: float, b: float) -> float:
    return abs(a - b) / max(1.0, abs(b))


@pytest.mark.parametrize("t", [0.0, 0.7, 2.1, 3.9])
def test_a_rate_and_accel_match_finite_differences(t: float) -> None:
    ang, rt, ac = traj(t), rates(t), accels(t)
    ax, ay, axd, ayd = fl.a_xy_rate(*ang, *rt)
    phi, theta, psi = ang  # a = H(psi) q, q = (tan theta, tan phi / cos theta)
    q0, q1 = math.tan(theta), math.tan(phi) / math.cos(theta)
    assert (ax, ay) == pytest.approx((math.cos(psi) * q0 + math.sin(psi) * q1,
                                      math.sin(psi) * q0 - math.cos(psi) * q1), rel=1e-15)
    assert rel(axd, fd(lambda s: a_of(*traj(s))[0], t)) < 1e-6
    assert rel(ayd, fd(lambda s: a_of(*traj(s))[1], t)) < 1e-6
    axdd, aydd = fl.a_xy_accel(*ang, *rt, *ac)
    assert rel(axdd, fd(lambda s: a_of(*traj(s))[0], t, order=2)) < 1e-6
    assert rel(aydd, fd(lambda s: a_of(*traj(s))[1], t, order=2)) < 1e-6


@pytest.mark.parametrize("t", [0.2, 1.4, 3.3])
def test_inversion_is_the_inverse_of_the_forward_map(t: float) -> None:
    ang, rt, ac = traj(t), rates(t), accels(t)
    axdd, aydd = fl.a_xy_accel(*ang, *rt, *ac)
    phi_dd, theta_dd = fl.invert_accel(axdd, aydd, *ang, *rt, ac[2])
    assert phi_dd == pytest.approx(ac[0], rel=1e-9, abs=1e-12)
    assert theta_dd == pytest.approx(ac[1], rel=1e-9, abs=1e-12)


def test_c1_fourth_derivative_identity() -> None:
    """x'''' - w'' = T a'' + 2 T' a' + T'' a for x'' - w = T a (w = 0 here)."""
    def thrust(s: float) -> float:
        return 3.71 + 0.8 * math.sin(1.1 * s)
    t = 1.3
    def xdd(s: float) -> float:
        return thrust(s) * a_of(*traj(s))[0]
    x4 = fd(xdd, t, order=2)  # xdd is x'' already
    ax, _, axd, _ = fl.a_xy_rate(*traj(t), *rates(t))
    axdd, _ = fl.a_xy_accel(*traj(t), *rates(t), *accels(t))
    rhs = thrust(t) * axdd + 2 * fd(thrust, t) * axd + fd(thrust, t, order=2) * ax
    assert rel(x4, rhs) < 1e-6


@pytest.mark.parametrize("phi,theta,psi", [(0.3, -0.2, 0.0), (-0.6, 0.5, 2.5), (0.1, 1.0, -1.0)])
def test_c2_recovers_attitude_from_plant_acceleration(phi: float, theta: float, psi: float) -> None:
    params = AirframeParams()
    u1 = 5.0
    s = [0.0] * 12
    s[6:9] = [phi, theta, psi]
    d = derivative(s, (u1, 0, 0, 0), (0, 0, 0), params)
    thrust = d[5] + params.g_mps2  # T = z'' + g with w = 0
    assert thrust == pytest.approx(math.cos(theta) * math.cos(phi) * u1)
    ax, ay = a_of(phi, theta, psi)
    assert d[3] == pytest.approx(thrust * ax) and d[4] == pytest.approx(thrust * ay)
    got_phi, got_theta = fl.attitude_from_flat(d[3], d[4], thrust, psi)
    assert (got_phi, got_theta) == pytest.approx((phi, theta), abs=1e-12)
    assert fl.thrust_to_u1(thrust, phi, theta) == pytest.approx(u1)
