"""MCAP flight log writer and recovery (design §5, "MCAP").

Pure I/O on a binary file object (tests round-trip through ``io.BytesIO``); used by the
``marscoax-logger`` process, never by the autopilot's control loop. Every message's
``log_time`` = ``publish_time`` = sim time in ns (``t_us * 1000``).

Channels (``L`` = hil|gcs, ``D`` = rx|tx as seen by the autopilot):

* ``/mavlink/L/D/raw`` - one MAVLink frame's wire bytes per message, no schema (schema id 0),
  message encoding ``mavlink2`` (the frame is self-describing with the common dialect).
* ``/mavlink/L/D/<MSGNAME>`` - the decoded message as JSON, schema ``mavlink.<MSGNAME>``
  (jsonschema generated from pymavlink's field table), plus ``t_us``.
* ``/<record>`` (e.g. ``/controller``) - one fixed-layout record per message as ROS 2 CDR
  (``t_us``, ``timestamp``, one float64 per field; ``gcs_tools.flightlog.record_codec``), schema
  ``marscoax_msgs/msg/<Record>`` (``ros2msg``); the field order is also in the channel metadata
  ``fields``. Logs from before held them as JSON; the log tools read both. The autopilot's ``/controller`` layout is
  ``marscoax_base.controller_record.CONTROLLER_FIELDS`` (the one the log tools read).
* ``/truth`` - the sim's truth decoded from HIL_STATE_QUATERNION (hil rx), converted to ENU/FLU
  (design §1), schema ``marscoax.truth``.
* ``/telemetry/<topic>`` - the autopilot's JSON telemetry exactly as received.
* ``/pose`` (``foxglove.PoseInFrame``, frame ``world``) and ``/tf`` (``foxglove.FrameTransform``
  world -> base_link), from the controller record's state, decimated to ``pose_rate_hz``.
* ``/reference_path`` (``foxglove.PosesInFrame``) - the recent reference trail (last 60 s at
  2 Hz, re-sent every 2 s); ``/planned_path`` - a planned path when one is published.
* ``/scene`` (``foxglove.SceneUpdate``, protobuf) - the airframe in ``base_link`` and the
  mission's waypoints, on a planned path and every 2 s.
* Metadata records: ``marscoax`` (software version, sysid, seed, ... as given), and whatever the
  caller adds (``mission``, ``parameters``, ``status``, ``logger``).

Channel metadata ``zenoh_key`` gives the key suffix (after ``marscoax/<sysid>/``) the data came
from, so ``marscoax log replay`` republishes on the original keys.

Crash safety: the mcap writer keeps the open chunk in memory, so a kill -9 loses it. Chunks are
small (``chunk_size``) and ``tick()`` (called on every 32nd write and by the logger's loop) closes
the chunk and flushes the file at least every ``flush_period_s``; a kill loses at most that.
``recover()`` stream-reads every complete record of a truncated file into a new indexed file.
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import IO, Any

from mcap.writer import Writer

from gcs_tools.flightlog import record_codec
from marscoax_base.controller_record import EULER_FIELDS, POSITION_FIELDS, REFERENCE_FIELDS
from marscoax_base.controller_record import TOPIC as CONTROLLER_TOPIC
from marscoax_base.frames import euler_enu_from_ned, euler_zyx_from_quat, frd_to_flu, ned_to_enu, quat_from_euler_zyx
from marscoax_base.geo import JEZERO_HOME, GeoPoint, geo_to_enu
from marscoax_base.json_safe import dumps as _dumps
from marscoax_base.json_safe import finite as _finite

_NO_T = object()  # write_mavlink: "the message had no t_us field"
_T_NS_END = 2**64

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {"type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE}},
    "foxglove.FrameTransform": {"type": "object", "properties": {
        "timestamp": _TIME, "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT}},
    "foxglove.PosesInFrame": {"type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"},
        "poses": {"type": "array", "items": _POSE}}},
}
_MAV_JSON_TYPES = {"char": "string", "float": "number", "double": "number"}


def foxglove_time(t_us: int) -> dict[str, int]:
    return {"sec": t_us // 1_000_000, "nsec": (t_us % 1_000_000) * 1000}


def quat_from_euler(phi: float, theta: float, psi: float) -> dict[str, float]:
    """Foxglove quaternion {x, y, z, w} of R = Rz(psi) Ry(theta) Rx(phi), the rotation of (A1)."""
    w, x, y, z = quat_from_euler_zyx(phi, theta, psi)
    return {"x": x, "y": y, "z": z, "w": w}


def _pose(pos: Sequence[float], euler: Sequence[float] = (0.0, 0.0, 0.0)) -> dict[str, Any]:
    return {"position": {"x": pos[0], "y": pos[1], "z": pos[2]}, "orientation": quat_from_euler(*euler)}


_MAV_CLASSES: dict[str, Any] = {}


def _mavlink_class(name: str) -> Any:
    """pymavlink's generated class of message type ``name`` (common dialect)."""
    if not _MAV_CLASSES:
        from pymavlink.dialects.v20 import common as mavlink2

        _MAV_CLASSES.update({cls.msgname: cls for cls in mavlink2.mavlink_map.values()})
    return _MAV_CLASSES[name]


