"""The wire contract between the simulator, the autopilot and the ground tools (design §5).

Ports per instance N (PX4's conventions), system and component ids, and the meaning of the flag
bits the two lockstep ends exchange. Every process takes these from here, under these names.
"""

from __future__ import annotations

from typing import Any

from marscoax_base.numeric import UINT16_MAX

HIL_BASE_PORT = 4560          # the sim binds UDP 127.0.0.1:4560+N (HIL link)
AUTOPILOT_HIL_BASE_PORT = 4660  # ... and accepts only the autopilot's HIL socket, bound to 4660+N
GROUND_BASE_PORT = 18570      # the autopilot binds UDP 127.0.0.1:18570+N (ground link)
API_BASE_PORT = 14540         # the autopilot also sends to 14540+N (MAVSDK / API clients)
GCS_PORT = 14550              # ... and to 14550 (QGC, MAVProxy)
ZENOH_BASE_PORT = 7450        # the autopilot's Zenoh peer listens on tcp/127.0.0.1:7450+N
MAX_INSTANCE = 99             # instances 0..99 keep every port family apart but one (shared_api_port_warning)

AUTOPILOT_COMPONENT_ID = 1    # MAV_COMP_ID_AUTOPILOT1
SIM_COMPONENT_ID = 200        # the simulator is its own component of the vehicle's system
GCS_COMPONENT_ID = 190        # MAV_COMP_ID_MISSIONPLANNER, as QGC uses

SIM_LOCKSTEP_BIT = 1          # the sim's HEARTBEAT.custom_mode bit 0: the sim runs lockstep
ACTUATOR_LOCKSTEP_FLAG = 1    # HIL_ACTUATOR_CONTROLS.flags bit 0: lockstep (as PX4 sets it)
ACTUATOR_HOLD_FLAG = 2        # HIL_ACTUATOR_CONTROLS.flags bit 1: the vehicle waits on the ground for
#                               its ground station; a lockstep sim keeps this frame (sim time stands still)
ACTUATOR_NAV_FLAG = 4         # HIL_ACTUATOR_CONTROLS.flags bit 2: the autopilot's estimator runs (it flies
#                               on it or monitors it): the sim sends the navigation sensors (design §10)
ACTUATOR_ARMED_FLAG = 128     # HIL_ACTUATOR_CONTROLS.mode: MAV_MODE_FLAG_SAFETY_ARMED


def sysid_of(instance: int) -> int:
    """The vehicle's MAVLink system id for instance N: N + 1."""
    return instance + 1


def hil_port(instance: int) -> int:
    return HIL_BASE_PORT + instance


def autopilot_hil_port(instance: int) -> int:
    return AUTOPILOT_HIL_BASE_PORT + instance


def ground_port(instance: int) -> int:
    return GROUND_BASE_PORT + instance


def api_port(instance: int) -> int:
    return API_BASE_PORT + instance


def zenoh_port(instance: int) -> int:
    return ZENOH_BASE_PORT + instance


def shared_api_port_warning(instance: int) -> str | None:
    """What a user of instance 10 should know (PX4's numbering has the same clash): its API port
    14540 + 10 is the ground-station port 14550 every vehicle sends to, so an API client there
    hears every vehicle on the machine, not this one alone. None for every other instance."""
    if api_port(instance) != GCS_PORT:
        return None
    return (f"instance {instance}: its API port {api_port(instance)} is the ground-station port {GCS_PORT} "
            f"every vehicle sends to, so a client there hears every running vehicle (select system "
            f"{sysid_of(instance)}), and its telemetry goes there once; another instance avoids this")


def parse_hostport(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``:PORT``, host 127.0.0.1) as the command lines take addresses."""
    host, _, port = text.rpartition(":")
    try:
        return (host or "127.0.0.1", int(port))
    except ValueError as exc:
        raise ValueError(f"expected HOST:PORT, got {text!r}") from exc


def hostport_arg(text: str) -> tuple[str, int]:
    """:func:`parse_hostport` as an argparse ``type`` (its error becomes argparse's usage error)."""
    import argparse

    try:
        return parse_hostport(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


STATUSTEXT_LEN = 50           # STATUSTEXT.text bytes per message (MAVLink common)
STATUSTEXT_MAX_CHUNKS = 256   # chunk_seq is a uint8


def statustext_chunks(text: str) -> list[bytes]:
    """``text`` as STATUSTEXT payloads: one when it fits 50 bytes, else 50-byte chunks whose last
    always holds a NUL (an empty chunk is added when the text is a multiple of 50), as the spec
    requires of MAVLink 2 chunked texts (sent with one non-zero id and chunk_seq 0, 1, ...)."""
    data = text.encode("ascii", errors="replace")
    if len(data) <= STATUSTEXT_LEN:
        return [data]
    chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    return chunks[:STATUSTEXT_MAX_CHUNKS]


def encode_statustext(mav: Any, severity: int, text: str, last_id: int) -> tuple[list[Any], int]:
    """STATUSTEXT message(s) for ``text`` from the pymavlink codec ``mav``, and the chunk id now
    last used: one message with id 0 when it fits, else :func:`statustext_chunks` sharing the
    id after ``last_id`` (1..65535, wrapping), chunk_seq 0, 1, ..."""
    chunks = statustext_chunks(text)
    if len(chunks) == 1:
        return [mav.statustext_encode(severity, chunks[0], 0, 0)], last_id
    text_id = last_id % UINT16_MAX + 1
    return [mav.statustext_encode(severity, c, text_id, i) for i, c in enumerate(chunks)], text_id
