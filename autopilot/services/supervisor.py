"""The vehicle's ground-facing brain, pure: arming, modes, missions, parameters, streams, failsafes.

Composes the socket-free services — Commander (commands), ParamStore (parameters),
MissionProtocol (mission transfer), StreamScheduler + TelemetryEncoder (telemetry) — with the
Navigator (mission execution) and the VehicleStatus they all read. The app (autopilot/app.py)
feeds it decoded ground messages and the state of every control step, and sends what it
returns; ``Out`` pairs a message with its destination (None = every ground peer).

Clocks: ``t_s`` is sim time (the flight); ``now_s`` is the wall clock, which only the ground
protocols' timeouts and stream pacing use (ground stations live in wall time).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from autopilot.control.controller import ControllerConfig
from autopilot.guidance.mission import MissionLimits, flight_items, item_position_enu
from autopilot.guidance.navigator import (
    CurrentItemChanged,
    ItemReached,
    ItemSkipped,
    MissionFinished,
    ModeChanged,
    Navigator,
    NavigatorConfig,
    NavMode,
    TouchedDown,
)
from autopilot.records import MissionItem, Reference, VehicleState
from autopilot.services import commander as cmd
from autopilot.services.mission_protocol import MissionProtocol
from autopilot.services.params import ParamStore
from autopilot.services.telemetry import DEFAULT_INTERVALS_S, StreamScheduler, TelemetryEncoder
from autopilot.services.vehicle_status import FlightMode, LinkCounters, SensorHealth, VehicleStatus
from marscoax_base.geo import JEZERO_HOME, GeoPoint

Out = tuple[Any, Hashable | None]
MAV_TYPE_GCS = mavlink2.MAV_TYPE_GCS
_MISSION_MSGS = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                           "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
                           "MISSION_SET_CURRENT"})
_PARAM_MSGS = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})
_SENSOR_FRESH_S = 1.0
_FS_ACTIONS = {1: "hold", 2: "rtl", 3: "land"}


@dataclass(frozen=True, slots=True)
class FlightPhase:
    """What the control loop should do this step."""

    flying: bool                      # close the loop (else idle: zero thrust)
    reference: Reference | None


class Supervisor:
    """See the module docstring. ``on_controller_config`` receives every parameter-driven change."""

    def __init__(self, sysid: int, compid: int, base_controller: ControllerConfig, preset: str,
                 on_controller_config: Callable[[ControllerConfig], None],
                 say: Callable[[str, int], None], home: GeoPoint = JEZERO_HOME) -> None:
        self.sysid = sysid
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.encoder = TelemetryEncoder(self.mav, capabilities=_capabilities())
        self.status = VehicleStatus(origin=home)
        self._home = home
        self._base_controller = base_controller
        self._on_controller_config = on_controller_config
        self._say = say
        self.params = ParamStore(self.mav, base_controller, preset=preset, encoder=self.encoder,
                                 on_change=self._param_changed)
        self.commander = cmd.Commander(self.mav, self.params.apply_to_commander_config(cmd.CommanderConfig()),
                                       encoder=self.encoder)
        self.mission = MissionProtocol(sysid, compid, self._mission_limits(), lambda: self._home,
                                       on_mission_changed=self._mission_changed,
                                       on_current_changed=self._current_changed)
        self.scheduler = StreamScheduler(self.params.stream_defaults_s(DEFAULT_INTERVALS_S))
        self.navigator = self._new_navigator()
        self.outbox: list[Out] = []
        self.mission_version = 0
        self.touchdowns = 0
        self.encode_errors = 0
        self._last_gcs_hb_s: float | None = None
        self._gcs_failsafe_stage = 0
        self._last_sensor_s: float | None = None
        self._last_gps_s: float | None = None
        self._was_flying_mode = False

    # ---------------------------------------------------------------- helpers
    def _new_navigator(self) -> Navigator:
        cfg = self.params.apply_to_navigator_config(NavigatorConfig())
        return Navigator(cfg, self._home)

    def _mission_limits(self) -> MissionLimits:
        return MissionLimits(max_alt_m=self.params.get("MIS_MAX_ALT"), max_distance_m=self.params.get("MIS_MAX_DIST"),
                             max_speed_mps=self.params.get("MIS_MAX_SPEED"))

    def text(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO) -> None:
        """A STATUSTEXT to every ground peer (and the process log through ``say``)."""
        self._say(text, severity)
        for m in self.encoder.statustext(text, severity):
            self.outbox.append((m, None))

    def drain(self) -> list[Out]:
        out, self.outbox = self.outbox, []
        return out

    def _param_changed(self, name: str, value: float) -> None:
        self._on_controller_config(self.params.apply_to_controller_config(self._base_controller))
        self.commander.config = self.params.apply_to_commander_config(self.commander.config)
        self.mission.limits = self._mission_limits()
        if name.startswith("TEL_"):
            self.scheduler = StreamScheduler(self.params.stream_defaults_s(DEFAULT_INTERVALS_S))

    def _mission_changed(self, items: list[MissionItem]) -> None:
        self.mission_version += 1
        self.status.mission_total = len(flight_items(items))
        self.text(f"mission accepted: {self.status.mission_total} items" if items else "mission cleared")

    def _current_changed(self, seq: int) -> None:
        self.status.mission_seq = seq
        if self.navigator.mode == NavMode.MISSION:
            pos = self.status.state.pos_enu_m
            self.navigator.set_current(seq, self.status.t_s, pos)

    def mission_path_enu(self) -> list[tuple[float, float, float]]:
        """Positions of the flight items with a position (the planned path, for Foxglove)."""
        out = []
        for it in flight_items(self.mission.items):
            p = item_position_enu(it, self._home)
            if all(math.isfinite(v) for v in p):
                out.append(p)
        return out

    # ------------------------------------------------------------ HIL inputs
    def on_hil_sensor(self, now_s: float, gps: bool) -> None:
        if gps:
            self._last_gps_s = now_s
            if self.status.home is None:
                self.status.home = self._home
        else:
            self._last_sensor_s = now_s

    def on_link_counters(self, rx_packets: int, rx_dropped: int, rx_errors: int) -> None:
        self.status.link = LinkCounters(rx_packets, rx_dropped, rx_errors)

    # ----------------------------------------------------------- control step
    def step(self, state: VehicleState, u1: float) -> FlightPhase:
        """Called every control step with the state the controller uses; returns what to fly."""
        st = self.status
        st.t_s = state.t_s
        st.state = state
        st.throttle_pct = max(0.0, min(100.0, 100.0 * u1 / self.params.get("U1_MAX")))
        nav = self.navigator
        if not st.armed or nav.mode == NavMode.IDLE:
            self._sync_mode()
            st.landed_state = (mavlink2.MAV_LANDED_STATE_ON_GROUND if state.pos_enu_m[2] < 0.05
                               else mavlink2.MAV_LANDED_STATE_IN_AIR)
            return FlightPhase(False, None)
        ref = nav.update(state.t_s, state.pos_enu_m, state.vel_enu_mps)
        for ev in nav.pop_events():
            self._on_nav_event(ev)
        self._sync_mode()
        if not st.armed:
            return FlightPhase(False, None)
        mode = nav.mode
        st.landed_state = (mavlink2.MAV_LANDED_STATE_TAKEOFF if mode == NavMode.TAKEOFF
                           else mavlink2.MAV_LANDED_STATE_LANDING if mode == NavMode.LAND
                           else mavlink2.MAV_LANDED_STATE_IN_AIR)
        return FlightPhase(True, ref)

    def paper_step(self, state: VehicleState) -> None:
        """Paper mode (--paper h3|h5): armed from t = 0, flying the paper's reference as a mission."""
        st = self.status
        st.t_s = state.t_s
        st.state = state
        if not st.armed:
            st.armed = True
            st.mode = FlightMode.MISSION
            st.landed_state = mavlink2.MAV_LANDED_STATE_IN_AIR
            self.outbox.append((self.encoder.heartbeat(st), None))

    def _sync_mode(self) -> None:
        mode = FlightMode(self.navigator.mode.value)
        if mode is not self.status.mode:
            self.status.mode = mode
            self.outbox.append((self.encoder.heartbeat(self.status), None))

    def _on_nav_event(self, ev: Any) -> None:
        st = self.status
        if isinstance(ev, ItemReached):
            self.outbox.append((self.encoder.mission_item_reached(ev.seq), None))
        elif isinstance(ev, CurrentItemChanged):
            st.mission_seq = ev.seq
            for m in self.mission.note_current(ev.seq):
                self.outbox.append((m, None))
        elif isinstance(ev, ItemSkipped):
            self.text(f"item {ev.seq} (cmd {ev.command}) skipped", mavlink2.MAV_SEVERITY_WARNING)
        elif isinstance(ev, MissionFinished):
            self.mission.mission_state = mavlink2.MISSION_STATE_COMPLETE
            st.mission_state = mavlink2.MISSION_STATE_COMPLETE
            self.text("mission complete")
        elif isinstance(ev, ModeChanged):
            self.text(f"mode {str(ev.mode).upper()}")
        elif isinstance(ev, TouchedDown):
            self.touchdowns += 1
            x, y, _z = ev.pos_enu_m
            self.disarm(f"landed at E{x:.2f} N{y:.2f}: disarmed")

    # ------------------------------------------------------------ execution
    def arm(self) -> None:
        self.status.armed = True
        self.status.mission_state = None
        self.text("armed")

    def disarm(self, why: str = "disarmed") -> None:
        self.status.armed = False
        self.navigator = self._new_navigator()
        self.status.landed_state = mavlink2.MAV_LANDED_STATE_ON_GROUND
        self._sync_mode()
        self.text(why)

    def _execute(self, action: Any, sender: Hashable) -> None:
        st = self.status
        t, pos = st.t_s, st.state.pos_enu_m
        nav = self.navigator
        if isinstance(action, cmd.Arm):
            self.arm()
        elif isinstance(action, cmd.Disarm):
            self.disarm("disarmed (forced)" if action.force else "disarmed")
        elif isinstance(action, cmd.Takeoff):
            nav.takeoff(action.alt_m, t, pos)
        elif isinstance(action, cmd.Land):
            nav.land(t, pos)
        elif isinstance(action, cmd.ReturnToLaunch):
            nav.rtl(t, pos)
        elif isinstance(action, cmd.SetMode):
            nav.hold(t, pos)
        elif isinstance(action, cmd.StartMission):
            items = self.mission.items
            first = action.first if action.first is not None else self.mission.current_seq
            self.mission.mission_state = mavlink2.MISSION_STATE_ACTIVE
            st.mission_state = None
            nav.start_mission(items, t, pos, start_seq=max(0, int(first)))
        elif isinstance(action, cmd.SetMissionCurrent):
            ok, msgs = self.mission.set_current(action.seq)
            self.outbox.extend((m, None) for m in msgs)
        elif isinstance(action, cmd.ChangeSpeed):
            nav.set_speed(action.speed_mps if action.speed_mps is not None else self.params.get("MIS_SPEED"))
        elif isinstance(action, cmd.RequestMessage):
            m = self.mission.mission_current_msg() if action.msg_id == mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT \
                else self.encoder.encode(action.msg_id, st)
            if m is not None:
                self.outbox.append((m, sender))
        elif isinstance(action, cmd.GetHomePosition):
            m = self.encoder.home_position(st)
            if m is not None:
                self.outbox.append((m, sender))
        elif isinstance(action, cmd.SetMessageInterval):
            self.scheduler.set_interval(action.msg_id, action.interval_us)
        elif isinstance(action, cmd.GetMessageInterval):
            self.outbox.append((self.encoder.message_interval(action.msg_id,
                                                              self.scheduler.interval_us(action.msg_id)), sender))

    # ------------------------------------------------------------ ground link
    def handle_ground(self, msg: Any, now_s: float, sender: Hashable) -> None:
        """One decoded message from a ground peer; replies land in the outbox."""
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            if msg.type == MAV_TYPE_GCS:
                self._last_gcs_hb_s = now_s
                if self._gcs_failsafe_stage:
                    self._gcs_failsafe_stage = 0
                    self.status.failsafe = None
                    self.text(f"ground link regained; staying in {self.status.mode.name}")
            return
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            outcome = self.commander.handle(msg, self.status, now_s)
            if outcome.result is None:
                return
            for m in outcome.messages:
                self.outbox.append((m, sender))
            if outcome.action is not None and not outcome.duplicate:
                self._execute(outcome.action, sender)
        elif mtype in _MISSION_MSGS:
            for m in self.mission.handle(msg, now_s, sender):
                self.outbox.append((m, sender))
            self.status.mission_seq = self.mission.current_seq
        elif mtype in _PARAM_MSGS:
            for m in self.params.handle(msg, now_s):
                self.outbox.append((m, sender))
        elif mtype == "REQUEST_DATA_STREAM":
            if msg.target_system in (0, self.sysid):
                self.scheduler.request_data_stream(msg.req_stream_id, msg.req_message_rate, bool(msg.start_stop))

    # ----------------------------------------------------------------- ticks
    def tick(self, now_s: float, hil_alive: bool) -> None:
        """Streams, protocol retries, sensor health and the ground-link failsafe (wall clock)."""
        st = self.status
        fresh = self._last_sensor_s is not None and now_s - self._last_sensor_s < _SENSOR_FRESH_S
        gps = self._last_gps_s is not None and now_s - self._last_gps_s < _SENSOR_FRESH_S
        if hil_alive and fresh:
            health = SensorHealth(True, True, True, True, gps)
        else:
            health = SensorHealth(False, False, False, False, gps)
        if health != st.sensors:
            st.sensors = health
        st.hil_enabled = hil_alive
        if not hil_alive and st.failsafe is None and self._last_sensor_s is not None:
            st.failsafe = "simulator link lost"
        elif hil_alive and st.failsafe == "simulator link lost":
            st.failsafe = None
        peer = self.mission.peer
        for m in self.mission.tick(now_s):
            self.outbox.append((m, peer))
        for m in self.params.tick(now_s):
            self.outbox.append((m, None))
        for mid in self.scheduler.due(now_s):
            try:
                m = (self.mission.mission_current_msg() if mid == mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT
                     else self.encoder.encode(mid, st))
            except (ValueError, OverflowError, struct.error):
                self.encode_errors += 1  # a value the message cannot carry: skip it, never crash
                continue
            if m is not None:
                self.outbox.append((m, None))
        self._ground_failsafe(now_s)

    def _ground_failsafe(self, now_s: float) -> None:
        timeout = self.params.get("FS_GCS_TIMEOUT")
        st = self.status
        if timeout <= 0 or self._last_gcs_hb_s is None or not st.armed or st.mode is FlightMode.IDLE:
            return
        silent = now_s - self._last_gcs_hb_s
        action = _FS_ACTIONS.get(int(self.params.get("FS_GCS_ACTION")))
        if action is None:
            return
        t, pos = st.t_s, st.state.pos_enu_m
        if self._gcs_failsafe_stage == 0 and silent > timeout:
            self._gcs_failsafe_stage = 1
            st.failsafe = "ground link lost"
            if st.mode not in (FlightMode.LAND, FlightMode.RTL):
                self.navigator.hold(t, pos)
            self.text(f"failsafe: ground link lost {silent:.1f}s, holding", mavlink2.MAV_SEVERITY_CRITICAL)
        elif self._gcs_failsafe_stage == 1 and silent > 2.0 * timeout and action != "hold":
            self._gcs_failsafe_stage = 2
            if action == "rtl" and st.mode is not FlightMode.RTL:
                self.navigator.rtl(t, pos)
            elif action == "land" and st.mode is not FlightMode.LAND:
                self.navigator.land(t, pos)
            self.text(f"failsafe: ground link still lost, {action.upper()}", mavlink2.MAV_SEVERITY_CRITICAL)

    # ---------------------------------------------------------------- status
    def status_dict(self) -> dict[str, Any]:
        st = self.status
        return {
            "mode": st.mode.name, "armed": st.armed, "landed_state": st.landed_state,
            "failsafe": st.failsafe, "touchdowns": self.touchdowns,
            "mission": {"current": st.mission_seq, "count": st.mission_total, "version": self.mission_version,
                        "items": [_item_dict(i) for i in self.mission.items]},
        }


def _item_dict(item: MissionItem) -> dict[str, float]:
    return {f: getattr(item, f) for f in item.__dataclass_fields__}


def _capabilities() -> int:
    from autopilot.services.telemetry import DEFAULT_CAPABILITIES

    # the mission protocol serves the legacy MISSION_ITEM / MISSION_REQUEST path too
    return DEFAULT_CAPABILITIES | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
