"""MAVLink command protocol (COMMAND_LONG / COMMAND_INT) as a pure decision module (design §5).

`Commander.handle(msg, status, now_s)` checks one command against the vehicle's status and
returns a `CommandOutcome`: the outgoing messages (any STATUSTEXT explaining a refusal, then
exactly one COMMAND_ACK addressed to the sender) and, when ACCEPTED, an *action* record the app
executes (arming, navigator mode changes, stream changes...). Nothing here touches sockets,
clocks or the navigator; like PX4's commander the protocol is apart from the execution.

Result policy (MAV_RESULT as the common.xml text defines it)
------------------------------------------------------------
* ACCEPTED: valid and executed (or already true: arming an armed vehicle, no action).
* UNSUPPORTED: a command this stack does not know.
* DENIED: a known command with parameters this vehicle cannot use (bad arm flag, altitude or
  speed out of the parameter limits, a mode with no equivalent here, seq out of range, a
  message id we cannot send).
* TEMPORARILY_REJECTED: waiting fixes it by itself (sensors still booting, no home yet,
  disarming while still in the air).
* FAILED: the operator must change something first (arm before takeoff / mission start,
  upload a mission, land/fly first, unhealthy sensor, active failsafe).
Every result other than ACCEPTED comes with a STATUSTEXT (UNSUPPORTED at NOTICE, the rest at
WARNING). Commands addressed to another system, or to a component other than 0 / ours, are
ignored without an ack (the spec's rule for commands that are not for us).

Retransmissions: a COMMAND_LONG with ``confirmation > 0`` from the same sender, for the same
command with the same parameters, within ``duplicate_window_s`` of the first one, is answered
with the first ack again and no action (so a lost ack does not arm or start twice). The
memory of recent commands is bounded: at most RECENT_MAX entries, none older than the window.

DO_SET_MODE / SET_MODE mapping (p1 must have MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
------------------------------------------------------------------------------
Two numberings arrive here, and some numbers mean different modes in each (6 is PX4 OFFBOARD
and ArduCopter RTL), so the numbering is decided first (design §5.5, README "Guided flight"):

* **PX4** (p2 = main mode, p3 = sub mode), what MAVSDK and QGC send: p2 = 4 with p3 >= 1, any
  p3 != 0, or a p1 with more than the custom-mode bit (MAVSDK and QGC send the vehicle's
  SAFETY_ARMED bit along: 129 when armed). Flown: AUTO.TAKEOFF (4, 2), AUTO.LOITER (4, 3) = hold,
  AUTO.MISSION (4, 4), AUTO.RTL (4, 5), AUTO.LAND (4, 6), OFFBOARD (6, 0).
* **ArduCopter** (p2 = mode, p3 = 0, p1 = 1 exactly), what MAVProxy and pymavlink's
  ``set_mode()`` send for a generic autopilot: 3 AUTO -> mission; 4 GUIDED, 5 LOITER,
  16 POSHOLD, 17 BRAKE -> hold (the hold accepts go-to targets, MAV_CMD_DO_REPOSITION);
  6 RTL, 21 SMART_RTL -> RTL; 9 LAND -> land.

A disarmed MAVSDK sends p1 = 1 too, so (1, 6, 0) reads as ArduCopter RTL; no mode can be
flown disarmed, so the refusal says which reading it used. Every other mode (PX4 MANUAL,
ALTCTL, POSCTL, ACRO, STABILIZED, AUTO.READY, FOLLOW_TARGET..., ArduCopter STABILIZE,
ALT_HOLD, CIRCLE, ...) is DENIED with a STATUSTEXT naming it: there is no stick input and no
such controller. An accepted mode is the mode HEARTBEAT reports next (tests/contract/
test_mode_honesty.py). The SET_MODE message is decoded the same way: a custom_mode with PX4's
main << 16 | sub << 24 bytes is PX4's whatever the base mode (MAVROS sends base 1), a small
number is ArduCopter's; it is answered with a COMMAND_ACK for MAV_CMD_DO_SET_MODE, as PX4 does.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.param_registry import Binding, ParamSpec
from autopilot.services.telemetry import REQUESTABLE_MESSAGES, STREAMABLE_MESSAGES, TelemetryEncoder
from autopilot.services.vehicle_status import (
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_MISSION,
    PX4_AUTO_RTL,
    PX4_AUTO_TAKEOFF,
    PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_OFFBOARD,
    FlightMode,
    VehicleStatus,
    prearm_failure,
    px4_split_custom_mode,
)
from marscoax_base.geo import GeoPoint, geo_to_enu

ARM_FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM p2: skip pre-arm / in-air checks (common.xml)
RECENT_MAX = 64  # COMMAND_LONGs remembered for retransmission detection (senders x commands)

R = mavlink  # MAV_RESULT_* and MAV_CMD_* live in the dialect module


# ---------------------------------------------------------------- actions the app executes
@dataclass(frozen=True, slots=True)
class Arm:
    force: bool = False


@dataclass(frozen=True, slots=True)
class Disarm:
    force: bool = False


@dataclass(frozen=True, slots=True)
class Takeoff:
    """Climb to ``alt_m`` above home."""

    alt_m: float


@dataclass(frozen=True, slots=True)
class Land:
    pass


@dataclass(frozen=True, slots=True)
class ReturnToLaunch:
    pass


@dataclass(frozen=True, slots=True)
class StartMission:
    """Run the mission from ``first`` (None = resume at the current item) to ``last``
    inclusive (None = to the end)."""

    first: int | None = None
    last: int | None = None


@dataclass(frozen=True, slots=True)
class SetMissionCurrent:
    seq: int


@dataclass(frozen=True, slots=True)
class ChangeSpeed:
    """New horizontal cruise speed; None = back to the parameter default."""

    speed_mps: float | None


@dataclass(frozen=True, slots=True)
class RequestMessage:
    """Send message ``msg_id`` once (after the ack); ``params`` = REQUEST_MESSAGE p2..p7."""

    msg_id: int
    params: tuple[float, ...] = ()


@dataclass(frozen=True, slots=True)
class SetMessageInterval:
    """StreamScheduler.set_interval(msg_id, interval_us): 0 = default, -1 = off."""

    msg_id: int
    interval_us: int


@dataclass(frozen=True, slots=True)
class GetMessageInterval:
    """Reply with MESSAGE_INTERVAL for ``msg_id`` (TelemetryEncoder.message_interval)."""

    msg_id: int


@dataclass(frozen=True, slots=True)
class GetHomePosition:
    pass


@dataclass(frozen=True, slots=True)
class SetMode:
    mode: FlightMode


@dataclass(frozen=True, slots=True)
class Reposition:
    """Fly to ``target_enu_m`` and hold there (PX4's DO_REPOSITION: the hold mode, a running
    mission paused); ``speed_mps`` None = the cruise speed, ``yaw_rad`` (ENU ψ) None = keep."""

    target_enu_m: tuple[float, float, float]
    speed_mps: float | None = None
    yaw_rad: float | None = None


Action = (Arm | Disarm | Takeoff | Land | ReturnToLaunch | StartMission | SetMissionCurrent
          | ChangeSpeed | RequestMessage | SetMessageInterval | GetMessageInterval
          | GetHomePosition | SetMode | Reposition)


@dataclass(frozen=True, slots=True)
class CommanderConfig:
    """Limits the commander checks parameters against (see docs/parameters.md: MIS_*)."""

    default_takeoff_alt_m: float = 2.0
    max_alt_m: float = 50.0
    max_speed_mps: float = 5.0
    max_distance_m: float = 500.0
    duplicate_window_s: float = 3.0


# Parameters (docs/parameters.md) beside the config they drive; MIS_MAX_ALT and MIS_MAX_SPEED are
# declared with the mission limits (autopilot.guidance.mission) and bound here too.
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_TAKEOFF_ALT", CommanderConfig().default_takeoff_alt_m, 0.1, 100.0, "m",
              "Takeoff altitude when a command gives none", field="default_takeoff_alt_m", at_most="MIS_MAX_ALT",
              effect="next takeoff command"),
)
BINDING = Binding.of(CommanderConfig, PARAMS, also=(("MIS_MAX_ALT", "max_alt_m"), ("MIS_MAX_SPEED", "max_speed_mps"),
                                                    ("MIS_MAX_DIST", "max_distance_m")))
# What this module implements, for AUTOPILOT_VERSION.capabilities (the supervisor ORs every
# service's bits, so each claim sits beside the code that makes it true).
CAPABILITIES = mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT


@dataclass(slots=True)
class CommandOutcome:
    """``result`` None = not for us (ignored, nothing to send). ``messages`` are to be sent
    in order (STATUSTEXT first, then the one COMMAND_ACK). ``action`` only when ACCEPTED."""

    result: int | None
    messages: list[Any] = field(default_factory=list)
    action: Action | None = None
    command: int | None = None
    duplicate: bool = False

    @property
    def ack(self) -> Any | None:
        for m in self.messages:
            if m.get_type() == "COMMAND_ACK":
                return m
        return None


class _Refusal(Exception):
    def __init__(self, result: int, text: str) -> None:
        super().__init__(text)
        self.result = result
        self.text = text


def _finite(x: float) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def _same_params(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all((x == y) or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


def result_name(result: int) -> str:
    """'MAV_RESULT_DENIED' for 2, etc."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT_{result}"


