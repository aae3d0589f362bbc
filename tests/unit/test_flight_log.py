"""FlightLogWriter round trips through memory and disk; recover() after truncation; batch codec."""

from __future__ import annotations

import io
import json
import math
import struct

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as mavlink2

from gcs_tools.flightlog.flight_log import FlightLogWriter, quat_from_euler, recover
from gcs_tools.flightlog.record_codec import decode_record
from marscoax_base.controller_record import CONTROLLER_FIELDS
from marscoax_base.geo import JEZERO_HOME, enu_to_geo, to_e7
from marscoax_base.zenoh_batch import (
    BatchFormatError,
    decode_frame_batch,
    decode_record_batch,
    encode_frame_batch,
    encode_record_batch,
)


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _controller_values(k: int) -> tuple[float, ...]:
    vals = dict.fromkeys(CONTROLLER_FIELDS, 0.0)
    vals.update(x_m=3.0 + 0.01 * k, y_m=0.002 * k, z_m=1.0, ref_x_m=3.0 + 0.01 * k + 0.1,
                ref_y_m=0.002 * k, ref_z_m=1.05, phi_rad=0.1, theta_rad=-0.05, psi_rad=0.3)
    return tuple(vals[f] for f in CONTROLLER_FIELDS)


def _write_flight(buf: io.BytesIO, n: int = 200, clock: FakeClock | None = None) -> FlightLogWriter:
    mav = mavlink2.MAVLink(None, 1, 1)
    w = FlightLogWriter(buf, {"sysid": "1", "seed": "7"}, clock=clock or FakeClock(), chunk_size=4096)
    pos = (2.0, -1.0, 5.0)
    geo = enu_to_geo(pos, JEZERO_HOME)
    for k in range(n):
        t_us = 10_000 * k
        if clock is not None:
            clock.t = k * 0.01
        w.write_record("controller", t_us, CONTROLLER_FIELDS, _controller_values(k))
        hb = mavlink2.MAVLink_heartbeat_message(2, 8, 0, 0, 4, 3)
        w.write_mavlink(t_us, "gcs", "tx", hb.pack(mav), hb)
        hs = mavlink2.MAVLink_hil_state_quaternion_message(
            t_us, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, to_e7(geo.lat_deg), to_e7(geo.lon_deg),
            int(round(geo.alt_m * 1000)), 100, 200, -50, 0, 0, 0, 0, 0)
        raw = hs.pack(mav)
        w.write_mavlink(t_us, "hil", "rx", raw, mav.decode(bytearray(raw)))
    return w


