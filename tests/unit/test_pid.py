"""High-order PID baseline (autopilot.control.baselines.pid_flat): gain rule and closed loops on (A1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.backstepping import position_gains
from autopilot.control.baselines.pid_flat import PidConfig, PidFlatController, binomial, matched_bandwidths
from autopilot.records import Reference, VehicleState
from marscoax_base.airframe import AirframeParams
from sitl.gusts import NoGust
from sitl.plant import hover_state, rk4_step


class ConstantGust:
    def __init__(self, d: tuple[float, float, float]) -> None:
        self.d = d

    def accel_enu_mps2(self, t_s: float) -> tuple[float, float, float]:
        return self.d


def _vs(s: list[float], t: float) -> VehicleState:
    return VehicleState(t, (s[0], s[1], s[2]), (s[3], s[4], s[5]), (s[6], s[7], s[8]),
                        (s[9], s[10], s[11]))


def _fly_hold(target: tuple[float, float, float], gust, t_end_s: float, drag_sign: float = 1.0):
    air = AirframeParams(drag_sign=drag_sign)
    ctrl = PidFlatController(PidConfig(airframe=air))
    s = hover_state((0.0, 0.0, 1.0))
    ctrl.reset(_vs(s, 0.0))
    ref = Reference.hold(0.0, target)
    dt, n = 0.004, 4
    tilt = 0.0
    for k in range(int(t_end_s / dt)):
        u = ctrl.update(_vs(s, k * dt), ref, dt)
        tilt = max(tilt, abs(s[6]), abs(s[7]))
        for j in range(n):
            s = rk4_step(s, u, k * dt + j * dt / n, dt / n, air, gust)
    return s, math.degrees(tilt)


def test_gains_place_all_poles_at_the_matched_bandwidth() -> None:
    cfg = PidConfig()
    w = cfg.omega_xy_radps
    roots = np.roots([1.0, *cfg.xy_gains()])
    assert np.allclose(np.abs(roots), w, rtol=2e-2)
    assert np.all(roots.real < 0)
    assert np.allclose(np.roots([1.0, *cfg.z_gains()]).real, -cfg.omega_z_radps, rtol=1e-3)


def test_matched_bandwidth_is_geometric_mean_of_backstepping_poles() -> None:
    k_vec, _ = position_gains(0.5, 1.0, 2.0, 5.0)
    poles = np.roots([1.0, k_vec[3], k_vec[2], k_vec[1], k_vec[0]])
    assert np.all(poles.real < 0)
    w_xy, w_z, w_psi = matched_bandwidths()
    assert w_xy == pytest.approx(float(np.prod(np.abs(poles)) ** 0.25), rel=1e-9)
    # E4's linear loop: s^2 + (c + k) s + (c k + 1), c = 2, k = 5
    assert w_z == pytest.approx(float(np.prod(np.abs(np.roots([1.0, 7.0, 11.0])))) ** 0.5)
    assert binomial(3, 2.0) == (6.0, 12.0, 8.0)
    assert 0.0 < w_psi < w_xy


@pytest.mark.parametrize("target", [(1.0, -1.0, 1.0), (0.0, 0.0, 2.0), (0.3, -0.3, 1.5)])
def test_step_to_a_new_hold_point_converges_without_disturbance(target) -> None:
    s, tilt = _fly_hold(target, NoGust(), 25.0)
    assert all(abs(s[i] - target[i]) < 1e-3 for i in range(3))
    assert max(abs(v) for v in s[3:6]) < 1e-3
    assert tilt < 75.0


def test_integral_rejects_a_constant_gust_with_ordinary_drag() -> None:
    s, _ = _fly_hold((0.5, 0.5, 1.5), ConstantGust((0.8, -0.6, 0.5)), 30.0, drag_sign=-1.0)
    assert abs(s[0] - 0.5) < 5e-3 and abs(s[1] - 0.5) < 5e-3 and abs(s[2] - 1.5) < 5e-3


def test_bad_derivative_source_is_rejected() -> None:
    with pytest.raises(ValueError):
        PidFlatController(PidConfig(derivative_source="magic"))
