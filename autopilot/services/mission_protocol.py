"""Vehicle side of the MAVLink mission protocol as a pure state machine (design §5).

No sockets, no clock: the shell (``autopilot.io.links``/``app``) passes every mission message to
:meth:`MissionProtocol.handle` with its receive time and an opaque ``sender`` (e.g. the peer's
UDP address) and sends the returned messages back to that sender; it calls
:meth:`MissionProtocol.tick` periodically and sends what it returns to :attr:`MissionProtocol.peer`
(read *before* the call; or route by ``target_system`` as MAVLink routing does). Outgoing
messages are built with pymavlink's socket-free codec, ``MAVLink(None, sysid, compid)``.

Behaviour (MAVLink mission protocol, "Upload/Download/Clear/Set current", timeouts 250 ms for
items and 5 retries as recommended):

* Upload is atomic: items collect in a scratch list; the stored mission changes only when the
  last item has arrived and :func:`autopilot.guidance.mission.validate_mission` accepts the whole list,
  then ``on_mission_changed(items)`` fires. An error, a cancel (MISSION_ACK from the partner),
  a timeout, a new MISSION_COUNT (which restarts the upload) or a download request from the
  partner all leave the stored mission as it was.
* Items must arrive in order: a later item is dropped and the expected one re-requested; a
  duplicate of an item already held is dropped silently (re-requesting on duplicates would
  double the traffic for the rest of the transfer).
* Each item is checked on arrival (:func:`autopilot.guidance.mission.validate_item`), so a bad item is
  refused at once with its MAV_MISSION_RESULT, after a STATUSTEXT with the reason (sent
  first, so a client that stops reading at the ACK has already seen why).
* Legacy path (QGC without MISSION_INT, old MAVProxy): a MISSION_ITEM (float x/y in degrees)
  is accepted in place of MISSION_ITEM_INT and the rest of that upload is requested with
  MISSION_REQUEST; a download MISSION_REQUEST is answered with MISSION_ITEM.
* Downloads are served statelessly from the stored mission, so several ground stations can
  download at once. Only one upload runs at a time; another partner's MISSION_COUNT gets
  MAV_MISSION_DENIED.
* The last item of a finished upload arriving again (our ACK was lost) is answered with the
  same ACK again, for ``timing.repeat_ack_s``.
* FENCE and RALLY mission types are answered MAV_MISSION_UNSUPPORTED.
* A clear (MISSION_CLEAR_ALL, or MISSION_COUNT 0) is refused with MAV_MISSION_ERROR and a
  STATUSTEXT while ``clear_refusal()`` gives a reason (the supervisor: a mission is being
  flown, ArduPilot's rule); the stored mission is kept.
* Downloaded items carry their stored fields; ``current`` is 1 for the current item, and the
  planned-home line (:func:`autopilot.guidance.mission.is_home_line`) keeps its current = 1 so that it
  round-trips; a real first item that has the home line's shape (seq 0, NAV_WAYPOINT, frame 0)
  is sent with current = 0 even when it is the current item, or it would come back as a home line.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

# The v20 dialect module always speaks MAVLink 2 (no MAVLINK20 environment needed).
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.guidance.mission import (
    E7,
    GLOBAL_FRAMES,
    LOCAL_SCALE,
    MissionLimits,
    MissionResult,
    ValidationResult,
    command_has_position,
    could_be_home_line,
    first_flight_seq,
    flight_items,
    is_home_line,
    legacy_xy,
    validate_item,
    validate_mission,
)
from autopilot.records import MissionItem
from marscoax_base.geo import GeoPoint
from marscoax_base.numeric import INT32_MAX, UINT16_MAX
from marscoax_base.wire import encode_statustext

MISSION = mavlink2.MAV_MISSION_TYPE_MISSION
# AUTOPILOT_VERSION bits this module makes true: MISSION_ITEM_INT transfers, and the legacy
# MISSION_ITEM / MISSION_REQUEST path (float x/y) it serves as well.
CAPABILITIES = mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
MISSION_TYPE_ALL = mavlink2.MAV_MISSION_TYPE_ALL


@dataclass(frozen=True, slots=True)
class ProtocolTiming:
    """Timeouts (s) and retries; defaults are the mission spec's recommendations."""

    item_timeout_s: float = 0.25
    max_retries: int = 5
    repeat_ack_s: float = 5.0


