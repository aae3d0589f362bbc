"""VehicleLogger (the logger's per-vehicle core) without sockets: what it republishes, what it
acknowledges, how it counts lost batches and publisher restarts."""

from __future__ import annotations

import io

from pymavlink.dialects.v20 import common as mavlink2

from gcs_tools.flightlog.flight_log import FlightLogWriter
from gcs_tools.flightlog.logger import AckPublisher, VehicleLogger, build_parser
from marscoax_base.zenoh_batch import encode_frame_batch

MAV = mavlink2.MAVLink(None, 1, 1)


def _frames(k: int) -> list[tuple[int, str, str, bytes]]:
    act = mavlink2.MAVLink_hil_actuator_controls_message(k, [3.71] + [0.0] * 15, 128, 1).pack(MAV)
    hb = mavlink2.MAVLink_heartbeat_message(2, 8, 128, 0, 4, 3).pack(MAV)
    return [(k, "hil", "tx", act), (k, "gcs", "tx", hb)]


def _logger(links: tuple[str, ...]) -> tuple[VehicleLogger, list[str]]:
    out: list[str] = []
    v = VehicleLogger(1, FlightLogWriter(io.BytesIO(), {}), lambda key, _p: out.append(key), links)
    return v, out


def test_default_republishes_only_the_ground_link() -> None:
    args = build_parser().parse_args(["--instance", "0"])
    links = {"all": ("hil", "gcs"), "gcs": ("gcs",), "none": ()}[args.republish]
    v, out = _logger(links)
    v.handle("marscoax/1/tap/mavlink", encode_frame_batch(0, _frames(0)))
    assert out == ["marscoax/1/mavlink/HEARTBEAT"]
    assert v.writer.counts["/mavlink/hil/tx/HIL_ACTUATOR_CONTROLS"] == 1  # the log has it all the same


def test_acked_seq_follows_written_frame_batches_and_gaps_are_counted() -> None:
    v, _ = _logger(())
    assert v.acked_seq is None
    v.handle("marscoax/1/tap/mavlink", encode_frame_batch(7, _frames(1)))
    assert v.acked_seq == 7
    v.handle("marscoax/1/tap/mavlink", encode_frame_batch(10, _frames(2)))  # 8 and 9 never came
    assert v.acked_seq == 10 and v.lost_batches == {"tap/mavlink": 2}
    v.handle("marscoax/1/tap/mavlink", encode_frame_batch(0, _frames(3)))  # a new autopilot
    assert v.acked_seq == 0 and v.publisher_restarts == 1 and v.lost_batches == {"tap/mavlink": 2}
    v.handle("marscoax/1/tap/mavlink", b"\x01\x01garbage")
    assert v.bad_batches == 1 and v.acked_seq == 0  # a batch it could not write is not acknowledged
    v.handle("marscoax/2/tap/mavlink", encode_frame_batch(50, _frames(4)))  # another vehicle's key
    assert v.acked_seq == 0


class _Pub:
    def __init__(self) -> None:
        self.sent: list[str] = []

    def put(self, payload: str) -> None:
        self.sent.append(payload)


def test_acks_are_sent_on_progress_and_rate_limited() -> None:
    pub = _Pub()
    a = AckPublisher(pub, period_s=0.01)
    a.maybe_send(None, 0.0)
    a.maybe_send(3, 0.0)
    a.maybe_send(3, 1.0)     # no progress: nothing to say
    a.maybe_send(4, 0.005)   # progress, but within the period
    a.maybe_send(5, 0.02)
    assert [p.count('"seq": ') for p in pub.sent] == [1, 1]
    assert '"seq": 3' in pub.sent[0] and '"seq": 5' in pub.sent[1]


def test_a_new_autopilot_process_starts_a_new_log_file() -> None:
    from mcap.reader import make_reader

    bufs: list[io.BytesIO] = []

    def reopen() -> FlightLogWriter:
        bufs.append(io.BytesIO())
        return FlightLogWriter(bufs[-1], {})

    first = reopen()
    v = VehicleLogger(1, first, None, (), reopen=reopen, min_file_s=0.0)
    for seq in range(3):  # flight 1: batches 0..2
        v.handle("marscoax/1/tap/mavlink", encode_frame_batch(seq, _frames(1000 * seq)))
    v.handle("marscoax/1/tap/mavlink", encode_frame_batch(5, _frames(4000)))  # 3, 4 lost
    for seq in range(2):  # flight 2: a new process, seq from 0, sim time from 0
        v.handle("marscoax/1/tap/mavlink", encode_frame_batch(seq, _frames(10 * seq)))
    v.close()
    assert v.files == 2 and len(bufs) == 2 and first.closed
    per_file = []
    for b in bufs:
        b.seek(0)
        r = make_reader(b)
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        times = [m.log_time for _s, c, m in r.iter_messages(log_time_order=False) if c.topic.endswith("/raw")]
        per_file.append((times, meta["logger"]))
    (t1, m1), (t2, m2) = per_file
    assert t1 == [0, 0, 1_000_000, 1_000_000, 2_000_000, 2_000_000, 4_000_000, 4_000_000]
    assert t2 == [0, 0, 10_000, 10_000]
    assert m1["lost_batches"] == '{"tap/mavlink": 2}' and m2["lost_batches"] == "{}"
    assert m1["publisher_restarts"] == "0" and m2["publisher_restarts"] == "0"


