"""``marscoax demo``: the whole stack end to end with no configuration.

Starts the autopilot (embedded Zenoh peer), the MCAP logger and the simulator as real
processes, waits until the logger is subscribed, uploads the bundled
``takeoff_spiral_cruise_land.plan`` (gcs_tools.commands.missions) over MAVLink, arms, starts it,
follows it with a progress bar (lockstep by default, as fast as the machine allows or at most ``--speed X``
times real time, the same flight either way; ``--realtime`` flies at wall-clock speed so a ground station
can watch), waits for landing and disarm, stops every process it started (also on Ctrl-C or a
failure), reads the flight log back and prints the summary (design §7; ``--json``: one object).
``--paper h3|h5`` flies the paper's exact reference instead of a mission (no upload).
``--inprocess`` flies the mission in this process (gcs_tools.research.mission_cosim): no
processes, no log, the same IAE as the lockstep flight to the last bit.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from gcs_tools.client.connection import GcsError
from gcs_tools.commands.stack import Stack, StackError
from gcs_tools.flightlog.live import DEFAULT_HOST, DEFAULT_PORT
from marscoax_base.wire import MAX_INSTANCE, shared_api_port_warning

DEMO_MISSION = "takeoff_spiral_cruise_land.plan"
PAPER_DURATION_S = 50.0  # H.3 and H.5 references (autopilot.guidance.reference)
LOGGER_NICE_LOCKSTEP = 19  # the logger's niceness in lockstep flights (see where it starts)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--realtime", action="store_true", help="fly at wall-clock speed (lockstep otherwise)")
    parser.add_argument("--speed", type=float, default=None,
                        help="with --realtime: sim seconds per wall second (1 when not given); in lockstep: "
                             "at most that many (the same flight to the bit, at a pace a ground station or "
                             "Foxglove can follow; as fast as the machine allows when not given)")
    parser.add_argument("--paper", choices=("h3", "h5"), default=None,
                        help="fly the paper's reference (H.3 / H.5) instead of the mission")
    parser.add_argument("--mission", default=None,
                        help=f"mission file or bundled mission name (default {DEMO_MISSION})")
    parser.add_argument("--instance", type=int, default=0,
                        help=f"vehicle instance N in 0..{MAX_INSTANCE} (sysid N+1; ports 4560+N, 14540+N, ...)")
    parser.add_argument("--preset", default=None,
                        help="controller preset (paper, paper_h1, tuned, mission; default: mission, "
                             "with --paper: paper)")
    parser.add_argument("--logs", type=Path, default=Path("logs"), help="directory for flight logs")
    parser.add_argument("--timeout", type=float, default=600.0, help="give up after this many wall seconds")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--foxglove", metavar="[HOST:]PORT", nargs="?", const=f"{DEFAULT_HOST}:{DEFAULT_PORT}",
                        default=None,
                        help="watch the flight live in Foxglove: the logger serves it over WebSocket "
                             f"(default {DEFAULT_HOST}:{DEFAULT_PORT}; open ws://HOST:PORT in Foxglove)")
    parser.add_argument("--state-source", choices=("truth", "estimate"), default=None,
                        help="the autopilot's state: the EKF estimate (the default for missions) or the "
                             "sim's truth (the default with --paper, which then equals `reproduce`)")
    parser.add_argument("--jit-build", action="store_true",
                        help="compile the processes' hot path (plant period, controller step) when the disk cache "
                             "lacks it: seconds of a core once, this flight slower meanwhile, later lockstep "
                             "flights load it (the same numbers either way; design §4.1)")
    parser.add_argument("--inprocess", action="store_true",
                        help="fly the mission in one process (the same sim and autopilot code, no UDP, "
                             "no logger): the same IAE as the lockstep two-process flight, bit for bit")


def check_args(args: argparse.Namespace) -> str | None:
    """What is wrong with the demo's arguments (None when nothing), checked before anything starts."""
    from autopilot.control.controller import PRESETS

    if not 0 <= args.instance <= MAX_INSTANCE:
        return f"--instance {args.instance}: must be in 0..{MAX_INSTANCE}"
    if args.preset is not None and args.preset not in PRESETS:
        return f"--preset {args.preset!r}: must be one of {', '.join(PRESETS)}"
    if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
        return f"--speed {args.speed:g}: must be a positive number"
    if args.paper and args.mission:
        return "--paper flies the paper's reference, not a mission: give one of --paper, --mission"
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        return f"--timeout {args.timeout:g}: must be a positive number of seconds"
    if getattr(args, "foxglove", None) is not None:
        from gcs_tools.flightlog.live import parse_endpoint

        try:
            parse_endpoint(args.foxglove)
        except ValueError as exc:
            return str(exc)
    if getattr(args, "inprocess", False) and getattr(args, "foxglove", None) is not None:
        return "--foxglove needs the logger: not with --inprocess"
    if getattr(args, "inprocess", False) and args.speed is not None:
        return "--speed paces the processes: not with --inprocess (it flies as fast as one core allows)"
    return busy_ports(args.instance)


