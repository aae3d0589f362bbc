"""Vehicle-side mission protocol: exact message sequences, atomic upload, timeouts (fake clock).

Every message goes through the wire: the ground station's codec packs it and the vehicle's
parser decodes it (so source ids are real), and every reply is packed and decoded back.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.guidance.mission import Cmd, Frame, MissionLimits, MissionResult, item_at_enu
from autopilot.records import MissionItem
from autopilot.services.mission_protocol import MissionProtocol, ProtocolTiming
from marscoax_base.geo import JEZERO_HOME, to_e7
from marscoax_base.wire import api_port

SYSID, COMPID = 1, 1
GCS_SYS, GCS_COMP = 255, 190
ADDR = ("127.0.0.1", api_port(0))
NAN = math.nan


class Wire:
    """A ground station's codec plus parsers for both directions."""

    def __init__(self, sysid: int = GCS_SYS, compid: int = GCS_COMP) -> None:
        self.gcs = mavlink2.MAVLink(None, sysid, compid)
        self.to_vehicle = mavlink2.MAVLink(None, 0, 0)
        self.to_gcs = mavlink2.MAVLink(None, 0, 0)
        self.vehicle_codec = mavlink2.MAVLink(None, SYSID, COMPID)

    def send(self, msg) -> mavlink2.MAVLink_message:
        out = self.to_vehicle.parse_buffer(msg.pack(self.gcs))
        assert out is not None and len(out) == 1
        return out[0]

    def back(self, msgs) -> list:
        decoded = []
        for m in msgs:
            got = self.to_gcs.parse_buffer(m.pack(self.vehicle_codec))
            assert got is not None and len(got) == 1
            decoded.append(got[0])
        return decoded


class Harness:
    def __init__(self, limits: MissionLimits | None = None, timing: ProtocolTiming | None = None) -> None:
        self.changes: list[list[MissionItem]] = []
        self.currents: list[int] = []
        self.proto = MissionProtocol(SYSID, COMPID, limits or MissionLimits(), lambda: JEZERO_HOME,
                                     timing=timing, on_mission_changed=self.changes.append,
                                     on_current_changed=self.currents.append)
        self.wire = Wire()
        self.g = self.wire.gcs

    def rx(self, msg, now_s: float = 0.0, wire: Wire | None = None, addr=ADDR) -> list:
        w = wire or self.wire
        return w.back(self.proto.handle(w.send(msg), now_s, addr))

    def tick(self, now_s: float) -> list:
        return self.wire.back(self.proto.tick(now_s))

    def item_msg(self, item: MissionItem, g=None):
        g = g or self.g
        return g.mission_item_int_encode(SYSID, COMPID, item.seq, item.frame, item.command, item.current,
                                         item.autocontinue, item.param1, item.param2, item.param3,
                                         item.param4, item.x, item.y, item.z, item.mission_type)

    def upload(self, items, now_s: float = 0.0) -> list:
        """Answer requests in order like a ground station; stop at the vehicle's ACK."""
        out = self.rx(self.g.mission_count_encode(SYSID, COMPID, len(items), 0), now_s)
        for it in items:
            out = self.rx(self.item_msg(it), now_s)
            if "MISSION_ACK" in types(out):
                break
        return out


def types(msgs) -> list[str]:
    """Message types, with a run of STATUSTEXT chunks shown as one STATUSTEXT."""
    out: list[str] = []
    for m in msgs:
        if not (m.get_type() == "STATUSTEXT" and out and out[-1] == "STATUSTEXT"):
            out.append(m.get_type())
    return out


def text_of(msgs) -> str:
    return "".join(m.text for m in msgs if m.get_type() == "STATUSTEXT")


def mission(n_wp: int = 3, z: float = 2.0) -> list[MissionItem]:
    items = [item_at_enu(0, Cmd.NAV_TAKEOFF, (0.0, 0.0, 1.0), JEZERO_HOME, (0.0, 0.0, 0.0, NAN))]
    for k in range(n_wp):
        items.append(item_at_enu(k + 1, Cmd.NAV_WAYPOINT, (2.0 * k, 1.0, z), JEZERO_HOME))
    items.append(item_at_enu(n_wp + 1, Cmd.NAV_LAND, (0.0, 0.0, 0.0), JEZERO_HOME))
    return items


def f32(v: float) -> float:
    import struct
    return struct.unpack("<f", struct.pack("<f", v))[0]


