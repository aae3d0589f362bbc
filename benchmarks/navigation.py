"""Benchmark: flying on the estimate (design §10) vs on the truth, in process, under the paper's gusts.

For H.3 and H.5 (the paper's references, gcs_tools.research.cosim with the wire codecs; each
seed one run of the sensor suite sitl.nav_sensors into autopilot.estimation.navigation) prints
the IAE on the truth-fed and on the estimate-fed flight of the same reference, their ratio, and
RMS / max estimation errors (horizontal, vertical, velocity, roll/pitch, yaw) over the flight.
Then the estimator's cost per control step: a recorded sensor stream (HIL_SENSOR every step,
DISTANCE_SENSOR 50 Hz, VIO 30 Hz) replayed through a fresh estimator, CPU time, the minimum of
interleaved replays timed beside FlatnessController.update on the same run's states (the ratio is
what transfers between machines), and its split by message type (README "Navigation"); and the
estimation error of that replay against the flight's truth (open loop: the estimate does not fly).
``--baseline TREE`` interleaves another tree's estimator with this one and the controller, and
says at how many steps the two trees' estimates are equal.
The demo mission (``--refs mission``) flies in process (gcs_tools.research.mission_cosim, the
two-process lockstep flight's own numbers), its errors from the autopilot's summary.
Every flight on the estimate also gives the IAE's two parts: ``est``, the estimate's own
position error integrated (|e_x| + |e_y| + |e_z|, m*s), and ``flown``, the IAE of the flown state
(the estimate) against the reference; the IAE on the truth lies between |flown - est| and
flown + est (README "Navigation"; benchmarks/navigation_gap.py splits it further).
Usage: python benchmarks/navigation.py [--seeds 0,1,2] [--refs h3,h5,mission] [--ideal] [--repeats 5]
       [--cost-only] [--baseline TREE]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.control.controller import ControllerConfig, FlatnessController
from autopilot.estimation.est_error import EstimationError
from autopilot.estimation.navigation import NavConfig, NavigationSource
from autopilot.guidance.reference import CircleReference, H3Reference
from gcs_tools.client.plan_files import load_mission_file
from gcs_tools.commands.missions import resolve_mission
from gcs_tools.research.cosim import CosimConfig, run_cosim
from gcs_tools.research.mission_cosim import fly_mission_inprocess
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


def _stream(sensors: NavSensorConfig, seed: int):  # noqa: ANN202
    """The truth-fed H.3 flight's decoded sensor messages per control step, and its wire states."""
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
    return ref, stream, states


def _baseline(tree: str):  # noqa: ANN202
    """NavigationSource class of another source tree's autopilot/estimation (e.g. an older commit's
    ``git archive``), loaded beside ours under other module names, its ekf import pointed at its own."""
    import importlib.util
    import sys

    mods = {}
    for name in ("ekf", "navigation"):
        spec = importlib.util.spec_from_file_location(f"baseline_{name}", f"{tree}/autopilot/estimation/{name}.py")
        assert spec is not None and spec.loader is not None
        mods[name] = sys.modules[spec.name] = importlib.util.module_from_spec(spec)   # dataclasses look it up
        ours = sys.modules["autopilot.estimation.ekf"]
        sys.modules["autopilot.estimation.ekf"] = mods.get("ekf", ours)
        try:
            spec.loader.exec_module(mods[name])
        finally:
            sys.modules["autopilot.estimation.ekf"] = ours
    return lambda: mods["navigation"].NavigationSource(mods["navigation"].NavConfig())


def _replay(stream: list, make=None, app: bool = False) -> float:  # noqa: ANN001
    """CPU seconds (this process) of one fresh estimator over the whole stream; ``app``: with what
    the autopilot asks it every control step when flying on it besides estimate() (autopilot.app:
    not_converged() for the preflight status, the failsafe's vision_lost_s, range_lost_s, diverged)."""
    nav = make() if make is not None else NavigationSource(NavConfig())
    t0 = time.process_time()
    if app:
        for k, msgs in enumerate(stream):
            for m in msgs:
                nav.on_message(m)
            nav.estimate(k * 0.004)
            nav.not_converged()
            nav.vision_lost_s, nav.range_lost_s, nav.diverged  # noqa: B018
    else:
        for k, msgs in enumerate(stream):
            for m in msgs:
                nav.on_message(m)
            nav.estimate(k * 0.004)
    return time.process_time() - t0