# DO_SET_MODE targets (module docstring): (numbering, main, sub) -> (what to fly, its name).
_PX4_MAIN_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                   7: "STABILIZED", 8: "RATTITUDE"}
_PX4_AUTO_NAMES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 7: "RTGS",
                   8: "FOLLOW_TARGET", 9: "PRECLAND", 10: "VTOL_TAKEOFF"}
_PX4_AUTO_SUBMODES = {PX4_AUTO_MISSION: "mission", PX4_AUTO_LOITER: "hold", PX4_AUTO_RTL: "rtl",
                      PX4_AUTO_LAND: "land", PX4_AUTO_TAKEOFF: "takeoff"}
_ARDUCOPTER_NAMES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                     7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
                     17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL",
                     22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL"}
_ARDUCOPTER_MODES = {3: "mission", 4: "hold", 5: "hold", 16: "hold", 17: "hold",
                     6: "rtl", 21: "rtl", 9: "land"}


@dataclass(frozen=True, slots=True)
class ModeRequest:
    """A decoded mode request: ``target`` is what the vehicle flies for it ('mission', 'hold',
    'rtl', 'land', 'takeoff', 'offboard'; None = nothing it can fly), ``name`` the mode as the
    sender's numbering calls it ('PX4 OFFBOARD', 'ArduCopter RTL', ...)."""

    target: str | None
    name: str


