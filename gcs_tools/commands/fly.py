"""``marscoax fly FILE``: upload a mission, arm, start it and follow it until landed and disarmed.

The follow loop is a small ground station: it sends a GCS HEARTBEAT every second (so the
vehicle's ground-link failsafe sees us), shows progress from MISSION_CURRENT /
MISSION_ITEM_REACHED with the elapsed *mission* time (vehicle time since the start command)
and an ETA from the planned mission length (gcs_tools.client.mission_plan), prints the
vehicle's STATUSTEXTs, and ends when the vehicle, after having been armed and in the air, is
disarmed and on the ground (HEARTBEAT + EXTENDED_SYS_STATE).

It prints the same summary as ``marscoax demo`` (``--json``: one object): items reached of
total, max tilt (marscoax_base.frames.tilt_rad of ATTITUDE), touchdown error against the
planned touchdown, failsafes, mission and wall time, and the IAE when the vehicle's Zenoh
status answers. Exit 0 only when the mission *completed*: landed and disarmed with every item
reached and no failsafe; 1 otherwise (RTL, failsafe, abort, timeout). Ctrl-C asks the vehicle
to hold (``--on-interrupt rtl`` to return, ``none`` to leave it) and says so; exit 130.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any

from autopilot.guidance.mission import flight_items
from autopilot.records import MissionItem
from gcs_tools.client.connection import (
    MAV_TYPE_GCS,
    GcsError,
    add_connection_args,
    connect_from_args,
    new_vehicle_texts,
    url_from_args,
)
from gcs_tools.client.mission_plan import planned_duration_s, planned_touchdown_enu
from gcs_tools.client.progress import Progress, eta_text
from gcs_tools.commands.vehicle_cli import (
    HOLD_PARAMS,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_MISSION_START,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    command_long,
)
from marscoax_base.frames import tilt_rad
from marscoax_base.geo import GeoPoint

__all__ = ["FlyResult", "fly_mission", "planned_touchdown_enu", "print_summary"]

MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_LANDED_STATE_ON_GROUND = 1
MAV_SEVERITY_CRITICAL = 2
INTERRUPT_ACTIONS = ("hold", "rtl", "none")


@dataclass
class FlyResult:
    """How a followed flight ended, and what the ground saw of it."""

    landed: bool
    reason: str
    completed: bool = False
    items_reached: list[int] = field(default_factory=list)
    items_total: int = 0
    texts: list[str] = field(default_factory=list)
    failsafes: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    mission_s: float | None = None
    planned_s: float | None = None
    last_time_boot_ms: int = 0
    max_tilt_deg: float | None = None
    final_pos_enu_m: list[float] | None = None
    touchdown_error_m: float | None = None
    interrupted: bool = False


MAV_RESULT_TEMPORARILY_REJECTED = 1
NOT_READY_WAIT_S = 15.0


ARM_WAIT_S = 60.0        # arming waits longer: the estimator may still be aligning (design §10)


def _command(conn: Any, command: int, params: tuple[float, ...], what: str,
             wait_s: float = NOT_READY_WAIT_S) -> None:
    """Send ``command``; a TEMPORARILY_REJECTED (e.g. sensors not yet healthy, the estimate not yet
    converged) is retried for ``wait_s``, as a pilot waits for the pre-arm checks."""
    give_up = time.monotonic() + wait_s
    reply = command_long(conn, command, params)
    while reply.result == MAV_RESULT_TEMPORARILY_REJECTED and time.monotonic() < give_up:
        time.sleep(0.5)
        reply = command_long(conn, command, params)
    if not reply.accepted:
        why = "; ".join(reply.texts) or "no reason given"
        raise GcsError(f"{what} refused: {reply.name} ({why})")


def _on_interrupt(conn: Any, action: str, bar: Progress, out: IO[str]) -> str:
    """Ctrl-C during a flight: ask the vehicle to hold / RTL (or nothing) and say what it answered."""
    bar.close()
    if action == "none":
        msg = "interrupted: the vehicle was left flying as it was"
    else:
        cmd, params = ((MAV_CMD_DO_SET_MODE, HOLD_PARAMS) if action == "hold"
                       else (MAV_CMD_NAV_RETURN_TO_LAUNCH, ()))
        try:
            reply = command_long(conn, cmd, params)
            msg = f"interrupted: asked the vehicle to {action}: {reply.name}"
            if reply.texts:
                msg += f" ({'; '.join(reply.texts)})"
        except (GcsError, OSError) as exc:
            msg = f"interrupted: asked the vehicle to {action}, no answer ({exc})"
    out.write(msg + "\n")
    out.flush()
    return msg


def fly_mission(conn: Any, items: list[MissionItem], *, home: GeoPoint | None = None, out: IO[str] = sys.stderr,
                progress: bool = True, timeout_s: float = 900.0, upload: bool = True,
                on_interrupt: str = "hold") -> FlyResult:
    """Upload ``items`` (unless ``upload`` is False), arm, start and follow until landed+disarmed.

    ``home`` (the mission file's planned home) gives the ETA and the touchdown error.
    """
    from gcs_tools.client.mission_client import MissionClient

    t0 = time.monotonic()
    total = len(flight_items(items))
    result = FlyResult(False, "", items_total=total)
    planned = planned_touchdown_enu(items, home) if home is not None else None
    result.planned_s = planned_duration_s(items, home) if home is not None else None
    if upload:
        MissionClient(conn).upload(items)
    _command(conn, MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arm", wait_s=ARM_WAIT_S)
    _command(conn, MAV_CMD_MISSION_START, (0.0, 0.0), "mission start")
    bar = Progress(out, progress)
    armed_seen = airborne_seen = False
    armed = True
    landed_state = 0
    current = 0
    start_boot_ms: int | None = None
    max_tilt = 0.0
    texts_seen = conn.vehicle_text_count
    next_hb = 0.0
    deadline = t0 + timeout_s
    try:
        while True:
            now = time.monotonic()
            if now > deadline:
                result.reason = f"timeout: not landed within {timeout_s:g} s"
                return result
            if now >= next_hb:
                conn.mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb = now + 1.0
            msg = conn.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_srcSystem() != conn.target_system:
                continue
            mtype = msg.get_type()
            if mtype == "HEARTBEAT" and msg.get_srcComponent() == 1:
                armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
                armed_seen = armed_seen or armed
            elif mtype == "EXTENDED_SYS_STATE":
                landed_state = msg.landed_state
                airborne_seen = airborne_seen or landed_state not in (0, MAV_LANDED_STATE_ON_GROUND)
            elif mtype == "MISSION_CURRENT":
                current = msg.seq
            elif mtype == "MISSION_ITEM_REACHED":
                if msg.seq not in result.items_reached:
                    result.items_reached.append(msg.seq)
            elif mtype == "STATUSTEXT":  # whole texts, chunks joined by the connection's hook
                fresh, texts_seen = new_vehicle_texts(conn, texts_seen)
                for severity, text in fresh:
                    result.texts.append(text)
                    bar.note(f"vehicle: {text}")
                    if severity <= MAV_SEVERITY_CRITICAL and "failsafe" in text.lower():
                        result.failsafes.append(text)
                        result.reason = f"failsafe: {text}"
            elif mtype in ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"):
                result.last_time_boot_ms = msg.time_boot_ms
                if start_boot_ms is None:
                    start_boot_ms = msg.time_boot_ms
                if mtype == "ATTITUDE" and airborne_seen:
                    max_tilt = max(max_tilt, tilt_rad(msg.roll, msg.pitch))
                elif mtype == "LOCAL_POSITION_NED":
                    result.final_pos_enu_m = [float(msg.y), float(msg.x), float(-msg.z)]
            if start_boot_ms is not None:
                result.mission_s = (result.last_time_boot_ms - start_boot_ms) / 1000.0
            done = len(result.items_reached)
            elapsed = result.mission_s or 0.0
            bar.show(done / max(1, total),
                     f"reached {done}/{total} items, at item {current}/{len(items)}, "
                     f"mission {elapsed:.1f} s, {eta_text(elapsed, result.planned_s)}",
                     key=done)  # one line per reached item when not a terminal
            if armed_seen and airborne_seen and not armed and landed_state == MAV_LANDED_STATE_ON_GROUND:
                result.landed = True
                result.completed = done >= total and not result.failsafes
                if not result.reason:
                    result.reason = ("mission complete, landed and disarmed" if result.completed else
                                     f"landed and disarmed with {done} of {total} items reached")
                return result
    except KeyboardInterrupt:
        result.interrupted = True
        result.reason = _on_interrupt(conn, on_interrupt, bar, out)
        return result
    finally:
        bar.close()
        result.wall_s = time.monotonic() - t0
        result.max_tilt_deg = math.degrees(max_tilt) if airborne_seen else None
        if planned is not None and result.final_pos_enu_m is not None and result.landed:
            fx, fy = result.final_pos_enu_m[0], result.final_pos_enu_m[1]
            result.touchdown_error_m = math.hypot(fx - planned[0], fy - planned[1])


def _fmt(v: Any, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def print_summary(title: str, s: dict[str, Any], out: IO[str] = sys.stdout) -> None:
    """The one flight summary table of ``demo`` and ``fly`` (keys as in their ``--json``)."""
    w = out.write
    w(f"{title}\n")
    verdict = "completed" if s.get("completed") else ("landed, NOT completed" if s.get("landed")
                                                      else "NOT landed")
    w(f"  result          {verdict} ({s.get('reason')})\n")
    if s.get("vehicle"):
        w(f"  vehicle         {s['vehicle']}\n")
    if s.get("items_total") is not None:
        w(f"  items reached   {s.get('items_reached', 0)} of {s['items_total']}\n")
    if s.get("iae_m_s") is not None:
        axes = ""
        if s.get("iae_x_m_s") is not None:
            axes = (f"  (x {_fmt(s['iae_x_m_s'], '.3f')}, y {_fmt(s.get('iae_y_m_s'), '.3f')}, "
                    f"z {_fmt(s.get('iae_z_m_s'), '.3f')})")
        log_iae = f"; from the log {_fmt(s['log_iae_m_s'], '.4f')}" if s.get("log_iae_m_s") is not None else ""
        w(f"  IAE             {s['iae_m_s']:.4f} m*s{axes}{log_iae}\n")
    w(f"  max tilt        {_fmt(s.get('max_tilt_deg'), '.1f')} deg (body z axis from vertical)\n")
    if s.get("state_source"):
        w(f"  state source    {s['state_source']}; estimate vs truth RMS: position "
          f"{_fmt(s.get('est_pos_rms_m'), '.3f')} m, attitude {_fmt(s.get('est_att_rms_deg'), '.2f')} deg\n")
        if s.get("est_iae_m_s") is not None:
            w(f"  IAE parts       estimate's own error {s['est_iae_m_s']:.3f} m*s; the flown state's "
              f"against the reference {_fmt(s.get('flown_iae_m_s'), '.3f')} m*s\n")
    if s.get("touchdown_error_m") is not None:
        w(f"  touchdown       {s['touchdown_error_m']:.3f} m from the planned point\n")
    fs = s.get("failsafes") or []
    w(f"  failsafes       {len(fs)}" + (f": {'; '.join(fs)}" if fs else "") + "\n")
    times = []
    if s.get("mission_s") is not None:
        times.append(f"mission {s['mission_s']:.1f} s (planned {_fmt(s.get('planned_s'), '.1f')})")
    if s.get("sim_s") is not None:
        times.append(f"sim {s['sim_s']:.1f} s")
    times.append(f"wall {s['wall_s']:.1f} s")
    if s.get("rtf") is not None:
        times.append(f"real-time factor {s['rtf']:.1f}x (control loop)")
    w(f"  time            {'   '.join(times)}\n")
    if s.get("compiled_controller") == "not built":
        w("  compiled steps  not built: `marscoax demo --jit-build` once makes lockstep flights faster, "
          "the same numbers\n")
    if s.get("log"):
        w(f"  flight log      {s['log']}  ({_fmt(s.get('log_messages'), 'd')} messages)\n")
    if s.get("process_logs"):
        w(f"  process logs    {s['process_logs']}\n")


def result_summary(res: FlyResult) -> dict[str, Any]:
    """The JSON-ready summary of a followed flight (the keys ``print_summary`` reads)."""
    d = asdict(res)
    d["items_reached"] = len(res.items_reached)
    d["items_reached_seqs"] = res.items_reached
    d.pop("texts")
    return d


def vehicle_status(instance: int, timeout_s: float = 1.5) -> dict[str, Any] | None:
    """The autopilot's Zenoh ``status`` (IAE, mode, ...), or None when it does not answer."""
    try:
        import zenoh

        from autopilot.io.zenoh_config import config_dict, instance_endpoint, to_zenoh_config

        conf = to_zenoh_config(config_dict("peer", listen=(), connect=[instance_endpoint(instance)]))
        with zenoh.open(conf) as session:
            for reply in session.get(f"marscoax/{instance + 1}/status", timeout=timeout_s):
                if reply.ok is not None:
                    return dict(json.loads(reply.ok.payload.to_bytes()))
    except Exception:  # noqa: BLE001 - the IAE is a bonus; no Zenoh peer is not an error
        return None
    return None


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="mission file (.plan or .waypoints), or a bundled mission's name")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--flight-timeout", type=float, default=900.0,
                        help="give up after this many wall seconds (default 900)")
    parser.add_argument("--on-interrupt", choices=INTERRUPT_ACTIONS, default="hold",
                        help="what Ctrl-C asks the vehicle to do before exiting (default hold)")
    add_connection_args(parser)


def run(args: argparse.Namespace) -> int:
    from gcs_tools.client.plan_files import load_mission_file
    from gcs_tools.commands.missions import resolve_mission

    try:
        path = resolve_mission(args.file)
        home, items = load_mission_file(path)
        conn = connect_from_args(args)
        try:
            res = fly_mission(conn, items, home=home, progress=not args.no_progress and not args.json,
                              timeout_s=args.flight_timeout, on_interrupt=args.on_interrupt)
            sysid = conn.target_system
        finally:
            conn.close()
    except (GcsError, OSError) as exc:
        print(f"marscoax fly: {exc}", file=sys.stderr)
        return 1
    summary = result_summary(res)
    summary["vehicle"] = f"instance {sysid - 1} (sysid {sysid}) via {url_from_args(args)}"
    status = None if res.interrupted else vehicle_status(sysid - 1)
    summary["iae_m_s"] = status.get("iae_m_s") if status else None
    if args.json:
        print(json.dumps(summary))
    else:
        print_summary("marscoax fly summary", summary)
    if res.interrupted:
        return 130
    return 0 if res.completed else 1