def _split(stream: list) -> dict[str, float]:
    """CPU ns per control step by message type (and the estimate() call), one replay."""
    nav = NavigationSource(NavConfig())
    pc = time.process_time_ns
    out: dict[str, int] = {}
    for k, msgs in enumerate(stream):
        for m in msgs:
            t0 = pc()
            nav.on_message(m)
            kind = m.get_type()
            out[kind] = out.get(kind, 0) + pc() - t0
        t0 = pc()
        nav.estimate(k * 0.004)
        out["estimate()"] = out.get("estimate()", 0) + pc() - t0
    out["covariance propagations"] = nav.ekf.cov_propagations * 1000   # shown as a count per step below
    return {key: v / len(stream) for key, v in out.items()}


def _controller_s(ref, states: list) -> float:  # noqa: ANN001
    """CPU seconds of FlatnessController.update over the flight's states (the cost's yardstick)."""
    ctrl = FlatnessController(ControllerConfig())
    ctrl.reset(states[0])
    t0 = time.process_time()
    for k, vs in enumerate(states):
        ctrl.update(vs, ref.sample(k * 0.004), 0.004)
    return time.process_time() - t0


def open_loop(stream: list, states: list, make=None) -> tuple[dict[str, float | None], list]:  # noqa: ANN001
    """The estimate replayed open loop on the truth-fed flight's stream, scored against its truth
    (``states``: the wire-decoded truth of each step; est_error's figures), and the estimates."""
    nav = make() if make is not None else NavigationSource(NavConfig())
    err = EstimationError()
    out = []
    for k, msgs in enumerate(stream):
        for m in msgs:
            nav.on_message(m)
        est = nav.estimate(k * 0.004)
        out.append(est)
        if est is not None:
            err.add(est, states[k], 0.004)
    return err.summary(), out


def cost_per_step(sensors: NavSensorConfig, seed: int,
                  repeats: int = 5) -> tuple[float, float, float, int, dict[str, float]]:
    """(estimator us/step, the same with the app's per-step queries, controller us/step, steps,
    split) on the truth-fed H.3 flight's sensor stream: CPU time (time.process_time, so other
    processes' load counts less), the minimum over ``repeats`` interleaved replays of the
    estimator and runs of FlatnessController.update on the same flight's states; the split (us
    per step by message type) is the per-key minimum of as many replays timed message by message
    (its sum exceeds the plain replay by the timers' cost)."""
    ref, stream, states = _stream(sensors, seed)
    est_s = app_s = ctrl_s = math.inf
    split: dict[str, float] = {}
    for _ in range(repeats):
        est_s = min(est_s, _replay(stream))
        app_s = min(app_s, _replay(stream, app=True))
        ctrl_s = min(ctrl_s, _controller_s(ref, states))
        sp = _split(stream)
        split = sp if not split else {key: min(v, sp[key]) for key, v in split.items()}
    n = len(stream)
    return est_s / n * 1e6, app_s / n * 1e6, ctrl_s / n * 1e6, n, {key: v / 1000 for key, v in split.items()}


def _open_loop_line(summary: dict[str, float | None]) -> str:
    return (f"horiz RMS {summary['est_horiz_rms_m']:.4f} m, vert RMS {summary['est_vert_rms_m']:.4f} m, "
            f"roll/pitch RMS {summary['est_roll_pitch_rms_deg']:.3f} deg, yaw RMS {summary['est_yaw_rms_deg']:.3f} deg")


