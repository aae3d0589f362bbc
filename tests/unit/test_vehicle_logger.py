"""VehicleLogger (the logger's per-vehicle core) without sockets: what it republishes, what it
acknowledges, how it counts lost batches and publisher restarts."""

from __future__ import annotations

import io

from pymavlink.dialects.v20 import common as mavlink2

from autopilot.flight_log import FlightLogWriter
from autopilot.zenoh_bridge import encode_frame_batch
from gcs_tools.logger import AckPublisher, VehicleLogger, build_parser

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
