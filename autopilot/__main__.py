"""`marscoax-autopilot`: the FESO + flatness controller, navigator and MAVLink services."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from autopilot.ap_config import AutopilotConfig, StateSourceConfig
from marscoax_base.wire import hostport_arg as _hostport


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="marscoax-autopilot",
        description="Run the FESO + differential-flatness autopilot for instance N (HIL 4560+N, ground 18570+N).")
    p.add_argument("--instance", "-i", type=int, default=0, help="vehicle instance N (sysid N+1)")
    p.add_argument("--preset", default=None,
                   help="controller preset: paper, paper_h1, tuned, mission (default: paper with --paper, "
                        "else mission = tuned + flight envelope, docs/envelope.md)")
    p.add_argument("--paper", choices=("h3", "h5"), default=None,
                   help="fly the paper's reference (H.3 or H.5) armed from t = 0 instead of missions")
    p.add_argument("--exit-when-done", action="store_true", help="with --paper: exit after the reference ends")
    p.add_argument("--paper-duration-s", type=float, default=None, metavar="S",
                   help="with --paper: end (and stop scoring) the reference after S s instead of its 50 s, "
                        "as a campaign row's duration_s does in the co-simulation")
    p.add_argument("--sim", type=_hostport, default=None, metavar="HOST:PORT",
                   help="simulator HIL address (default 127.0.0.1:4560+N)")
    p.add_argument("--hil-bind", type=_hostport, default=None, metavar="HOST:PORT",
                   help="bind the HIL socket here (default 127.0.0.1:4660+N, where the sim expects us)")
    p.add_argument("--ground-bind", type=_hostport, default=None, metavar="HOST:PORT",
                   help="ground link bind address (default 127.0.0.1:18570+N)")
    p.add_argument("--gcs", type=_hostport, action="append", default=None, metavar="HOST:PORT",
                   help="ground station target(s) (default 127.0.0.1:14550 and 127.0.0.1:14540+N)")
    p.add_argument("--hil-timeout-s", type=float, default=1.0,
                   help="simulator silence before failsafe (wall s; start value of FS_HIL_TIMEOUT)")
    p.add_argument("--state-noise", type=float, nargs=4, default=None,
                   metavar=("POS_M", "VEL_MPS", "ATT_RAD", "RATE_RADPS"),
                   help="seeded white noise on the truth state source")
    p.add_argument("--state-latency-steps", type=int, default=0, help="delay the state by N control steps")
    p.add_argument("--state-source", choices=("truth", "estimate"), default=None,
                   help="the controller's state: 'estimate' (the EKF on IMU, laser rangefinder and visual "
                        "odometry; the default for missions) or 'truth' (the simulator's full state, the "
                        "paper's assumption; the default with --paper)")
    p.add_argument("--nav-monitor", action="store_true",
                   help="with --state-source truth: run the estimator anyway and report how far it is from "
                        "the truth (est_* figures, /estimator in the log); off by default, it costs "
                        "about the controller's CPU per step again (benchmarks/navigation.py)")
    p.add_argument("--seed", type=int, default=0, help="seed for state-source noise")
    p.add_argument("--no-zenoh", action="store_true", help="do not open a Zenoh session")
    p.add_argument("--summary", type=Path, default=None, help="write the flight summary JSON here on exit")
    p.add_argument("--signing-key", type=Path, default=None,
                   help="MAVLink 2 signing key file (32 bytes, 64 hex digits, or a passphrase as MAVProxy uses)")
    p.add_argument("--allow-unsigned", type=_hostport, action="append", default=None, metavar="HOST:PORT",
                   help="with --signing-key: accept unsigned messages from this ground peer (e.g. a local MAVSDK)")
    p.add_argument("--log-pacing", choices=("auto", "off"), default="auto",
                   help="auto: when the sim runs lockstep, wait for the logger's acks so its log is "
                        "complete; off: never wait (a slow logger loses batches, counted)")
    p.add_argument("--wait-logger-s", type=float, default=0.0, metavar="S",
                   help="before answering the simulator, wait up to S wall seconds for a marscoax-logger "
                        "to link, so the log starts at t = 0 (0: do not wait)")
    p.add_argument("--no-jit", dest="jit", action="store_false",
                   help="keep the controller step in Python (default: its numba-compiled twin, "
                        "the same numbers to the bit, swapped in once loaded from the disk cache; "
                        "MARSCOAX_JIT=0 too)")
    p.add_argument("--jit-build", action="store_true",
                   help="lockstep: compile the controller's twin when the cache lacks it (seconds of a core; "
                        "this flight runs slower meanwhile, later ones load it)")
    from autopilot.io.zenoh_config import add_zenoh_args

    add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.paper_duration_s is not None and (args.paper is None or not 0 < args.paper_duration_s < 1e6):
        parser.error("--paper-duration-s needs --paper and a positive number of seconds")
    noise = args.state_noise or (0.0, 0.0, 0.0, 0.0)
    src = StateSourceConfig(kind=args.state_source, pos_noise_m=noise[0], vel_noise_mps=noise[1],
                            att_noise_rad=noise[2],
                            rate_noise_radps=noise[3], latency_steps=args.state_latency_steps, seed=args.seed)
    sim_host, sim_port = args.sim if args.sim else ("127.0.0.1", None)
    preset = args.preset or ("paper" if args.paper else "mission")
    cfg = AutopilotConfig(instance=args.instance, preset=preset, paper=args.paper,
                          sim_host=sim_host, sim_port=sim_port, hil_bind=args.hil_bind,
                          ground_bind=args.ground_bind, gcs_targets=tuple(args.gcs) if args.gcs else None,
                          hil_timeout_s=args.hil_timeout_s, state_source=src, zenoh=not args.no_zenoh,
                          zenoh_args=args, summary_path=args.summary, exit_when_done=args.exit_when_done,
                          paper_duration_s=args.paper_duration_s,
                          signing_key=args.signing_key, allow_unsigned=tuple(args.allow_unsigned or ()),
                          log_pacing=args.log_pacing == "auto", wait_logger_s=args.wait_logger_s,
                          nav_monitor=args.nav_monitor, jit=args.jit,
                          jit_build=args.jit_build)
    from autopilot.app import Autopilot
    from autopilot.io.links import LinkError

    try:
        ap = Autopilot(cfg)
    except (LinkError, ValueError, OSError) as exc:
        print(f"marscoax-autopilot: error: {exc}", file=sys.stderr)
        return 1
    ap.install_signal_handlers()
    return ap.run()


if __name__ == "__main__":
    sys.exit(main())
