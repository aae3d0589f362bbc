"""``marscoax demo``: the whole stack end to end with no configuration.

Starts the autopilot (embedded Zenoh peer), the MCAP logger and the simulator as real
processes, waits until the logger is subscribed, uploads
``missions/takeoff_spiral_cruise_land.plan`` over MAVLink, arms, starts it, follows it with a
progress bar (lockstep by default; ``--realtime`` flies at wall-clock speed so a ground station
can watch), waits for landing and disarm, stops every process it started (also on Ctrl-C or a
failure), reads the flight log back and prints the summary (design §7; ``--json``: one object).
``--paper h3|h5`` flies the paper's exact reference instead of a mission (no upload).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from gcs_tools.client.connection import GcsError
from gcs_tools.commands.stack import Stack, StackError

DEMO_MISSION = "takeoff_spiral_cruise_land.plan"


def find_missions_dir() -> Path:
    """missions/ of the checkout: $MARSCOAX_MISSIONS, ./missions, or beside the package."""
    candidates = [os.environ.get("MARSCOAX_MISSIONS"), "missions",
                  str(Path(__file__).resolve().parents[2] / "missions")]
    for c in candidates:
        if c and (Path(c) / DEMO_MISSION).is_file():
            return Path(c)
    raise GcsError("cannot find missions/ (run from the repository, or set MARSCOAX_MISSIONS)")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--realtime", action="store_true", help="fly at wall-clock speed (lockstep otherwise)")
    parser.add_argument("--speed", type=float, default=1.0, help="with --realtime: sim seconds per wall second")
    parser.add_argument("--paper", choices=("h3", "h5"), default=None,
                        help="fly the paper's reference (H.3 / H.5) instead of the mission")
    parser.add_argument("--mission", type=Path, default=None, help="mission file (default: the demo mission)")
    parser.add_argument("--instance", type=int, default=0, help="vehicle instance N (ports 4560+N, 14540+N, ...)")
    parser.add_argument("--preset", default="paper", help="controller preset (paper, paper_h1, tuned)")
    parser.add_argument("--logs", type=Path, default=Path("logs"), help="directory for flight logs")
    parser.add_argument("--timeout", type=float, default=600.0, help="give up after this many wall seconds")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--state-source", choices=("truth", "estimate"), default=None,
                        help="the autopilot's state: the EKF estimate or the sim's truth (default; "
                             "with --paper it equals `reproduce`)")


def _wait_logger(instance: int, timeout_s: float) -> None:
    """Block until the autopilot reports its logger subscribed (its ``status`` queryable).

    Asked of the autopilot because in peer mode only the autopilot's session links to the
    logger's; the autopilot follows the logger's liveliness token.
    """
    import zenoh

    from autopilot.io.zenoh_config import config_dict, instance_endpoint, to_zenoh_config

    key = f"marscoax/{instance + 1}/status"
    conf = to_zenoh_config(config_dict("peer", listen=(), connect=[instance_endpoint(instance)]))
    deadline = time.monotonic() + timeout_s
    with zenoh.open(conf) as session:
        while time.monotonic() < deadline:
            for reply in session.get(key, timeout=0.5):
                if reply.ok is not None and json.loads(reply.ok.payload.to_bytes()).get("logger"):
                    return
            time.sleep(0.1)
    raise StackError(f"the autopilot did not see its logger within {timeout_s:g}s (asked {key})")


def _progress_paper(stack: Stack, ap: Any, duration_s: float, timeout_s: float, show: bool) -> None:
    """Wait for a --paper autopilot to finish; the progress comes from its sim-time log lines."""
    deadline = time.monotonic() + timeout_s
    while ap.proc.poll() is None:
        if time.monotonic() > deadline:
            raise StackError(f"paper flight did not finish within {timeout_s:g}s")
        stack.check_alive(allow_exited=("autopilot",))
        time.sleep(0.1)
    if ap.proc.returncode != 0:
        raise StackError(f"autopilot exited with {ap.proc.returncode}:\n{ap.tail()}")


def _sigterm_as_interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt  # the same clean-up path as Ctrl-C: every child is stopped


def run(args: argparse.Namespace) -> int:
    import signal

    from gcs_tools.flightlog.log_tools import summarize

    signal.signal(signal.SIGTERM, _sigterm_as_interrupt)

    started = time.monotonic()
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    inst = args.instance
    args.logs.mkdir(parents=True, exist_ok=True)
    run_dir = args.logs / f"run-{stamp}-i{inst}"
    summary_path = run_dir / "autopilot-summary.json"
    planned = None
    items: list[Any] = []
    try:
        if args.paper is None:
            from gcs_tools.client.plan_files import load_mission_file
            from gcs_tools.commands.fly import planned_touchdown_enu

            mission = args.mission or (find_missions_dir() / DEMO_MISSION)
            home, items = load_mission_file(mission)
            planned = planned_touchdown_enu(items, home)
        with Stack(inst, run_dir) as stack:
            ap_args = ["--instance", str(inst), "--preset", args.preset, "--summary", str(summary_path)]
            if args.paper:
                ap_args += ["--paper", args.paper, "--exit-when-done"]
            if args.state_source:
                ap_args += ["--state-source", args.state_source]
            ap = stack.start("autopilot", "autopilot", ap_args)
            stack.wait_for_line(ap, "ground link on", 20.0)
            lg = stack.start("logger", "gcs_tools.flightlog.logger", ["--instance", str(inst), "--out", str(args.logs),
                                                            "--republish", "gcs"])
            log_line = stack.wait_for_line(lg, "->", 20.0)
            log_path = log_line.split("->", 1)[1].strip()
            _wait_logger(inst, 20.0)
            sim_args = ["--instance", str(inst), "--gust", "paper"]
            if args.realtime:
                sim_args += ["--realtime", "--speed", str(args.speed)]
            if args.paper:
                sim_args += ["--initial-pos", "3,0,1"]
            stack.start("sitl", "sitl", sim_args)
            if args.paper:
                _progress_paper(stack, ap, 50.0, args.timeout, not args.no_progress)
                fly_ok, reason = True, "paper reference flown"
            else:
                from gcs_tools.client.connection import connect, instance_url
                from gcs_tools.commands.fly import fly_mission

                conn = connect(instance_url(inst), 20.0)
                try:
                    res = fly_mission(conn, items, progress=not args.no_progress and not args.json,
                                      timeout_s=args.timeout)
                finally:
                    conn.close()
                fly_ok, reason = res.landed, res.reason
                stack.check_alive()
            stack.stop()
        ap_summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        log_summary = summarize(log_path)
    except KeyboardInterrupt:
        print("marscoax demo: interrupted; every process stopped", file=sys.stderr)
        return 130
    except (GcsError, StackError, OSError) as exc:
        print(f"marscoax demo: {exc}", file=sys.stderr)
        print(f"marscoax demo: process logs are in {run_dir}", file=sys.stderr)
        return 1
    final = ap_summary.get("final_pos_enu_m")
    touchdown_err = None
    if planned is not None and final:
        touchdown_err = math.hypot(final[0] - planned[0], final[1] - planned[1])
    summary = {
        "landed": bool(fly_ok and (args.paper is not None or not ap_summary.get("armed", True))),
        "reason": reason,
        "mode": "paper-" + args.paper if args.paper else "mission",
        "iae_m_s": ap_summary.get("iae_m_s"),
        "iae_x_m_s": ap_summary.get("iae_x_m_s"), "iae_y_m_s": ap_summary.get("iae_y_m_s"),
        "iae_z_m_s": ap_summary.get("iae_z_m_s"),
        "log_iae_m_s": log_summary.get("iae_m_s"),
        "max_tilt_deg": ap_summary.get("max_tilt_deg"),
        "state_source": ap_summary.get("state_source"),
        "est_pos_rms_m": ap_summary.get("est_pos_rms_m"), "est_att_rms_deg": ap_summary.get("est_att_rms_deg"),
        "sim_s": ap_summary.get("sim_s"), "flight_s": ap_summary.get("flight_steps", 0) / 250.0,
        "wall_s": time.monotonic() - started, "loop_wall_s": ap_summary.get("wall_s"),
        "rtf": ap_summary.get("rtf"),
        "touchdown_error_m": touchdown_err,
        "final_pos_enu_m": final,
        "log": log_path, "log_messages": log_summary.get("messages"),
        "process_logs": str(run_dir),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        _print_table(summary)
    return 0 if summary["landed"] else 1


def _fmt(v: Any, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def _print_table(s: dict[str, Any]) -> None:
    print("marscoax demo summary")
    print(f"  result          {'landed' if s['landed'] else 'NOT landed'} ({s['reason']})")
    print(f"  IAE             {_fmt(s['iae_m_s'], '.4f')} m*s  (x {_fmt(s['iae_x_m_s'], '.3f')}, "
          f"y {_fmt(s['iae_y_m_s'], '.3f')}, z {_fmt(s['iae_z_m_s'], '.3f')}); from the log "
          f"{_fmt(s['log_iae_m_s'], '.4f')}")
    print(f"  max tilt        {_fmt(s['max_tilt_deg'], '.1f')} deg")
    print(f"  state source    {s['state_source']}; estimate vs truth RMS: position "
          f"{_fmt(s['est_pos_rms_m'], '.3f')} m, attitude {_fmt(s['est_att_rms_deg'], '.2f')} deg")
    if s["touchdown_error_m"] is not None:
        print(f"  touchdown       {s['touchdown_error_m']:.3f} m from the planned point")
    print(f"  sim time        {_fmt(s['sim_s'], '.1f')} s   wall {s['wall_s']:.1f} s   "
          f"real-time factor {_fmt(s['rtf'], '.1f')}x (control loop)")
    print(f"  flight log      {s['log']}  ({_fmt(s['log_messages'], 'd')} messages)")
    print(f"  process logs    {s['process_logs']}")
