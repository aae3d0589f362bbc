"""``marscoax param get NAME | set NAME VALUE | list`` (design §7, docs/parameters.md).

Integer parameters travel bytewise (the autopilot advertises PARAM_ENCODE_BYTEWISE), so this
tool decodes and encodes INT32 values that way. ``set`` first reads the parameter to learn its
type, sends PARAM_SET and checks the echoed PARAM_VALUE: the autopilot echoes the unchanged
value and a STATUSTEXT when it refuses, which this tool reports (exit 1).
"""

from __future__ import annotations

import argparse
import math
import struct
import sys
import time
from typing import Any

from gcs_tools.client.connection import GcsError, add_connection_args, connect_from_args, no_answer

REAL32 = 9
INT_TYPES = {1: ("<B", 1), 2: ("<b", 1), 3: ("<H", 2), 4: ("<h", 2), 5: ("<I", 4), 6: ("<i", 4)}
INT_RANGES = {1: (0, 2**8 - 1), 2: (-(2**7), 2**7 - 1), 3: (0, 2**16 - 1), 4: (-(2**15), 2**15 - 1),
              5: (0, 2**32 - 1), 6: (-(2**31), 2**31 - 1)}
FLT_MAX = 3.4028234663852886e38


def value_problem(value: float, ptype: int | None = None) -> str | None:
    """Why ``value`` cannot travel as a parameter of MAV_PARAM_TYPE ``ptype`` (None: as a float
    of any type), checked before anything is sent; None when it can."""
    if not math.isfinite(value):
        return f"{value} is not a finite number"
    if abs(value) > FLT_MAX:
        return f"{value:g} is outside the float32 range of PARAM_SET (|v| <= {FLT_MAX:.7g})"
    if ptype in INT_TYPES:
        lo, hi = INT_RANGES[ptype]
        if value != int(value):
            return f"an integer parameter; {value:g} is not an integer"
        if not lo <= value <= hi:
            return f"an integer parameter of range {lo}..{hi}; {value:g} is outside it"
    return None


def decode_value(raw: float, ptype: int) -> float | int:
    """PARAM_VALUE.param_value -> the parameter's value (bytewise for integer types)."""
    fmt = INT_TYPES.get(ptype)
    if fmt is None:
        return float(raw)
    return int(struct.unpack(fmt[0], struct.pack("<f", raw)[:fmt[1]])[0])


def encode_value(value: float, ptype: int) -> float:
    fmt = INT_TYPES.get(ptype)
    if fmt is None:
        return float(value)
    b = struct.pack(fmt[0], int(value)).ljust(4, b"\0")
    return float(struct.unpack("<f", b)[0])


def _fmt(v: float | int) -> str:
    return str(v) if isinstance(v, int) else f"{v:.7g}"


def _wait_value(conn: Any, name: str | None, timeout_s: float, texts: list[str]) -> Any | None:
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = conn.recv_match(type=["PARAM_VALUE", "STATUSTEXT", "PARAM_ERROR"], blocking=True, timeout=left)
        if msg is None or msg.get_srcSystem() != conn.target_system:
            continue
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            texts.append(str(msg.text))
        elif kind == "PARAM_ERROR" and (name is None or str(msg.param_id) == name):
            return msg
        elif kind == "PARAM_VALUE" and (name is None or str(msg.param_id) == name):
            return msg
    return None


def read_param(conn: Any, name: str, timeout_s: float = 1.0, retries: int = 3) -> Any:
    """PARAM_VALUE of ``name`` (GcsError when unknown or unanswered)."""
    texts: list[str] = []
    for _ in range(retries):
        conn.mav.param_request_read_send(conn.target_system, conn.target_component, name.encode(), -1)
        msg = _wait_value(conn, name, timeout_s, texts)
        if msg is not None and msg.get_type() == "PARAM_ERROR":
            reason = "; ".join(texts) or f"PARAM_ERROR {msg.error}"
            raise GcsError(f"parameter {name}: {reason}")
        if msg is not None:
            return msg
    raise no_answer(conn, f"no PARAM_VALUE for {name} from system {conn.target_system}")