def same_item(a: MissionItem, b: MissionItem, ignore_current: bool = True) -> bool:
    def key(it: MissionItem):
        d = dataclasses.asdict(it)
        if ignore_current:
            d.pop("current")
        return {k: ("nan" if isinstance(v, float) and math.isnan(v) else
                    (f32(v) if isinstance(v, float) else v)) for k, v in d.items()}
    return key(a) == key(b)


def test_upload_exact_sequence_and_commit() -> None:
    h = Harness()
    items = mission(2)
    out = h.rx(h.g.mission_count_encode(SYSID, COMPID, len(items), 0))
    assert types(out) == ["MISSION_REQUEST_INT"]
    assert (out[0].seq, out[0].target_system, out[0].target_component) == (0, GCS_SYS, GCS_COMP)
    assert out[0].get_srcSystem() == SYSID and out[0].get_srcComponent() == COMPID
    for it in items[:-1]:
        out = h.rx(h.item_msg(it))
        assert types(out) == ["MISSION_REQUEST_INT"] and out[0].seq == it.seq + 1
        assert h.changes == [] and h.proto.items == []  # nothing committed mid-transfer
    out = h.rx(h.item_msg(items[-1]))
    assert types(out) == ["MISSION_ACK", "MISSION_CURRENT"]
    assert out[0].type == MissionResult.ACCEPTED and out[0].target_system == GCS_SYS
    assert out[1].seq == 0 and out[1].total == len(items)
    assert out[1].mission_state == mavlink2.MISSION_STATE_NOT_STARTED
    assert len(h.changes) == 1 and all(same_item(a, b) for a, b in zip(h.changes[0], items, strict=True))
    assert h.proto.counters.uploads_ok == 1 and not h.proto.busy


def test_download_exact_sequence() -> None:
    h = Harness()
    items = mission(2)
    h.upload(items)
    out = h.rx(h.g.mission_request_list_encode(SYSID, COMPID, 0))
    assert types(out) == ["MISSION_COUNT"] and out[0].count == len(items)
    assert out[0].target_system == GCS_SYS
    for it in items:
        got = h.rx(h.g.mission_request_int_encode(SYSID, COMPID, it.seq, 0))
        assert types(got) == ["MISSION_ITEM_INT"]
        m = got[0]
        assert (m.seq, m.frame, m.command, m.x, m.y) == (it.seq, it.frame, it.command, it.x, it.y)
        assert m.current == (1 if it.seq == 0 else 0)  # current item = first one after upload
        assert m.z == pytest.approx(it.z)
    assert h.rx(h.g.mission_ack_encode(SYSID, COMPID, 0, 0)) == []
    assert h.proto.counters.downloads_acked == 1
    bad = h.rx(h.g.mission_request_int_encode(SYSID, COMPID, len(items), 0))
    assert types(bad) == ["STATUSTEXT", "MISSION_ACK"] and bad[-1].type == MissionResult.INVALID_SEQUENCE


def test_clear_all_and_empty_count() -> None:
    h = Harness()
    h.upload(mission())
    out = h.rx(h.g.mission_clear_all_encode(SYSID, COMPID, 0))
    assert types(out) == ["MISSION_ACK", "MISSION_CURRENT"] and out[0].type == MissionResult.ACCEPTED
    assert out[1].total == 65535 and out[1].mission_state == mavlink2.MISSION_STATE_NO_MISSION
    assert h.proto.items == [] and h.changes[-1] == []
    h.upload(mission())
    out = h.rx(h.g.mission_count_encode(SYSID, COMPID, 0, 0))  # empty upload = clear (spec)
    assert types(out) == ["MISSION_ACK", "MISSION_CURRENT"] and out[0].type == MissionResult.ACCEPTED
    assert h.proto.items == [] and h.proto.counters.clears == 2
    assert types(h.rx(h.g.mission_request_list_encode(SYSID, COMPID, 0))) == ["MISSION_COUNT"]


