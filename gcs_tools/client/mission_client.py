"""Ground side of the MAVLink mission protocol over a pymavlink connection.

Upload: MISSION_COUNT -> answer each MISSION_REQUEST_INT (or legacy MISSION_REQUEST, with
MISSION_ITEM) -> MISSION_ACK. Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> one
MISSION_REQUEST_INT per item -> MISSION_ACK(ACCEPTED). Clear: MISSION_CLEAR_ALL -> MISSION_ACK.
Timeouts and retries as the mission spec recommends (1.5 s for the count/ack, 0.25 s for
items, 5 retries); a rejection raises :class:`GcsError` naming the MAV_MISSION_RESULT and
quoting the vehicle's STATUSTEXT when it sent one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from autopilot.guidance.mission import (
    E7,
    GLOBAL_FRAMES,
    LOCAL_SCALE,
    MissionLimits,
    MissionResult,
    command_has_position,
    validate_item,
)
from autopilot.records import MissionItem
from gcs_tools.client.connection import GcsError, no_answer
from gcs_tools.client.statustext import StatusTextJoiner
from marscoax_base.geo import GeoPoint

MISSION = 0
MAV_MISSION_ACCEPTED = 0
FLT_MAX = 3.4028234663852886e38
MAX_WIRE_ITEMS = 0xFFFF  # MISSION_COUNT.count is a uint16
_U8, _U16, _I32 = (0, 0xFF), (0, 0xFFFF), (-(2**31), 2**31 - 1)
# What the vehicle's own validator checks, without its limits (the vehicle applies MIS_MAX_*).
UNLIMITED = MissionLimits(max_alt_m=math.inf, max_distance_m=math.inf, max_speed_mps=math.inf,
                          max_loiter_radius_m=math.inf, max_loiter_turns=math.inf, max_items=MAX_WIRE_ITEMS)


def _wire_problem(item: MissionItem) -> str | None:
    """Why ``item`` cannot be packed into MISSION_ITEM_INT (pymavlink would raise mid-upload)."""
    ints = {"seq": (item.seq, _U16), "frame": (item.frame, _U8), "command": (item.command, _U16),
            "current": (item.current, _U8), "autocontinue": (item.autocontinue, _U8),
            "mission_type": (item.mission_type, _U8), "x": (item.x, _I32), "y": (item.y, _I32)}
    for name, (v, (lo, hi)) in ints.items():
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            return f"{name} {v!r} outside the wire range {lo}..{hi}"
    floats = {"param1": item.param1, "param2": item.param2, "param3": item.param3, "param4": item.param4,
              "z": item.z}
    for name, v in floats.items():
        if not isinstance(v, int | float) or (math.isfinite(v) and abs(v) > FLT_MAX):
            return f"{name} {v!r} is not a float32"
    return None


def check_upload(items: Sequence[MissionItem], home: GeoPoint | None = None) -> str | None:
    """The first reason ``items`` must not be uploaded, or None (nothing is sent before this).

    Always: at most 65535 items, seq 0..n-1, every field within its MISSION_ITEM_INT wire type.
    With ``home`` (the planned home the file gives): also the vehicle's own item validator
    (supported command and frame, parameters, latitude/longitude) without its range limits,
    which only the vehicle knows (MIS_MAX_*)."""
    if len(items) > MAX_WIRE_ITEMS:
        return f"{len(items)} items: MAVLink missions hold at most {MAX_WIRE_ITEMS}"
    for i, it in enumerate(items):
        if not isinstance(it, MissionItem):
            return f"item {i} is not a mission item"
        if it.seq != i:
            return f"item at index {i} has seq {it.seq}: renumber before upload"
        why = _wire_problem(it)
        if why is not None:
            return f"item {i}: {why}"
        if home is not None:
            res = validate_item(it, UNLIMITED, home)
            if not res.ok:
                return f"{res.reason} ({result_name(res.result)})"
    return None


@dataclass(frozen=True, slots=True)
class ClientTiming:
    ack_timeout_s: float = 1.5
    item_timeout_s: float = 0.25
    max_retries: int = 5


def result_name(code: int) -> str:
    try:
        return f"MAV_MISSION_{MissionResult(code).name}"
    except ValueError:
        return f"MAV_MISSION_RESULT({code})"


class MissionClient:
    """Mission operations against one vehicle (``conn.target_system``, compid 1 by default)."""

    def __init__(self, conn: Any, target_system: int | None = None, target_component: int = 1,
                 timing: ClientTiming | None = None) -> None:
        self.conn = conn
        self.ts = target_system if target_system is not None else conn.target_system
        self.tc = target_component
        self.timing = timing or ClientTiming()
        self.status_texts: list[str] = []
        self._upload_open = False  # MISSION_COUNT sent, no MISSION_ACK yet
        self._joiner = StatusTextJoiner()

    # ------------------------------------------------------------- helpers
    def _recv(self, types: list[str], deadline: float) -> Any:
        """Next message of ``types`` from our vehicle before ``deadline`` (monotonic), or None."""
        wanted = types + ["STATUSTEXT"]
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            msg = self.conn.recv_match(type=wanted, blocking=True, timeout=remaining)
            if msg is None:
                return None
            if msg.get_srcSystem() != self.ts:
                continue
            if msg.get_type() == "STATUSTEXT":
                self._add_statustext(msg)
                continue
            if getattr(msg, "mission_type", MISSION) != MISSION:
                continue
            tgt = getattr(msg, "target_system", None)
            if tgt not in (None, 0, self.conn.mav.srcSystem):
                continue
            return msg

    def _add_statustext(self, msg: Any) -> None:
        """Collect STATUSTEXT, joining MAVLink 2 chunks (id != 0; a chunk with a NUL is the last)."""
        text = self._joiner.add(getattr(msg, "id", 0), getattr(msg, "chunk_seq", 0), str(msg.text))
        if text is not None:
            self.status_texts.append(text)

    def _rejected(self, what: str, code: int) -> GcsError:
        recent = f" ({self.status_texts[-1]})" if self.status_texts else ""
        return GcsError(f"{what} rejected: {result_name(code)}{recent}")

    def _send_item(self, item: MissionItem, legacy: bool) -> None:
        mav = self.conn.mav
        p = (item.param1, item.param2, item.param3, item.param4)
        if not legacy:
            mav.mission_item_int_send(self.ts, self.tc, item.seq, item.frame, item.command, item.current,
                                      item.autocontinue, *p, item.x, item.y, item.z, MISSION)
            return
        if command_has_position(item.command) and item.frame in GLOBAL_FRAMES:
            x, y = item.x / E7, item.y / E7
        elif command_has_position(item.command) and item.frame == 1:
            x, y = item.x / LOCAL_SCALE, item.y / LOCAL_SCALE
        else:
            x, y = float(item.x), float(item.y)
        mav.mission_item_send(self.ts, self.tc, item.seq, item.frame, item.command, item.current,
                              item.autocontinue, *p, x, y, item.z, MISSION)

    # ---------------------------------------------------------- operations
    def upload(self, items: Sequence[MissionItem], home: GeoPoint | None = None) -> None:
        """Upload ``items`` (seq must be 0..n-1); returns when the vehicle accepts.

        :func:`check_upload` runs first (with ``home``, the vehicle's validator too), so a bad
        item is refused before anything is sent. If the upload fails after MISSION_COUNT (an
        error, Ctrl-C), the vehicle gets MISSION_ACK(OPERATION_CANCELLED): it is free for other
        ground stations at once instead of after its own timeout."""
        items = list(items)
        problem = check_upload(items, home)
        if problem is not None:
            raise GcsError(f"mission refused before upload: {problem}")
        self._upload_open = False
        try:
            self._upload(items)
        finally:
            if self._upload_open:  # the vehicle still waits for us
                self._upload_open = False
                try:
                    self.conn.mav.mission_ack_send(self.ts, self.tc, int(MissionResult.OPERATION_CANCELLED),
                                                   MISSION)
                except Exception:  # noqa: S110 - the link itself failed; the vehicle times out
                    pass

    def _upload(self, items: list[MissionItem]) -> None:
        t = self.timing
        self.status_texts.clear()
        retries = 0
        last_sent: int | None = None
        legacy = False
        self._upload_open = True
        self.conn.mav.mission_count_send(self.ts, self.tc, len(items), MISSION)
        deadline = time.monotonic() + t.ack_timeout_s
        while True:
            msg = self._recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], deadline)
            if msg is None:
                retries += 1
                if retries > t.max_retries:
                    raise no_answer(self.conn, f"mission upload timed out (last item sent: {last_sent})")
                if last_sent is None:
                    self.conn.mav.mission_count_send(self.ts, self.tc, len(items), MISSION)
                elif last_sent == len(items) - 1:
                    self._send_item(items[last_sent], legacy)  # our last item or its ACK was lost
                deadline = time.monotonic() + t.ack_timeout_s
                continue
            if msg.get_type() == "MISSION_ACK":
                self._upload_open = False  # the vehicle has closed the transaction
                if msg.type != MAV_MISSION_ACCEPTED:
                    raise self._rejected("mission upload", msg.type)
                if len(items) == 0 or last_sent == len(items) - 1:
                    return
                raise GcsError(f"vehicle accepted after item {last_sent} of {len(items)}")
            if not 0 <= msg.seq < len(items):
                continue  # a request we cannot answer; the vehicle will time out or re-request
            legacy = msg.get_type() == "MISSION_REQUEST"
            self._send_item(items[msg.seq], legacy)
            last_sent = msg.seq
            retries = 0
            deadline = time.monotonic() + t.ack_timeout_s

    def download(self) -> list[MissionItem]:
        """Download the vehicle's mission (as stored, home line included if it has one)."""
        from autopilot.services.mission_protocol import item_from_msg

        t = self.timing
        self.status_texts.clear()
        count_msg = self._retry(lambda: self.conn.mav.mission_request_list_send(self.ts, self.tc, MISSION),
                                ["MISSION_COUNT", "MISSION_ACK"], t.ack_timeout_s, "mission count")
        if count_msg.get_type() == "MISSION_ACK":
            raise self._rejected("mission download", count_msg.type)
        items: list[MissionItem] = []
        for seq in range(count_msg.count):
            def request(seq: int = seq) -> None:
                self.conn.mav.mission_request_int_send(self.ts, self.tc, seq, MISSION)
            msg = self._retry(request, ["MISSION_ITEM_INT", "MISSION_ACK"], t.item_timeout_s,
                              f"mission item {seq}", seq=seq)
            if msg.get_type() == "MISSION_ACK":
                raise self._rejected("mission download", msg.type)
            item = item_from_msg(msg)
            if not isinstance(item, MissionItem):
                raise GcsError(f"vehicle sent a bad item: {item.reason}")
            items.append(item)
        self.conn.mav.mission_ack_send(self.ts, self.tc, MAV_MISSION_ACCEPTED, MISSION)
        return items

    def clear(self) -> None:
        """Clear the vehicle's mission."""
        self.status_texts.clear()
        ack = self._retry(lambda: self.conn.mav.mission_clear_all_send(self.ts, self.tc, MISSION),
                          ["MISSION_ACK"], self.timing.ack_timeout_s, "mission clear")
        if ack.type != MAV_MISSION_ACCEPTED:
            raise self._rejected("mission clear", ack.type)

    def set_current(self, seq: int) -> int:
        """MISSION_SET_CURRENT; returns the vehicle's current seq from MISSION_CURRENT."""
        self.status_texts.clear()
        deadline = time.monotonic() + self.timing.ack_timeout_s
        self.conn.mav.mission_set_current_send(self.ts, self.tc, seq)
        last: int | None = None
        while True:
            msg = self._recv(["MISSION_CURRENT"], deadline)
            if self.status_texts:
                raise GcsError(f"set current {seq} refused: {self.status_texts[-1]}")
            if msg is None:
                if last is None:
                    raise no_answer(self.conn, f"no MISSION_CURRENT after setting item {seq}")
                return last  # the vehicle chose another item (e.g. past a home line)
            last = int(msg.seq)
            if last == seq:
                return last

    def _retry(self, send: Any, types: list[str], timeout_s: float, what: str,
               seq: int | None = None) -> Any:
        for _ in range(self.timing.max_retries + 1):
            send()
            deadline = time.monotonic() + timeout_s
            while True:
                msg = self._recv(types, deadline)
                if msg is None:
                    break
                if seq is not None and msg.get_type() != "MISSION_ACK" and msg.seq != seq:
                    continue  # a late answer to an earlier request
                return msg
        if seq is not None:
            self.conn.mav.mission_ack_send(self.ts, self.tc, int(MissionResult.OPERATION_CANCELLED), MISSION)
        raise no_answer(self.conn, f"timed out waiting for {what} after {self.timing.max_retries} retries")