@dataclass(slots=True)
class MissionCounters:
    """Exposed for telemetry and tests (monotonic counts since start)."""

    uploads_ok: int = 0
    uploads_failed: int = 0
    upload_timeouts: int = 0  # uploads cancelled after the last retry
    request_retries: int = 0  # MISSION_REQUEST(_INT) re-sent after a timeout
    rejected_items: int = 0  # refused by validation
    dropped_items: int = 0  # duplicates, out-of-order, strays
    clears: int = 0
    clears_refused: int = 0  # clears refused while a mission is flown (clear_refusal)
    downloads_acked: int = 0
    items_served: int = 0


@dataclass(slots=True)
class _Upload:
    partner: tuple[Hashable, int, int]  # (sender, src system, src component)
    count: int
    deadline_s: float
    items: list[MissionItem] = field(default_factory=list)
    legacy: bool = False
    retries: int = 0


def item_from_msg(msg: mavlink2.MAVLink_message) -> MissionItem | ValidationResult:
    """MISSION_ITEM_INT (or legacy MISSION_ITEM, float x/y) -> MissionItem (x/y scaled ints)."""
    x, y = msg.x, msg.y
    if msg.get_type() == "MISSION_ITEM":
        if command_has_position(msg.command) and msg.frame in GLOBAL_FRAMES:
            scale = E7
        elif command_has_position(msg.command) and msg.frame == 1:
            scale = LOCAL_SCALE
        else:
            scale = 1.0
        for i, v in enumerate((x, y)):
            if not math.isfinite(v) or abs(v * scale) > INT32_MAX:
                code = MissionResult.INVALID_PARAM5_X if i == 0 else MissionResult.INVALID_PARAM6_Y
                return ValidationResult(int(code), f"item {msg.seq}: param{5 + i}={v!r}", msg.seq)
        x, y = int(round(x * scale)), int(round(y * scale))
    return MissionItem(seq=msg.seq, frame=msg.frame, command=msg.command, param1=msg.param1,
                       param2=msg.param2, param3=msg.param3, param4=msg.param4, x=int(x), y=int(y),
                       z=msg.z, current=msg.current, autocontinue=msg.autocontinue,
                       mission_type=getattr(msg, "mission_type", MISSION))