def mavlink_json_schema(msg: Any) -> dict[str, Any]:
    """jsonschema of a pymavlink message type (a message, its class or its name) from its field
    table (arrays kept as arrays)."""
    cls = _mavlink_class(msg) if isinstance(msg, str) else msg
    props: dict[str, Any] = {"t_us": {"type": "integer"}, "mavpackettype": {"type": "string"}}
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        base = _MAV_JSON_TYPES.get(ftype, "integer")
        if base == "string" or lengths.get(name, 0) == 0:
            props[name] = {"type": base}
        else:
            props[name] = {"type": "array", "items": {"type": base}}
    return {"type": "object", "title": cls.msgname, "properties": props}


def truth_from_hil_state(msg: dict[str, Any], home: GeoPoint = JEZERO_HOME) -> dict[str, Any]:
    """ENU/FLU truth from a decoded HIL_STATE_QUATERNION (its ``to_dict()``; NED/FRD on the
    wire, design §1)."""
    t_us = int(msg["time_usec"])
    euler = euler_enu_from_ned(euler_zyx_from_quat(*msg["attitude_quaternion"]))
    pos = geo_to_enu(GeoPoint(msg["lat"] / 1e7, msg["lon"] / 1e7, msg["alt"] / 1000.0), home)
    return {
        "t_us": t_us,
        "timestamp": foxglove_time(t_us),
        "pos_enu_m": list(pos),
        "vel_enu_mps": list(ned_to_enu((msg["vx"] / 100.0, msg["vy"] / 100.0, msg["vz"] / 100.0))),
        "euler_rad": list(euler),
        "body_rate_flu_radps": list(frd_to_flu((msg["rollspeed"], msg["pitchspeed"], msg["yawspeed"]))),
    }


class _Chan:
    """One topic's channel in the file, its live channel (or None) and its message count."""

    __slots__ = ("file", "live", "count")

    def __init__(self, file: Any, live: Any) -> None:
        self.file, self.live, self.count = file, live, 0


