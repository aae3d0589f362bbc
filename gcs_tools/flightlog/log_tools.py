"""``marscoax log summary|plot|replay|recover LOG.mcap`` (design §5, §4).

* ``summary LOG [--json]`` - duration, messages per channel, IAE (H.4) total and per axis
  recomputed from the ``/controller`` records (reference vs the state the controller used,
  rectangle rule at the control samples: IAE = sum_k |e_k| dt_k with dt_k the record's
  ``iae_dt_s`` — the step the autopilot scored, 0 outside the scored flight — or, for records
  without it, dt_k = t_k - t_{k-1} and dt_0 = t_1 - t_0), max tilt acos(cos phi cos theta),
  STATUSTEXTs and the failsafes among them (text containing "failsafe"), the logger's loss counts.
* ``plot LOG --out DIR`` - figures through ``gcs_tools.flightlog.plots.plot_flight``.
* ``replay LOG [--speed X] [--mavlink-out udp:HOST:PORT]`` - republish on Zenoh with the original
  keys (channel metadata ``zenoh_key``) and timing: raw frames and records re-batched per 20 ms
  of log time on ``tap/...``, telemetry JSON byte for byte, decoded MAVLink JSON on
  ``mavlink/<MSG>``; declares ``marscoax/<sysid>/alive``. By default it listens where the
  logged vehicle's autopilot listened (7450 + instance), so tools connect to a replay exactly as
  to a vehicle (``--instance`` picks another port). ``--mavlink-out`` also re-streams the gcs
  link's tx frames to a UDP ground station. ``--speed 0`` = as fast as possible.
* ``recover LOG [-o OUT]`` - rebuild a truncated log (``gcs_tools.flightlog.flight_log.recover``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterator, Sequence
from typing import Any

from autopilot.io.zenoh_config import add_zenoh_args
from gcs_tools.flightlog.record_codec import decode_record
from marscoax_base.controller_record import (
    DISTURBANCE_ESTIMATE_FIELDS,
    EULER_FIELDS,
    INPUT_FIELDS,
    POSITION_FIELDS,
    REFERENCE_FIELDS,
)
from marscoax_base.controller_record import TOPIC as CONTROLLER_TOPIC
from marscoax_base.frames import tilt_rad, wrap_pi

CONTROLLER_CHANNEL = f"/{CONTROLLER_TOPIC}"
# y-axis labels of the disturbance figure, one per DISTURBANCE_ESTIMATE_FIELDS entry
DISTURBANCE_LABELS = ("p5_x (x lumped) [m/s^4]", "p5_y (y lumped) [m/s^4]", "w_z = z3 [m/s^2]")


def configure_log(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="log_command", metavar="ACTION", required=True)
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = sub.add_parser("summary", help="print what a log holds, IAE, max tilt, failsafes",
                       formatter_class=fmt)
    p.add_argument("log", nargs="*", help="one or more .mcap logs (each is summarised)")
    p.add_argument("--latest", action="store_true", help="summarise the newest log in --dir")
    p.add_argument("--dir", default="logs", help="where --latest looks for marscoax-sys*-*.mcap")
    p.add_argument("--json", action="store_true", help="one JSON object per log on stdout")
    p = sub.add_parser("plot", help="write the flight figures", formatter_class=fmt)
    p.add_argument("log", help="the .mcap flight log")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--prefix", default="", help="prefix for the figure file names")
    p = sub.add_parser("replay", help="republish a log on Zenoh with its original keys and timing",
                       formatter_class=fmt)
    p.add_argument("log", help="the .mcap flight log")
    p.add_argument("--speed", type=float, default=1.0, help="time factor; 0 = as fast as possible")
    p.add_argument("--mavlink-out", default=None, metavar="[udp:]HOST:PORT",
                   help="also send the gcs-link tx frames to this UDP ground station (default: none)")
    p.add_argument("--instance", type=int, default=None,
                   help="listen on 7450+instance (default: the logged instance)")
    p.add_argument("--sysid", type=int, default=None,
                   help="republish under marscoax/<sysid>/ (default: the log's sysid)")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    p.add_argument("--wait-s", type=float, default=5.0,
                   help="wait up to this long for a Zenoh peer to connect before starting (default 5)")
    add_zenoh_args(p)
    p = sub.add_parser("recover", help="rebuild a truncated log into a new indexed file", formatter_class=fmt)
    p.add_argument("log", help="the truncated .mcap flight log")
    p.add_argument("-o", "--out", default=None, help="output (default: LOG with .recovered.mcap)")


def run_log(args: argparse.Namespace) -> int:
    """Run one action; a damaged or hostile file is refused with one line and exit code 1."""
    action = {"summary": _run_summary, "plot": _run_plot, "replay": _run_replay,
              "recover": _run_recover}[args.log_command]
    try:
        return action(args)
    except Exception as exc:
        log = args.log if isinstance(args.log, str) else ", ".join(args.log)
        print(f"marscoax log {args.log_command}: {log}: {refusal(exc)}", file=sys.stderr)
        return 1


def refusal(exc: Exception) -> str:
    """One line naming what is wrong with a log file, from what reading it raised."""
    from gcs_tools.flightlog.log_check import LogFileError

    if isinstance(exc, LogFileError):
        return str(exc)
    if isinstance(exc, json.JSONDecodeError):
        return f"a message is not valid JSON ({exc.msg} at char {exc.pos})"
    if isinstance(exc, KeyError):
        return f"a record lacks {exc} (not a marscoax flight log?)"
    if isinstance(exc, ValueError | TypeError | OverflowError):
        return f"a record holds an unusable value ({type(exc).__name__}: {str(exc)[:120]})"
    if isinstance(exc, OSError):
        return exc.strerror or str(exc)
    # the mcap library's own errors on a file check_log let through
    return f"unreadable ({type(exc).__name__}: {str(exc)[:120]})"


configure = configure_log
run = run_log


# ---- reading ----------------------------------------------------------------------------------
class LogNotIndexed(RuntimeError):
    """The file has no summary/footer (a killed writer): run ``marscoax log recover``."""


def _open_reader(f: Any) -> Any:
    """A seeking mcap reader over ``f``, after ``log_check.check_log`` (bounded; refuses a
    damaged or hostile file with ``LogFileError``)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    from gcs_tools.flightlog.log_check import check_log

    check_log(f)
    reader = make_reader(f)
    try:
        summary = reader.get_summary()
    except McapError as exc:
        raise LogNotIndexed(str(exc)) from exc
    if summary is None:
        raise LogNotIndexed("no summary section")
    return reader