# ---- issue 13, finding 6: one hostile sample must not stop the logger -----------------------
class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_hostile_telemetry_is_counted_and_dropped() -> None:
    """Old code: a JSON list on ``pose`` raised AttributeError and an infinite ``t_us``
    OverflowError out of ``handle`` (the logger process exited)."""
    v, _ = _logger(())
    hostile = [b"[1, 2, 3]", b'{"t_us": Infinity}', b'{"t_us": 1e300}', b'{"t_us": -5}', b'"text"',
               b'{"t_us": "soon"}', b"\xff\xfe", b"", b'{"t_us": true}', b"[" * 100_000,
               b'{"t_us": 1, "poses_enu_m": [[1, 2]]}', b'{"t_us": 1, "poses_enu_m": 7}']
    for payload in hostile:
        v.handle("marscoax/1/path" if b"poses" in payload else "marscoax/1/pose", payload)
    assert v.bad_samples == len(hostile)
    v.handle("marscoax/1/pose", b'{"t_us": 5, "pos_enu_m": [1, 2, 3]}')
    v.handle("marscoax/1/tap/mavlink", encode_frame_batch(0, [(2**62, "gcs", "tx", b"\xfd")]))
    assert v.bad_samples == len(hostile) + 1  # a time beyond the MCAP range
    v.close()
    assert v.writer.counts == {"/telemetry/pose": 1}


def test_backwards_sequences_cannot_open_a_file_each() -> None:
    """Old code: 300 frame batches whose seq goes back opened 301 files. Rule: a restart (seq
    back below RESTART_SEQ_MAX) rotates only when the file is >= min_file_s old; any other
    backward seq is counted in the current file."""
    from gcs_tools.flightlog.logger import RESTART_SEQ_MAX

    clock = _Clock()
    opened: list[FlightLogWriter] = []

    def reopen() -> FlightLogWriter:
        opened.append(FlightLogWriter(io.BytesIO(), {}))
        return opened[-1]

    v = VehicleLogger(1, reopen(), None, (), reopen=reopen, min_file_s=10.0, clock=clock)
    for k in range(300):  # 300 samples in 3 s: 150 steps back, then 150 alternating restarts
        clock.t = k * 0.01
        seq = 5000 - k if k < 150 else k % 2
        v.handle("marscoax/1/tap/mavlink", encode_frame_batch(seq, _frames(k)))
    assert v.files == 1 and len(opened) == 1
    assert v.seq_regressions == 149 and v.publisher_restarts == 75
    for k in range(300):  # the same for 300 s: at most one new file per 10 s
        clock.t = 3.0 + k
        v.handle("marscoax/1/tap/mavlink", encode_frame_batch(k % 2, _frames(k)))
    assert v.files <= 1 + 300 // 10 + 1
    assert RESTART_SEQ_MAX < 4850  # the backward steps above never counted as restarts
    v.handle("marscoax/1/tap/other", encode_frame_batch(0, _frames(1)))  # other keys never rotate


def test_parameter_values_at_arming_and_changes_go_to_the_metadata() -> None:
    """Issue 19: the log held parameters only when a ground station had downloaded them."""
    import json as _json

    from mcap.reader import make_reader

    buf = io.BytesIO()
    v = VehicleLogger(1, FlightLogWriter(buf, {}), None, ())
    boot = {"values": {"POS_C1": 0.5, "MAX_TILT_DEG": 75.0}, "changed": {}, "gains": {"c1": 0.5}}
    for t_us, event, values, changed in ((0, "boot", boot["values"], boot["values"]),
                                         (2_000_000, "change", {"POS_C1": 0.6, "MAX_TILT_DEG": 75.0},
                                          {"POS_C1": 0.6}),
                                         (3_500_000, "arming", {"POS_C1": 0.6, "MAX_TILT_DEG": 75.0}, {})):
        body = {"t_us": t_us, "event": event, "values": values, "changed": changed, "gains": {"c1": values["POS_C1"]}}
        v.handle("marscoax/1/params", _json.dumps(body).encode())
    v.close()
    buf.seek(0)
    meta = {m.name: dict(m.metadata) for m in make_reader(buf).iter_metadata()}
    assert _json.loads(meta["parameters_at_arming"]["3.500"]) == {"POS_C1": 0.6, "MAX_TILT_DEG": 75.0}
    assert _json.loads(meta["parameter_changes"]["2.000"]) == {"POS_C1": 0.6}
    assert _json.loads(meta["parameters_at_start"]["POS_C1"]) == 0.5
    assert _json.loads(meta["gains"]["c1"]) == 0.6
