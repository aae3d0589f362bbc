"""The H.3 flight over MAVLink (two real processes, lockstep) equals the in-process co-simulation.

With the wire codec injected (float32 as MAVLink carries it) the co-simulation sees exactly
the numbers the autopilot decodes, so the IAE must agree to the last bit; two lockstep runs
must also agree with each other (determinism).
"""

from __future__ import annotations

import json

import pytest

from autopilot.guidance.reference import H3Reference
from gcs_tools.research.cosim import CosimConfig, run_cosim
from gcs_tools.research.wire_codec import wire_command_codec, wire_state_codec
from tests.integration.harness import free_instances, processes, wait_exit

pytestmark = pytest.mark.slow


def _fly_h3(procs, instance: int, tag: str) -> dict:
    procs.start(f"sitl-{tag}", ["-m", "sitl", "--instance", str(instance), "--initial-pos", "3,0,1",
                                "--gust", "paper"])
    summary = procs.workdir / f"summary-{tag}.json"
    ap = procs.start(f"autopilot-{tag}", ["-m", "autopilot", "--instance", str(instance), "--paper", "h3",
                                          "--exit-when-done", "--no-zenoh", "--summary", str(summary)])
    assert wait_exit(ap, 120) == 0
    return json.loads(summary.read_text())


def test_mavlink_h3_equals_cosim_and_is_deterministic():
    (inst,) = free_instances(1)
    with processes() as procs:
        first = _fly_h3(procs, inst, "a")
        procs.stop_all()
        (inst2,) = free_instances(1)
        second = _fly_h3(procs, inst2, "b")
    cos = run_cosim(CosimConfig(state_codec=wire_state_codec, command_codec=wire_command_codec), H3Reference())
    assert first["flight_steps"] == 12500
    assert first["hil_link"]["rx_rejected"] == 0
    # equivalence: identical discretisation and wire numerics -> identical IAE (issue asks >= 4 digits)
    assert first["iae_m_s"] == cos.iae_m_s
    assert first["iae_x_m_s"] == cos.iae_x_m_s
    assert first["max_abs_phi_deg"] == pytest.approx(cos.max_abs_phi_deg, rel=1e-6)
    assert first["max_abs_theta_deg"] == pytest.approx(cos.max_abs_theta_deg, rel=1e-6)
    # determinism: bit-identical second run
    for key in ("iae_m_s", "iae_x_m_s", "iae_y_m_s", "iae_z_m_s", "max_tilt_deg", "max_abs_phi_deg",
                "u1_min_mps2", "u1_max_mps2"):
        assert first[key] == second[key], key
    # and the float64 co-simulation agrees to 4 significant digits (wire rounding is tiny)
    exact = run_cosim(CosimConfig(keep_records=False), H3Reference())
    assert first["iae_m_s"] == pytest.approx(exact.iae_m_s, rel=5e-5)
