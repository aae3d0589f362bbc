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
    v = VehicleLogger(1, first, None, (), reopen=reopen)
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