def test_set_current() -> None:
    h = Harness()
    items = mission(3)
    h.upload(items)
    out = h.rx(h.g.mission_set_current_encode(SYSID, COMPID, 3))
    assert types(out) == ["MISSION_CURRENT"] and out[0].seq == 3
    assert h.proto.current_seq == 3 and h.currents == [3]
    out = h.rx(h.g.mission_set_current_encode(SYSID, COMPID, 99))
    assert types(out) == ["STATUSTEXT"] and "99" in text_of(out)
    assert h.proto.current_seq == 3 and h.currents == [3]
    ok, msgs = h.proto.set_current(1)  # what the commander calls for DO_SET_MISSION_CURRENT
    assert ok and h.wire.back(msgs)[0].seq == 1 and h.currents == [3, 1]
    msgs = h.proto.note_current(2)  # the navigator moving on: no callback
    assert h.wire.back(msgs)[0].seq == 2 and h.currents == [3, 1]
    h.proto.mission_state = mavlink2.MISSION_STATE_ACTIVE
    assert h.proto.mission_current_msg().mission_state == mavlink2.MISSION_STATE_ACTIVE
    ok, msgs = h.proto.set_current(-1, reset=True)  # DO_SET_MISSION_CURRENT(-1, 1): reset only
    assert ok and h.proto.current_seq == 2
    assert h.wire.back(msgs)[0].mission_state == mavlink2.MISSION_STATE_NOT_STARTED


def test_legacy_mission_item_upload_and_mission_request_download() -> None:
    h = Harness()
    items = mission(2)
    out = h.rx(h.g.mission_count_encode(SYSID, COMPID, len(items), 0))
    assert types(out) == ["MISSION_REQUEST_INT"]
    for it in items:
        legacy = h.g.mission_item_encode(SYSID, COMPID, it.seq, it.frame, it.command, 0, 1, it.param1,
                                         it.param2, it.param3, it.param4, it.x / 1e7, it.y / 1e7, it.z, 0)
        out = h.rx(legacy)
        if it.seq < len(items) - 1:
            assert types(out) == ["MISSION_REQUEST"] and out[0].seq == it.seq + 1
    assert types(out) == ["MISSION_ACK", "MISSION_CURRENT"] and out[0].type == 0
    # float degrees of float32 precision come back as degE7 within float32 rounding (~1e-6 deg)
    for got, want in zip(h.proto.items, items, strict=True):
        assert abs(got.x - want.x) <= 20 and abs(got.y - want.y) <= 40
    got = h.rx(h.g.mission_request_encode(SYSID, COMPID, 1, 0))
    assert types(got) == ["MISSION_ITEM"]
    assert got[0].x == pytest.approx(h.proto.items[1].x / 1e7, abs=1e-5)


def test_timeouts_resend_the_request_then_cancel() -> None:
    h = Harness()
    h.upload(mission(1))
    before = h.proto.items
    items = mission(3)
    h.rx(h.g.mission_count_encode(SYSID, COMPID, len(items), 0), now_s=10.0)
    h.rx(h.item_msg(items[0]), now_s=10.1)  # request for item 1 sent at 10.1
    assert h.tick(10.34) == []
    sent = []
    t = 10.35
    for _ in range(5):
        out = h.tick(t)
        assert types(out) == ["MISSION_REQUEST_INT"] and out[0].seq == 1
        assert h.tick(t + 0.2) == []
        sent.append(t)
        t += 0.25
    out = h.tick(t)
    assert types(out) == ["STATUSTEXT", "MISSION_ACK"]
    assert out[-1].type == MissionResult.OPERATION_CANCELLED and "item 1" in text_of(out)
    assert h.tick(t + 5) == [] and not h.proto.busy
    assert h.proto.items == before and len(h.changes) == 1
    c = h.proto.counters
    assert (c.request_retries, c.upload_timeouts, c.uploads_failed) == (5, 1, 1)


def test_progress_resets_the_retry_budget() -> None:
    h = Harness(timing=ProtocolTiming(item_timeout_s=1.0, max_retries=1))
    items = mission(3)
    h.rx(h.g.mission_count_encode(SYSID, COMPID, len(items), 0), now_s=0.0)
    t = 0.0
    for it in items:
        t += 1.0
        assert types(h.tick(t)) == ["MISSION_REQUEST_INT"]  # one retry per item, never a cancel
        t += 0.5
        out = h.rx(h.item_msg(it), now_s=t)
    assert out[0].type == MissionResult.ACCEPTED


