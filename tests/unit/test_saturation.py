"""Controller safety limits (MAVLink parameters U23_MAX, MAX_TILT_DEG, U1_MAX): an H.3 flight
that runs into them stays stable, reports the saturation, and the observers do not wind up."""

from __future__ import annotations

from dataclasses import replace

import pytest

from autopilot.control.controller import ControllerConfig
from autopilot.guidance.reference import H3Reference
from gcs_tools.research.cosim import CosimConfig, run_cosim


@pytest.mark.parametrize("limits", [
    {"u2u3_max_radps2": 5.0},
    {"max_tilt_deg": 40.0, "u2u3_max_radps2": 10.0, "u1_max_mps2": 6.0},
])
def test_saturated_h3_flight_stays_stable_and_reports_it(limits):
    nominal = run_cosim(CosimConfig(keep_records=False), H3Reference())
    cfg = replace(ControllerConfig.preset("paper"), **limits)
    res = run_cosim(CosimConfig(controller=cfg), H3Reference())
    assert res.saturated_steps > 100            # the limits were really hit
    assert res.fault_count == 0
    assert res.u[:, 1:3].max() <= cfg.u2u3_max_radps2 + 1e-9
    assert res.u[:, 0].max() <= cfg.u1_max_mps2 + 1e-9
    # stable: bounded attitude and a tracking error of the same order as without limits
    assert max(res.max_abs_phi_deg, res.max_abs_theta_deg) < 65.0
    assert res.iae_m_s < 1.35 * nominal.iae_m_s
    assert abs(res.final_state[0]) < 0.5 and abs(res.final_state[2] - 1.0) < 0.2
