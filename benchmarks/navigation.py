"""Benchmark: flying on the estimate (design §10) vs on the truth, in process, under the paper's gusts.

For H.3 and H.5 (the paper's references, gcs_tools.research.cosim with the wire codecs; each
seed one run of the sensor suite sitl.nav_sensors into autopilot.estimation.navigation) prints
the IAE on the truth-fed and on the estimate-fed flight of the same reference, their ratio, and
RMS / max estimation errors (horizontal, vertical, velocity, roll/pitch, yaw) over the flight.
Then the estimator's cost per control step: a recorded sensor stream (HIL_SENSOR every step,
DISTANCE_SENSOR 50 Hz, VIO 30 Hz) replayed through a fresh estimator, timed beside
FlatnessController.update on the same run's states (the ratio is what transfers between machines).
The demo mission needs the navigator in process (in-process missions: another branch); its
figures come from ``marscoax demo --json`` (est_pos_rms_m, est_att_rms_deg).
Usage: python benchmarks/navigation.py [--seeds 0,1,2] [--refs h3,h5] [--ideal]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.control.controller import ControllerConfig, FlatnessController
from autopilot.estimation.navigation import NavConfig, NavigationSource
from autopilot.guidance.reference import CircleReference, H3Reference
from gcs_tools.research.cosim import CosimConfig, run_cosim
from gcs_tools.research.wire_codec import wire_command_codec, wire_state_codec
from marscoax_base.airframe import AirframeParams
from sitl.__main__ import IDEAL_VIO
from sitl.imu import ImuParams
from sitl.nav_sensors import NavSensorConfig, NavSensors
from sitl.rangefinder import RangefinderParams
from sitl.sensors import SensorParams
from sitl.simulator import coordinate_accel_enu_mps2
from sitl.terrain import TerrainParams

REFS = {"h3": H3Reference, "h5": CircleReference}


def errors(res) -> dict[str, float]:  # noqa: ANN001
    e = res.est_pos_enu_m - res.pos_enu_m
    ev = np.linalg.norm(res.est_vel_enu_mps - res.vel_enu_mps, axis=1)
    ea = np.degrees(res.est_euler_rad - res.euler_rad)
    ea[:, 2] = (ea[:, 2] + 180.0) % 360.0 - 180.0
    h = np.hypot(e[:, 0], e[:, 1])

    def rms(a: np.ndarray) -> float:
        return float(np.sqrt(np.mean(a ** 2)))
    return {"horiz_rms_m": rms(h), "horiz_max_m": float(h.max()), "vert_rms_m": rms(e[:, 2]),
            "vert_max_m": float(np.abs(e[:, 2]).max()), "vel_rms_mps": rms(ev), "vel_max_mps": float(ev.max()),
            "rp_rms_deg": rms(ea[:, :2]), "rp_max_deg": float(np.abs(ea[:, :2]).max()),
            "yaw_rms_deg": rms(ea[:, 2]), "yaw_max_deg": float(np.abs(ea[:, 2]).max())}


def cost_per_step(sensors: NavSensorConfig, seed: int) -> tuple[float, float, int]:
    """(estimator us/step, controller us/step, steps) on the truth-fed H.3 flight's sensor stream."""
    ref = H3Reference()
    truth = run_cosim(CosimConfig(state_codec=wire_state_codec, command_codec=wire_command_codec,
                                  keep_records=False), ref)
    air = AirframeParams()
    suite = NavSensors(sensors.seeded(seed), SensorParams(g_mps2=air.g_mps2))
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=200)
    rx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=200)
    gust = CosimConfig().gust
    stream = []
    states = []
    for k, t in enumerate(truth.t_s):
        s = list(truth.pos_enu_m[k]) + list(truth.vel_enu_mps[k]) + list(truth.euler_rad[k]) + [0.0, 0.0, 0.0]
        s = [float(v) for v in s]
        u = tuple(float(v) for v in truth.u[k - 1]) if k else (0.0, 0.0, 0.0, 0.0)
        acc = coordinate_accel_enu_mps2(s, u, float(t), air, gust)  # type: ignore[arg-type]
        stream.append([rx.decode(bytearray(m.pack(tx))) for m in suite.messages(tx, s, acc, int(round(t * 1e6)))])
        states.append(wire_state_codec(s, float(t)))
    nav = NavigationSource(NavConfig())
    t0 = time.perf_counter()
    for k, msgs in enumerate(stream):
        for m in msgs:
            nav.on_message(m)
        nav.estimate(k * 0.004)
    est_s = time.perf_counter() - t0
    ctrl = FlatnessController(ControllerConfig())
    ctrl.reset(states[0])
    t0 = time.perf_counter()
    for k, vs in enumerate(states):
        ctrl.update(vs, ref.sample(k * 0.004), 0.004)
    ctrl_s = time.perf_counter() - t0
    n = len(stream)
    return est_s / n * 1e6, ctrl_s / n * 1e6, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--refs", default="h3,h5")
    ap.add_argument("--ideal", action="store_true",
                    help="error-free sensors, flat ground (the estimator still in the loop)")
    args = ap.parse_args()
    sensors = (NavSensorConfig(ImuParams.ideal(), RangefinderParams(noise_m=0.0), IDEAL_VIO,
                               TerrainParams(ripple_amplitude_m=0.0)) if args.ideal else NavSensorConfig())
    codecs = {"state_codec": wire_state_codec, "command_codec": wire_command_codec, "keep_records": False}
    for name in args.refs.split(","):
        ref = REFS[name]()
        truth = run_cosim(CosimConfig(**codecs), ref)
        print(f"{name}: IAE on truth {truth.iae_m_s:.4f} m*s")
        for seed in (int(s) for s in args.seeds.split(",")):
            est = run_cosim(CosimConfig(nav_sensors=sensors, seed=seed, **codecs), ref)
            ratio = est.iae_m_s / truth.iae_m_s
            ok = math.isfinite(est.iae_m_s) and ratio < 10.0
            e = errors(est) if ok else {}
            figures = "  ".join(f"{k} {v:.4g}" for k, v in e.items()) if ok else "diverged (vehicle lost)"
            print(f"  seed {seed}: IAE on estimate {est.iae_m_s:.4g} m*s (x{ratio:.3f})  {figures}", flush=True)
    est_us, ctrl_us, n = cost_per_step(sensors, 0)
    print(f"estimator cost: {est_us:.1f} us per control step (IMU propagation + laser/VIO updates, {n} steps); "
          f"controller update {ctrl_us:.1f} us; ratio {est_us / ctrl_us:.2f}")


if __name__ == "__main__":
    main()