@pytest.mark.parametrize("how", ["timeout", "gcs_cancel", "new_count", "bad_item", "download"])
def test_interrupted_upload_at_every_index_keeps_the_previous_mission(how: str) -> None:
    old = mission(2, z=3.0)
    new = mission(4, z=5.0)
    for k in range(len(new)):
        h = Harness()
        h.upload(old)
        stored = h.proto.items
        h.rx(h.g.mission_count_encode(SYSID, COMPID, len(new), 0), now_s=1.0)
        for it in new[:k]:
            h.rx(h.item_msg(it), now_s=1.0)
        if how == "timeout":
            for i in range(7):
                h.tick(2.0 + i)
        elif how == "gcs_cancel":
            assert h.rx(h.g.mission_ack_encode(SYSID, COMPID, MissionResult.OPERATION_CANCELLED, 0)) == []
        elif how == "new_count":
            out = h.rx(h.g.mission_count_encode(SYSID, COMPID, 2, 0), now_s=1.5)
            assert types(out) == ["MISSION_REQUEST_INT"] and out[0].seq == 0  # restarted
        elif how == "bad_item":
            out = h.rx(h.item_msg(dataclasses.replace(new[k], frame=4)))
            assert types(out) == ["STATUSTEXT", "MISSION_ACK"]
            assert out[-1].type == MissionResult.UNSUPPORTED_FRAME and f"item {k}" in text_of(out)
        elif how == "download":
            assert types(h.rx(h.g.mission_request_list_encode(SYSID, COMPID, 0))) == ["MISSION_COUNT"]
        assert h.proto.items == stored, (how, k)
        assert len(h.changes) == 1, (how, k)
        assert h.proto.counters.uploads_ok == 1
        # download still returns the old mission exactly
        count = h.rx(h.g.mission_request_list_encode(SYSID, COMPID, 0))[0]
        assert count.count == len(old)
        if how != "new_count":
            assert not h.proto.busy


def test_a_restarted_upload_completes_with_the_new_mission() -> None:
    h = Harness()
    h.upload(mission(2))
    new = mission(3, z=4.0)
    h.rx(h.g.mission_count_encode(SYSID, COMPID, 9, 0))
    h.rx(h.item_msg(mission(8)[0]))
    out = h.upload(new)
    assert out[0].type == MissionResult.ACCEPTED
    assert all(same_item(a, b) for a, b in zip(h.proto.items, new, strict=True))
    assert len(h.proto.items) == len(new)


def test_duplicates_are_dropped_and_out_of_order_items_re_requested() -> None:
    h = Harness()
    items = mission(3)
    h.rx(h.g.mission_count_encode(SYSID, COMPID, len(items), 0))
    assert types(h.rx(h.item_msg(items[0]))) == ["MISSION_REQUEST_INT"]
    assert h.rx(h.item_msg(items[0])) == []  # duplicate: silently dropped
    out = h.rx(h.item_msg(items[3]))  # ahead of sequence: ask again for item 1
    assert types(out) == ["MISSION_REQUEST_INT"] and out[0].seq == 1
    for it in items[1:]:
        out = h.rx(h.item_msg(it))
    assert out[0].type == MissionResult.ACCEPTED
    assert all(same_item(a, b) for a, b in zip(h.proto.items, items, strict=True))
    assert h.proto.counters.dropped_items == 2


def test_lost_final_ack_is_repeated_and_strays_are_cancelled() -> None:
    h = Harness()
    items = mission(1)
    h.upload(items, now_s=1.0)
    again = h.rx(h.item_msg(items[-1]), now_s=2.0)  # the GCS never saw our ACK
    assert types(again) == ["MISSION_ACK"] and again[0].type == MissionResult.ACCEPTED
    late = h.rx(h.item_msg(items[-1]), now_s=20.0)  # long after: no operation in progress
    assert late[0].type == MissionResult.OPERATION_CANCELLED
    stray = h.rx(h.item_msg(items[0]), now_s=2.0)
    assert stray[0].type == MissionResult.OPERATION_CANCELLED
    assert len(h.changes) == 1


@pytest.mark.parametrize("mtype", [mavlink2.MAV_MISSION_TYPE_FENCE, mavlink2.MAV_MISSION_TYPE_RALLY])
def test_fence_and_rally_are_unsupported(mtype: int) -> None:
    h = Harness()
    h.upload(mission())
    stored = h.proto.items
    for msg in (h.g.mission_count_encode(SYSID, COMPID, 3, mtype),
                h.g.mission_request_list_encode(SYSID, COMPID, mtype),
                h.g.mission_clear_all_encode(SYSID, COMPID, mtype),
                h.g.mission_request_int_encode(SYSID, COMPID, 0, mtype)):
        out = h.rx(msg)
        assert types(out) == ["MISSION_ACK"]
        assert (out[0].type, out[0].mission_type) == (MissionResult.UNSUPPORTED, mtype)
    assert h.proto.items == stored and not h.proto.busy