def busy_ports(instance: int) -> str | None:
    """Which of instance ``instance``'s ports another process holds (None when all are free)."""
    from marscoax_base import wire

    # instance 10's API port is the shared GCS port: a ground station listening there is expected
    api = [] if wire.shared_api_port_warning(instance) is not None else [
        (socket.SOCK_DGRAM, wire.api_port(instance), "API")]
    checks = [(socket.SOCK_DGRAM, wire.hil_port(instance), "HIL"),
              (socket.SOCK_DGRAM, wire.ground_port(instance), "ground link"),
              *api,
              (socket.SOCK_STREAM, wire.zenoh_port(instance), "Zenoh")]
    for kind, port, what in checks:
        s = socket.socket(socket.AF_INET, kind)
        if kind == socket.SOCK_STREAM:
            # as Zenoh's listener binds (SO_REUSEADDR): the last flight's connections in TIME_WAIT do
            # not make the port busy, only a listening stack does (a second demo at once failed)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return (f"instance {instance} (sysid {instance + 1}) is busy: its {what} port "
                    f"{'UDP' if kind == socket.SOCK_DGRAM else 'TCP'} {port} is in use (another stack?); "
                    f"pick another --instance")
        finally:
            s.close()
    return None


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


def _progress_paper(stack: Stack, ap: Any, inst: int, timeout_s: float, show: bool) -> None:
    """Wait for a --paper autopilot to finish, showing sim time of the reference from its telemetry."""
    from gcs_tools.client.connection import connect, instance_url
    from gcs_tools.client.progress import Progress, eta_text

    deadline = time.monotonic() + timeout_s
    bar = Progress(sys.stderr, show)
    conn = None
    try:
        if show:
            try:
                conn = connect(instance_url(inst), 20.0)
            except GcsError:
                conn = None  # progress is a courtesy; the flight goes on without it
        while ap.proc.poll() is None:
            if time.monotonic() > deadline:
                raise StackError(f"paper flight did not finish within {timeout_s:g}s")
            stack.check_alive(allow_exited=("autopilot",))
            msg = conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.2) if conn is not None else None
            if msg is None:
                if conn is None:
                    time.sleep(0.1)
                continue
            t_s = msg.time_boot_ms / 1000.0
            bar.show(t_s / PAPER_DURATION_S, f"reference t {t_s:5.1f} / {PAPER_DURATION_S:.0f} s, "
                     f"{eta_text(t_s, PAPER_DURATION_S)}", key=int(t_s // 5))
    finally:
        bar.close()
        if conn is not None:
            conn.close()
    if ap.proc.returncode != 0:
        raise StackError(f"autopilot exited with {ap.proc.returncode}:\n{ap.tail()}")


def _sigterm_as_interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt  # the same clean-up path as Ctrl-C: every child is stopped


def _mark_failed(log_path: str | None) -> str | None:
    """Rename a failed demo's flight log to ``*.FAILED.mcap`` so it cannot pass for a flight."""
    if not log_path or not Path(log_path).is_file():
        return log_path
    target = Path(log_path).with_suffix(".FAILED.mcap")
    try:
        Path(log_path).rename(target)
    except OSError:
        return log_path
    return str(target)


def run(args: argparse.Namespace) -> int:
    import signal

    from gcs_tools.commands.fly import FlyResult, print_summary, result_summary
    from gcs_tools.flightlog.log_tools import summarize

    problem = check_args(args)
    if problem is not None:
        print(f"marscoax demo: error: {problem}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    if args.inprocess:
        return _run_inprocess(args)

    started = time.monotonic()
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    inst = args.instance
    shared = shared_api_port_warning(inst)
    if shared is not None:
        print(f"marscoax demo: warning: {shared}", file=sys.stderr)
    run_dir = args.logs / f"run-{stamp}-i{inst}"
    summary_path = run_dir / "autopilot-summary.json"
    items: list[Any] = []
    home = None
    log_path: str | None = None
    res: FlyResult | None = None
    try:
        if args.paper is None:
            from gcs_tools.client.plan_files import load_mission_file
            from gcs_tools.commands.missions import resolve_mission

            home, items = load_mission_file(resolve_mission(args.mission or DEMO_MISSION))
        args.logs.mkdir(parents=True, exist_ok=True)
        with Stack(inst, run_dir) as stack:
            preset = args.preset or ("paper" if args.paper else "mission")
            ap_args = ["--instance", str(inst), "--preset", preset, "--summary", str(summary_path)]
            if args.paper:
                ap_args += ["--paper", args.paper, "--exit-when-done"]
            if args.state_source:
                ap_args += ["--state-source", args.state_source]
            if args.jit_build:
                ap_args += ["--jit-build"]
            ap = stack.start("autopilot", "autopilot", ap_args)
            stack.wait_for_line(ap, "ground link on", 20.0)
            lg_args = ["--instance", str(inst), "--out", str(args.logs), "--republish", "gcs"]
            if args.foxglove is not None:
                lg_args += ["--foxglove", args.foxglove]
            # In lockstep the logger is waited for (its acks pace the autopilot, so the log is
            # complete) and needs ~a quarter of a core: at the lowest priority it takes the cores
            # the lockstep pair leaves, instead of preempting the one that is due (docs/logging.md
            # §6c). In real time nothing waits for it, so it keeps its priority and its log.
            lg = stack.start("logger", "gcs_tools.flightlog.logger", lg_args,
                             nice=None if args.realtime else LOGGER_NICE_LOCKSTEP)
            if args.foxglove is not None:
                live = stack.wait_for_line(lg, "live in Foxglove at", 20.0)
                if not args.json:
                    print(f"marscoax demo: {live.split('marscoax-logger: ', 1)[-1].strip()}", flush=True)
            log_line = stack.wait_for_line(lg, "->", 20.0)
            log_path = log_line.split("->", 1)[1].strip()
            _wait_logger(inst, 20.0)
            sim_args = ["--instance", str(inst), "--gust", "paper"]
            if args.realtime:
                sim_args += ["--realtime", "--speed", str(args.speed or 1.0)]
            elif args.speed is not None:
                sim_args += ["--max-speed", str(args.speed)]
            if args.paper:
                sim_args += ["--initial-pos", "3,0,1"]
            if args.jit_build:
                sim_args += ["--jit-build"]
            stack.start("sitl", "sitl", sim_args)
            show = not args.no_progress and not args.json
            if args.paper:
                _progress_paper(stack, ap, inst, args.timeout, show)
            else:
                from gcs_tools.client.connection import connect, instance_url
                from gcs_tools.commands.fly import fly_mission

                conn = connect(instance_url(inst), 20.0)
                try:
                    res = fly_mission(conn, items, home=home, progress=show, timeout_s=args.timeout)
                finally:
                    conn.close()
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
        marked = _mark_failed(log_path)
        if marked:
            print(f"marscoax demo: the flight log of this failed run is {marked}", file=sys.stderr)
        return 1
    # landed = what the vehicle says: touched down and disarmed (a --paper flight ends hovering)
    vehicle_landed = ap_summary.get("touchdowns", 0) > 0 and ap_summary.get("armed") is False
    if args.paper:
        done = bool(ap_summary.get("paper_done"))
        summary: dict[str, Any] = {
            "landed": vehicle_landed, "completed": done,
            "reason": ("paper reference flown" if done else "paper reference NOT finished")
            + ("" if vehicle_landed else "; the vehicle is still in the air (the reference ends hovering)"),
        }
    else:
        assert res is not None
        summary = result_summary(res)
        summary["landed"] = bool(res.landed and vehicle_landed)
        summary["completed"] = bool(res.completed and vehicle_landed)
    final = ap_summary.get("final_pos_enu_m")
    summary.update({
        "mode": "paper-" + args.paper if args.paper else "mission",
        "vehicle": f"instance {inst} (sysid {inst + 1})",
        "iae_m_s": ap_summary.get("iae_m_s"),
        "iae_x_m_s": ap_summary.get("iae_x_m_s"), "iae_y_m_s": ap_summary.get("iae_y_m_s"),
        "iae_z_m_s": ap_summary.get("iae_z_m_s"),
        "log_iae_m_s": log_summary.get("iae_m_s"),
        "max_tilt_deg": ap_summary.get("max_tilt_deg"),  # the vehicle's, at the control rate
        "touchdowns": ap_summary.get("touchdowns"),
        "preset": ap_summary.get("preset"), "saturated_steps": ap_summary.get("saturated_steps"),
        "envelope_steps": ap_summary.get("envelope_steps"),
        "ground_contact_steps": ap_summary.get("ground_contact_steps"),
        "state_source": ap_summary.get("state_source"),
        "est_pos_rms_m": ap_summary.get("est_pos_rms_m"), "est_att_rms_deg": ap_summary.get("est_att_rms_deg"),
        # the IAE's two parts when flying on the estimate (README "Navigation"): the estimate's own
        # position error integrated, and the flown state's against the reference
        "est_iae_m_s": ap_summary.get("est_iae_m_s"), "flown_iae_m_s": ap_summary.get("flown_iae_m_s"),
        "sim_s": ap_summary.get("sim_s"), "flight_s": ap_summary.get("flight_steps", 0) / 250.0,
        "wall_s": time.monotonic() - started, "loop_wall_s": ap_summary.get("wall_s"),
        "rtf": ap_summary.get("rtf"),
        # the controller step's compiled twin: 'compiled' (it flew from a step on), 'not built'
        # (none in the cache: --jit-build once), 'off', ... (design §4.1)
        "compiled_controller": (ap_summary.get("control_jit") or {}).get("status"),
        "final_pos_enu_m": final,
        "log": log_path, "log_messages": log_summary.get("messages"),
        "process_logs": str(run_dir),
    })
    if not args.paper and final and home is not None:
        from gcs_tools.client.mission_plan import planned_touchdown_enu

        planned = planned_touchdown_enu(items, home)
        if planned is not None and summary["landed"]:
            summary["touchdown_error_m"] = math.hypot(final[0] - planned[0], final[1] - planned[1])
    if args.json:
        print(json.dumps(summary))
    else:
        print_summary("marscoax demo summary", summary)
    return 0 if summary["completed"] else 1


def _run_inprocess(args: argparse.Namespace) -> int:
    from gcs_tools.client.mission_plan import planned_touchdown_enu
    from gcs_tools.client.plan_files import load_mission_file
    from gcs_tools.commands.missions import resolve_mission
    from gcs_tools.research.mission_cosim import fly_mission_inprocess

    if args.paper or args.realtime:
        print("marscoax demo: --inprocess flies missions in lockstep (for --paper use marscoax reproduce)",
              file=sys.stderr)
        return 2
    started = time.monotonic()
    try:
        home, items = load_mission_file(resolve_mission(args.mission or DEMO_MISSION))
        res = fly_mission_inprocess(items, instance=args.instance, preset=args.preset or "mission",
                                    state_source=args.state_source)
    except (GcsError, OSError, RuntimeError) as exc:
        print(f"marscoax demo: {exc}", file=sys.stderr)
        return 1
    ap = res.summary
    planned = planned_touchdown_enu(items, home)
    final = ap.get("final_pos_enu_m")
    summary = {
        "landed": bool(res.touchdowns and not ap.get("armed", True)), "reason": "landed and disarmed"
        if res.touchdowns else "no touchdown", "mode": "mission-inprocess",
        "iae_m_s": ap["iae_m_s"], "iae_x_m_s": ap["iae_x_m_s"], "iae_y_m_s": ap["iae_y_m_s"],
        "iae_z_m_s": ap["iae_z_m_s"], "log_iae_m_s": None, "max_tilt_deg": ap["max_tilt_deg"],
        "sim_s": res.sim_s, "flight_s": ap["flight_steps"] / 250.0, "wall_s": time.monotonic() - started,
        "loop_wall_s": None, "rtf": None,
        "touchdown_error_m": math.hypot(final[0] - planned[0], final[1] - planned[1])
        if planned is not None and final else None,
        "final_pos_enu_m": final, "log": None, "log_messages": None, "process_logs": None,
        "state_source": ap.get("state_source"), "est_pos_rms_m": ap.get("est_pos_rms_m"),
        "est_att_rms_deg": ap.get("est_att_rms_deg"),
        "est_iae_m_s": ap.get("est_iae_m_s"), "flown_iae_m_s": ap.get("flown_iae_m_s"),
    }
    summary["completed"] = summary["landed"]
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"marscoax demo --inprocess: {summary['reason']}; IAE {summary['iae_m_s']:.6f} m*s, "
              f"max tilt {summary['max_tilt_deg']:.1f} deg, sim {summary['sim_s']:.1f} s")
    return 0 if summary["landed"] else 1
