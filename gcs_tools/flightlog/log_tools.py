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
from marscoax_base.controller_record import (
    DISTURBANCE_ESTIMATE_FIELDS,
    EULER_FIELDS,
    INPUT_FIELDS,
    POSITION_FIELDS,
    REFERENCE_FIELDS,
)
from marscoax_base.controller_record import TOPIC as CONTROLLER_TOPIC

CONTROLLER_CHANNEL = f"/{CONTROLLER_TOPIC}"
# y-axis labels of the disturbance figure, one per DISTURBANCE_ESTIMATE_FIELDS entry
DISTURBANCE_LABELS = ("p5_x (x lumped) [m/s^4]", "p5_y (y lumped) [m/s^4]", "w_z = z3 [m/s^2]")


def configure_log(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="log_command", metavar="ACTION", required=True)
    p = sub.add_parser("summary", help="print what a log holds, IAE, max tilt, failsafes")
    p.add_argument("log")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p = sub.add_parser("plot", help="write the flight figures")
    p.add_argument("log")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--prefix", default="")
    p = sub.add_parser("replay", help="republish a log on Zenoh with its original keys and timing")
    p.add_argument("log")
    p.add_argument("--speed", type=float, default=1.0, help="time factor; 0 = as fast as possible")
    p.add_argument("--mavlink-out", default=None, metavar="udp:HOST:PORT",
                   help="also send the gcs-link tx frames to this UDP ground station")
    p.add_argument("--instance", type=int, default=None,
                   help="listen on 7450+instance (default: the logged instance)")
    p.add_argument("--wait-s", type=float, default=5.0,
                   help="wait up to this long for a peer to connect before starting")
    add_zenoh_args(p)
    p = sub.add_parser("recover", help="rebuild a truncated log into a new indexed file")
    p.add_argument("log")
    p.add_argument("-o", "--out", default=None, help="output (default: LOG with .recovered.mcap)")


def run_log(args: argparse.Namespace) -> int:
    return {"summary": _run_summary, "plot": _run_plot, "replay": _run_replay,
            "recover": _run_recover}[args.log_command](args)


configure = configure_log
run = run_log


# ---- reading ----------------------------------------------------------------------------------
class LogNotIndexed(RuntimeError):
    """The file has no summary/footer (a killed writer): run ``marscoax log recover``."""


def _open_reader(f: Any) -> Any:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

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
    cols: dict[str, list[float]] = {}
    with open(path, "rb") as f:
        msgs = _open_reader(f).iter_messages(topics=[topic], log_time_order=True)
        for _s, channel, message in msgs:
            body = json.loads(message.data)
            declared = channel.metadata.get("fields")
            fields = declared.split(",") if declared else [k for k in body if k not in ("t_us", "timestamp")]
            cols.setdefault("t_us", []).append(body["t_us"])
            for k in fields:
                v = body.get(k)
                cols.setdefault(k, []).append(math.nan if v is None else float(v))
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
        return {"state_source": "truth" if n == 0 else None, "est_pos_rms_m": None, "est_att_rms_deg": None}
    flown_estimate = all(a == b for a, b in zip(cols["x_m"], est["est_x_m"], strict=True))
    scored = cols.get("iae_dt_s") or [1.0] * n
    sq_p = sq_a = 0.0
    k = 0
    for i in range(n):
        if not scored[i] > 0.0:
            continue
        k += 1
        sq_p += sum((est[f"est_{a}_m"][i] - est[f"truth_{a}_m"][i]) ** 2 for a in "xyz")
        for name in ("phi", "theta", "psi"):
            d = est[f"est_{name}_rad"][i] - est[f"truth_{name}_rad"][i]
            sq_a += math.degrees((d + math.pi) % (2.0 * math.pi) - math.pi) ** 2
    if flown_estimate:
        for name in ("x_m", "y_m", "z_m", "phi_rad", "theta_rad"):
            cols[name] = est[f"truth_{name}"]
    return {"state_source": "estimate" if flown_estimate else "truth",
            "est_pos_rms_m": math.sqrt(sq_p / k) if k else None,
            "est_att_rms_deg": math.sqrt(sq_a / k) if k else None}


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
        texts = []
        msgs = reader.iter_messages(topics=["/mavlink/gcs/tx/STATUSTEXT"], log_time_order=True)
        for _s, _c, message in msgs:
            body = json.loads(message.data)
            texts.append({"t_s": message.log_time / 1e9, "severity": body.get("severity"),
                          "text": body.get("text", "")})
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    cols = controller_series(path)
    nav = navigation_from_log(path, cols)
    iae = iae_from_series(cols)
    max_tilt = 0.0
    for phi, theta in zip(cols.get(EULER_FIELDS[0], []), cols.get(EULER_FIELDS[1], []), strict=True):
        c = max(-1.0, min(1.0, math.cos(phi) * math.cos(theta)))
        max_tilt = max(max_tilt, math.degrees(math.acos(c)))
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
        "lost_batches": json.loads(logger.get("lost_batches", "{}")),
        "bad_frames": int(logger.get("bad_frames", "0")),
        "metadata": meta.get("marscoax", {}),
    }


