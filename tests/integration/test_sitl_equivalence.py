"""The H.3 flight over MAVLink (two real processes, lockstep) equals the in-process co-simulation.

With the wire codec injected (float32 as MAVLink carries it) the co-simulation sees exactly
the numbers the autopilot decodes, so the IAE must agree to the last bit; two lockstep runs
must also agree with each other (determinism), the second paced by the sim's ``--max-speed``.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from autopilot.guidance.reference import H3Reference
from gcs_tools.research.cosim import CosimConfig, run_cosim
from gcs_tools.research.wire_codec import wire_command_codec, wire_state_codec
from sitl.__main__ import IDEAL_VIO
from sitl.imu import ImuParams
from sitl.nav_sensors import NavSensorConfig
from sitl.rangefinder import RangefinderParams
from sitl.terrain import TerrainParams
from tests.integration.harness import free_instances, processes, wait_exit

pytestmark = pytest.mark.slow


def _fly_h3(procs, instance: int, tag: str, max_speed: float | None = None) -> dict:
    pace = [] if max_speed is None else ["--max-speed", str(max_speed)]
    procs.start(f"sitl-{tag}", ["-m", "sitl", "--instance", str(instance), "--initial-pos", "3,0,1",
                                "--gust", "paper", *pace])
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
        second = _fly_h3(procs, inst2, "b", max_speed=12.0)   # paced lockstep: the same flight
    cos = run_cosim(CosimConfig(state_codec=wire_state_codec, command_codec=wire_command_codec), H3Reference())
    assert first["flight_steps"] == 12500
    assert first["hil_link"]["rx_rejected"] == 0
    # equivalence: identical discretisation and wire numerics -> identical IAE (issue asks >= 4 digits)
    assert first["iae_m_s"] == cos.iae_m_s
    assert first["iae_x_m_s"] == cos.iae_x_m_s
    assert first["max_abs_phi_deg"] == pytest.approx(cos.max_abs_phi_deg, rel=1e-6)
    assert first["max_abs_theta_deg"] == pytest.approx(cos.max_abs_theta_deg, rel=1e-6)
    # the paced run kept its pace (50 s of sim took at least ~50/12 s of wall) ...
    assert second["rtf"] <= 12.0 * 1.02, second["rtf"]
    # ... and determinism: a bit-identical second run, at any pace
    for key in ("iae_m_s", "iae_x_m_s", "iae_y_m_s", "iae_z_m_s", "max_tilt_deg", "max_abs_phi_deg",
                "u1_min_mps2", "u1_max_mps2"):
        assert first[key] == second[key], key
    # flown on the truth, the flown state's IAE is the IAE and there is no estimate to score
    assert first["flown_iae_m_s"] == first["iae_m_s"] and first["est_iae_m_s"] is None
    # and the float64 co-simulation agrees to 4 significant digits (wire rounding is tiny)
    exact = run_cosim(CosimConfig(keep_records=False), H3Reference())
    assert first["iae_m_s"] == pytest.approx(exact.iae_m_s, rel=5e-5)


def test_mavlink_h3_on_the_estimate_equals_cosim():
    """Flying on the EKF (simulated IMU, laser, visual odometry through the wire; seed 3) the
    two-process lockstep flight equals the in-process co-simulation bit for bit: same sensor
    suite and seed, the same MAVLink packing, the same estimator (wire_codec.NavWire).

    The sensors are error-free and the ground flat (--ideal-nav-sensors, no ripples): with the
    default error models the paper's controller does not survive H.3's 50-60 deg tilt phase on
    the estimate (README "Navigation"), and a vehicle that hits the ground differs from the
    co-simulation, which has no ground. The estimator, its messages and their timing are the same."""
    (inst,) = free_instances(1)
    with processes() as procs:
        procs.start("sitl-est", ["-m", "sitl", "--instance", str(inst), "--initial-pos", "3,0,1",
                                 "--gust", "paper", "--seed", "3", "--ideal-nav-sensors",
                                 "--ripple-amplitude-m", "0"])
        summary = procs.workdir / "summary-est.json"
        ap = procs.start("autopilot-est", ["-m", "autopilot", "--instance", str(inst), "--paper", "h3",
                                           "--state-source", "estimate", "--exit-when-done", "--no-zenoh",
                                           "--summary", str(summary)])
        assert wait_exit(ap, 180) == 0
        flight = json.loads(summary.read_text())
    sensors = NavSensorConfig(ImuParams.ideal(), RangefinderParams(noise_m=0.0), IDEAL_VIO,
                              TerrainParams(ripple_amplitude_m=0.0))
    cos = run_cosim(CosimConfig(state_codec=wire_state_codec, command_codec=wire_command_codec,
                                nav_sensors=sensors, seed=3, keep_records=False), H3Reference())
    assert flight["state_source"] == "estimate"
    assert flight["flight_steps"] == 12500
    assert flight["iae_m_s"] == cos.iae_m_s
    assert flight["iae_y_m_s"] == cos.iae_y_m_s
    assert flight["nav"]["counters"]["vision"] > 1400   # ~30 Hz over 50 s: the camera was fused
    err = np.linalg.norm(cos.est_pos_enu_m - cos.pos_enu_m, axis=1)
    # the autopilot scores against the float32 truth message, the arrays hold the float64 plant state
    assert flight["est_pos_rms_m"] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=1e-5)
    # the IAE's two parts (README "Navigation"): the estimate's own error integrated, and the flown
    # state's (the estimate's) IAE against the reference, each as the co-simulation's arrays give it
    dt = 1.0 / 250.0
    est_iae = float(np.abs(cos.est_pos_enu_m - cos.pos_enu_m).sum() * dt)
    assert flight["est_iae_m_s"] == pytest.approx(est_iae, rel=1e-3)
    assert flight["flown_iae_m_s"] == pytest.approx(float(np.abs(cos.est_pos_enu_m - cos.ref_enu_m).sum() * dt),
                                                    rel=1e-9)
    lo, hi = abs(flight["flown_iae_m_s"] - flight["est_iae_m_s"]), flight["flown_iae_m_s"] + flight["est_iae_m_s"]
    assert lo <= flight["iae_m_s"] <= hi


def test_mavlink_h3_with_the_compiled_steps_equals_cosim():
    """The processes' compiled hot path (design §4.1): with MARSCOAX_JIT=1 the SITL flies the
    plant period's numba twin and the autopilot the controller step's, loaded from the disk cache
    before their loops; the flight is still the co-simulation's to the bit, and the twins flew all
    of it. (Swapping a twin in mid-flight, as --jit-build does, is the same arithmetic per call.)

    The suite's processes otherwise run in Python (tests/conftest.py sets MARSCOAX_JIT=0); the
    twins are built here first (for the argument types the processes use), which leaves them in
    the cache for the processes."""
    pytest.importorskip("numba")
    from benchmarks.sitl_rtf import compiled_twins

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MARSCOAX_JIT", "1")
        compiled_twins(wait_s=300)   # raises when either twin is missing
    (inst,) = free_instances(1)
    with processes() as procs:
        jit = {"MARSCOAX_JIT": "1"}
        procs.start("sitl-jit", ["-m", "sitl", "--instance", str(inst), "--initial-pos", "3,0,1", "--gust", "paper"],
                    env=jit)
        summary = procs.workdir / "summary-jit.json"
        ap = procs.start("autopilot-jit", ["-m", "autopilot", "--instance", str(inst), "--paper", "h3",
                                           "--exit-when-done", "--no-zenoh", "--summary", str(summary)], env=jit)
        assert wait_exit(ap, 180) == 0
        procs.stop_all()
        flight = json.loads(summary.read_text())
        sim_log = procs.log("sitl-jit")
    cos = run_cosim(CosimConfig(state_codec=wire_state_codec, command_codec=wire_command_codec), H3Reference())
    assert flight["flight_steps"] == 12500
    for key, value in (("iae_m_s", cos.iae_m_s), ("iae_x_m_s", cos.iae_x_m_s), ("iae_y_m_s", cos.iae_y_m_s),
                       ("iae_z_m_s", cos.iae_z_m_s)):
        assert flight[key] == value, key
    rep = flight["control_jit"]
    assert rep["status"] == "compiled" and rep["python_fallbacks"] == 0, rep
    assert rep["ready_at_call"] == 1 and rep["compiled_calls"] == rep["calls"], rep   # loaded before the loop
    got = re.search(r"plant_jit=compiled@call(\d+)\(fallbacks=(\d+)", sim_log)
    assert got is not None, sim_log[-500:]
    assert got.group(1) == "1" and got.group(2) == "0"   # (a call per control period, the first one on)
