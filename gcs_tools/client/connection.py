"""One connection factory for the ground tools (design §5 "Ground link").

The autopilot of instance i sends from UDP 127.0.0.1:18570+i to 14550 (GCS) and 14540+i (API),
so our tools listen on ``udpin:0.0.0.0:14540+i`` by default; ``--connect URL`` takes any
pymavlink URL (``udpout:127.0.0.1:18570`` writes to the autopilot directly).
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

from marscoax_base.wire import AUTOPILOT_COMPONENT_ID, GCS_COMPONENT_ID, api_port

DEFAULT_URL = f"udpin:0.0.0.0:{api_port(0)}"  # instance 0
MAV_TYPE_GCS = 6


class GcsError(RuntimeError):
    """Every failure the ground tools report to the user (one exception base)."""


def instance_url(instance: int) -> str:
    """Default URL for autopilot instance ``instance`` (design §5)."""
    return f"udpin:0.0.0.0:{api_port(instance)}"


def add_connection_args(parser: argparse.ArgumentParser) -> None:
    """``--connect URL``, ``--instance N`` and ``--timeout S`` for a sub-command's parser."""
    parser.add_argument("--connect", metavar="URL", default=None,
                        help=f"pymavlink URL of the vehicle link (default {DEFAULT_URL} + instance)")
    parser.add_argument("--instance", metavar="N", type=int, default=0,
                        help="autopilot instance number (listens on 14540+N; default 0)")
    parser.add_argument("--timeout", metavar="S", type=float, default=10.0,
                        help="seconds to wait for the vehicle's heartbeat (default 10)")


def url_from_args(args: argparse.Namespace) -> str:
    return args.connect or instance_url(getattr(args, "instance", 0) or 0)


def connect(url: str, timeout_s: float = 10.0, source_system: int = 255,
            source_component: int = GCS_COMPONENT_ID) -> Any:
    """Open ``url`` and wait for an autopilot's HEARTBEAT (compid 1, type != GCS).

    Returns the pymavlink connection with ``target_system``/``target_component`` set to that
    autopilot. Sends a GCS heartbeat each second while waiting, so an ``udpout:`` link makes
    itself known. Raises :class:`GcsError` when nothing arrives in ``timeout_s``.
    """
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil  # heavy; imported on use

    try:
        conn = mavutil.mavlink_connection(url, source_system=source_system,
                                          source_component=source_component)
    except OSError as exc:
        raise GcsError(f"cannot open {url}: {exc}") from exc
    deadline = time.monotonic() + timeout_s
    next_hb = 0.0
    while True:
        now = time.monotonic()
        if now >= deadline:
            conn.close()
            raise GcsError(f"no heartbeat from {url} within {timeout_s:g} s")
        if now >= next_hb:
            conn.mav.heartbeat_send(MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            next_hb = now + 1.0
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=min(0.5, deadline - now))
        if (msg is not None and msg.get_srcComponent() == AUTOPILOT_COMPONENT_ID
                and msg.type != MAV_TYPE_GCS):
            conn.target_system = msg.get_srcSystem()
            conn.target_component = msg.get_srcComponent()
            return conn