def _run_summary(args: argparse.Namespace) -> int:
    try:
        s = summarize(args.log)
    except LogNotIndexed as exc:
        print(f"marscoax log summary: {args.log} is not indexed ({exc}); "
              f"run `marscoax log recover {args.log}` first", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(s, allow_nan=True))
        return 0
    print(f"log        {s['log']}")
    print(f"duration   {s['duration_s']:.3f} s (sim), {s['messages']} messages")
    print(f"IAE        {s['iae_m_s']:.4f} m*s  (x {s['iae_x_m_s']:.4f}, y {s['iae_y_m_s']:.4f}, "
          f"z {s['iae_z_m_s']:.4f}) from {s['controller_samples']} controller samples")
    print(f"max tilt   {s['max_tilt_deg']:.2f} deg")
    if s["est_pos_rms_m"] is not None:
        print(f"state      {s['state_source']}; estimate vs truth: position RMS {s['est_pos_rms_m']:.4f} m, "
              f"attitude RMS {s['est_att_rms_deg']:.3f} deg")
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
        print("marscoax log plot: no /controller records in the log", file=sys.stderr)
        return 2
    paths = plot_flight(args.out, **plot_arrays(cols), dist_labels=DISTURBANCE_LABELS, prefix=args.prefix)
    for p in paths:
        print(p)
    return 0


def _run_recover(args: argparse.Namespace) -> int:
    from gcs_tools.flightlog.flight_log import recover

    out = args.out or (args.log[:-5] if args.log.endswith(".mcap") else args.log) + ".recovered.mcap"
    rep = recover(args.log, out)
    state = "intact" if rep.had_footer else f"truncated, {rep.bytes_dropped} bytes of incomplete tail dropped"
    print(f"{out}: {rep.messages} messages on {rep.channels} channels, {rep.metadata} metadata, "
          f"up to t = {rep.end_time_ns / 1e9:.3f} s ({state})")
    return 0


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
                body = json.loads(message.data)
                yield t_us, "record", (key[4:], fields, tuple(float(body[k]) for k in fields))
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
    from marscoax_base.zenoh_batch import encode_frame_batch, encode_record_batch

    with open(args.log, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in _open_reader(f).iter_metadata()}
    sysid = int(meta.get("marscoax", {}).get("sysid", "1"))
    instance = args.instance if args.instance is not None else sysid - 1
    udp = None
    if args.mavlink_out:
        _, host, port = args.mavlink_out.split(":")
        udp = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM), (host, int(port)))
    prefix = f"marscoax/{sysid}/"
    seqs: dict[str, int] = {}
    counts = {"frames": 0, "records": 0, "json": 0}
    with zenoh.open(config_from_args(args, instance)) as session:
        token = session.liveliness().declare_token(f"{prefix}alive")
        status = meta.get("status")
        queryable = session.declare_queryable(
            f"{prefix}status", lambda q: q.reply(q.key_expr, json.dumps(status or {}).encode()))
        deadline = time.monotonic() + args.wait_s
        while time.monotonic() < deadline and not (session.info.peers_zid() or session.info.routers_zid()):
            time.sleep(0.05)
        time.sleep(0.5)  # let the peer's subscriptions arrive
        print(f"marscoax log replay: {args.log} as sysid {sysid} on instance {instance}", flush=True)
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
        time.sleep(0.2)
        queryable.undeclare()
        token.undeclare()
    print(f"marscoax log replay: done, {counts['frames']} frames, {counts['records']} records, "
          f"{counts['json']} JSON samples", flush=True)
    return 0