def test_validation_failure_reports_code_and_reason_and_keeps_mission() -> None:
    h = Harness()
    h.upload(mission())
    stored = h.proto.items
    items = mission(2)
    items[2] = dataclasses.replace(items[2], z=40.0)
    out = h.upload(items)
    assert types(out) == ["STATUSTEXT", "MISSION_ACK"]
    assert out[-1].type == MissionResult.INVALID_PARAM7 and "item 2" in text_of(out)
    assert h.proto.items == stored and h.proto.counters.rejected_items == 1
    unsupported = dataclasses.replace(mission(1)[1], command=mavlink2.MAV_CMD_DO_SET_SERVO)
    h.rx(h.g.mission_count_encode(SYSID, COMPID, 2, 0))
    h.rx(h.item_msg(mission(1)[0]))
    out = h.rx(h.item_msg(unsupported))
    assert out[-1].type == MissionResult.UNSUPPORTED


def test_too_many_items_no_space() -> None:
    h = Harness(limits=MissionLimits(max_items=4))
    out = h.rx(h.g.mission_count_encode(SYSID, COMPID, 5, 0))
    assert types(out) == ["STATUSTEXT", "MISSION_ACK"] and out[-1].type == MissionResult.NO_SPACE
    assert not h.proto.busy


def test_second_ground_station_is_denied_during_an_upload() -> None:
    h = Harness()
    items = mission(2)
    other = Wire(sysid=254, compid=191)
    h.rx(h.g.mission_count_encode(SYSID, COMPID, len(items), 0))
    h.rx(h.item_msg(items[0]))
    out = h.rx(other.gcs.mission_count_encode(SYSID, COMPID, 2, 0), wire=other, addr=("127.0.0.1", 9))
    assert types(out) == ["STATUSTEXT", "MISSION_ACK"] and out[-1].type == MissionResult.DENIED
    assert (out[-1].target_system, out[-1].target_component) == (254, 191)
    # its download is served meanwhile
    served = h.rx(other.gcs.mission_request_list_encode(SYSID, COMPID, 0), wire=other)
    assert types(served) == ["MISSION_COUNT"]
    for it in items[1:]:
        out = h.rx(h.item_msg(it))
    assert out[0].type == MissionResult.ACCEPTED
    assert h.proto.peer is None


def test_messages_for_other_vehicles_are_ignored() -> None:
    h = Harness()
    assert h.rx(h.g.mission_count_encode(7, COMPID, 3, 0)) == []
    assert h.rx(h.g.mission_request_list_encode(SYSID, 42, 0)) == []
    assert types(h.rx(h.g.mission_request_list_encode(0, 0, 0))) == ["MISSION_COUNT"]  # broadcast


def test_mavproxy_home_line_is_kept_for_download_and_skipped_for_flight() -> None:
    h = Harness()
    home = MissionItem(0, Frame.GLOBAL, Cmd.NAV_WAYPOINT, x=to_e7(JEZERO_HOME.lat_deg),
                       y=to_e7(JEZERO_HOME.lon_deg), z=0.0, current=1)
    items = [home] + [dataclasses.replace(it, seq=it.seq + 1) for it in mission(2)]
    out = h.upload(items)
    assert out[0].type == MissionResult.ACCEPTED
    assert out[1].seq == 1 and out[1].total == len(items) - 1
    assert h.proto.current_seq == 1
    got = h.rx(h.g.mission_request_int_encode(SYSID, COMPID, 0, 0))[0]
    assert (got.frame, got.command, got.current, got.x, got.y) == (0, 16, 1, home.x, home.y)
    ok, _ = h.proto.set_current(0)
    assert ok and h.proto.current_seq == 1  # the home line is not flyable


def test_long_statustext_is_chunked() -> None:
    h = Harness()
    msgs = h.wire.back(h.proto.statustext("x" * 120))
    assert [m.chunk_seq for m in msgs] == [0, 1, 2] and len({m.id for m in msgs}) == 1
    assert msgs[0].id != 0 and "".join(m.text for m in msgs) == "x" * 120
    exact = h.wire.back(h.proto.statustext("y" * 100))
    assert len(exact) == 3 and exact[-1].text == ""  # a NUL-terminated last chunk
