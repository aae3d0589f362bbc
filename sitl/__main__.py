"""`marscoax-sitl`: simulate the Mars coaxial airframe (A1) and speak MAVLink HIL over UDP."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

from marscoax_base.wire import hostport_arg as _hostport
from sitl.imu import ImuParams
from sitl.nav_sensors import NavSensorConfig
from sitl.rangefinder import RangefinderParams
from sitl.sim_config import SimConfig
from sitl.terrain import TerrainParams
from sitl.vio import VioParams


def _triple(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}") from exc
    return (x, y, z)


def _window(text: str) -> tuple[float, float]:
    try:
        t0, dur = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected START_S,DURATION_S, got {text!r}") from exc
    return (t0, dur)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="marscoax-sitl",
        description="Simulate the Mars coaxial UAV (A1, RK4) and serve MAVLink HIL on UDP 127.0.0.1:4560+N.")
    p.add_argument("--instance", "-i", type=int, default=0, help="vehicle instance N (HIL port 4560+N, sysid N+1)")
    p.add_argument("--hil-port", type=int, default=None, help="bind this UDP port instead of 4560+N")
    p.add_argument("--autopilot", type=_hostport, default=None, metavar="HOST:PORT",
                   help="the autopilot's HIL address, the only one the sim accepts (default 127.0.0.1:4660+N)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                      help="step only when the autopilot answered the current frame (default)")
    mode.add_argument("--realtime", dest="lockstep", action="store_false", help="pace to the wall clock")
    p.add_argument("--no-jit", dest="jit", action="store_false",
                   help="keep the plant step in Python (default: its numba-compiled twin, the same "
                        "numbers to the bit, swapped in once loaded from the disk cache; MARSCOAX_JIT=0 too)")
    p.add_argument("--jit-build", action="store_true",
                   help="lockstep: compile the twin when the cache lacks it (seconds of a core; this flight runs "
                        "slower meanwhile, later ones load it)")
    p.add_argument("--speed", type=float, default=1.0, help="real-time mode: sim seconds per wall second")
    p.add_argument("--max-speed", type=float, default=None, metavar="X",
                   help="lockstep: at most X sim seconds per wall second (default: as fast as the pair goes; "
                        "the flight's numbers are the same at any pace)")
    p.add_argument("--plant-rate-hz", type=int, default=1000, help="RK4 integration rate")
    p.add_argument("--hil-rate-hz", type=int, default=250, help="state/actuator exchange rate (control rate)")
    p.add_argument("--sensor-rate-hz", type=int, default=50, help="HIL_SENSOR / HIL_STATE_QUATERNION rate")
    p.add_argument("--gps-rate-hz", type=int, default=10, help="HIL_GPS rate")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this much sim time")
    p.add_argument("--initial-pos", type=_triple, default=(0.0, 0.0, 0.0), metavar="X,Y,Z",
                   help="initial position ENU m (z > 0 starts in hover at rest)")
    p.add_argument("--gust", choices=("none", "paper", "stochastic"), default="paper",
                   help="gust model: paper's sinusoids (H.3), seeded stochastic, or none")
    p.add_argument("--seed", type=int, default=0, help="seed for stochastic gusts and sensor noise")
    p.add_argument("--sensor-noise", action="store_true", help="add seeded noise to HIL_SENSOR/HIL_GPS")
    p.add_argument("--autopilot-timeout-s", type=float, default=2.0, help="report a silent autopilot after this")
    p.add_argument("--hold-last-command-s", type=float, default=0.5,
                   help="real-time mode: hold the last command this long (sim s), then cut thrust")
    nav = p.add_argument_group("navigation sensors (sitl.nav_sensors; seeded by --seed)")
    nav.add_argument("--ideal-nav-sensors", action="store_true",
                     help="IMU, laser and VIO without errors (diagnostics; faults below still apply)")
    nav.add_argument("--ripple-amplitude-m", type=float, default=0.02, help="sand ripple amplitude (0: flat)")
    nav.add_argument("--ripple-wavelength-m", type=float, default=1.5, help="sand ripple wavelength")
    nav.add_argument("--range-dropout-prob", type=float, default=0.0, help="laser: lost samples, probability")
    nav.add_argument("--range-outage", type=_window, action="append", default=[], metavar="START_S,DUR_S",
                     help="laser: no message in this window (repeatable)")
    nav.add_argument("--vio-latency-s", type=float, default=0.040, help="camera frame latency")
    nav.add_argument("--vio-drop-prob", type=float, default=0.0, help="camera: lost frames, probability")
    nav.add_argument("--vio-timestamp-fault", type=float, default=None, metavar="T_S",
                     help="flight 6: at T_S one frame is lost and every later stamp is one frame off")
    nav.add_argument("--vio-desync", type=float, default=None, metavar="T_S",
                     help="flight 53: from T_S the camera's stamps are 0.5 s off the IMU clock")
    nav.add_argument("--vio-featureless", type=_window, action="append", default=[], metavar="START_S,DUR_S",
                     help="featureless terrain: no visual fix in this window (repeatable)")
    return p


IDEAL_VIO = VioParams(pixel_noise_px=0.0, pos_noise_floor_m=0.0, vel_noise_floor_mps=0.0, heading_noise_rad=0.0,
                      pos_drift_m_sqrts=0.0, heading_drift_rad_sqrts=0.0, rebase_jump_per_m=0.0)


def nav_config(args: argparse.Namespace) -> NavSensorConfig:
    imu = ImuParams.ideal() if args.ideal_nav_sensors else ImuParams()
    rf = RangefinderParams(dropout_prob=args.range_dropout_prob, outages_s=tuple(args.range_outage),
                           **({"noise_m": 0.0} if args.ideal_nav_sensors else {}))
    vio = VioParams(latency_s=args.vio_latency_s, drop_prob=args.vio_drop_prob,
                    timestamp_fault_s=args.vio_timestamp_fault, desync_s_at=args.vio_desync,
                    featureless_s=tuple(args.vio_featureless))
    if args.ideal_nav_sensors:
        vio = replace(IDEAL_VIO, latency_s=vio.latency_s, drop_prob=vio.drop_prob,
                      timestamp_fault_s=vio.timestamp_fault_s, desync_s_at=vio.desync_s_at,
                      featureless_s=vio.featureless_s)
    terrain = TerrainParams(ripple_amplitude_m=args.ripple_amplitude_m, ripple_wavelength_m=args.ripple_wavelength_m)
    return NavSensorConfig(imu, rf, vio, terrain)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    cfg = SimConfig(instance=args.instance, plant_rate_hz=args.plant_rate_hz, hil_rate_hz=args.hil_rate_hz,
                    sensor_rate_hz=args.sensor_rate_hz, gps_rate_hz=args.gps_rate_hz, lockstep=args.lockstep,
                    jit=args.jit, jit_build=args.jit_build, speed=args.speed, max_speed=args.max_speed,
                    duration_s=args.duration_s, initial_pos_enu_m=args.initial_pos,
                    gust=args.gust, seed=args.seed, sensor_noise=args.sensor_noise,
                    autopilot_timeout_s=args.autopilot_timeout_s, hold_last_command_s=args.hold_last_command_s,
                    bind_port=args.hil_port, nav=nav_config(args),
                    **({"autopilot_host": args.autopilot[0], "autopilot_port": args.autopilot[1]}
                       if args.autopilot else {}))
    try:
        cfg.validate()
    except ValueError as exc:
        print(f"marscoax-sitl: error: {exc}", file=sys.stderr)
        return 2
    from sitl.sim_process import SimProcess

    sim = SimProcess(cfg)
    sim.install_signal_handlers()
    return sim.run()


if __name__ == "__main__":
    sys.exit(main())
