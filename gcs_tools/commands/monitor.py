"""``marscoax monitor``: live terminal view of vehicles from Zenoh, or raw samples (design §5).

    marscoax monitor [--instance N ...] [--raw KEYEXPR] [--once] [zenoh args]

The view shows one line per vehicle (sysid = instance + 1): liveliness, mode, armed, ENU
position, altitude, mission item, age of the last sample. It reads the autopilot's JSON
telemetry keys ``marscoax/S/{status,pose,mission}`` (fields used: status ``mode``, ``armed``,
``mission``/``mission_current``/``mission_count``; pose ``pos_enu_m``; missing fields print as
"-"), the liveliness token ``marscoax/S/alive`` and, once at start, the ``marscoax/S/status``
queryable. ``--raw`` prints every sample of KEYEXPR instead (binary tap batches summarised).
``--once`` prints one view (or one raw sample) and exits: status 0 if every vehicle answered.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from typing import Any

from autopilot.io.zenoh_config import add_zenoh_args, tool_config_from_args


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--instance", type=int, action="append", default=None,
                        help="vehicle instance to follow (repeatable; default 0)")
    parser.add_argument("--raw", default=None, metavar="KEYEXPR",
                        help="print raw samples of KEYEXPR (e.g. 'marscoax/1/**')")
    parser.add_argument("--once", action="store_true", help="print once and exit")
    parser.add_argument("--timeout-s", type=float, default=3.0, help="--once: how long to wait")
    parser.add_argument("--period-s", type=float, default=0.5, help="refresh period of the view")
    add_zenoh_args(parser)


class VehicleView:
    """Latest known state of one vehicle, merged from several topics."""

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.alive = False
        self.fields: dict[str, Any] = {}
        self.last_wall: float | None = None

    def update(self, topic: str, body: dict[str, Any]) -> None:
        self.last_wall = time.monotonic()
        if topic == "pose":
            self.fields["pos_enu_m"] = body.get("pos_enu_m")
        elif topic == "status":
            self.fields.update({k: v for k, v in body.items() if k != "schema"})
        elif topic == "mission":
            self.fields["mission"] = {k: v for k, v in body.items() if k != "schema"}
        if "t_us" in body:
            self.fields["t_us"] = body["t_us"]

    def line(self) -> str:
        f = self.fields
        pos: Any = f.get("pos_enu_m")
        if _is_vec3(pos):
            pos_s, alt = f"({pos[0]:7.2f},{pos[1]:7.2f},{pos[2]:6.2f})", f"{pos[2]:6.2f}"
        else:
            pos_s = alt = "-"
        mission = f.get("mission")
        if isinstance(mission, dict):
            cur, cnt = mission.get("current", "-"), mission.get("count", "-")
        else:
            cur, cnt = f.get("mission_current", "-"), f.get("mission_count", "-")
        armed = f.get("armed")
        armed_s = "-" if armed is None else ("ARMED" if armed else "disarmed")
        t_s = f"{f['t_us'] / 1e6:8.2f}" if isinstance(f.get("t_us"), (int, float)) else "-"
        age = f"{time.monotonic() - self.last_wall:5.1f}s" if self.last_wall else "never"
        name = f"instance {self.sysid - 1} (sysid {self.sysid})"
        return (f"{name} {'alive' if self.alive else 'LOST ':5s} {str(f.get('mode', '-')):>10s} "
                f"{armed_s:>8s} pos_enu {pos_s} alt {alt} item {cur}/{cnt} t {t_s} age {age}")


def _is_vec3(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v)


def describe_raw(key: str, payload: bytes) -> str:
    """One line for a raw sample: JSON as text, tap batches decoded to a summary."""
    from marscoax_base.zenoh_batch import BatchFormatError, decode_frame_batch, decode_record_batch

    if key.endswith("/tap/mavlink"):
        try:
            from pymavlink.dialects.v20 import common as mavlink2

            mav = mavlink2.MAVLink(None, 255, 190)
            seq, frames = decode_frame_batch(payload)
            names = []
            for _t, link, direction, raw in frames:
                try:
                    names.append(f"{link}/{direction}:{mav.decode(bytearray(raw)).get_type()}")
                except Exception:
                    names.append(f"{link}/{direction}:?")
            return f"{key} batch {seq}: {len(frames)} frames " + " ".join(names[:8]) + (
                " ..." if len(names) > 8 else "")
        except BatchFormatError as exc:
            return f"{key} bad batch: {exc}"
    if "/tap/" in key:
        try:
            seq, fields, recs = decode_record_batch(payload)
            last = dict(zip(fields, recs[-1][1], strict=True)) if recs else {}
            shown = ", ".join(f"{k}={v:.4g}" for k, v in list(last.items())[:8])
            return f"{key} batch {seq}: {len(recs)} records t_us={recs[-1][0] if recs else '-'} {shown}"
        except BatchFormatError as exc:
            return f"{key} bad batch: {exc}"
    try:
        text = payload.decode()
    except UnicodeDecodeError:
        return f"{key} {len(payload)} bytes"
    return f"{key} {text[:300]}"


def run(args: argparse.Namespace) -> int:
    import zenoh

    instances = args.instance or [0]
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with zenoh.open(tool_config_from_args(args, instances)) as session:
        if args.raw:
            return _run_raw(session, args, stop)
        return _run_view(session, args, instances, stop)


def _run_raw(session: Any, args: argparse.Namespace, stop: threading.Event) -> int:
    got = threading.Event()

    def on_sample(sample: Any) -> None:
        if stop.is_set():
            return
        print(describe_raw(str(sample.key_expr), sample.payload.to_bytes()), flush=True)
        got.set()
        if args.once:
            stop.set()

    sub = session.declare_subscriber(args.raw, on_sample)
    deadline = time.monotonic() + args.timeout_s
    while not stop.wait(0.1):
        if args.once and time.monotonic() > deadline:
            break
    sub.undeclare()
    return 0 if (got.is_set() or not args.once) else 1


def _run_view(session: Any, args: argparse.Namespace, instances: list[int], stop: threading.Event) -> int:
    import zenoh

    views = {i + 1: VehicleView(i + 1) for i in instances}
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) != 3:
            return
        try:
            sysid, body = int(parts[1]), json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            return
        with lock:
            if sysid in views and isinstance(body, dict):
                views[sysid].update(parts[2], body)
                views[sysid].alive = True

    def on_alive(sample: Any) -> None:
        sysid = int(str(sample.key_expr).split("/")[1])
        with lock:
            if sysid in views:
                views[sysid].alive = sample.kind == zenoh.SampleKind.PUT

    subs = [session.declare_subscriber(f"marscoax/{s}/*", on_sample) for s in views]
    subs += [session.liveliness().declare_subscriber(f"marscoax/{s}/alive", on_alive, history=True)
             for s in views]
    deadline = time.monotonic() + args.timeout_s
    while time.monotonic() < deadline and not session.info.peers_zid() and not session.info.routers_zid():
        time.sleep(0.05)
    for sysid, view in views.items():
        for reply in session.get(f"marscoax/{sysid}/status", timeout=min(1.0, args.timeout_s)):
            if reply.ok is not None:
                with lock:
                    view.update("status", json.loads(reply.ok.payload.to_bytes()))
                    view.alive = True
    tty = sys.stdout.isatty()
    try:
        while True:
            if args.once:
                while time.monotonic() < deadline and not all(
                        v.fields.get("pos_enu_m") is not None for v in views.values()):
                    if stop.wait(0.05):
                        break
            with lock:
                lines = [v.line() for v in views.values()]
            if tty and not args.once:
                sys.stdout.write("\x1b[H\x1b[2J")
            print("\n".join(lines), flush=True)
            if args.once or stop.wait(args.period_s):
                break
    finally:
        for s in subs:
            s.undeclare()
    return 0 if all(v.last_wall is not None for v in views.values()) else 1