def test_round_trip_indexed_reader_sees_exact_schemas_and_times() -> None:
    buf = io.BytesIO()
    w = _write_flight(buf)
    w.close()
    buf.seek(0)
    reader = make_reader(buf)
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    schema_names = {s.name for s in summary.schemas.values()}
    assert {"foxglove.PoseInFrame", "foxglove.FrameTransform", "foxglove.PosesInFrame",
            "mavlink.HEARTBEAT", "mavlink.HIL_STATE_QUATERNION", "marscoax_msgs/msg/Controller",
            "marscoax.truth"} <= schema_names
    for s in summary.schemas.values():
        if s.name == "foxglove.SceneUpdate":  # the SDK's protobuf schema (a FileDescriptorSet)
            assert s.encoding == "protobuf" and s.data
            continue
        if s.name == "marscoax_msgs/msg/Controller":  # CDR records (record_codec)
            lines = s.data.decode().splitlines()
            assert s.encoding == "ros2msg" and lines[:3] == ["int64 t_us", "builtin_interfaces/Time timestamp",
                                                               f"float64 {CONTROLLER_FIELDS[0]}"]
            assert len([ln for ln in lines if ln.startswith("float64 ")]) == len(CONTROLLER_FIELDS)
            continue
        assert s.encoding == "jsonschema"
        json.loads(s.data)
    assert "foxglove.SceneUpdate" in schema_names
    topics = {c.topic: c for c in summary.channels.values()}
    assert topics["/mavlink/gcs/tx/raw"].schema_id == 0
    counts = {topics_id: n for topics_id, n in summary.statistics.channel_message_counts.items()}
    by_topic = {summary.channels[cid].topic: n for cid, n in counts.items()}
    assert by_topic["/controller"] == 200
    assert by_topic["/mavlink/hil/rx/HIL_STATE_QUATERNION"] == 200
    assert by_topic["/truth"] == 200
    # pose decimated to 50 Hz from a 100 Hz record
    assert by_topic["/pose"] == 100 and by_topic["/tf"] == 100

    buf.seek(0)
    poses = []
    wanted = ["/pose", "/truth", "/controller"]
    for _schema, channel, message in make_reader(buf).iter_messages(topics=wanted):
        if channel.topic == "/controller":
            assert channel.message_encoding == "cdr"
            t_us, values = decode_record("cdr", CONTROLLER_FIELDS, message.data)
            sec, nsec = struct.unpack_from("<iI", message.data, 12)
            assert message.log_time == t_us * 1000 == sec * 10**9 + nsec
            assert values == pytest.approx(_controller_values(t_us // 10_000))
            continue
        body = json.loads(message.data)
        if channel.topic == "/pose":
            ts = body["timestamp"]
            assert message.log_time == ts["sec"] * 10**9 + ts["nsec"]
            poses.append(body)
        elif channel.topic == "/truth":
            assert body["pos_enu_m"] == pytest.approx([2.0, -1.0, 5.0], abs=0.02)
            assert body["vel_enu_mps"] == pytest.approx([2.0, 1.0, 0.5])
            assert body["euler_rad"][2] == pytest.approx(math.pi / 2)  # yaw_ned 0 = north
    q = poses[0]["pose"]["orientation"]
    assert q == pytest.approx(quat_from_euler(0.1, -0.05, 0.3))
    assert sum(v * v for v in q.values()) == pytest.approx(1.0)
    buf.seek(0)
    meta = {m.name: m.metadata for m in make_reader(buf).iter_metadata()}
    assert meta["marscoax"]["seed"] == "7"


def test_quaternion_matches_rotation_of_a1() -> None:
    # R e3 must be the thrust direction of (A1).
    phi, theta, psi = 0.2, -0.3, 1.1
    q = quat_from_euler(phi, theta, psi)
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    r13 = 2 * (x * z + w * y)
    r23 = 2 * (y * z - w * x)
    r33 = 1 - 2 * (x * x + y * y)
    cps, sps = math.cos(psi), math.sin(psi)
    assert r13 == pytest.approx(cps * math.sin(theta) * math.cos(phi) + sps * math.sin(phi))
    assert r23 == pytest.approx(sps * math.sin(theta) * math.cos(phi) - cps * math.sin(phi))
    assert r33 == pytest.approx(math.cos(theta) * math.cos(phi))


def test_recover_truncated_file_keeps_flushed_data(tmp_path) -> None:
    clock = FakeClock()
    path = tmp_path / "flight.mcap"
    with open(path, "wb") as f:
        # kept referenced: an unreferenced writer closes itself (footer) when collected
        dying = _write_flight(f, n=300, clock=clock)  # flushes every 0.5 s of fake clock = 50 samples
        f.flush()
        size = f.tell()
        # no close(): the process "dies" here, with the open chunk only in memory
        data = path.read_bytes()
    assert len(data) == size
    cut = path.with_name("cut.mcap")
    cut.write_bytes(data[: len(data) - 7])  # also tear the last record
    with pytest.raises(McapError):
        list(make_reader(open(cut, "rb")).iter_messages())  # no footer: the indexed reader fails
    out = tmp_path / "fixed.mcap"
    rep = recover(str(cut), str(out))
    assert not rep.had_footer and rep.bytes_dropped > 0
    with open(out, "rb") as f:
        reader = make_reader(f)
        ctl = [decode_record(c.message_encoding, c.metadata["fields"].split(","), m.data)[0]
               for _, c, m in reader.iter_messages(topics=["/controller"])]
    # everything up to the last flush (>= 0.5 s of fake wall time before the end) survives, in order
    assert ctl == sorted(ctl) and ctl[0] == 0
    assert ctl[-1] >= (300 - 1 - 50 - 1) * 10_000
    assert len(ctl) == len(set(ctl)) == ctl[-1] // 10_000 + 1
    assert rep.end_time_ns >= ctl[-1] * 1000
    assert not dying.closed  # it never wrote its footer: the file above was truly torn


def test_recover_intact_file_is_lossless(tmp_path) -> None:
    path = tmp_path / "ok.mcap"
    with open(path, "wb") as f:
        _write_flight(f, n=50).close()
    rep = recover(str(path), str(tmp_path / "copy.mcap"))
    with open(path, "rb") as a, open(tmp_path / "copy.mcap", "rb") as b:
        sa, sb = make_reader(a).get_summary(), make_reader(b).get_summary()
        assert sa.statistics.message_count == sb.statistics.message_count == rep.messages
    assert rep.had_footer


def test_frame_batch_round_trip_and_rejects_garbage() -> None:
    frames = [(123, "hil", "rx", b"\xfd\x01\x02"), (2**40, "gcs", "tx", b"")]
    seq, back = decode_frame_batch(encode_frame_batch(7, frames))
    assert seq == 7 and back == frames
    with pytest.raises(BatchFormatError):
        decode_frame_batch(b"\x09" + encode_frame_batch(0, frames)[1:])
    with pytest.raises(BatchFormatError):
        decode_frame_batch(encode_frame_batch(0, frames)[:-4])


def test_record_batch_round_trip_exact_floats() -> None:
    recs = [(10, (0.1, -2.5e-9, math.pi)), (20, (1.0, 2.0, 3.0))]
    seq, names, back = decode_record_batch(encode_record_batch(3, ("a", "b", "c"), recs))
    assert (seq, names, back) == (3, ("a", "b", "c"), recs)
    with pytest.raises(BatchFormatError):
        decode_record_batch(encode_record_batch(3, ("a", "b", "c"), recs)[:-1])


def test_non_finite_mavlink_fields_become_null_every_time_and_text_stays_text() -> None:
    mav = mavlink2.MAVLink(None, 1, 200)
    nan = math.nan
    odo = [mavlink2.MAVLink_odometry_message(k, 1, 1, 1.0 * k, 2.0, -3.0, [1.0, 0.0, 0.0, 0.0], 0.5, 0.0, 0.0,
                                             0.0, 0.0, math.inf if k == 2 else 0.1, [nan] * 21, [nan] * 21, 0, 0, 0)
           for k in range(3)]
    text = mavlink2.MAVLink_statustext_message(6, b"NaN in Infinity", 0, 0)
    buf = io.BytesIO()
    w = FlightLogWriter(buf, {})
    for k, msg in enumerate(odo):
        msg.pack(mav)
        w.write_mavlink(1000 * k, "hil", "rx", msg.get_msgbuf(), msg)
    text.pack(mav)
    w.write_mavlink(5000, "gcs", "tx", text.get_msgbuf(), text)
    w.close()
    buf.seek(0)
    bodies = {}
    for _s, channel, message in make_reader(buf).iter_messages():
        if not channel.topic.endswith("/raw"):
            # strict JSON: a bare NaN/Infinity token would not parse
            body = json.loads(message.data, parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
            bodies.setdefault(channel.topic, []).append(body)
    odos = bodies["/mavlink/hil/rx/ODOMETRY"]
    assert [b["x"] for b in odos] == [0.0, 1.0, 2.0]
    assert all(b["pose_covariance"] == [None] * 21 for b in odos)
    assert [b["yawspeed"] for b in odos] == [0.1, 0.1, None]
    assert bodies["/mavlink/gcs/tx/STATUSTEXT"][0]["text"] == "NaN in Infinity"