def _mission(sensors: NavSensorConfig, seeds: list[int],
             mission: str = "takeoff_spiral_cruise_land.plan") -> None:
    """The demo mission in process, on the truth and on the estimate of each sensor seed."""
    _home, items = load_mission_file(resolve_mission(mission))
    truth = fly_mission_inprocess(items, state_source="truth").summary["iae_m_s"]
    print(f"mission {mission}: IAE on truth {truth:.4f} m*s")
    keys = ("est_horiz_rms_m", "est_horiz_max_m", "est_vert_rms_m", "est_vert_max_m", "est_vel_rms_mps",
            "est_vel_max_mps", "est_roll_pitch_rms_deg", "est_roll_pitch_max_deg", "est_yaw_rms_deg",
            "est_yaw_max_deg")
    for seed in seeds:
        s = fly_mission_inprocess(items, seed=seed, state_source="estimate", nav=sensors).summary
        figures = "  ".join(f"{k[4:]} {s[k]:.4g}" for k in keys)
        print(f"  seed {seed}: IAE on estimate {s['iae_m_s']:.4g} m*s (x{s['iae_m_s'] / truth:.3f})  est "
              f"{s['est_iae_m_s']:.3g}, flown {s['flown_iae_m_s']:.4g} m*s  max tilt {s['max_tilt_deg']:.1f} deg  "
              f"{figures}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--refs", default="h3,h5,mission")
    ap.add_argument("--repeats", type=int, default=5, help="replays timed for the cost (the minimum counts)")
    ap.add_argument("--cost-only", action="store_true", help="only the estimator's cost per step")
    ap.add_argument("--baseline", metavar="TREE", default=None,
                    help="only the cost, interleaved with another source tree's estimator (e.g. "
                         "`git archive 01413f5 | tar -x -C TREE`): before/after ratio")
    ap.add_argument("--ideal", action="store_true",
                    help="error-free sensors, flat ground (the estimator still in the loop)")
    args = ap.parse_args()
    sensors = (NavSensorConfig(ImuParams.ideal(), RangefinderParams(noise_m=0.0), IDEAL_VIO,
                               TerrainParams(ripple_amplitude_m=0.0)) if args.ideal else NavSensorConfig())
    codecs = {"state_codec": wire_state_codec, "command_codec": wire_command_codec, "keep_records": False}
    for name in ([] if args.cost_only or args.baseline else args.refs.split(",")):
        if name == "mission":
            _mission(sensors, [int(v) for v in args.seeds.split(",")])
            continue
        ref = REFS[name]()
        truth = run_cosim(CosimConfig(**codecs), ref)
        print(f"{name}: IAE on truth {truth.iae_m_s:.4f} m*s")
        for seed in (int(s) for s in args.seeds.split(",")):
            est = run_cosim(CosimConfig(nav_sensors=sensors, seed=seed, **codecs), ref)
            ratio = est.iae_m_s / truth.iae_m_s
            ok = math.isfinite(est.iae_m_s) and ratio < 10.0
            e = errors(est) if ok else {}
            figures = "  ".join(f"{k} {v:.4g}" for k, v in e.items()) if ok else "diverged (vehicle lost)"
            est_iae, flown_iae = est.iae_parts(0.004)
            parts = f"est {est_iae:.3g}, flown {flown_iae:.4g} m*s  " if ok else ""
            print(f"  seed {seed}: IAE on estimate {est.iae_m_s:.4g} m*s (x{ratio:.3f})  {parts}{figures}", flush=True)
    if args.baseline:
        ref, stream, states = _stream(sensors, 0)
        make = _baseline(args.baseline)
        ours = base = ours_app = base_app = ctrl = math.inf
        for _ in range(args.repeats):   # interleaved, the minimum of each
            base = min(base, _replay(stream, make))
            ours = min(ours, _replay(stream))
            base_app = min(base_app, _replay(stream, make, app=True))
            ours_app = min(ours_app, _replay(stream, app=True))
            ctrl = min(ctrl, _controller_s(ref, states))
        n = len(stream)
        print(f"baseline {args.baseline}: {base / n * 1e6:.1f} us CPU per control step; this tree "
              f"{ours / n * 1e6:.1f} us; baseline / this {base / ours:.2f}; controller {ctrl / n * 1e6:.1f} us: "
              f"estimator / controller {base / ctrl:.2f} (baseline), {ours / ctrl:.2f} (this) "
              f"(min of {args.repeats} interleaved replays)")
        print(f"  with the app's per-step queries: baseline {base_app / n * 1e6:.1f} us, "
              f"this {ours_app / n * 1e6:.1f} us; "
              f"baseline / this {base_app / ours_app:.2f}; estimator / controller {base_app / ctrl:.2f} (baseline), "
              f"{ours_app / ctrl:.2f} (this)")
        (eb, sb), (eo, so) = open_loop(stream, states, make), open_loop(stream, states)
        same = sum(a == b for a, b in zip(sb, so, strict=True))
        print(f"  open loop on the truth-fed H.3 stream: baseline {_open_loop_line(eb)}; this {_open_loop_line(eo)}; "
              f"estimates equal at {same} of {n} steps")
        return
    est_us, app_us, ctrl_us, n, split = cost_per_step(sensors, 0, args.repeats)
    print(f"estimator cost: {est_us:.1f} us CPU per control step (IMU propagation + laser/VIO updates, {n} "
          f"steps, min of {args.repeats} replays); controller update {ctrl_us:.1f} us; ratio {est_us / ctrl_us:.2f}; "
          f"with the app's per-step queries (preflight status, failsafe inputs) {app_us:.1f} us, "
          f"ratio {app_us / ctrl_us:.2f}")
    props = split.pop("covariance propagations")
    print("  per step by message (us): " + ", ".join(f"{k} {v:.1f}" for k, v in split.items())
          + f"; covariance propagations per step {props:.2f}")
    _ref, stream, states = _stream(sensors, 0)
    print(f"  open loop on the truth-fed H.3 stream: {_open_loop_line(open_loop(stream, states)[0])}")


if __name__ == "__main__":
    main()