def controller_series(path: str, topic: str = CONTROLLER_CHANNEL) -> dict[str, list[float]]:
    """Columns of the ``/controller`` (or another fixed-layout record topic, e.g. ``/estimator``)
    records: ``t_us`` and every declared field."""
    with open(path, "rb") as f:
        return _controller_columns(_open_reader(f), topic)


def _controller_columns(reader: Any, topic: str = CONTROLLER_CHANNEL) -> dict[str, list[float]]:
    cols: dict[str, list[float]] = {}
    for _s, channel, message in reader.iter_messages(topics=[topic], log_time_order=True):
        declared = channel.metadata.get("fields")
        if declared:
            fields = declared.split(",")
            t_us, values = decode_record(channel.message_encoding, fields, message.data)
        else:  # an undeclared JSON layout: the record's own keys
            body = json.loads(message.data)
            fields = [k for k in body if k not in ("t_us", "timestamp")]
            t_us, values = body["t_us"], [math.nan if body[k] is None else float(body[k]) for k in fields]
        cols.setdefault("t_us", []).append(t_us)
        for k, v in zip(fields, values, strict=True):
            cols.setdefault(k, []).append(v)
    return cols


def iae_from_series(cols: dict[str, list[float]]) -> dict[str, float]:
    """IAE (H.4) per axis and total from controller columns (rectangle rule, see module doc)."""
    t = [x / 1e6 for x in cols.get("t_us", [])]
    out = {"iae_x_m_s": 0.0, "iae_y_m_s": 0.0, "iae_z_m_s": 0.0}
    scored = cols.get("iae_dt_s")  # the autopilot's own weights: the step it counted, 0 if unscored
    if scored is not None or len(t) >= 2:
        dts = scored if scored is not None else [t[1] - t[0]] + [t[k] - t[k - 1] for k in range(1, len(t))]
        for axis, ref_name, pos_name in zip("xyz", REFERENCE_FIELDS, POSITION_FIELDS, strict=False):
            ref, pos = cols.get(ref_name), cols.get(pos_name)
            if ref is None or pos is None:
                out[f"iae_{axis}_m_s"] = math.nan
                continue
            out[f"iae_{axis}_m_s"] = sum(abs(r - p) * dt for r, p, dt in zip(ref, pos, dts, strict=True))
    out["iae_m_s"] = out["iae_x_m_s"] + out["iae_y_m_s"] + out["iae_z_m_s"]
    return out