def decode_set_mode(p1: float, p2: float, p3: float, px4: bool = False) -> ModeRequest:
    """DO_SET_MODE params (base mode, custom mode, custom sub mode) -> :class:`ModeRequest`
    (module docstring: the numbering is chosen first, then the mode; ``px4`` True when the
    sender is known to use PX4's, as a SET_MODE whose custom_mode is PX4-encoded)."""
    if not (_finite(p1) and _finite(p2)) or p1 != int(p1) or p2 != int(p2):
        return ModeRequest(None, f"{p1:g}/{p2:g}/{p3:g} (not integral)")
    base = int(p1)
    if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return ModeRequest(None, f"base mode {base} (no custom mode: this stack has only custom modes)")
    main = int(p2)
    sub = int(p3) if _finite(p3) else 0
    px4 = px4 or (main == PX4_MAIN_MODE_AUTO and sub >= 1) or sub != 0 \
        or base != mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if px4:
        if main == PX4_MAIN_MODE_AUTO:
            name = f"PX4 AUTO.{_PX4_AUTO_NAMES.get(sub, sub)}"
            return ModeRequest(_PX4_AUTO_SUBMODES.get(sub), name)
        name = f"PX4 {_PX4_MAIN_NAMES.get(main, main)}" + (f".{sub}" if sub else "")
        return ModeRequest("offboard" if (main, sub) == (PX4_MAIN_MODE_OFFBOARD, 0) else None, name)
    name = f"ArduCopter {_ARDUCOPTER_NAMES.get(main, main)}"
    return ModeRequest(_ARDUCOPTER_MODES.get(main), name)


