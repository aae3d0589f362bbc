"""One connection factory for the ground tools (design §5 "Ground link").

The autopilot of instance i sends from UDP 127.0.0.1:18570+i to 14550 (GCS) and 14540+i (API),
so our tools listen on ``udpin:0.0.0.0:14540+i`` by default; ``--connect URL`` takes any
pymavlink URL (``udpout:127.0.0.1:18570`` writes to the autopilot directly).

``--signing-key FILE`` (the autopilot's key formats, ``autopilot.mavlink.signing.load_key``)
signs everything we send, so a vehicle started with ``--signing-key`` obeys us. Incoming frames
are accepted signed or not: the key protects the vehicle's commands, and an unsigned vehicle's
STATUSTEXT is still worth showing. Every connection keeps the vehicle's recent STATUSTEXTs
(``vehicle_texts``) so that a request that gets no answer can say what the vehicle said
(``no_answer``): a signing vehicle explains its silence that way ("signing: rejected ...").
"""

from __future__ import annotations

import argparse
import os
import time
from collections import deque
from pathlib import Path
from typing import Any

from gcs_tools.client.statustext import StatusTextJoiner
from marscoax_base.wire import (
    AUTOPILOT_COMPONENT_ID,
    GCS_COMPONENT_ID,
    api_port,
    ground_port,
    shared_api_port_warning,
)

DEFAULT_URL = f"udpin:0.0.0.0:{api_port(0)}"  # instance 0
MAV_TYPE_GCS = 6
MAV_SEVERITY_WARNING = 4
KEPT_TEXTS = 20


class GcsError(RuntimeError):
    """Every failure the ground tools report to the user (one exception base)."""


def instance_url(instance: int) -> str:
    """Default URL for autopilot instance ``instance`` (design §5): its API port, or for the one
    instance whose API port is the shared GCS port (``wire.shared_api_port_warning``) its own
    ground link, so the tool talks to that vehicle and no other."""
    if shared_api_port_warning(instance) is not None:
        return f"udpout:127.0.0.1:{ground_port(instance)}"
    return f"udpin:0.0.0.0:{api_port(instance)}"


def add_connection_args(parser: argparse.ArgumentParser) -> None:
    """``--connect URL``, ``--instance N`` and ``--timeout S`` for a sub-command's parser."""
    parser.add_argument("--connect", metavar="URL", default=None,
                        help=f"pymavlink URL of the vehicle link (default {DEFAULT_URL} + instance)")
    parser.add_argument("--instance", metavar="N", type=int, default=0,
                        help="autopilot instance number (listens on 14540+N; default 0)")
    parser.add_argument("--timeout", metavar="S", type=float, default=10.0,
                        help="seconds to wait for the vehicle's heartbeat (default 10)")
    add_signing_arg(parser)


def add_signing_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--signing-key", metavar="FILE", type=Path, default=None,
                        help="MAVLink 2 signing key: 32 raw bytes, 64 hex digits or a passphrase "
                             "(the autopilot's --signing-key formats; default: do not sign)")


def url_from_args(args: argparse.Namespace) -> str:
    return args.connect or instance_url(getattr(args, "instance", 0) or 0)


def signing_key_from_args(args: argparse.Namespace) -> bytes | None:
    """The key of ``--signing-key`` (GcsError naming the file when it is unusable)."""
    path = getattr(args, "signing_key", None)
    if path is None:
        return None
    from autopilot.mavlink.signing import SigningError, load_key

    try:
        return load_key(Path(path))
    except (SigningError, UnicodeDecodeError) as exc:
        raise GcsError(str(exc)) from exc


def connect_from_args(args: argparse.Namespace) -> Any:
    """``connect`` with the sub-command's ``--connect/--instance``, ``--timeout`` and ``--signing-key``."""
    return connect(url_from_args(args), args.timeout, signing_key=signing_key_from_args(args))


def _keep_statustext(conn: Any, msg: Any) -> None:
    """message hook: the vehicle's STATUSTEXTs, MAVLink 2 chunks joined (id != 0, short = last)."""
    if msg.get_type() != "STATUSTEXT" or msg.get_srcSystem() != getattr(conn, "target_system", 0):
        return
    text = conn.statustext_joiner.add(getattr(msg, "id", 0), getattr(msg, "chunk_seq", 0), str(msg.text))
    if text is None:
        return
    conn.vehicle_texts.append((int(msg.severity), text))
    conn.vehicle_text_count += 1


def last_vehicle_text(conn: Any) -> str | None:
    """The vehicle's most recent STATUSTEXT of severity WARNING or worse (else its latest)."""
    texts = list(getattr(conn, "vehicle_texts", ()))
    for severity, text in reversed(texts):
        if severity <= MAV_SEVERITY_WARNING:
            return text
    return texts[-1][1] if texts else None


def new_vehicle_texts(conn: Any, seen: int) -> tuple[list[tuple[int, str]], int]:
    """Whole STATUSTEXTs (severity, text) received since ``seen`` texts; returns them and the new count."""
    count = conn.vehicle_text_count
    fresh = list(conn.vehicle_texts)[-(count - seen):] if count > seen else []
    return fresh, count


def no_answer(conn: Any, what: str) -> GcsError:
    """The error for a request the vehicle did not answer, with what the vehicle last said."""
    said = last_vehicle_text(conn)
    return GcsError(what + (f"; the vehicle last said: {said!r}" if said else
                            "; the vehicle said nothing (a signing vehicle needs --signing-key)"))


def connect(url: str, timeout_s: float = 10.0, source_system: int = 255,
            source_component: int = GCS_COMPONENT_ID, signing_key: bytes | None = None) -> Any:
    """Open ``url`` and wait for an autopilot's HEARTBEAT (compid 1, type != GCS).

    Returns the pymavlink connection with ``target_system``/``target_component`` set to that
    autopilot, signing with ``signing_key`` when given. Sends a GCS heartbeat each second while
    waiting, so an ``udpout:`` link makes itself known. Raises :class:`GcsError` when nothing
    arrives in ``timeout_s``.
    """
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil  # heavy; imported on use

    try:
        conn = mavutil.mavlink_connection(url, source_system=source_system,
                                          source_component=source_component)
    except OSError as exc:
        raise GcsError(f"cannot open {url}: {exc}") from exc
    conn.vehicle_texts = deque(maxlen=KEPT_TEXTS)
    conn.statustext_joiner = StatusTextJoiner()
    conn.vehicle_text_count = 0
    conn.message_hooks.append(_keep_statustext)
    if signing_key is not None:
        conn.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=lambda _m, _id: True)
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