def navigation_from_log(path: str, cols: dict[str, list[float]]) -> dict[str, Any]:
    """From ``/estimator`` (design §10): ``state_source`` and the estimate's RMS errors vs the truth
    over the scored steps. With an estimate flown, ``cols``' state columns are replaced by the
    logged truth (in place), so the IAE and tilt below score the vehicle as the autopilot does."""
    est = controller_series(path, "/estimator")
    n = len(est.get("t_us", []))
    if n == 0 or n != len(cols.get("t_us", [])):
        return {"state_source": "truth" if n == 0 else None, "est_pos_rms_m": None, "est_att_rms_deg": None,
                "est_iae_m_s": None}
    flown_estimate = all(a == b for a, b in zip(cols["x_m"], est["est_x_m"], strict=True))
    dts = cols.get("iae_dt_s")
    scored = dts or [1.0] * n
    sq_p = sq_a = iae = 0.0
    k = 0
    for i in range(n):
        if not scored[i] > 0.0:
            continue
        k += 1
        sq_p += sum((est[f"est_{a}_m"][i] - est[f"truth_{a}_m"][i]) ** 2 for a in "xyz")
        iae += sum(abs(est[f"est_{a}_m"][i] - est[f"truth_{a}_m"][i]) for a in "xyz") * scored[i]
        for name in ("phi", "theta", "psi"):
            d = est[f"est_{name}_rad"][i] - est[f"truth_{name}_rad"][i]
            sq_a += math.degrees(wrap_pi(d)) ** 2
    if flown_estimate:
        for name in ("x_m", "y_m", "z_m", "phi_rad", "theta_rad"):
            cols[name] = est[f"truth_{name}"]
    return {"state_source": "estimate" if flown_estimate else "truth",
            "est_pos_rms_m": math.sqrt(sq_p / k) if k else None,
            "est_att_rms_deg": math.sqrt(sq_a / k) if k else None,
            # the estimate's own position error integrated (the autopilot's est_iae_m_s)
            "est_iae_m_s": iae if k and dts else None}