class MissionProtocol:
    """Vehicle-side mission protocol (see the module docstring for the rules)."""

    def __init__(self, sysid: int, compid: int, limits: MissionLimits,
                 home_provider: Callable[[], GeoPoint], timing: ProtocolTiming | None = None,
                 on_mission_changed: Callable[[list[MissionItem]], None] | None = None,
                 on_current_changed: Callable[[int], None] | None = None,
                 clear_refusal: Callable[[], str | None] | None = None) -> None:
        self.sysid, self.compid = sysid, compid
        self.limits = limits
        self.timing = timing or ProtocolTiming()
        self._home = home_provider
        self.on_mission_changed = on_mission_changed
        self.on_current_changed = on_current_changed
        self.clear_refusal = clear_refusal
        self.mav = mavlink2.MAVLink(None, sysid, compid)
        self.counters = MissionCounters()
        self._items: list[MissionItem] = []
        self._current = 0
        self._state: int | None = None
        self._upload: _Upload | None = None
        self._last_ack: tuple[tuple[Hashable, int, int], int, int, float] | None = None
        self._text_id = 0

    # ----------------------------------------------------------------- state
    @property
    def items(self) -> list[MissionItem]:
        """The accepted mission (a copy), home line included if one was uploaded."""
        return list(self._items)

    @property
    def current_seq(self) -> int:
        return self._current

    @property
    def mission_state(self) -> int:
        """MISSION_STATE for MISSION_CURRENT; the navigator sets it (ACTIVE, PAUSED, COMPLETE)."""
        if not flight_items(self._items):
            return mavlink2.MISSION_STATE_NO_MISSION
        return self._state if self._state is not None else mavlink2.MISSION_STATE_NOT_STARTED

    @mission_state.setter
    def mission_state(self, state: int) -> None:
        self._state = state

    @property
    def busy(self) -> bool:
        return self._upload is not None

    @property
    def peer(self) -> Hashable | None:
        """``sender`` of the upload in progress (where :meth:`tick`'s messages go)."""
        return self._upload.partner[0] if self._upload else None

    # -------------------------------------------------------------- messages
    def mission_current_msg(self) -> mavlink2.MAVLink_message:
        """MISSION_CURRENT (seq, total = items to fly or UINT16_MAX if none, mission_state)."""
        total = len(flight_items(self._items)) or UINT16_MAX
        return self.mav.mission_current_encode(self._current, total, self.mission_state, 0)

    def _ack(self, to: tuple[Hashable, int, int], result: int, mission_type: int = MISSION):
        return self.mav.mission_ack_encode(to[1], to[2], int(result), mission_type)

    def statustext(self, text: str, severity: int = mavlink2.MAV_SEVERITY_WARNING) -> list:
        """STATUSTEXT(s) for ``text``; long texts are chunked (MAVLink 2 id/chunk_seq)."""
        msgs, self._text_id = encode_statustext(self.mav, severity, text, self._text_id)
        return msgs

    def _request(self, up: _Upload, seq: int) -> mavlink2.MAVLink_message:
        to = up.partner
        if up.legacy:
            return self.mav.mission_request_encode(to[1], to[2], seq, MISSION)
        return self.mav.mission_request_int_encode(to[1], to[2], seq, MISSION)

    def _item_msg(self, item: MissionItem, to: tuple[Hashable, int, int], legacy: bool):
        # current = 1 marks the home line and the current item, except a real item that would
        # then read back as a home line (seq 0, NAV_WAYPOINT, frame 0): the round trip is lossless.
        current = 1 if is_home_line(item) or (item.seq == self._current and not could_be_home_line(item)) else 0
        fields = (item.param1, item.param2, item.param3, item.param4)
        if not legacy:
            return self.mav.mission_item_int_encode(
                to[1], to[2], item.seq, item.frame, item.command, current, item.autocontinue,
                *fields, item.x, item.y, item.z, item.mission_type)
        x, y = legacy_xy(item)
        return self.mav.mission_item_encode(to[1], to[2], item.seq, item.frame, item.command, current,
                                            item.autocontinue, *fields, x, y, item.z, item.mission_type)

    # ---------------------------------------------------------------- inputs
    def handle(self, msg: mavlink2.MAVLink_message, now_s: float, sender: Hashable) -> list:
        """Process one incoming message; returns the replies for ``sender``."""
        mtype = msg.get_type()
        handler = self._HANDLERS.get(mtype)
        if handler is None:
            return []
        if getattr(msg, "target_system", 0) not in (0, self.sysid):
            return []
        if getattr(msg, "target_component", 0) not in (0, self.compid):
            return []
        partner = (sender, msg.get_srcSystem(), msg.get_srcComponent())
        return handler(self, msg, now_s, partner)

    def tick(self, now_s: float) -> list:
        """Re-send the pending request after a timeout; cancel after the last retry."""
        up = self._upload
        if up is None or now_s < up.deadline_s:
            return []
        seq = len(up.items)
        if up.retries < self.timing.max_retries:
            up.retries += 1
            up.deadline_s = now_s + self.timing.item_timeout_s
            self.counters.request_retries += 1
            return [self._request(up, seq)]
        self._upload = None
        self.counters.upload_timeouts += 1
        self.counters.uploads_failed += 1
        return [*self.statustext(f"Mission upload timed out waiting for item {seq}"),
                self._ack(up.partner, MissionResult.OPERATION_CANCELLED)]

    # ------------------------------------------------------------ operations
    def _on_count(self, msg, now_s: float, partner) -> list:
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype != MISSION:
            return [self._ack(partner, MissionResult.UNSUPPORTED, mtype)]
        if self._upload is not None and self._upload.partner != partner:
            return [*self.statustext("Mission upload busy with another ground station"),
                    self._ack(partner, MissionResult.DENIED)]
        self._upload = None  # a new MISSION_COUNT from the partner restarts its upload
        if msg.count == 0:
            return self._clear(partner, MISSION)
        if msg.count > self.limits.max_items:
            self.counters.uploads_failed += 1
            return [*self.statustext(f"Mission of {msg.count} items exceeds {self.limits.max_items}"),
                    self._ack(partner, MissionResult.NO_SPACE)]
        up = _Upload(partner, msg.count, now_s + self.timing.item_timeout_s)
        self._upload = up
        return [self._request(up, 0)]

    def _on_item(self, msg, now_s: float, partner) -> list:
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype != MISSION:
            return [self._ack(partner, MissionResult.UNSUPPORTED, mtype)]
        up = self._upload
        if up is None or up.partner != partner:
            return self._stray_item(msg, now_s, partner)
        expected = len(up.items)
        if msg.seq != expected:
            self.counters.dropped_items += 1
            if msg.seq < expected:
                return []
            up.deadline_s = now_s + self.timing.item_timeout_s
            return [self._request(up, expected)]
        item = item_from_msg(msg)
        if isinstance(item, ValidationResult):
            return self._fail(up, item)
        res = validate_item(item, self.limits, self._home())
        if not res.ok:
            return self._fail(up, res)
        up.items.append(item)
        up.legacy = msg.get_type() == "MISSION_ITEM"
        if len(up.items) < up.count:
            up.retries = 0
            up.deadline_s = now_s + self.timing.item_timeout_s
            return [self._request(up, len(up.items))]
        return self._finish(up, now_s)

    def _stray_item(self, msg, now_s: float, partner) -> list:
        last = self._last_ack
        if (last is not None and last[0] == partner and msg.seq == last[1] - 1
                and now_s - last[3] <= self.timing.repeat_ack_s):
            return [self._ack(partner, last[2])]
        self.counters.dropped_items += 1
        return [self._ack(partner, MissionResult.OPERATION_CANCELLED)]

    def _fail(self, up: _Upload, res: ValidationResult) -> list:
        self._upload = None
        self.counters.rejected_items += 1
        self.counters.uploads_failed += 1
        return [*self.statustext(f"Mission rejected: {res.reason}"), self._ack(up.partner, res.result)]

    def _finish(self, up: _Upload, now_s: float) -> list:
        self._upload = None
        res = validate_mission(up.items, self.limits, self._home())
        self._last_ack = (up.partner, up.count, res.result, now_s)
        if not res.ok:
            return self._fail(up, res)
        self._items = list(up.items)
        self._current = first_flight_seq(self._items)
        self._state = None
        self.counters.uploads_ok += 1
        if self.on_mission_changed is not None:
            self.on_mission_changed(self.items)
        return [self._ack(up.partner, MissionResult.ACCEPTED), self.mission_current_msg()]

    def _abort_partner_upload(self, partner) -> None:
        if self._upload is not None and self._upload.partner == partner:
            self._upload = None
            self.counters.uploads_failed += 1

    def _on_request_list(self, msg, now_s: float, partner) -> list:
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype != MISSION:
            return [self._ack(partner, MissionResult.UNSUPPORTED, mtype)]
        self._abort_partner_upload(partner)
        return [self.mav.mission_count_encode(partner[1], partner[2], len(self._items), MISSION)]

    def _on_request(self, msg, now_s: float, partner) -> list:
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype != MISSION:
            return [self._ack(partner, MissionResult.UNSUPPORTED, mtype)]
        self._abort_partner_upload(partner)
        if not 0 <= msg.seq < len(self._items):
            return [*self.statustext(f"Mission request for item {msg.seq} of {len(self._items)}"),
                    self._ack(partner, MissionResult.INVALID_SEQUENCE)]
        self.counters.items_served += 1
        return [self._item_msg(self._items[msg.seq], partner, msg.get_type() == "MISSION_REQUEST")]

    def _on_ack(self, msg, now_s: float, partner) -> list:
        if self._upload is not None and self._upload.partner == partner:
            self._abort_partner_upload(partner)  # the ground station cancelled its upload
        elif msg.type == MissionResult.ACCEPTED:
            self.counters.downloads_acked += 1
        return []

    def _on_clear(self, msg, now_s: float, partner) -> list:
        mtype = getattr(msg, "mission_type", MISSION)
        if mtype not in (MISSION, MISSION_TYPE_ALL):
            return [self._ack(partner, MissionResult.UNSUPPORTED, mtype)]
        self._abort_partner_upload(partner)
        return self._clear(partner, mtype)

    def _clear(self, partner, mission_type: int) -> list:
        why = self.clear_refusal() if self.clear_refusal is not None else None
        if why is not None:
            self.counters.clears_refused += 1
            return [*self.statustext(f"Mission clear refused: {why}"),
                    self._ack(partner, MissionResult.ERROR, mission_type)]
        self._items = []
        self._current = 0
        self._state = None
        self.counters.clears += 1
        if self.on_mission_changed is not None:
            self.on_mission_changed([])
        return [self._ack(partner, MissionResult.ACCEPTED, mission_type), self.mission_current_msg()]

    def _on_set_current(self, msg, now_s: float, partner) -> list:
        return self.set_current(msg.seq)[1]

    # ------------------------------------------------------ current item API
    def set_current(self, seq: int, reset: bool = False) -> tuple[bool, list]:
        """MISSION_SET_CURRENT / MAV_CMD_DO_SET_MISSION_CURRENT (p1 = seq, p2 = reset): (accepted, messages).

        The home line is not flyable: asking for it selects the first item to fly. ``seq = -1``
        keeps the current item (the command's "reset only" form); ``reset`` puts the mission
        state back to NOT_STARTED. On success ``on_current_changed(seq)`` fires and
        MISSION_CURRENT is returned; on failure a STATUSTEXT says why (mission spec).
        """
        if seq == -1 and self._items:
            seq = self._current
        if not 0 <= seq < len(self._items):
            return False, self.statustext(f"Set current item {seq} failed: mission has "
                                          f"{len(self._items)} items")
        if is_home_line(self._items[seq]):
            seq = first_flight_seq(self._items)
        self._current = seq
        if reset:
            self._state = None
        if self.on_current_changed is not None:
            self.on_current_changed(seq)
        return True, [self.mission_current_msg()]

    def note_current(self, seq: int) -> list:
        """The navigator moved on to ``seq`` itself: update and return MISSION_CURRENT (no callback)."""
        self._current = seq
        return [self.mission_current_msg()]

    _HANDLERS: Mapping[str, Callable[..., list]] = MappingProxyType({
        "MISSION_COUNT": _on_count,
        "MISSION_ITEM_INT": _on_item,
        "MISSION_ITEM": _on_item,
        "MISSION_REQUEST_LIST": _on_request_list,
        "MISSION_REQUEST_INT": _on_request,
        "MISSION_REQUEST": _on_request,
        "MISSION_ACK": _on_ack,
        "MISSION_CLEAR_ALL": _on_clear,
        "MISSION_SET_CURRENT": _on_set_current,
    })
