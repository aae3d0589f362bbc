"""Plant (A1) and its RK4 integrator."""

from __future__ import annotations

import math

import pytest

from marscoax_base.airframe import AirframeParams
from sitl.gusts import NoGust
from sitl.plant import derivative, hover_state, rk4_step

P = AirframeParams()
NO_DRAG = AirframeParams(k_x_per_s=0.0, k_y_per_s=0.0, k_z_per_s=0.0, k_phi_per_s=0.0,
                         k_theta_per_s=0.0, k_psi_per_s=0.0)


def _state(**kw: float) -> list[float]:
    names = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r"]
    return [kw.get(n, 0.0) for n in names]


def test_table_h1_values() -> None:
    assert (P.mass_kg, P.g_mps2) == (1.8, 3.71)
    assert (P.inertia_x_kgm2, P.inertia_y_kgm2, P.inertia_z_kgm2) == (0.004, 0.004, 0.009)
    assert P.effective_damping() == (0.1, 0.1, 0.1, 0.05, 0.05, 0.05)
    assert AirframeParams(drag_sign=-1.0).effective_damping()[0] == -0.1


def test_hover_is_equilibrium() -> None:
    d = derivative(hover_state((1.0, 2.0, 3.0)), (P.g_mps2, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), P)
    assert d == [0.0] * 12


def test_hand_computed_pitch_case() -> None:
    # theta = 0.3, psi = 0, u1 = 5, vx = 1: x'' = sin(0.3) 5 + 0.1 * 1, z'' = -3.71 + cos(0.3) 5
    s = _state(vx=1.0, vz=-2.0, theta=0.3, q=0.2)
    d = derivative(s, (5.0, 1.0, 2.0, 3.0), (0.5, -0.5, 0.25), P)
    assert d[0] == 1.0 and d[2] == -2.0
    assert d[3] == pytest.approx(5.0 * math.sin(0.3) + 0.1 + 0.5, rel=1e-14)
    assert d[4] == pytest.approx(-0.5, abs=1e-14)
    assert d[5] == pytest.approx(-3.71 + 5.0 * math.cos(0.3) - 0.2 + 0.25, rel=1e-14)
    assert d[7] == 0.2
    assert d[9:] == pytest.approx([1.0, 2.0 + 0.05 * 0.2, 3.0])
    damped = derivative(s, (5.0, 1.0, 2.0, 3.0), (0.0, 0.0, 0.0), AirframeParams(drag_sign=-1.0))
    assert damped[3] == pytest.approx(5.0 * math.sin(0.3) - 0.1, rel=1e-14)


def test_enu_attitude_conventions() -> None:
    u = (1.0, 0.0, 0.0, 0.0)
    # yaw 90 deg faces north: pitching up pushes +y
    d = derivative(_state(theta=0.2, psi=math.pi / 2), u, (0.0, 0.0, 0.0), NO_DRAG)
    assert d[4] == pytest.approx(math.sin(0.2)) and abs(d[3]) < 1e-15
    # positive roll (FLU, about +x east) tilts the thrust towards -y
    d = derivative(_state(phi=0.2), u, (0.0, 0.0, 0.0), NO_DRAG)
    assert d[4] == pytest.approx(-math.sin(0.2))


@pytest.mark.parametrize("phi,theta,psi", [(0.1, -0.4, 2.0), (-0.7, 0.3, -1.2), (0.5, 0.5, 3.0)])
def test_thrust_direction_is_zyx_body_z(phi: float, theta: float, psi: float) -> None:
    params = AirframeParams(g_mps2=0.0)
    d = derivative(_state(phi=phi, theta=theta, psi=psi), (1.0, 0, 0, 0), (0, 0, 0), params)
    cph, sph, cth, sth, cps, sps = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                                    math.cos(psi), math.sin(psi))
    # third column of Rz(psi) Ry(theta) Rx(phi)
    col = (cps * sth * cph + sps * sph, sps * sth * cph - cps * sph, cth * cph)
    assert d[3:6] == pytest.approx(list(col), abs=1e-15)
    assert math.hypot(*d[3:6]) == pytest.approx(1.0)


def test_rk4_free_fall_with_drag_matches_closed_form() -> None:
    s = _state(z=10.0, vz=1.0)
    k, g = P.k_z_per_s, P.g_mps2
    t, dt = 0.0, 1e-3
    for i in range(2000):
        s = rk4_step(s, (0.0, 0.0, 0.0, 0.0), i * dt, dt, P, NoGust())
    t = 2.0
    vz = (1.0 - g / k) * math.exp(k * t) + g / k
    z = 10.0 + (1.0 - g / k) * (math.exp(k * t) - 1.0) / k + g / k * t
    assert s[5] == pytest.approx(vz, abs=1e-10)
    assert s[2] == pytest.approx(z, abs=1e-10)


class _RampGust:
    def __init__(self) -> None:
        self.times: list[float] = []

    def accel_enu_mps2(self, t_s: float) -> tuple[float, float, float]:
        self.times.append(t_s)
        return (2.0 * t_s, 0.0, 0.0)


def test_rk4_evaluates_gust_at_stage_times() -> None:
    gust = _RampGust()
    s = hover_state((0.0, 0.0, 0.0))
    for i in range(10):
        s = rk4_step(s, (NO_DRAG.g_mps2, 0, 0, 0), 1.0 + i * 0.1, 0.1, NO_DRAG, gust)
    # d = 2t from t0 = 1: x = t0 (t-1)^2 + (t-1)^3 / 3, exact for RK4 (cubic)
    assert s[0] == pytest.approx(1.0 + 1.0 / 3.0, abs=1e-12)
    assert gust.times[:3] == pytest.approx([1.0, 1.05, 1.1])


def test_unrolled_rk4_matches_textbook_rk4() -> None:
    from sitl.gusts import SinusoidalGust
    from sitl.plant import rk4_step_reference
    s = [0.3, -1.0, 2.0, 0.5, -0.2, 0.1, 0.2, -0.3, 1.1, 0.4, -0.5, 0.3]
    u = (4.2, 0.7, -1.3, 0.2)
    for params in (P, AirframeParams(drag_sign=-1.0)):
        a = rk4_step(s, u, 3.0, 0.01, params, SinusoidalGust())
        b = rk4_step_reference(s, u, 3.0, 0.01, params, SinusoidalGust())
        assert a == pytest.approx(b, rel=1e-13, abs=1e-15)