def summarize(path: str) -> dict[str, Any]:
    """Everything ``log summary`` prints, as one dict."""
    with open(path, "rb") as f:
        reader = _open_reader(f)
        summary = reader.get_summary()
        stats = summary.statistics
        per_channel: dict[str, int] = {}
        for cid, n in stats.channel_message_counts.items():
            topic = summary.channels[cid].topic
            per_channel[topic] = per_channel.get(topic, 0) + n
        msgs = reader.iter_messages(topics=["/mavlink/gcs/tx/STATUSTEXT"], log_time_order=True)
        texts = join_statustexts((message.log_time / 1e9, json.loads(message.data)) for _s, _c, message in msgs)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        cols = _controller_columns(reader)
    nav = navigation_from_log(path, cols)
    iae = iae_from_series(cols)
    max_tilt = 0.0
    for phi, theta in zip(cols.get(EULER_FIELDS[0], []), cols.get(EULER_FIELDS[1], []), strict=True):
        max_tilt = max(max_tilt, math.degrees(tilt_rad(phi, theta)))
    logger = meta.get("logger", {})
    span_ns = stats.message_end_time - stats.message_start_time if stats.message_count else 0
    return {
        "log": path,
        "duration_s": span_ns / 1e9,
        "start_s": stats.message_start_time / 1e9,
        "messages": stats.message_count,
        "messages_per_channel": dict(sorted(per_channel.items())),
        "controller_samples": len(cols.get("t_us", [])),
        **iae,
        "max_tilt_deg": max_tilt,
        **nav,
        "statustexts": texts,
        "failsafes": [t for t in texts if "failsafe" in str(t["text"]).lower()],
        "outcome": flight_outcome(texts),
        "lost_batches": json.loads(logger.get("lost_batches", "{}")),
        "bad_frames": int(logger.get("bad_frames", "0")),
        "metadata": meta.get("marscoax", {}),
    }


def _run_summary(args: argparse.Namespace) -> int:
    logs = list(args.log)
    try:
        if args.latest:
            logs.append(latest_log(args.dir))
    except FileNotFoundError as exc:
        print(f"marscoax log summary: {exc}", file=sys.stderr)
        return 2
    if not logs:
        print("marscoax log summary: give one or more LOG files, or --latest", file=sys.stderr)
        return 2
    rc = 0
    for i, path in enumerate(logs):
        if i and not args.json:
            print()
        rc = max(rc, _summary_one(path, args.json))
    return rc


