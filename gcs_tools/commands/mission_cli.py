"""``marscoax mission upload|download|clear [FILE]`` (design §7).

FILE is a QGC ``.plan`` or a ``QGC WPL 110`` ``.waypoints`` file (gcs_tools.client.plan_files). Upload
sends the file's items as seq 0.. (the planned home stays on the ground); download writes the
vehicle's mission with the vehicle's home (HOME_POSITION) as the planned home.
"""

from __future__ import annotations

import argparse
import sys

from gcs_tools.client.connection import GcsError, add_connection_args, connect_from_args

MAV_CMD_REQUEST_MESSAGE = 512
HOME_POSITION_ID = 242


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=["upload", "download", "clear"], help="what to do")
    parser.add_argument("file", nargs="?", help=".plan or .waypoints file (upload, download)")
    add_connection_args(parser)


def _vehicle_home(conn, timeout_s: float = 2.0):
    """The vehicle's HOME_POSITION as a GeoPoint, or None (asks with REQUEST_MESSAGE)."""
    from marscoax_base.geo import GeoPoint

    conn.mav.command_long_send(conn.target_system, conn.target_component, MAV_CMD_REQUEST_MESSAGE, 0,
                               HOME_POSITION_ID, 0, 0, 0, 0, 0, 0)
    msg = conn.recv_match(type="HOME_POSITION", blocking=True, timeout=timeout_s)
    if msg is None:
        return None
    return GeoPoint(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)


def run(args: argparse.Namespace) -> int:
    from gcs_tools.client.mission_client import MissionClient
    from gcs_tools.client.plan_files import load_mission_file, save_mission_file
    from marscoax_base.geo import JEZERO_HOME

    if args.action in ("upload", "download") and not args.file:
        print(f"marscoax mission {args.action}: FILE is required", file=sys.stderr)
        return 2
    try:
        items = []
        if args.action == "upload":
            _, items = load_mission_file(args.file)  # read before connecting: fail fast
        conn = connect_from_args(args)
        try:
            client = MissionClient(conn)
            if args.action == "upload":
                client.upload(items)
                print(f"uploaded {len(items)} items from {args.file} to system {client.ts}")
            elif args.action == "download":
                items = client.download()
                home = _vehicle_home(conn)
                if home is None:
                    print("no HOME_POSITION from the vehicle; using Jezero as planned home",
                          file=sys.stderr)
                save_mission_file(args.file, home or JEZERO_HOME, items)
                print(f"downloaded {len(items)} items from system {client.ts} to {args.file}")
            else:
                client.clear()
                print(f"cleared the mission of system {client.ts}")
        finally:
            conn.close()
    except (GcsError, OSError) as exc:
        print(f"marscoax mission {args.action}: {exc}", file=sys.stderr)
        return 1
    return 0
