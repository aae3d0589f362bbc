"""``marscoax arm [--disarm] [--force]``, ``start [--first N]``, ``rtl``, ``land``, ``hold`` and
``takeoff ALT`` (design §7).

``rtl``, ``land`` and ``takeoff`` send MAV_CMD_NAV_RETURN_TO_LAUNCH / NAV_LAND / NAV_TAKEOFF
(ALT metres above home in param 7); ``hold`` sends DO_SET_MODE with PX4's AUTO.LOITER (main 4,
sub 3), the autopilot's hold (design §5.5).

Both send one COMMAND_LONG to the autopilot and wait for its COMMAND_ACK, retransmitting with
an increasing ``confirmation`` when no ack arrives (the autopilot acks a retransmission again
without executing it twice). A refusal prints the MAV_RESULT name and the vehicle's STATUSTEXT
reason and exits 1; no heartbeat exits 1 naming the URL.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from gcs_tools.client.connection import GcsError, add_connection_args, connect_from_args, no_answer

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_MISSION_START = 300
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
PX4_MAIN_AUTO, PX4_SUB_LOITER = 4, 3
HOLD_PARAMS = (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PX4_MAIN_AUTO), float(PX4_SUB_LOITER))
ARM_FORCE_MAGIC = 21196
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_NAMES = {0: "MAV_RESULT_ACCEPTED", 1: "MAV_RESULT_TEMPORARILY_REJECTED", 2: "MAV_RESULT_DENIED",
                    3: "MAV_RESULT_UNSUPPORTED", 4: "MAV_RESULT_FAILED", 5: "MAV_RESULT_IN_PROGRESS",
                    6: "MAV_RESULT_CANCELLED", 7: "MAV_RESULT_COMMAND_LONG_ONLY",
                    8: "MAV_RESULT_COMMAND_INT_ONLY", 9: "MAV_RESULT_COMMAND_UNSUPPORTED_MAV_FRAME"}


@dataclass
class CommandReply:
    result: int
    texts: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return MAV_RESULT_NAMES.get(self.result, f"MAV_RESULT_{self.result}")

    @property
    def accepted(self) -> bool:
        return self.result == MAV_RESULT_ACCEPTED


def command_long(conn: Any, command: int, params: tuple[float, ...], timeout_s: float = 1.0,
                 retries: int = 3) -> CommandReply:
    """Send COMMAND_LONG ``command`` with up to 7 ``params`` to the connection's target and
    return its final ack (IN_PROGRESS acks extend the wait). STATUSTEXTs the vehicle sends
    meanwhile are collected in ``texts``. Raises GcsError when no ack arrives."""
    p = list(params) + [0.0] * (7 - len(params))
    texts: list[str] = []
    for confirmation in range(retries + 1):
        conn.mav.command_long_send(conn.target_system, conn.target_component, command, confirmation, *p)
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            msg = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=left)
            if msg is None or msg.get_srcSystem() != conn.target_system:
                continue
            if msg.get_type() == "STATUSTEXT":
                texts.append(str(msg.text))
            elif msg.command == command:
                if msg.result == 5:  # IN_PROGRESS: the final ack is still to come
                    deadline = time.monotonic() + timeout_s
                    continue
                return CommandReply(int(msg.result), texts)
    raise no_answer(conn, f"no COMMAND_ACK for command {command} from system {conn.target_system} "
                          f"after {retries + 1} tries")


def _run_command(label: str, args: argparse.Namespace, command: int, params: tuple[float, ...],
                 done: str) -> int:
    try:
        conn = connect_from_args(args)
        try:
            reply = command_long(conn, command, params)
        finally:
            conn.close()
    except (GcsError, OSError) as exc:
        print(f"marscoax {label}: {exc}", file=sys.stderr)
        return 1
    if not reply.accepted:
        reason = f": {'; '.join(reply.texts)}" if reply.texts else ""
        print(f"marscoax {label}: refused by system {conn.target_system} with {reply.name}{reason}",
              file=sys.stderr)
        return 1
    print(f"{done} (system {conn.target_system})")
    return 0


def configure_arm(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--disarm", action="store_true", help="disarm instead of arming")
    parser.add_argument("--force", action="store_true",
                        help="skip the vehicle's pre-arm checks / allow disarming in the air (21196)")
    add_connection_args(parser)


def run_arm(args: argparse.Namespace) -> int:
    params = (0.0 if args.disarm else 1.0, float(ARM_FORCE_MAGIC) if args.force else 0.0)
    label = "arm --disarm" if args.disarm else "arm"
    return _run_command(label, args, MAV_CMD_COMPONENT_ARM_DISARM, params,
                        "disarmed" if args.disarm else "armed")


def configure_start(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--first", type=int, default=0, metavar="N",
                        help="first mission item to fly (default 0)")
    add_connection_args(parser)


def run_start(args: argparse.Namespace) -> int:
    return _run_command("start", args, MAV_CMD_MISSION_START, (float(args.first), 0.0), "mission started")


def configure_rtl(parser: argparse.ArgumentParser) -> None:
    add_connection_args(parser)


def run_rtl(args: argparse.Namespace) -> int:
    return _run_command("rtl", args, MAV_CMD_NAV_RETURN_TO_LAUNCH, (), "returning to launch")


def configure_land(parser: argparse.ArgumentParser) -> None:
    add_connection_args(parser)


def run_land(args: argparse.Namespace) -> int:
    return _run_command("land", args, MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan),
                        "landing")


def configure_hold(parser: argparse.ArgumentParser) -> None:
    add_connection_args(parser)


def run_hold(args: argparse.Namespace) -> int:
    return _run_command("hold", args, MAV_CMD_DO_SET_MODE, HOLD_PARAMS, "holding")


def configure_takeoff(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("alt", metavar="ALT", type=float, help="take-off altitude, metres above home")
    add_connection_args(parser)


def run_takeoff(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.alt) and args.alt > 0):
        print(f"marscoax takeoff: ALT must be a positive number of metres, not {args.alt:g}", file=sys.stderr)
        return 2
    return _run_command("takeoff", args, MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan,
                                                               float(args.alt)),
                        f"taking off to {args.alt:g} m")