class FlightLogWriter:
    """Write one flight's MCAP (see the module docstring for channels and crash safety).

    The file is written by foxglove-sdk's MCAP writer (its Rust core: ~1.5 µs a message here
    against ~5 µs for the pure-Python ``mcap`` writer, docs/logging.md); the ``mcap`` package
    reads it back everywhere (log tools, tests, recovery).

    Parameters
    ----------
    fileobj : binary, writable, seekable file object (a real file or ``io.BytesIO``).
    metadata : written as the ``marscoax`` metadata record (str -> str).
    chunk_size : bytes of uncompressed chunk data before a chunk is closed.
    compression_level : zstd level (1: on a 50 s H.3 log, 11.3 MB against 12.2 MB with the
        writer's default, at the same CPU within this machine's noise; docs/logging.md).
    flush_period_s : upper bound on the time data stays in memory (wall clock, ``clock``).
    pose_rate_hz : decimation of /pose and /tf from the controller record.
    live : an optional ``LiveView`` (gcs_tools.flightlog.live) that also gets the channels a
        person watches live (everything except the raw frames and the hil link's decoded
        frames); it must never block (it drops instead).
    """

    def __init__(self, fileobj: IO[bytes], metadata: dict[str, str], *, chunk_size: int = 256 * 1024,
                 flush_period_s: float = 0.5, pose_rate_hz: float = 50.0,
                 home: GeoPoint = JEZERO_HOME, clock: Callable[[], float] = time.monotonic,
                 compression: str = "zstd", compression_level: int = 1, live: Any = None) -> None:
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self._file = fileobj
        comp = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}
        self._fg = foxglove
        self._ctx = foxglove.Context()  # this file's channels only: a fresh context per file
        # compression_threads=0: zstd on this thread, so the logger never takes the vehicle's core
        self._w = foxglove.open_mcap(fileobj, context=self._ctx, writer_options=MCAPWriteOptions(
            compression=comp[compression], chunk_size=chunk_size, compression_threads=0, profile="",
            compression_level=compression_level))
        self._w.write_metadata("marscoax", {str(k): str(v) for k, v in metadata.items()})
        self._channels: dict[str, _Chan] = {}
        self._clock = clock
        self._flush_period_s = flush_period_s
        self._last_flush = clock()
        self._writes = 0
        self._pose_period_us = int(1e6 / pose_rate_hz)
        self._last_pose_us = -(10**18)
        self._home = home
        self._trail: deque[dict[str, Any]] = deque(maxlen=120)
        self._last_trail_us = -(10**18)
        self._last_trail_sent_us = -(10**18)
        self._raw_channels: dict[tuple[str, str], _Chan] = {}
        self._derive_index: dict[tuple[str, ...], tuple[Any, ...]] = {}
        self._waypoints: list[tuple[float, ...]] = []
        self.closed = False
        self._live = live

    # ---- channels ---------------------------------------------------------------------------
    def _channel(self, topic: str, encoding: str, schema_name: str, schema: dict[str, Any] | Any | None,
                 meta: dict[str, str] | None = None, live: bool = True) -> _Chan:
        """The channel of ``topic``; ``schema``: a jsonschema dict, or a ready ``foxglove.Schema``
        (the SDK's protobuf schemas), or None (no schema)."""
        ch = self._channels.get(topic)
        if ch is None:
            fg_schema = schema if schema is None or not isinstance(schema, dict) else self._fg.Schema(
                name=schema_name, encoding="jsonschema", data=_dumps(schema))
            # _create_channel: the SDK's public Channel refuses a channel without a schema, and
            # the raw frames have none (MCAP schema id 0, message encoding "mavlink2")
            file_ch = self._ctx._create_channel(topic, message_encoding=encoding, schema=fg_schema,
                                                metadata=meta or {})
            live_ch = None
            if live and self._live is not None:
                live_ch = self._live.channel(topic, encoding, fg_schema, meta or {})
            ch = self._channels[topic] = _Chan(file_ch, live_ch)
        return ch

    def _write(self, ch: _Chan, t_us: int, data: bytes) -> None:
        t_ns = int(t_us) * 1000
        if t_ns < 0:
            t_ns = 0
        elif t_ns >= _T_NS_END:  # MCAP times are u64 ns: refuse before the writer packs it
            raise ValueError(f"t_us {t_us} beyond the MCAP time range")
        ch.file.log(data, t_ns)
        ch.count += 1
        if ch.live is not None:
            ch.live.log(data, t_ns)
        self._writes += 1
        if not self._writes & 31:  # the clock every 32nd write (the logger's loop ticks too)
            self.tick()

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per channel topic."""
        return {t: c.count for t, c in self._channels.items() if c.count}

    # ---- writers ----------------------------------------------------------------------------
    def write_mavlink(self, t_us: int, link: str, direction: str, raw: bytes, msg: Any = None) -> None:
        """One frame: raw bytes, and if ``msg`` is given, its JSON. ``msg`` is the decoded frame
        as ``to_dict()`` gives it (``marscoax_base.mavlink_codec.FrameDecoder``) or a pymavlink
        message. A HIL_STATE_QUATERNION received on the hil link also becomes a /truth sample."""
        key = (link, direction)
        raw_ch = self._raw_channels.get(key)
        if raw_ch is None:
            raw_ch = self._raw_channels[key] = self._channel(
                f"/mavlink/{link}/{direction}/raw", "mavlink2", "", None,
                {"zenoh_key": "tap/mavlink", "link": link, "direction": direction}, live=False)
        self._write(raw_ch, t_us, raw if type(raw) is bytes else bytes(raw))
        if msg is None:
            return
        body = msg if isinstance(msg, dict) else msg.to_dict()
        name = body["mavpackettype"]
        topic = f"/mavlink/{link}/{direction}/{name}"
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channel(topic, "json", f"mavlink.{name}", mavlink_json_schema(name),
                               {"zenoh_key": f"mavlink/{name}", "link": link, "direction": direction},
                               live=link != "hil")  # the hil link's 250 Hz frames stay in the file
        # the stored JSON is the message plus its time, last; the caller's dict comes back as it
        # was (no copy per frame: t_us is added for the dump and taken out again)
        had = body.get("t_us", _NO_T)
        body["t_us"] = int(t_us)
        data = _dumps(body)
        if had is _NO_T:
            del body["t_us"]
        else:
            body["t_us"] = had
        self._write(ch, t_us, data)
        if name == "HIL_STATE_QUATERNION" and link == "hil" and direction == "rx":
            truth = truth_from_hil_state(body, self._home)
            tch = self._channel("/truth", "json", "marscoax.truth", {"type": "object"})
            self._write(tch, truth["t_us"], _dumps(truth))

    def write_record(self, topic: str, t_us: int, fields: Sequence[str], values: Sequence[float]) -> None:
        """One fixed-layout record on ``/<topic>`` as CDR (``record_codec``); the controller
        record also feeds /pose, /tf and the reference path."""
        if len(values) != len(fields):
            raise ValueError(f"/{topic}: {len(values)} values for {len(fields)} fields")
        self._record(topic, int(t_us), fields, record_codec.encode_record(t_us, values), values, b"")

    def write_record_raw(self, topic: str, t_us: int, fields: Sequence[str], doubles: bytes) -> None:
        """``write_record`` of values as the little-endian float64 bytes a Zenoh record batch
        carries (``zenoh_batch.decode_record_batch_raw``): stored without unpacking them."""
        if len(doubles) != 8 * len(fields):
            raise ValueError(f"/{topic}: {len(doubles)} bytes for {len(fields)} float64 fields")
        self._record(topic, int(t_us), fields, record_codec.encode_record_raw(t_us, doubles), None, doubles)

    def _record(self, topic: str, t_us: int, fields: Sequence[str], data: bytes,
                values: Sequence[float] | None, doubles: bytes) -> None:
        chan = f"/{topic}"
        ch = self._channels.get(chan)
        if ch is None:
            schema = self._fg.Schema(name=record_codec.schema_name(topic), encoding=record_codec.SCHEMA_ENCODING,
                                     data=record_codec.ros2msg_schema(fields).encode())
            ch = self._channel(chan, record_codec.ENCODING, "", schema,
                               {"zenoh_key": f"tap/{topic}", "fields": ",".join(fields)})
        self._write(ch, t_us, data)
        if topic == CONTROLLER_TOPIC:
            self._derive_from_controller(t_us, fields, values, doubles)

    def _derive_from_controller(self, t_us: int, fields: Sequence[str], values: Sequence[float] | None,
                                doubles: bytes) -> None:
        """/pose and /tf at ``pose_rate_hz``, the reference trail every 0.5 s and /reference_path
        and /scene every 2 s from controller records; ``values`` None: unpacked from ``doubles``
        only when one of them is due (most records need none)."""
        idx = self._derive_index.get(tuple(fields))
        if idx is None:
            at = {f: k for k, f in enumerate(fields)}
            idx = self._derive_index[tuple(fields)] = (
                tuple(at[f] for f in POSITION_FIELDS) if all(f in at for f in POSITION_FIELDS) else None,
                tuple(at.get(f) for f in EULER_FIELDS),
                tuple(at[f] for f in REFERENCE_FIELDS[:3]) if all(f in at for f in REFERENCE_FIELDS[:3]) else None,
                at.get(REFERENCE_FIELDS[3]))
        pos_i, euler_i, ref_i, ref_psi_i = idx
        pose_due = pos_i is not None and t_us - self._last_pose_us >= self._pose_period_us
        trail_due = ref_i is not None and t_us - self._last_trail_us >= 500_000
        sent_due = ref_i is not None and t_us - self._last_trail_sent_us >= 2_000_000
        if not (pose_due or trail_due or sent_due):
            return
        if values is None:
            values = record_codec.unpack_doubles(doubles)
        if pose_due:
            self._last_pose_us = t_us
            euler = tuple(values[k] if k is not None else 0.0 for k in euler_i)
            self.write_pose(t_us, tuple(values[k] for k in pos_i), euler)
        if trail_due:
            self._last_trail_us = t_us
            self._trail.append(_pose(tuple(values[k] for k in ref_i),
                                     (0.0, 0.0, values[ref_psi_i] if ref_psi_i is not None else 0.0)))
        if sent_due:
            self._last_trail_sent_us = t_us
            self._write_poses("/reference_path", t_us, list(self._trail))
            self.write_scene(t_us)  # re-sent: a viewer that joins late still sees the scene

    def write_pose(self, t_us: int, pos_enu_m: Sequence[float], euler_rad: Sequence[float]) -> None:
        """Vehicle pose as ``foxglove.PoseInFrame`` (/pose) and ``foxglove.FrameTransform`` (/tf)."""
        pose = _pose(pos_enu_m, euler_rad)
        ts = foxglove_time(t_us)
        ch = self._channel("/pose", "json", "foxglove.PoseInFrame", FOXGLOVE_SCHEMAS["foxglove.PoseInFrame"])
        self._write(ch, t_us, _dumps({"timestamp": ts, "frame_id": "world", "pose": pose}))
        ch = self._channel("/tf", "json", "foxglove.FrameTransform",
                           FOXGLOVE_SCHEMAS["foxglove.FrameTransform"])
        self._write(ch, t_us, _dumps({
            "timestamp": ts, "parent_frame_id": "world", "child_frame_id": "base_link",
            "translation": pose["position"], "rotation": pose["orientation"]}))

    def write_planned_path(self, t_us: int, points_enu_m: Iterable[Sequence[float]]) -> None:
        """A planned path (e.g. the mission's waypoints) as ``foxglove.PosesInFrame``; its points
        also become the waypoint markers of ``/scene``."""
        points = [tuple(float(v) for v in p) for p in points_enu_m]
        self._write_poses("/planned_path", t_us, [_pose(p) for p in points])
        self._waypoints = points
        self.write_scene(t_us)

    def write_scene(self, t_us: int) -> None:
        """``/scene`` (``foxglove.SceneUpdate``, protobuf): the airframe drawn in ``base_link``
        (a 14 cm body, a mast and two 1.2 m rotor discs: Ingenuity's proportions, a drawing only) and the mission's
        waypoints as spheres in ``world``."""
        from foxglove import messages as fm

        ts = fm.Timestamp(sec=t_us // 1_000_000, nsec=(t_us % 1_000_000) * 1000)

        def pose(x: float, y: float, z: float) -> Any:
            return fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=fm.Quaternion(x=0, y=0, z=0, w=1))

        grey, rotor = fm.Color(r=0.75, g=0.75, b=0.7, a=1.0), fm.Color(r=0.2, g=0.2, b=0.25, a=0.6)
        body = fm.SceneEntity(timestamp=ts, frame_id="base_link", id="airframe", frame_locked=True,
                              cubes=[fm.CubePrimitive(pose=pose(0, 0, 0), size=fm.Vector3(x=0.14, y=0.14, z=0.14),
                                                      color=grey)],
                              cylinders=[fm.CylinderPrimitive(pose=pose(0, 0, dz), size=fm.Vector3(
                                  x=1.2, y=1.2, z=0.01), bottom_scale=1.0, top_scale=1.0, color=rotor)
                                  for dz in (0.25, 0.35)] + [fm.CylinderPrimitive(
                                      pose=pose(0, 0, 0.17), size=fm.Vector3(x=0.02, y=0.02, z=0.3),
                                      bottom_scale=1.0, top_scale=1.0, color=grey)])
        entities = [body]
        if self._waypoints:
            wp = fm.Color(r=1.0, g=0.55, b=0.0, a=0.9)
            entities.append(fm.SceneEntity(
                timestamp=ts, frame_id="world", id="waypoints",
                spheres=[fm.SpherePrimitive(pose=pose(*p), size=fm.Vector3(x=0.3, y=0.3, z=0.3), color=wp)
                         for p in self._waypoints]))
        ch = self._channel("/scene", "protobuf", "foxglove.SceneUpdate", fm.SceneUpdate.get_schema())
        self._write(ch, t_us, fm.SceneUpdate(entities=entities).encode())

    def _write_poses(self, chan: str, t_us: int, poses: list[dict[str, Any]]) -> None:
        ch = self._channel(chan, "json", "foxglove.PosesInFrame", FOXGLOVE_SCHEMAS["foxglove.PosesInFrame"])
        self._write(ch, t_us, _dumps({"timestamp": foxglove_time(t_us), "frame_id": "world",
                                      "poses": poses}))

    def write_telemetry(self, topic: str, t_us: int, payload: bytes) -> None:
        """A JSON telemetry sample of ``marscoax/S/<topic>``, stored byte for byte."""
        chan = f"/telemetry/{topic}"
        ch = self._channel(chan, "json", f"marscoax.{topic}", {"type": "object"}, {"zenoh_key": topic})
        self._write(ch, t_us, bytes(payload))

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """A metadata record; values are stringified (JSON for non-strings)."""
        self._w.write_metadata(name, {str(k): v if isinstance(v, str) else json.dumps(_finite(v))
                                    for k, v in data.items()})

    # ---- flushing -----------------------------------------------------------------------
    def tick(self) -> None:
        """Close the chunk and flush the file if ``flush_period_s`` has passed."""
        now = self._clock()
        if now - self._last_flush >= self._flush_period_s:
            self.flush()

    def flush(self) -> None:
        self._last_flush = self._clock()
        self._w.flush()
        self._file.flush()

    def close(self) -> None:
        """Write the summary and footer (the file object stays open)."""
        if not self.closed:
            self.closed = True
            self._w.close()
            self._file.flush()


@dataclass(frozen=True)
class RecoverReport:
    """What ``recover`` kept and what it dropped (``intact``: a footer and nothing dropped)."""

    messages: int
    channels: int
    schemas: int
    metadata: int
    attachments: int
    chunks: int
    bytes_read: int
    end_time_ns: int
    had_footer: bool
    bytes_dropped: int = 0              # the incomplete (or unreadable) tail
    chunks_dropped: int = 0             # corrupt / oversized / CRC-failing chunks
    records_dropped: int = 0            # malformed top-level records
    messages_dropped: int = 0           # messages whose channel was never declared
    drop_reasons: tuple[str, ...] = ()  # the first few reasons, one line each

    @property
    def intact(self) -> bool:
        return (self.had_footer and not self.bytes_dropped and not self.chunks_dropped
                and not self.records_dropped and not self.messages_dropped)


def recover(src_path: str, dst_path: str) -> RecoverReport:
    """Rebuild ``src_path`` (possibly truncated by a kill, or damaged) into an indexed ``dst_path``.

    Streams one record at a time through ``gcs_tools.flightlog.log_check`` (bounded memory:
    a record and a decompressed chunk are capped), keeping every complete, well-formed record
    in order (schemas, channels, messages, metadata, attachments). Dropped and counted: a
    corrupt chunk (whole), a malformed record, a message on an undeclared channel, and the
    tail from the first incomplete or oversized record on (records cannot be re-synchronised
    after a bad length). The summary section is regenerated, not copied. Raises
    ``LogFileError`` when the file is not an MCAP log (empty, bad magic) or nothing in it is
    recoverable (then no output is left behind).
    """
    import os

    from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema

    from gcs_tools.flightlog.log_check import (
        OP_CHUNK,
        OP_DATA_END,
        OP_FOOTER,
        LogFileError,
        Truncated,
        chunk_records,
        file_size,
        parse_record,
        read_magic,
        walk_records,
    )

    schema_map: dict[int, int] = {}
    chan_map: dict[int, int] = {}
    n = {"messages": 0, "metadata": 0, "attachments": 0, "chunks": 0, "chunks_dropped": 0,
         "records_dropped": 0, "messages_dropped": 0}
    reasons: list[str] = []
    end_ns = 0
    had_footer = False
    in_summary = False

    def drop(kind: str, why: str) -> None:
        n[kind] += 1
        if len(reasons) < 5:
            reasons.append(why)

    with open(src_path, "rb") as src:
        size = file_size(src)
        read_magic(src)
        with open(dst_path, "wb") as out:
            w = Writer(out)
            w.start(profile="", library="marscoax-recover")

            def handle(rec: Any) -> None:
                nonlocal end_ns
                if isinstance(rec, Schema):
                    if rec.id not in schema_map:
                        schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    if rec.id not in chan_map:
                        chan_map[rec.id] = w.register_channel(
                            rec.topic, rec.message_encoding, schema_map.get(rec.schema_id, 0),
                            dict(rec.metadata))
                elif in_summary:
                    return  # indexes and statistics: regenerated by the writer
                elif isinstance(rec, Message):
                    if rec.channel_id not in chan_map:
                        drop("messages_dropped", f"message on undeclared channel {rec.channel_id}")
                        return
                    w.add_message(chan_map[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                                  rec.sequence)
                    n["messages"] += 1
                    end_ns = max(end_ns, rec.log_time)
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata))
                    n["metadata"] += 1
                elif isinstance(rec, Attachment):
                    w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                    n["attachments"] += 1

            end = size
            try:
                for raw in walk_records(src, size):
                    if raw.opcode == OP_FOOTER:
                        had_footer = True
                        break
                    if raw.opcode == OP_DATA_END:
                        in_summary = True
                        continue
                    try:
                        rec = parse_record(raw.opcode, raw.body)
                        if raw.opcode != OP_CHUNK:
                            handle(rec)
                            continue
                        if in_summary:
                            continue
                        inner = [parse_record(op, body) for op, body in chunk_records(rec)]
                    except LogFileError as exc:
                        drop("chunks_dropped" if raw.opcode == OP_CHUNK else "records_dropped",
                             f"offset {raw.offset}: {exc}")
                        continue
                    assert isinstance(rec, Chunk)
                    n["chunks"] += 1
                    for r in inner:
                        handle(r)
            except Truncated as exc:
                end = exc.offset
            except LogFileError as exc:  # an oversized record: nothing after it can be trusted
                end = src.tell()
                reasons.append(str(exc))
            else:
                end = src.tell()
            w.finish()
    kept = n["messages"] + n["metadata"] + n["attachments"] + len(chan_map) + len(schema_map)
    if kept == 0:
        os.remove(dst_path)
        why = "; ".join(reasons) or f"{size - end} bytes of incomplete records"
        raise LogFileError(f"nothing recoverable ({why})")
    return RecoverReport(messages=n["messages"], channels=len(chan_map), schemas=len(schema_map),
                         metadata=n["metadata"], attachments=n["attachments"], chunks=n["chunks"],
                         bytes_read=end, end_time_ns=end_ns, had_footer=had_footer,
                         bytes_dropped=size - end if not had_footer else 0,
                         chunks_dropped=n["chunks_dropped"], records_dropped=n["records_dropped"],
                         messages_dropped=n["messages_dropped"], drop_reasons=tuple(reasons))