def set_mode_params(base_mode: int, custom_mode: int) -> tuple[float, float, float]:
    """A SET_MODE message as DO_SET_MODE params: PX4's encoding (main << 16 | sub << 24) when
    the upper bytes are used, else an ArduCopter number in custom_mode."""
    main, sub = px4_split_custom_mode(custom_mode)
    if main or sub:
        return (float(base_mode), float(main), float(sub))
    return (float(base_mode), float(custom_mode), 0.0)


class Commander:
    """Command protocol endpoint of one vehicle.

    Parameters
    ----------
    mav : pymavlink ``MAVLink`` codec of this vehicle (its srcSystem/srcComponent are ours).
    config : limits (``commander.config = ...`` replaces them, e.g. after a PARAM_SET).
    encoder : shared TelemetryEncoder for STATUSTEXT (so chunk ids stay unique); a private one
        is created when omitted.
    requestable / streamable : message ids REQUEST_MESSAGE / SET_MESSAGE_INTERVAL accept.
    """

    def __init__(self, mav: Any, config: CommanderConfig | None = None, *,
                 encoder: TelemetryEncoder | None = None,
                 requestable: frozenset[int] = REQUESTABLE_MESSAGES,
                 streamable: frozenset[int] = STREAMABLE_MESSAGES) -> None:
        self.mav = mav
        self.config = config or CommanderConfig()
        self.encoder = encoder or TelemetryEncoder(mav)
        self.requestable = requestable
        self.streamable = streamable
        # (src sys, src comp, command) -> (params, time, ack message), oldest first; bounded in
        # size (RECENT_MAX) and age (duplicate_window_s): remote input must not grow memory.
        self._recent: OrderedDict[tuple[int, int, int], tuple[tuple[float, ...], float, Any]] = OrderedDict()
        self._handlers: dict[int, Callable[[tuple[float, ...], VehicleStatus, Any], Action | None]] = {
            R.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            R.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            R.MAV_CMD_NAV_LAND: lambda p, s, m: self._land(s),
            R.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda p, s, m: self._rtl(s),
            R.MAV_CMD_MISSION_START: self._mission_start,
            R.MAV_CMD_DO_SET_MODE: self._set_mode,
            R.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_mission_current,
            R.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            R.MAV_CMD_GET_HOME_POSITION: lambda p, s, m: self._home(s),
            R.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            R.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            R.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
            R.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._capabilities,
            R.MAV_CMD_DO_REPOSITION: self._reposition,
            R.MAV_CMD_NAV_LOITER_UNLIM: self._loiter_unlim,
            R.MAV_CMD_DO_PAUSE_CONTINUE: self._pause_continue,
        }

    # ------------------------------------------------------------------ entry point
    def handle(self, msg: Any, status: VehicleStatus, now_s: float) -> CommandOutcome:
        """Decide on one COMMAND_LONG or COMMAND_INT (anything else: result None)."""
        kind = msg.get_type()
        if kind not in ("COMMAND_LONG", "COMMAND_INT"):
            return CommandOutcome(None)
        if msg.target_system not in (0, self.mav.srcSystem):
            return CommandOutcome(None, command=msg.command)
        if msg.target_component not in (0, self.mav.srcComponent):
            return CommandOutcome(None, command=msg.command)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        key = (src[0], src[1], int(msg.command))
        if kind == "COMMAND_LONG" and msg.confirmation > 0:
            prev = self._recent.get(key)
            if prev is not None and now_s - prev[1] <= self.config.duplicate_window_s \
                    and _same_params(prev[0], params):
                return CommandOutcome(prev[2].result, [prev[2]], None, msg.command, duplicate=True)

        outcome = self._decide(int(msg.command), params, status, msg, src)
        if kind == "COMMAND_LONG":
            self._remember(key, (params, now_s, outcome.ack), now_s)
        return outcome

    def handle_set_mode(self, msg: Any, status: VehicleStatus, now_s: float) -> CommandOutcome:
        """The SET_MODE message (deprecated, still what many pymavlink scripts send): decoded as
        DO_SET_MODE (:func:`set_mode_params`) and answered with a COMMAND_ACK for
        MAV_CMD_DO_SET_MODE, as PX4 does, plus a STATUSTEXT when refused."""
        if msg.get_type() != "SET_MODE" or msg.target_system not in (0, self.mav.srcSystem):
            return CommandOutcome(None)
        params = (*set_mode_params(msg.base_mode, msg.custom_mode), 0.0, 0.0, 0.0, 0.0)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        return self._decide(R.MAV_CMD_DO_SET_MODE, params, status, msg, src)

    def _decide(self, command: int, params: tuple[float, ...], status: VehicleStatus, msg: Any,
                src: tuple[int, int]) -> CommandOutcome:
        messages: list[Any] = []
        action: Action | None = None
        handler = self._handlers.get(command)
        if handler is None:
            result = R.MAV_RESULT_UNSUPPORTED
            messages += self.encoder.statustext(f"Command {command} unsupported",
                                                R.MAV_SEVERITY_NOTICE)
        else:
            try:
                action = handler(params, status, msg)
                result = R.MAV_RESULT_ACCEPTED
            except _Refusal as refusal:
                result = refusal.result
                messages += self.encoder.statustext(refusal.text, R.MAV_SEVERITY_WARNING)
            if result == R.MAV_RESULT_ACCEPTED and isinstance(action, Arm) and action.force:
                why = prearm_failure(status)
                if why is not None:
                    messages += self.encoder.statustext(f"Arming forced: {why[1]}", R.MAV_SEVERITY_WARNING)
        ack = self.mav.command_ack_encode(command, result, 0, 0, src[0], src[1])
        messages.append(ack)
        return CommandOutcome(result, messages, action, command)

    def _remember(self, key: tuple[int, int, int], entry: tuple[tuple[float, ...], float, Any],
                  now_s: float) -> None:
        recent = self._recent
        recent.pop(key, None)
        recent[key] = entry
        window = self.config.duplicate_window_s
        while recent:
            t = next(iter(recent.values()))[1]
            if len(recent) <= RECENT_MAX and now_s - t <= window:
                break
            recent.popitem(last=False)

    @property
    def recent_size(self) -> int:
        """Entries held for retransmission detection (<= RECENT_MAX)."""
        return len(self._recent)

    # ------------------------------------------------------------------ command paths
    def _arm_disarm(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action | None:
        if not _finite(p[0]) or p[0] not in (0.0, 1.0):
            raise _Refusal(R.MAV_RESULT_DENIED, "Arm refused: param1 must be 0 or 1")
        force = _finite(p[1]) and int(round(p[1])) == ARM_FORCE_MAGIC
        if p[0] == 1.0:
            if s.armed:
                return None
            if not force:
                if not s.on_ground:
                    raise _Refusal(R.MAV_RESULT_TEMPORARILY_REJECTED, "Arm refused: not landed")
                why = prearm_failure(s)
                if why is not None:
                    raise _Refusal(why[0], f"Arm refused: {why[1]}")
                if s.mission_problem is not None:  # limits re-checked at arming (as PX4 does)
                    raise _Refusal(R.MAV_RESULT_FAILED, f"Arm refused: mission {s.mission_problem}")
            return Arm(force=force)
        if not s.armed:
            return None
        if not force and not s.on_ground:
            raise _Refusal(R.MAV_RESULT_TEMPORARILY_REJECTED, "Disarm refused: in air (force: 21196)")
        return Disarm(force=force)

    def _check_flyable(self, s: VehicleStatus, what: str) -> None:
        if not s.armed:
            raise _Refusal(R.MAV_RESULT_FAILED, f"{what} refused: arm first")
        if s.failsafe is not None:
            raise _Refusal(R.MAV_RESULT_FAILED, f"{what} refused: failsafe {s.failsafe}")

    def _takeoff_to(self, alt_m: float, s: VehicleStatus) -> Action:
        if not _finite(alt_m) or not 0.0 < alt_m <= self.config.max_alt_m:
            raise _Refusal(R.MAV_RESULT_DENIED,
                           f"Takeoff refused: alt {alt_m:g} m not in (0, {self.config.max_alt_m:g}]")
        self._check_flyable(s, "Takeoff")
        if not s.on_ground:
            raise _Refusal(R.MAV_RESULT_FAILED, "Takeoff refused: already in air")
        return Takeoff(alt_m=float(alt_m))

    def _takeoff(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action:
        alt = p[6]
        if msg.get_type() == "COMMAND_INT":
            if msg.frame in (R.MAV_FRAME_GLOBAL, R.MAV_FRAME_GLOBAL_INT):
                home_alt = s.home.alt_m if s.home is not None else s.origin.alt_m
                alt = alt - home_alt
            elif msg.frame not in (R.MAV_FRAME_GLOBAL_RELATIVE_ALT, R.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                raise _Refusal(R.MAV_RESULT_DENIED, f"Takeoff refused: frame {msg.frame} unsupported")
        # COMMAND_LONG p7 is read as metres above home (home altitude is 0 on Mars' areoid here).
        if not math.isfinite(alt):
            alt = self.config.default_takeoff_alt_m
        return self._takeoff_to(alt, s)

    def _land(self, s: VehicleStatus) -> Action:
        self._check_flyable(s, "Land")
        if s.on_ground:
            raise _Refusal(R.MAV_RESULT_FAILED, "Land refused: not flying")
        return Land()

    def _rtl(self, s: VehicleStatus) -> Action:
        if not s.armed or s.on_ground:
            raise _Refusal(R.MAV_RESULT_FAILED, "RTL refused: not flying")
        if s.home is None:
            raise _Refusal(R.MAV_RESULT_FAILED, "RTL refused: no home position")
        return ReturnToLaunch()

    def _hold(self, s: VehicleStatus) -> Action:
        if not s.armed or s.on_ground:
            raise _Refusal(R.MAV_RESULT_FAILED, "Hold refused: not flying")
        return SetMode(FlightMode.HOLD)

    def _start(self, s: VehicleStatus, first: int | None, last: int | None) -> Action:
        if s.mission_total <= 0:
            raise _Refusal(R.MAV_RESULT_FAILED, "Mission refused: no mission uploaded")
        if first is not None and not 0 <= first < s.mission_total:
            raise _Refusal(R.MAV_RESULT_DENIED, f"Mission refused: item {first} not in mission")
        self._check_flyable(s, "Mission")
        if s.mission_problem is not None:  # limits re-checked at mission start
            raise _Refusal(R.MAV_RESULT_FAILED, f"Mission refused: {s.mission_problem}")
        return StartMission(first=first, last=last)

    def _mission_start(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action:
        first = int(p[0]) if _finite(p[0]) and p[0] >= 0 else 0
        last: int | None = int(p[1]) if _finite(p[1]) and p[1] > 0 and p[1] >= first else None
        if last is not None and last >= s.mission_total:
            last = None
        return self._start(s, first, last)

    def _set_mode(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action:
        # a SET_MODE whose custom_mode has PX4's main/sub bytes speaks PX4 whatever its base mode
        # (MAVROS sends base 1 with custom_mode 6 << 16 for OFFBOARD)
        px4 = msg.get_type() == "SET_MODE" and any(px4_split_custom_mode(msg.custom_mode))
        req = decode_set_mode(p[0], p[1], p[2], px4)
        if req.target is None:
            raise _Refusal(R.MAV_RESULT_DENIED, f"Mode refused: {req.name} not supported here")
        try:
            if req.target == "mission":
                return self._start(s, None, None)
            if req.target == "hold":
                return self._hold(s)
            if req.target == "rtl":
                return self._rtl(s)
            if req.target == "land":
                return self._land(s)
            if req.target == "offboard":
                return self._offboard(s)
            return self._takeoff_to(self.config.default_takeoff_alt_m, s)
        except _Refusal as refusal:  # say which mode it was read as (module docstring)
            raise _Refusal(refusal.result, f"{req.name}: {refusal.text}") from None

    def _offboard(self, s: VehicleStatus) -> Action:
        """PX4's rule (docs/guided.md §3): only while setpoints stream at >= 2 Hz."""
        self._check_flyable(s, "Offboard")
        if not s.offboard_streaming:
            raise _Refusal(R.MAV_RESULT_DENIED, "Offboard refused: no setpoint stream >= 2 Hz")
        return SetMode(FlightMode.OFFBOARD)

    # ------------------------------------------------------- go-to and hold (docs/guided.md §4)
    def _target_enu(self, lat_deg: float, lon_deg: float, alt: float, frame: int | None, s: VehicleStatus,
                    what: str) -> tuple[float, float, float]:
        """A global target -> ENU (design §1). ``frame`` None = COMMAND_LONG (AMSL, as PX4 reads
        it); NaN lat/lon or alt = where the vehicle is."""
        here = s.state.pos_enu_m
        if frame is not None and frame not in (R.MAV_FRAME_GLOBAL, R.MAV_FRAME_GLOBAL_INT,
                                               R.MAV_FRAME_GLOBAL_RELATIVE_ALT, R.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            raise _Refusal(R.MAV_RESULT_DENIED, f"{what} refused: frame {frame} unsupported")
        if _finite(lat_deg) and _finite(lon_deg):
            if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
                raise _Refusal(R.MAV_RESULT_DENIED, f"{what} refused: lat/lon out of range")
            e, n, _u = geo_to_enu(GeoPoint(lat_deg, lon_deg, 0.0), s.origin)
        else:
            e, n = here[0], here[1]
        if _finite(alt):
            relative = frame in (R.MAV_FRAME_GLOBAL_RELATIVE_ALT, R.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            up = alt if relative else alt - (s.home.alt_m if s.home is not None else s.origin.alt_m)
        else:
            up = here[2]
        if math.hypot(e, n) > self.config.max_distance_m:
            raise _Refusal(R.MAV_RESULT_DENIED, f"{what} refused: {math.hypot(e, n):.0f} m from home "
                                                f"exceeds {self.config.max_distance_m:g} m")
        if not 0.0 < up <= self.config.max_alt_m:
            raise _Refusal(R.MAV_RESULT_DENIED,
                           f"{what} refused: alt {up:.1f} m not in (0, {self.config.max_alt_m:g}]")
        return (e, n, up)

    def _global_params(self, p: tuple[float, ...], msg: Any) -> tuple[float, float, float, int | None]:
        """(lat deg, lon deg, alt, frame): COMMAND_INT x/y in degE7 (0 and INT32_MAX = not
        given), COMMAND_LONG p5/p6 in degrees (NaN = not given)."""
        if msg.get_type() == "COMMAND_INT":
            x, y = int(msg.x), int(msg.y)
            given = not ((x == 0 and y == 0) or x == 0x7FFFFFFF or y == 0x7FFFFFFF)
            return ((x * 1e-7, y * 1e-7, float(msg.z), int(msg.frame)) if given
                    else (math.nan, math.nan, float(msg.z), int(msg.frame)))
        return (p[4], p[5], p[6], None)

    def _reposition(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action:
        """MAV_CMD_DO_REPOSITION (p1 ground speed, -1/NaN = default; p2 flags; p4 yaw rad, NaN =
        keep; lat, lon, alt): fly there and hold, pausing a mission (PX4's behaviour)."""
        if not s.armed or s.on_ground:
            raise _Refusal(R.MAV_RESULT_FAILED, "Reposition refused: not flying")
        if s.failsafe is not None:
            raise _Refusal(R.MAV_RESULT_FAILED, f"Reposition refused: failsafe {s.failsafe}")
        lat, lon, alt, frame = self._global_params(p, msg)
        target = self._target_enu(lat, lon, alt, frame, s, "Reposition")
        speed: float | None = None
        if _finite(p[0]) and p[0] > 0.0:
            if p[0] > self.config.max_speed_mps:
                raise _Refusal(R.MAV_RESULT_DENIED,
                               f"Reposition refused: {p[0]:g} m/s exceeds {self.config.max_speed_mps:g}")
            speed = float(p[0])
        yaw = math.pi / 2.0 - p[3] if _finite(p[3]) else None  # NED heading -> ENU psi (design §1)
        return Reposition(target, speed, yaw)

    def _loiter_unlim(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action:
        """MAV_CMD_NAV_LOITER_UNLIM: hold here (MAVProxy's `loiter` sends all zeros), or go to the
        given lat/lon (alt 0 or NaN = keep the altitude) and hold there."""
        lat, lon, alt, frame = self._global_params(p, msg)
        if msg.get_type() == "COMMAND_LONG" and _finite(lat) and _finite(lon) and lat == 0.0 and lon == 0.0:
            lat = lon = math.nan
        if not (_finite(lat) and _finite(lon)):
            return self._hold(s)
        if not s.armed or s.on_ground:
            raise _Refusal(R.MAV_RESULT_FAILED, "Loiter refused: not flying")
        return Reposition(self._target_enu(lat, lon, alt if _finite(alt) and alt != 0.0 else math.nan, frame, s,
                                           "Loiter"))

    def _pause_continue(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action:
        """MAV_CMD_DO_PAUSE_CONTINUE: p1 0 = hold, 1 = continue the paused mission from its
        current item."""
        if not _finite(p[0]) or int(p[0]) not in (0, 1):
            raise _Refusal(R.MAV_RESULT_DENIED, "Pause/continue refused: param1 must be 0 or 1")
        if int(p[0]) == 0:
            return self._hold(s)
        if s.mode is FlightMode.MISSION:
            raise _Refusal(R.MAV_RESULT_FAILED, "Continue refused: mission already running")
        if s.effective_mission_state() == mavlink.MISSION_STATE_COMPLETE or s.mission_total <= 0:
            raise _Refusal(R.MAV_RESULT_FAILED, "Continue refused: no paused mission")
        if s.on_ground:
            raise _Refusal(R.MAV_RESULT_FAILED, "Continue refused: not flying")
        return self._start(s, None, None)

    def _set_mission_current(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action:
        if s.mission_total <= 0:
            raise _Refusal(R.MAV_RESULT_FAILED, "Set current refused: no mission")
        if not _finite(p[0]) or not 0 <= int(p[0]) < s.mission_total:
            raise _Refusal(R.MAV_RESULT_DENIED, f"Set current refused: {p[0]:g} not in mission")
        return SetMissionCurrent(int(p[0]))

    def _change_speed(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action | None:
        if not _finite(p[0]) or int(p[0]) not in (0, 1):
            raise _Refusal(R.MAV_RESULT_DENIED, "Speed refused: only ground/air speed (type 0/1)")
        v = p[1]
        if v == -1.0:
            return None  # "no change" per the spec
        if v == -2.0:
            return ChangeSpeed(None)
        if not _finite(v) or not 0.0 < v <= self.config.max_speed_mps:
            raise _Refusal(R.MAV_RESULT_DENIED,
                           f"Speed refused: {v:g} m/s not in (0, {self.config.max_speed_mps:g}]")
        return ChangeSpeed(float(v))

    def _home(self, s: VehicleStatus) -> Action:
        if s.home is None:
            raise _Refusal(R.MAV_RESULT_TEMPORARILY_REJECTED, "Home refused: no home position yet")
        return GetHomePosition()

    def _msg_id(self, x: float, allowed: frozenset[int], what: str) -> int:
        if not _finite(x) or int(x) != x or int(x) not in allowed:
            raise _Refusal(R.MAV_RESULT_DENIED, f"{what} refused: message {x:g} not available")
        return int(x)

    def _request_message(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action:
        msg_id = self._msg_id(p[0], self.requestable, "Request")
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION and s.home is None:
            raise _Refusal(R.MAV_RESULT_TEMPORARILY_REJECTED, "Request refused: no home position yet")
        return RequestMessage(msg_id, tuple(p[1:]))

    def _set_message_interval(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action:
        msg_id = self._msg_id(p[0], self.streamable, "Interval")
        if not _finite(p[1]) or int(p[1]) != p[1] or p[1] < -1:
            raise _Refusal(R.MAV_RESULT_DENIED, f"Interval refused: {p[1]:g} us invalid")
        return SetMessageInterval(msg_id, int(p[1]))

    def _get_message_interval(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action:
        return GetMessageInterval(self._msg_id(p[0], self.streamable, "Interval"))

    def _capabilities(self, p: tuple[float, ...], s: VehicleStatus, msg: Any) -> Action | None:
        if _finite(p[0]) and int(p[0]) == 1:
            return RequestMessage(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, ())
        return None