def set_param(conn: Any, name: str, value: float, timeout_s: float = 1.0, retries: int = 3) -> float | int:
    """Set ``name`` to ``value``; returns the value the vehicle now holds (GcsError if refused)."""
    current = read_param(conn, name, timeout_s, retries)
    ptype = int(current.param_type)
    problem = value_problem(value, ptype)
    if problem is not None:
        raise GcsError(f"parameter {name}: {problem}; nothing sent")
    texts: list[str] = []
    for _ in range(retries):
        conn.mav.param_set_send(conn.target_system, conn.target_component, name.encode(),
                                encode_value(value, ptype), ptype)
        msg = _wait_value(conn, name, timeout_s, texts)
        if msg is None:
            continue
        if msg.get_type() == "PARAM_ERROR":  # the unchanged PARAM_VALUE follows; the verdict is here
            _wait_value(conn, name, 0.3, texts)
            raise GcsError(f"{name} = {value:g} refused: " + ("; ".join(texts) or f"PARAM_ERROR {msg.error}"))
        got = decode_value(msg.param_value, int(msg.param_type))
        want = int(value) if ptype in INT_TYPES else struct.unpack("<f", struct.pack("<f", value))[0]
        if got == want:
            return got
        raise GcsError(f"{name} = {value:g} refused (still {_fmt(got)})"
                       + (f": {'; '.join(texts)}" if texts else ""))
    raise no_answer(conn, f"no PARAM_VALUE echo for {name} from system {conn.target_system}")


def list_params(conn: Any, idle_s: float = 1.0, retries: int = 3) -> dict[str, float | int]:
    """All parameters: PARAM_REQUEST_LIST, then missing indices re-read one by one (as QGC does)."""
    conn.mav.param_request_list_send(conn.target_system, conn.target_component)
    values: dict[int, tuple[str, float | int]] = {}
    count: int | None = None
    texts: list[str] = []
    while True:
        msg = _wait_value(conn, None, idle_s, texts)
        if msg is None or msg.get_type() != "PARAM_VALUE":
            break
        count = int(msg.param_count)
        values[int(msg.param_index)] = (str(msg.param_id), decode_value(msg.param_value, int(msg.param_type)))
        if len(values) >= count:
            break
    if count is None:
        raise no_answer(conn, f"no PARAM_VALUE from system {conn.target_system}")
    for index in range(count):
        for _ in range(retries):
            if index in values:
                break
            conn.mav.param_request_read_send(conn.target_system, conn.target_component, b"", index)
            msg = _wait_value(conn, None, idle_s, texts)
            if msg is not None and msg.get_type() == "PARAM_VALUE":
                values[int(msg.param_index)] = (str(msg.param_id),
                                                decode_value(msg.param_value, int(msg.param_type)))
    missing = [i for i in range(count) if i not in values]
    if missing:
        raise no_answer(conn, f"parameters {missing} of {count} never arrived")
    return dict(values[i] for i in range(count))


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="param_action", metavar="ACTION", required=True)
    fmt = argparse.ArgumentDefaultsHelpFormatter
    g = sub.add_parser("get", help="print one parameter", formatter_class=fmt)
    g.add_argument("name", metavar="NAME", help="parameter name (docs/parameters.md), case-insensitive")
    s = sub.add_parser("set", help="set one parameter", formatter_class=fmt)
    s.add_argument("name", metavar="NAME", help="parameter name (docs/parameters.md), case-insensitive")
    s.add_argument("value", metavar="VALUE", type=float, help="new value (integers for integer parameters)")
    sub.add_parser("list", help="print all parameters", formatter_class=fmt)
    for p in (g, s, sub.choices["list"]):
        add_connection_args(p)


def run(args: argparse.Namespace) -> int:
    try:
        if args.param_action == "set" and (problem := value_problem(args.value)) is not None:
            raise GcsError(f"{args.name.upper()}: {problem}; nothing sent")
        conn = connect_from_args(args)
        try:
            if args.param_action == "get":
                msg = read_param(conn, args.name.upper())
                print(f"{msg.param_id} = {_fmt(decode_value(msg.param_value, int(msg.param_type)))}")
            elif args.param_action == "set":
                got = set_param(conn, args.name.upper(), args.value)
                print(f"{args.name.upper()} = {_fmt(got)}")
            else:
                for name, value in sorted(list_params(conn).items()):
                    print(f"{name:<16} {_fmt(value)}")
        finally:
            conn.close()
    except (GcsError, OSError) as exc:
        print(f"marscoax param {args.param_action}: {exc}", file=sys.stderr)
        return 1
    return 0
