"""`marscoax-sitl`: simulate the Mars coaxial airframe (A1) and speak MAVLink HIL over UDP."""

from __future__ import annotations

import argparse
import sys

from marscoax_base.wire import hostport_arg as _hostport
from sitl.sim_config import SimConfig


def _triple(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}") from exc
    return (x, y, z)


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
    p.add_argument("--speed", type=float, default=1.0, help="real-time mode: sim seconds per wall second")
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
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    cfg = SimConfig(instance=args.instance, plant_rate_hz=args.plant_rate_hz, hil_rate_hz=args.hil_rate_hz,
                    sensor_rate_hz=args.sensor_rate_hz, gps_rate_hz=args.gps_rate_hz, lockstep=args.lockstep,
                    speed=args.speed, duration_s=args.duration_s, initial_pos_enu_m=args.initial_pos,
                    gust=args.gust, seed=args.seed, sensor_noise=args.sensor_noise,
                    autopilot_timeout_s=args.autopilot_timeout_s, hold_last_command_s=args.hold_last_command_s,
                    bind_port=args.hil_port,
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