def _summary_one(path: str, as_json: bool) -> int:
    try:
        s = summarize(path)
    except LogNotIndexed as exc:
        print(f"marscoax log summary: {path} is not indexed ({exc}); "
              f"run `marscoax log recover {path}` first", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"marscoax log summary: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # a damaged or hostile file: one line, rc 1, the next file still read
        print(f"marscoax log summary: {path}: {refusal(exc)}", file=sys.stderr)
        return 1
    if as_json:
        print(json.dumps(s, allow_nan=True))
        return 0
    print(f"log        {s['log']}")
    print(f"outcome    {s['outcome']}")
    print(f"duration   {s['duration_s']:.3f} s (sim), {s['messages']} messages")
    print(f"IAE        {s['iae_m_s']:.4f} m*s  (x {s['iae_x_m_s']:.4f}, y {s['iae_y_m_s']:.4f}, "
          f"z {s['iae_z_m_s']:.4f}) from {s['controller_samples']} controller samples")
    print(f"max tilt   {s['max_tilt_deg']:.2f} deg")
    if s["est_pos_rms_m"] is not None:
        print(f"state      {s['state_source']}; estimate vs truth: position RMS {s['est_pos_rms_m']:.4f} m, "
              f"attitude RMS {s['est_att_rms_deg']:.3f} deg"
              + (f", position error integrated {s['est_iae_m_s']:.4f} m*s" if s.get("est_iae_m_s") is not None else ""))
    print(f"failsafes  {len(s['failsafes'])}")
    for t in s["statustexts"]:
        print(f"  {t['t_s']:9.3f} s  [{t['severity']}] {t['text']}")
    if s["lost_batches"] or s["bad_frames"]:
        print(f"losses     batches {s['lost_batches']}, undecodable frames {s['bad_frames']}")
    print("channels")
    for topic, n in s["messages_per_channel"].items():
        print(f"  {n:8d}  {topic}")
    return 0


def plot_arrays(cols: dict[str, list[float]]) -> dict[str, Any]:
    """The arrays ``log plot`` hands to ``plots.plot_flight`` from the ``/controller`` columns
    (``marscoax_base.controller_record`` layout); a group the log lacks is None (zeros for the
    attitude), so a partial log still plots."""
    import numpy as np

    def stack(names: Sequence[str]) -> Any:
        if not all(n in cols for n in names):
            return None
        return np.column_stack([cols[n] for n in names])

    euler = stack(EULER_FIELDS)
    return {"t_s": np.asarray(cols["t_us"]) / 1e6, "pos_enu_m": stack(POSITION_FIELDS),
            "ref_enu_m": stack(REFERENCE_FIELDS[:3]),
            "euler_rad": euler if euler is not None else np.zeros((len(cols["t_us"]), 3)),
            "u": stack(INPUT_FIELDS), "dist_est": stack(DISTURBANCE_ESTIMATE_FIELDS)}


def _run_plot(args: argparse.Namespace) -> int:
    from gcs_tools.flightlog.plots import plot_flight

    cols = controller_series(args.log)
    if not cols:
        print(f"marscoax log plot: {args.log}: no /controller records in the log", file=sys.stderr)
        return 1
    paths = plot_flight(args.out, **plot_arrays(cols), dist_labels=DISTURBANCE_LABELS, prefix=args.prefix,
                        max_tilt_deg=_max_tilt_param(args.log), events=_plot_events(args.log))
    for p in paths:
        print(p)
    return 0


def _max_tilt_param(path: str) -> float:
    """MAX_TILT_DEG as the log records it (parameters_at_start), else the controller default."""
    from autopilot.control.controller import ControllerConfig

    with open(path, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in _open_reader(f).iter_metadata()}
    for name in ("parameters_at_start", "parameters"):
        value = meta.get(name, {}).get("MAX_TILT_DEG")
        if value is not None:
            return float(value)
    return ControllerConfig().max_tilt_deg


def _plot_events(path: str) -> list[tuple[float, str]]:
    """Mode changes (the vehicle's "mode X" STATUSTEXTs) and reached mission items, by log time."""
    with open(path, "rb") as f:
        reader = _open_reader(f)
        texts = join_statustexts((m.log_time / 1e9, json.loads(m.data)) for _s, _c, m in
                                 reader.iter_messages(topics=["/mavlink/gcs/tx/STATUSTEXT"], log_time_order=True))
        items = [(m.log_time / 1e9, f"item {json.loads(m.data).get('seq')}") for _s, _c, m in
                 reader.iter_messages(topics=["/mavlink/gcs/tx/MISSION_ITEM_REACHED"], log_time_order=True)]
    modes = [(t["t_s"], str(t["text"])) for t in texts if str(t["text"]).startswith("mode ")]
    return sorted(modes + items)


def _run_recover(args: argparse.Namespace) -> int:
    from gcs_tools.flightlog.flight_log import recover

    out = args.out or (args.log[:-5] if args.log.endswith(".mcap") else args.log) + ".recovered.mcap"
    rep = recover(args.log, out)
    print(f"{out}: kept {rep.messages} messages on {rep.channels} channels, {rep.schemas} schemas, "
          f"{rep.metadata} metadata, {rep.attachments} attachments in {rep.chunks} chunks, "
          f"up to t = {rep.end_time_ns / 1e9:.3f} s")
    if rep.intact:
        print("intact: nothing dropped")
        return 0
    dropped = [f"{rep.chunks_dropped} corrupt chunks", f"{rep.records_dropped} malformed records",
               f"{rep.messages_dropped} messages on undeclared channels",
               f"{rep.bytes_dropped} bytes of tail" + ("" if rep.had_footer else " (no footer)")]
    print("dropped: " + ", ".join(dropped))
    for why in rep.drop_reasons:
        print(f"  {why}")
    return 0


def join_statustexts(bodies: Iterator[tuple[float, dict[str, Any]]]) -> list[dict[str, Any]]:
    """STATUSTEXT bodies (time, decoded JSON) -> whole texts (gcs_tools.client.statustext),
    each timed by its first chunk; a text whose last chunk never came is kept as it arrived."""
    from gcs_tools.client.statustext import StatusTextJoiner

    joiner = StatusTextJoiner()
    out: list[dict[str, Any]] = []
    first: dict[int, tuple[float, Any]] = {}
    for t_s, body in bodies:
        text_id = int(body.get("id", 0) or 0)
        t0, sev = first.setdefault(text_id, (t_s, body.get("severity"))) if text_id else (t_s, body.get("severity"))
        text = joiner.add(text_id, int(body.get("chunk_seq", 0) or 0), str(body.get("text", "")))
        if text is not None:
            first.pop(text_id, None)
            out.append({"t_s": t0, "severity": sev, "text": text})
    for text_id, text in joiner.unfinished():
        t0, sev = first[text_id]
        out.append({"t_s": t0, "severity": sev, "text": text})
    return sorted(out, key=lambda d: d["t_s"])


def flight_outcome(texts: list[dict[str, Any]]) -> str:
    """What the vehicle's own STATUSTEXTs say about the end of the flight in this log."""
    said = [str(t["text"]) for t in texts]
    landed = [s for s in said if s.startswith("landed at")]
    if any("mission complete" in s for s in said) and landed:
        return f"mission complete, {landed[-1]}"
    if landed:
        return landed[-1]
    if any(s == "armed" for s in said):
        return "NOT landed: armed and no touchdown in this log"
    return "no flight: the vehicle was never armed in this log"


def latest_log(directory: str) -> str:
    """The newest ``marscoax-sys*-*.mcap`` in ``directory`` (by modification time)."""
    from pathlib import Path

    logs = sorted(Path(directory).glob("marscoax-sys*-*.mcap"), key=lambda p: p.stat().st_mtime)
    if not logs:
        raise FileNotFoundError(f"no marscoax-sys*-*.mcap in {directory}")
    return str(logs[-1])


def parse_udp_target(text: str) -> tuple[str, int]:
    """``udp:HOST:PORT``, ``udpout:HOST:PORT`` or ``HOST:PORT`` -> (host, port); ValueError otherwise."""
    rest = text.split(":", 1)[1] if text.split(":", 1)[0] in ("udp", "udpout") else text
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--mavlink-out {text!r}: expected [udp:]HOST:PORT, e.g. 127.0.0.1:14550")
    return host, int(port)


# ---- replay -----------------------------------------------------------------------------------
def replay_items(path: str) -> Iterator[tuple[int, str, Any]]:
    """Log messages as ``(t_us, kind, item)`` in log-time order, for what has a Zenoh key.

    kinds: 'frame' (link, dir, raw), 'record' (topic, fields, values), 'json' (key suffix, bytes).
    """
    with open(path, "rb") as f:
        for _s, channel, message in _open_reader(f).iter_messages(log_time_order=True):
            key = channel.metadata.get("zenoh_key")
            if key is None:
                continue
            t_us = message.log_time // 1000
            if key == "tap/mavlink":
                yield t_us, "frame", (channel.metadata["link"], channel.metadata["direction"], message.data)
            elif key.startswith("tap/"):
                fields = tuple(channel.metadata["fields"].split(","))
                _t, values = decode_record(channel.message_encoding, fields, message.data)
                yield t_us, "record", (key[4:], fields, values)
            elif key.startswith("mavlink/"):
                body = json.loads(message.data)
                out = {"schema": "marscoax.mavlink/1", "t_us": body.pop("t_us", t_us),
                       "link": channel.metadata.get("link"), "dir": channel.metadata.get("direction"),
                       "msg": body}
                yield t_us, "json", (key, json.dumps(out).encode())
            else:
                yield t_us, "json", (key, message.data)


def _run_replay(args: argparse.Namespace) -> int:
    import socket

    import zenoh

    from autopilot.io.zenoh_config import config_from_args
    from gcs_tools.client.progress import Progress, eta_text
    from marscoax_base.zenoh_batch import encode_frame_batch, encode_record_batch

    with open(args.log, "rb") as f:
        reader = _open_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        stats = reader.get_summary().statistics if reader.get_summary() is not None else None
    span_s = (stats.message_end_time - stats.message_start_time) / 1e9 if stats and stats.message_count else 0.0
    log_sysid = int(meta.get("marscoax", {}).get("sysid", "1"))
    sysid = args.sysid if args.sysid is not None else log_sysid
    instance = args.instance if args.instance is not None else sysid - 1
    udp = None
    if args.mavlink_out:
        try:
            target = parse_udp_target(args.mavlink_out)
            socket.getaddrinfo(target[0], target[1], socket.AF_INET, socket.SOCK_DGRAM)
        except (ValueError, OSError) as exc:
            print(f"marscoax log replay: {exc}", file=sys.stderr)
            return 2
        udp = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM), target)
    prefix = f"marscoax/{sysid}/"
    seqs: dict[str, int] = {}
    counts = {"frames": 0, "records": 0, "json": 0}
    with zenoh.open(config_from_args(args, instance)) as session:
        token = session.liveliness().declare_token(f"{prefix}alive")
        status = meta.get("status")
        queryable = session.declare_queryable(
            f"{prefix}status", lambda q: q.reply(q.key_expr, json.dumps(status or {}).encode()))
        print(f"marscoax log replay: waiting up to {args.wait_s:g} s for a Zenoh peer on instance {instance}",
              file=sys.stderr, flush=True)
        deadline = time.monotonic() + args.wait_s
        while time.monotonic() < deadline and not (session.info.peers_zid() or session.info.routers_zid()):
            time.sleep(0.05)
        time.sleep(0.5)  # let the peer's subscriptions arrive
        source = "the log's sysid" if args.sysid is None else f"given; the log's is {log_sysid}"
        print(f"marscoax log replay: {args.log} as instance {instance} (sysid {sysid}, {source})"
              f" on marscoax/{sysid}/", flush=True)
        pubs: dict[str, Any] = {}

        def put(key: str, payload: bytes) -> None:
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = session.declare_publisher(prefix + key)
            pub.put(payload)

        def next_seq(key: str) -> int:
            seqs[key] = seqs.get(key, -1) + 1
            return seqs[key]

        frames: list[tuple[int, str, str, bytes]] = []
        records: dict[str, tuple[tuple[str, ...], list[tuple[int, tuple[float, ...]]]]] = {}
        jsons: list[tuple[str, bytes]] = []

        def flush() -> None:
            if frames:
                put("tap/mavlink", encode_frame_batch(next_seq("tap/mavlink"), frames))
                counts["frames"] += len(frames)
                frames.clear()
            for topic, (fields, recs) in records.items():
                if recs:
                    put(f"tap/{topic}", encode_record_batch(next_seq(f"tap/{topic}"), fields, recs))
                    counts["records"] += len(recs)
                    recs.clear()
            for key, payload in jsons:
                put(key, payload)
            counts["json"] += len(jsons)
            jsons.clear()

        bar = Progress(sys.stderr, not args.no_progress)
        wall0 = time.monotonic()
        t0_us: int | None = None
        window_end = 0
        for t_us, kind, item in replay_items(args.log):
            if t0_us is None:
                t0_us = window_end = t_us
            if t_us >= window_end:
                flush()
                window_end = t_us + 20_000
                if args.speed > 0:
                    delay = wall0 + (t_us - t0_us) / 1e6 / args.speed - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                done_s = (t_us - t0_us) / 1e6
                eta = eta_text(done_s / args.speed, span_s / args.speed) if args.speed > 0 else "as fast as possible"
                bar.show(done_s / span_s if span_s > 0 else 1.0, f"log t {done_s:6.1f} / {span_s:.1f} s, {eta}",
                         key=int(done_s // 5))
            if kind == "frame":
                link, direction, raw = item
                frames.append((t_us, link, direction, raw))
                if udp and link == "gcs" and direction == "tx":
                    udp[0].sendto(raw, udp[1])
            elif kind == "record":
                topic, fields, values = item
                records.setdefault(topic, (fields, []))[1].append((t_us, values))
            else:
                jsons.append(item)
        flush()
        bar.close()
        time.sleep(0.2)
        queryable.undeclare()
        token.undeclare()
    print(f"marscoax log replay: done, {counts['frames']} frames, {counts['records']} records, "
          f"{counts['json']} JSON samples", flush=True)
    return 0
