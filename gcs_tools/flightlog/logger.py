"""``marscoax-logger``: record vehicles' Zenoh telemetry into MCAP flight logs (design §5).

    marscoax-logger --instance 0 [--instance 1 ...] [--out logs/] [--republish gcs|all|none]
                    [--foxglove [HOST:]PORT] [--rotate-s S]
                    [--zenoh-mode/--zenoh-listen/--zenoh-connect/--zenoh-config ...]

Why a separate process: the autopilot's ``ZenohBridge`` only batches raw frames and float
records; decoding MAVLink, JSON encoding, compression and disk I/O happen here, off the control
loop.

Per vehicle (sysid = instance + 1) the logger

* subscribes to ``marscoax/<sysid>/**`` through a ring of ``--queue`` samples inside Zenoh
  (bounded memory however far behind it falls; what the ring overwrites shows up as lost
  batches) and writes one MCAP file per autopilot process it follows,
  ``<out>/marscoax-sys<sysid>-<UTC YYYYmmddTHHMMSSZ>.mcap``; channels as in
  ``gcs_tools.flightlog.flight_log``. Rotation rule (not on re-arm): a new file when the frame
  batches (``tap/mavlink``) start again - a batch whose seq went back to below
  ``RESTART_SEQ_MAX``, what a new autopilot process sends (sim time would otherwise run
  backwards inside one log) - and the current file is at least ``--min-file-s`` (wall) old.
  Any other backwards seq, on any key, is counted (``seq_regressions``) and written to the
  current file, so forged samples open at most one file per ``--min-file-s``;
* counts and drops a sample it cannot use (``bad_samples``: telemetry that is not a JSON
  object with a usable ``t_us``, a record or frame it cannot store), never raising out of
  ``handle``: one hostile sample cannot stop the logger;
* decodes every frame of ``tap/mavlink`` (``marscoax_base.mavlink_codec``: pymavlink's tables,
  proven equal to its decoder) and republishes it
  as JSON on ``marscoax/<sysid>/mavlink/<MSGNAME>`` (``--republish``: only the gcs link's, the
  default, all frames, or none), payload ``{"schema": "marscoax.mavlink/1", "t_us", "link", "dir", "msg": {...}}``;
* acknowledges on ``marscoax/<sysid>/logger/ack`` the seq of the last frame batch it wrote: a
  lockstep autopilot waits for it (``autopilot.io.log_pacer``), so lockstep logs are complete;
* counts batches lost in transit from the per-key batch ``seq`` and frames it cannot decode,
  written with the final ``parameters``/``mission``/``status`` metadata records on close;
* declares the liveliness token ``marscoax/<sysid>/logger`` once it is subscribed, so the
  autopilot (``--wait-logger-s``) or ``demo`` can wait for it before flying;
* prints ``marscoax-logger: sysid S -> PATH`` on start and closes every file cleanly on
  SIGTERM/SIGINT. A kill -9 loses at most ``--flush-period-s`` (``marscoax log recover``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from typing import IO, Any

from autopilot.io.zenoh_config import add_zenoh_args, tool_config_from_args
from gcs_tools.flightlog.flight_log import FlightLogWriter
from gcs_tools.flightlog.live import DEFAULT_HOST, DEFAULT_PORT, LiveView, parse_endpoint
from marscoax_base.json_safe import dumps as _dumps
from marscoax_base.mavlink_codec import DecodeError, FrameDecoder
from marscoax_base.zenoh_batch import BatchFormatError, decode_frame_batch, decode_record_batch_raw

QUEUE_DEFAULT = 1000   # samples per vehicle (~8 s of a real-time vehicle's batches and telemetry)
# Samples taken from one vehicle before serving the next and acking: a lockstep batch can hold
# ~200 frames (~15 ms of work), so a large budget made one round over 10 vehicles take seconds
# and a paced autopilot saw no ack for > 2 s (a false "logger stalled", soak).
SERVICE_BUDGET = 8
IDLE_SLEEP_S = 0.002   # nothing to read on any subscriber: sleep this long
FRAMES_KEY = "tap/mavlink"  # key suffix of the frame batches, the ones acknowledged
# A restarted ZenohBridge counts batch seqs from 0; a few may be lost before we see one.
RESTART_SEQ_MAX = 16
MIN_FILE_S_DEFAULT = 10.0  # a file is at least this old (wall) before a restart rotates it
MAX_T_US = 2**63 // 1000 - 1  # MCAP times are u64 ns; later stamps are refused, not raised


def log_path(out_dir: str, sysid: int, now: datetime | None = None) -> str:
    """A fresh file name ``marscoax-sys<S>-<UTC stamp>.mcap`` in ``out_dir`` (suffix on clash)."""
    stamp = (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")
    base = os.path.join(out_dir, f"marscoax-sys{sysid}-{stamp}")
    path, n = base + ".mcap", 1
    while os.path.exists(path):
        n += 1
        path = f"{base}-{n}.mcap"
    return path


def _software_version() -> str:
    try:
        from importlib.metadata import version

        return version("marscoax")
    except Exception:
        return "unknown"


class VehicleLogger:
    """Turns one vehicle's Zenoh samples into MCAP records (single-threaded: call ``handle``
    from one thread only)."""

    def __init__(self, sysid: int, writer: FlightLogWriter, republish: Any = None,
                 republish_links: tuple[str, ...] = ("hil", "gcs"),
                 reopen: Callable[[], FlightLogWriter] | None = None,
                 min_file_s: float = MIN_FILE_S_DEFAULT, clock: Callable[[], float] = time.monotonic,
                 rotate_s: float | None = None) -> None:
        """``reopen`` (optional) gives a fresh writer: when the vehicle's publisher restarts (a
        new autopilot process: its frame batch seq starts again) and the current file is at
        least ``min_file_s`` old on ``clock``, the current file is closed and the new flight
        goes to a new one (the rotation rule in the module docstring). ``rotate_s`` (needs
        ``reopen``): also start a new file once the current one is that old on ``clock``,
        between two samples, so every message is in exactly one file; the vehicle's captured
        state (parameters, mission, batch sequence numbers) carries over to the new file."""
        self.sysid = sysid
        self.prefix = f"marscoax/{sysid}/"
        self.writer = writer
        self._decoder = FrameDecoder()
        self._republish = republish
        self._republish_links = republish_links
        self.acked_seq: int | None = None  # seq of the last frame batch written (see AckPublisher)
        self._reopen = reopen
        self._min_file_s = min_file_s
        self._clock = clock
        self._rotate_s = rotate_s if reopen is not None and rotate_s and rotate_s > 0 else None
        self.files = 1
        self._start_file_counts()

    def _start_file_counts(self) -> None:
        """Counters and captured state that belong to one log file (reset on rotation)."""
        self._next_seq: dict[str, int] = {}
        self.lost_batches: dict[str, int] = {}
        self.publisher_restarts = 0
        self.bad_frames = 0
        self.bad_batches = 0
        self.bad_samples = 0
        self.seq_regressions = 0
        self.samples = 0
        self._file_t0 = self._clock()
        self._params: dict[str, float] = {}
        self._mission: dict[str, str] = {}
        self._param_events: list[dict[str, Any]] = []   # the autopilot's ``params`` samples

    def handle(self, key: str, payload: bytes) -> None:
        if not key.startswith(self.prefix):
            return
        suffix = key[len(self.prefix):]
        head = suffix.split("/", 1)[0]
        if head in ("mavlink", "logger", "alive"):
            return  # our own republished JSON, and tokens
        if self._rotate_s is not None and self._clock() - self._file_t0 >= self._rotate_s:
            self._rotate(carry=True)
        self.samples += 1
        try:
            if suffix == FRAMES_KEY:
                seq, frames = decode_frame_batch(payload)
                self._check_seq(suffix, seq)
                for t_us, link, direction, raw in frames:
                    self._frame(t_us, link, direction, raw)
                self.acked_seq = seq
            elif head == "tap":
                seq, fields, rows = decode_record_batch_raw(payload)
                self._check_seq(suffix, seq)
                topic = suffix[4:]
                for t_us, doubles in rows:
                    self.writer.write_record_raw(topic, t_us, fields, doubles)
            elif "/" not in suffix:
                self._telemetry(suffix, payload)
        except BatchFormatError:
            self.bad_batches += 1
        except Exception:  # counted and dropped: no sample may stop the logger (design §8)
            self.bad_samples += 1

    def _check_seq(self, key: str, seq: int) -> None:
        expected = self._next_seq.get(key)
        if expected is not None and seq != expected:
            gap = (seq - expected) & 0xFFFFFFFF
            if gap < 0x80000000:  # a forward jump: batches lost in transit
                self.lost_batches[key] = self.lost_batches.get(key, 0) + gap
            elif key == FRAMES_KEY and seq < RESTART_SEQ_MAX:
                # the publisher restarted (a new autopilot), nothing was lost
                if self._reopen is not None and self._clock() - self._file_t0 >= self._min_file_s:
                    self._rotate()  # the new flight starts a new file
                else:
                    self.publisher_restarts += 1
            else:  # went back, not to a fresh start: reordered or forged
                self.seq_regressions += 1
        self._next_seq[key] = (seq + 1) & 0xFFFFFFFF

    def _rotate(self, carry: bool = False) -> None:
        """Close this file and continue in a fresh one; ``carry``: the same flight goes on (a
        time rotation), so its parameters, mission and batch sequence numbers carry over."""
        assert self._reopen is not None
        kept = (self._next_seq, self._params, self._mission, self._param_events)  # fresh ones follow
        self.close()
        self.writer = self._reopen()
        self.files += 1
        self._start_file_counts()
        if carry:
            self._next_seq, self._params, self._mission, self._param_events = kept

    def _frame(self, t_us: int, link: str, direction: str, raw: bytes) -> None:
        try:
            _, name, msg = self._decoder.decode(raw)
        except DecodeError:
            self.bad_frames += 1
            self.writer.write_mavlink(t_us, link, direction, raw, None)
            return
        self.writer.write_mavlink(t_us, link, direction, raw, msg)
        if name == "PARAM_VALUE":
            self._params[msg["param_id"]] = msg["param_value"]
        elif name == "MISSION_ITEM_INT":
            self._mission[str(msg["seq"])] = json.dumps(msg)
        if self._republish is not None and link in self._republish_links:
            body = {"schema": "marscoax.mavlink/1", "t_us": t_us, "link": link, "dir": direction,
                    "msg": msg}
            self._republish(f"{self.prefix}mavlink/{name}", _dumps(body))

    def _telemetry(self, topic: str, payload: bytes) -> None:
        body = json.loads(payload)
        if not isinstance(body, dict):
            raise ValueError("telemetry is not a JSON object")
        t = body.get("t_us", 0)
        if isinstance(t, bool) or not isinstance(t, int | float) or not 0 <= t <= MAX_T_US:
            raise ValueError(f"t_us {t!r} unusable")
        t_us = int(t)
        path = body.get("poses_enu_m") if topic == "path" else None
        if path is not None:
            points = [tuple(float(v) for v in p) for p in path]
            if not all(len(p) == 3 and all(math.isfinite(v) for v in p) for p in points):
                raise ValueError("path points are not finite (x, y, z)")
        self.writer.write_telemetry(topic, t_us, payload)
        if path is not None:
            self.writer.write_planned_path(t_us, points)
        elif topic == "params" and isinstance(body.get("values"), dict):
            self._param_events.append(body)

    def _param_metadata(self) -> None:
        """``parameters_at_arming`` (every value at each arming, by time), ``parameter_changes``
        (time -> changed values) and ``gains`` (the controller config last in use)."""
        ev = self._param_events
        if not ev:
            return
        at_arming = {f"{e.get('t_us', 0) / 1e6:.3f}": e["values"] for e in ev if e.get("event") == "arming"}
        changes = {f"{e.get('t_us', 0) / 1e6:.3f}": e.get("changed", {}) for e in ev if e.get("event") == "change"}
        self.writer.add_metadata("parameters_at_arming", at_arming)
        self.writer.add_metadata("parameter_changes", changes)
        self.writer.add_metadata("parameters_at_start", ev[0]["values"])
        if isinstance(ev[-1].get("gains"), dict):
            self.writer.add_metadata("gains", ev[-1]["gains"])

    def close(self, extra_status: dict[str, Any] | None = None) -> None:
        if self._params:
            self.writer.add_metadata("parameters", self._params)
        self._param_metadata()
        if self._mission:
            self.writer.add_metadata("mission", self._mission)
        if extra_status:
            self.writer.add_metadata("status_end", extra_status)
        self.writer.add_metadata("logger", {
            "samples": self.samples, "lost_batches": self.lost_batches,
            "publisher_restarts": self.publisher_restarts, "bad_frames": self.bad_frames,
            "bad_batches": self.bad_batches, "bad_samples": self.bad_samples,
            "seq_regressions": self.seq_regressions, "messages_per_channel": self.writer.counts})
        self.writer.close()


def query_status(session: Any, sysid: int, timeout_s: float = 1.0) -> dict[str, Any] | None:
    """Ask ``marscoax/<sysid>/status``; None if nobody answers in time."""
    try:
        for reply in session.get(f"marscoax/{sysid}/status", timeout=timeout_s):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
    except Exception:
        return None
    return None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="marscoax-logger", description=__doc__.split("\n")[0])
    p.add_argument("--instance", type=int, action="append", required=True,
                   help="vehicle instance to log (sysid = instance + 1); repeatable")
    p.add_argument("--out", default="logs", help="output directory (default: logs/)")
    p.add_argument("--republish", choices=("all", "gcs", "none"), default="gcs",
                   help="republish decoded MAVLink JSON live for the gcs link's frames (default), all "
                        "frames (HIL too: ~15 %% more CPU), or none; the log always holds every frame")
    p.add_argument("--queue", type=int, default=QUEUE_DEFAULT,
                   help="samples buffered per vehicle inside Zenoh; when full the oldest are "
                        "overwritten and show up as lost batches (bounds memory)")
    p.add_argument("--min-file-s", type=float, default=MIN_FILE_S_DEFAULT,
                   help="a restarted autopilot starts a new file only once the current one is this "
                        "old (wall s; bounds the files forged samples can open)")
    p.add_argument("--rotate-s", type=float, default=None,
                   help="also start a new file when the current one is this old (wall s; a fleet "
                        "logged for days keeps bounded files; no message is dropped or repeated)")
    p.add_argument("--foxglove", metavar="[HOST:]PORT", nargs="?", const=f"{DEFAULT_HOST}:{DEFAULT_PORT}",
                   default=None,
                   help="serve the live flight to Foxglove (WebSocket, foxglove.sdk.v1) on HOST:PORT "
                        f"(default {DEFAULT_HOST}:{DEFAULT_PORT}); the k-th --instance gets PORT+k "
                        "(PORT 0: any free port)")
    p.add_argument("--flush-period-s", type=float, default=0.5,
                   help="upper bound on data held in memory (a kill -9 loses at most this)")
    add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        foxglove_at = parse_endpoint(args.foxglove) if args.foxglove is not None else None
    except ValueError as exc:
        parser.error(str(exc))
    import zenoh

    os.makedirs(args.out, exist_ok=True)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    session = zenoh.open(tool_config_from_args(args, args.instance))
    publishers: dict[str, Any] = {}

    def republish(key: str, payload: bytes) -> None:
        pub = publishers.get(key)
        if pub is None:
            pub = publishers[key] = session.declare_publisher(key, encoding=zenoh.Encoding.APPLICATION_JSON)
        pub.put(payload)

    links = {"all": ("hil", "gcs"), "gcs": ("gcs",), "none": ()}[args.republish]
    vehicles: dict[int, VehicleLogger] = {}
    subscribers: dict[int, Any] = {}
    acks: dict[int, AckPublisher] = {}
    open_files: dict[int, IO[bytes]] = {}
    entities: list[Any] = []
    lives: dict[int, LiveView] = {}
    if foxglove_at is not None:
        for k, inst in enumerate(dict.fromkeys(args.instance)):
            host, port = foxglove_at
            lv = lives[inst + 1] = LiveView(host, port + k if port else 0, f"marscoax sysid {inst + 1}")
            print(f"marscoax-logger: sysid {inst + 1} live in Foxglove at ws://{host}:{lv.port}", flush=True)

    def open_writer(inst: int) -> FlightLogWriter:
        sysid = inst + 1
        old = open_files.pop(sysid, None)
        if old is not None:
            old.close()  # its writer has just been closed (rotation on a new autopilot)
        path = log_path(args.out, sysid)
        f = open_files[sysid] = open(path, "wb")
        print(f"marscoax-logger: sysid {sysid} -> {path}", flush=True)
        return FlightLogWriter(f, {"sysid": str(sysid), "instance": str(inst),
                                   "software_version": _software_version(),
                                   "started_utc": datetime.now(UTC).isoformat(),
                                   "zenoh_prefix": f"marscoax/{sysid}"},
                               flush_period_s=args.flush_period_s, live=lives.get(sysid))

    for inst in dict.fromkeys(args.instance):
        sysid = inst + 1
        vehicles[sysid] = VehicleLogger(sysid, open_writer(inst), republish if links else None, links,
                                        reopen=lambda inst=inst: open_writer(inst),
                                        min_file_s=args.min_file_s, rotate_s=args.rotate_s)
        # A ring inside Zenoh, not a Python callback: zenoh-python hands callbacks to a thread of
        # its own, with no bound we set, and our old inbox behind it was a second queue. The ring
        # keeps memory bounded in one place; what it overwrites shows up as batch-seq gaps. (The soak's 2.4 GiB was
        # Zenoh's shared memory, see autopilot.io.zenoh_config.SHARED_MEMORY, not this queue.)
        # REMOTE only: our own republished JSON and acks must not take the ring's room.
        subscribers[sysid] = session.declare_subscriber(f"marscoax/{sysid}/**",
                                                        zenoh.handlers.RingChannel(args.queue),
                                                        allowed_origin=zenoh.Locality.REMOTE)
        entities.append(subscribers[sysid])
        acks[sysid] = AckPublisher(session.declare_publisher(
            f"marscoax/{sysid}/logger/ack", encoding=zenoh.Encoding.APPLICATION_JSON, express=True,
            allowed_destination=zenoh.Locality.REMOTE))
        entities.append(acks[sysid].publisher)
        entities.append(session.liveliness().declare_token(f"marscoax/{sysid}/logger"))
    for sysid, v in vehicles.items():
        status = query_status(session, sysid, timeout_s=0.5)
        if status:
            v.writer.add_metadata("status", status)

    def service(budget: int) -> int:
        """Handle up to ``budget`` samples per vehicle; returns how many were handled."""
        handled = 0
        for sysid, sub in subscribers.items():
            v = vehicles[sysid]
            for _ in range(budget):
                sample = sub.try_recv()
                if sample is None:
                    break
                v.handle(str(sample.key_expr), sample.payload.to_bytes())
                handled += 1
            acks[sysid].maybe_send(v.acked_seq, time.monotonic())
        return handled

    try:
        while not stop.is_set():
            if service(SERVICE_BUDGET) == 0:
                time.sleep(IDLE_SLEEP_S)
            for v in vehicles.values():
                v.writer.tick()
    finally:
        # what already arrived is written before the files close
        while service(1024):
            pass
        for e in entities:
            try:
                e.undeclare()
            except Exception:
                pass
        for sysid, v in vehicles.items():
            v.close(query_status(session, sysid, timeout_s=0.3))
        for f in open_files.values():
            f.close()
        for lv in lives.values():
            lv.close()
        session.close()
        for sysid, v in vehicles.items():
            print(f"marscoax-logger: sysid {sysid} closed ({sum(v.writer.counts.values())} messages, "
                  f"lost batches {sum(v.lost_batches.values())}, bad samples {v.bad_samples}, "
                  f"files {v.files})", flush=True)
    return 0


class AckPublisher:
    """Tells the vehicle how far this logger has written (``marscoax/<S>/logger/ack``).

    Payload ``{"schema": "marscoax.logger_ack/1", "key": "tap/mavlink", "seq": N}``: the last
    frame batch written. A lockstep autopilot paces itself on it so that its log is complete
    (``autopilot.io.log_pacer``). Sent on progress, at most every ``period_s`` (wall).
    """

    def __init__(self, publisher: Any, period_s: float = 0.01) -> None:
        self.publisher = publisher
        self.period_s = period_s
        self._sent: int | None = None
        self._next = 0.0

    def maybe_send(self, seq: int | None, now: float) -> None:
        if seq is None or seq == self._sent or now < self._next:
            return
        self._sent = seq
        self._next = now + self.period_s
        try:
            self.publisher.put(json.dumps({"schema": "marscoax.logger_ack/1", "key": FRAMES_KEY, "seq": seq}))
        except Exception:  # a closing session; the ack is advisory
            pass


def _sysid_of(key: str) -> int:
    parts = key.split("/", 2)
    try:
        return int(parts[1])
    except (IndexError, ValueError):
        return -1


if __name__ == "__main__":
    sys.exit(main())
