"""Closed loop: plant + controller + reference + gust (gcs_tools.research.cosim), H.3 and H.5.

IAE bounds come from our measured values (1000/250, preset 'paper' 21.04 m s,
'tuned' 12.59 m s; H.5 paper 11.81 m s); a deliberate change of the controller must
re-measure them. The paper reports 17.4885 for H.3; we do not tune toward it.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from autopilot.control.controller import ControllerConfig
from autopilot.guidance.reference import CircleReference, H3Reference
from gcs_tools.research.cosim import CosimConfig, exact_state_codec, run_cosim
from marscoax_base.airframe import AirframeParams
from sitl.gusts import NoGust, StochasticMarsGust


def test_h3_paper_preset() -> None:
    r = run_cosim(CosimConfig(controller=ControllerConfig.preset("paper")), H3Reference())
    assert 0.9 * 21.04 < r.iae_m_s < 1.1 * 21.04
    assert r.iae_m_s == pytest.approx(r.iae_x_m_s + r.iae_y_m_s + r.iae_z_m_s)
    assert r.iae_z_m_s < 2.0
    assert r.max_abs_phi_deg < 80 and r.max_abs_theta_deg < 80
    assert r.fault_count == 0 and r.u1_min_mps2 > 0
    assert len(r.t_s) == 50 * 250 and r.t_s[1] == 1 / 250
    # the altitude observer's lumped disturbance tracks the truth (k_z vz + d_z) after takeoff
    late = r.t_s > 5
    err = r.lumped_w_hat_enu_mps2[late, 2] - r.lumped_w_true_enu_mps2[late, 2]
    assert np.sqrt(np.mean(err ** 2)) < 0.3
    # landing: ends near (0, 0, 1)
    assert np.allclose(r.pos_enu_m[-1], (0.0, 0.0, 1.0), atol=0.2)


def test_h3_tuned_preset_meets_issue_target() -> None:
    r = run_cosim(CosimConfig(controller=ControllerConfig.preset("tuned"), keep_records=False),
                  H3Reference())
    assert r.iae_m_s < 14.0
    assert r.max_abs_phi_deg < 60 and r.max_abs_theta_deg < 60


def test_h5_circle() -> None:
    r = run_cosim(CosimConfig(keep_records=False), CircleReference())
    assert r.iae_m_s < 1.1 * 11.81
    late = r.t_s > 30
    assert np.max(np.abs(r.pos_enu_m[late] - r.ref_enu_m[late])) < 0.3  # measured 0.24


@pytest.mark.parametrize("kind,bound", [("leso", 1e-6), ("feso", 0.05)])
def test_hover_without_disturbance_from_offset(kind: str, bound: float) -> None:
    """Damped airframe, no gust: with the linear ESO the error goes to zero; with the
    paper's FESO it stays bounded (UUB) but the fractional terms' limit cycle keeps a
    ~2 cm error alive (measured 2.5e-2 m at 20 s, 9e-3 m at 40 s)."""
    ref = CircleReference(radius_m=0.0, rate_radps=0.0, altitude_m=2.0, duration_s=30.0)
    start = (0.5, -0.4, 1.5, 0, 0, 0, 0, 0, 0.3, 0, 0, 0)
    cfg = ControllerConfig(model_drag_sign=-1.0, observer_kind=kind)
    r = run_cosim(CosimConfig(gust=NoGust(), airframe=AirframeParams(drag_sign=-1.0), controller=cfg,
                              initial_state=start, keep_records=False), ref)
    late = r.t_s > 20
    assert np.max(np.abs(r.pos_enu_m[late] - r.ref_enu_m[late])) < bound
    assert abs(r.final_state[8]) < 1e-3  # yaw back to psi_r = 0


def test_stochastic_gust_runs_are_bit_identical() -> None:
    def once() -> np.ndarray:
        cfg = CosimConfig(gust=StochasticMarsGust(seed=42), duration_s=4.0, keep_records=False)
        return run_cosim(cfg, H3Reference()).pos_enu_m
    assert np.array_equal(once(), once())


def test_codec_hooks_are_used() -> None:
    calls = {"cmd": 0}

    def f32(v: float) -> float:
        return struct.unpack("f", struct.pack("f", v))[0]

    def cmd_codec(u: tuple[float, ...]) -> tuple[float, ...]:
        calls["cmd"] += 1
        return tuple(f32(v) for v in u)

    def state_codec(s: list[float], t: float):  # type: ignore[no-untyped-def]
        return exact_state_codec([f32(v) for v in s], t)

    base = CosimConfig(duration_s=2.0, keep_records=False)
    a = run_cosim(base, H3Reference())
    b = run_cosim(CosimConfig(duration_s=2.0, keep_records=False, state_codec=state_codec,
                              command_codec=cmd_codec), H3Reference())
    assert calls["cmd"] == 500
    assert b.iae_m_s == pytest.approx(a.iae_m_s, rel=1e-3) and b.iae_m_s != a.iae_m_s
    assert np.all(b.u == b.u.astype(np.float32))
