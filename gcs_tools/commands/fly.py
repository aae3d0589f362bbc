"""``marscoax fly FILE``: upload a mission, arm, start it and follow it until landed and disarmed.

The follow loop is a small ground station: it sends a GCS HEARTBEAT every second (so the
vehicle's ground-link failsafe sees us), shows progress from MISSION_CURRENT /
MISSION_ITEM_REACHED, prints the vehicle's STATUSTEXTs, and ends when the vehicle, after having
been armed and in the air, is disarmed and on the ground (HEARTBEAT + EXTENDED_SYS_STATE).
Exit 0 when it landed and disarmed; 1 with the reason otherwise.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from autopilot.guidance.mission import flight_items, item_position_enu
from autopilot.records import MissionItem
from gcs_tools.client.connection import MAV_TYPE_GCS, GcsError, add_connection_args, connect, url_from_args
from gcs_tools.commands.vehicle_cli import MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_MISSION_START, command_long
from marscoax_base.geo import GeoPoint

MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_LANDED_STATE_ON_GROUND = 1
MAV_SEVERITY_CRITICAL = 2


@dataclass
class FlyResult:
    """How a followed flight ended."""

    landed: bool
    reason: str
    items_reached: list[int] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    last_time_boot_ms: int = 0


def planned_touchdown_enu(items: list[MissionItem], home: GeoPoint) -> tuple[float, float] | None:
    """Where the mission means to land: its last NAV_LAND position, home for RTL, else None."""
    for it in reversed(flight_items(items)):
        if it.command == 21:
            x, y, _z = item_position_enu(it, home)
            return (x, y) if math.isfinite(x) and math.isfinite(y) else None
        if it.command == 20:
            return (0.0, 0.0)
    return None


class Progress:
    """A one-line progress bar on a terminal; one line per change otherwise."""

    def __init__(self, total: int, out: IO[str], enabled: bool = True) -> None:
        self.total = max(1, total)
        self.out = out
        self.enabled = enabled
        self.tty = hasattr(out, "isatty") and out.isatty()
        self._last = ""
        self._last_key = ""

    def show(self, done: int, label: str, key: str = "") -> None:
        """Redraw on a terminal; elsewhere print a line only when ``key`` (progress, not clock) changes."""
        if not self.enabled:
            return
        frac = min(1.0, done / self.total)
        n = int(round(30 * frac))
        line = f"[{'#' * n}{'-' * (30 - n)}] {100 * frac:5.1f}%  {label}"
        if line == self._last or (not self.tty and key == self._last_key):
            return
        self._last = line
        self._last_key = key
        if self.tty:
            self.out.write("\r" + line.ljust(100)[:100])
        else:
            self.out.write(line + "\n")
        self.out.flush()

    def note(self, text: str) -> None:
        if not self.enabled:
            return
        if self.tty:
            self.out.write("\r" + " " * 100 + "\r")
        self.out.write(text + "\n")
        self.out.flush()
        self._last = ""
        self._last_key = ""

    def close(self) -> None:
        if self.enabled and self.tty:
            self.out.write("\n")
            self.out.flush()


ARM_WAIT_S = 60.0        # keep asking while the vehicle says "temporarily rejected" (estimator aligning)
MAV_RESULT_TEMPORARILY_REJECTED = 1


def _command(conn: Any, command: int, params: tuple[float, ...], what: str, wait_s: float = 0.0) -> None:
    """Send a command; with ``wait_s`` retry a TEMPORARILY_REJECTED one (once a second) that long,
    as a pilot waits for the pre-arm checks (sensors booting, the estimate converging)."""
    deadline = time.monotonic() + wait_s
    reply = command_long(conn, command, params)
    while reply.result == MAV_RESULT_TEMPORARILY_REJECTED and time.monotonic() < deadline:
        time.sleep(1.0)
        reply = command_long(conn, command, params)
    if not reply.accepted:
        why = "; ".join(reply.texts) or "no reason given"
        raise GcsError(f"{what} refused: {reply.name} ({why})")


def fly_mission(conn: Any, items: list[MissionItem], *, out: IO[str] = sys.stderr, progress: bool = True,
                timeout_s: float = 900.0, upload: bool = True) -> FlyResult:
    """Upload ``items`` (unless ``upload`` is False), arm, start and follow until landed+disarmed."""
    from gcs_tools.client.mission_client import MissionClient

    t0 = time.monotonic()
    if upload:
        MissionClient(conn).upload(items)
    _command(conn, MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arm", wait_s=ARM_WAIT_S)
    _command(conn, MAV_CMD_MISSION_START, (0.0, 0.0), "mission start")
    total = len(flight_items(items))
    bar = Progress(total, out, progress)
    result = FlyResult(False, "")
    armed_seen = airborne_seen = False
    armed = True
    landed_state = 0
    current = 0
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
            elif mtype == "STATUSTEXT":
                text = str(msg.text).rstrip("\x00")
                result.texts.append(text)
                bar.note(f"vehicle: {text}")
                if msg.severity <= MAV_SEVERITY_CRITICAL and "failsafe" in text:
                    result.reason = f"failsafe: {text}"
            elif mtype in ("ATTITUDE", "GLOBAL_POSITION_INT"):
                result.last_time_boot_ms = msg.time_boot_ms
            done = len(result.items_reached)
            bar.show(done, f"reached {done}/{total}, current seq {current}, t={result.last_time_boot_ms / 1000:.1f}s",
                     key=f"{done}/{current}")
            if armed_seen and airborne_seen and not armed and landed_state == MAV_LANDED_STATE_ON_GROUND:
                result.landed = True
                result.reason = result.reason or "landed and disarmed"
                return result
    finally:
        bar.close()
        result.wall_s = time.monotonic() - t0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="mission file (.plan or .waypoints)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--flight-timeout", type=float, default=900.0, help="give up after this many wall seconds")
    add_connection_args(parser)


def run(args: argparse.Namespace) -> int:
    from gcs_tools.client.plan_files import load_mission_file

    url = url_from_args(args)
    try:
        _home, items = load_mission_file(args.file)
        conn = connect(url, args.timeout)
        try:
            res = fly_mission(conn, items, progress=not args.no_progress, timeout_s=args.flight_timeout)
        finally:
            conn.close()
    except (GcsError, OSError) as exc:
        print(f"marscoax fly: {exc}", file=sys.stderr)
        return 1
    if res.landed:
        print(f"landed and disarmed after {res.wall_s:.1f} s wall; items reached {len(res.items_reached)}")
        return 0
    print(f"marscoax fly: {res.reason}", file=sys.stderr)
    return 1
