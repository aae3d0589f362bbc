"""The vehicle's ground-facing brain, pure: arming, modes, missions, parameters, streams, failsafes.

Composes the socket-free services — Commander (commands), ParamProtocol over the ParamRegistry (parameters),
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
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from autopilot.control import controller as ctl
from autopilot.control.controller import ControllerConfig
from autopilot.guidance import mission as mission_items
from autopilot.guidance import navigator as nav_params
from autopilot.guidance.mission import (
    MissionLimits,
    first_flight_seq,
    flight_items,
    item_position_enu,
    validate_mission,
)
from autopilot.guidance.navigator import (
    CurrentItemChanged,
    FlightMode,
    ItemReached,
    ItemSkipped,
    MissionFinished,
    ModeChanged,
    Navigator,
    NavigatorConfig,
    TouchedDown,
)
from autopilot.param_registry import INT32, Binding, ParamRegistry, ParamSpec
from autopilot.records import MissionItem, Reference, Vec3, VehicleState
from autopilot.services import commander as cmd
from autopilot.services import mission_protocol, offboard, params, telemetry
from autopilot.services.mission_protocol import MissionProtocol
from autopilot.services.params import ParamProtocol
from autopilot.services.telemetry import StreamScheduler, TelemetryConfig, TelemetryEncoder
from autopilot.services.vehicle_status import LinkCounters, SensorHealth, VehicleStatus
from marscoax_base.geo import JEZERO_HOME, GeoPoint

Out = tuple[Any, Hashable | None]
MAV_TYPE_GCS = mavlink2.MAV_TYPE_GCS
_MISSION_MSGS = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                           "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL",
                           "MISSION_SET_CURRENT"})
_PARAM_MSGS = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})
_SENSOR_FRESH_S = 1.0
# AUTOPILOT_VERSION.capabilities: what each service makes true, declared beside its code.
CAPABILITIES = telemetry.CAPABILITIES | cmd.CAPABILITIES | params.CAPABILITIES | mission_protocol.CAPABILITIES
_FS_ACTIONS = {1: "hold", 2: "rtl", 3: "land"}
FAULT_HOLD_S = 2.0        # sim s the vehicle holds after an internal error before it lands (design §8)
_VISION_LOST_WARN_S = 0.3  # no visual fix this long in flight: say the vehicle dead-reckons
FAULT_TEXT_PERIOD_S = 1.0  # at most one CRITICAL STATUSTEXT per this many sim s while errors repeat


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    """What the supervisor itself is tuned by (the parameters below)."""

    control_rate_hz: int = 250       # one control step per simulator frame (read-only: the sim sets it)
    land_disarm_s: float = 2.0       # disarm this long after touchdown (0: stay armed)
    hil_timeout_s: float = 1.0       # simulator silent this long -> failsafe
    gcs_timeout_s: float = 0.0       # no GCS heartbeat this long -> gcs_action (0: off)
    gcs_action: int = 2              # 0 none, 1 hold, 2 rtl, 3 land
    nav_noaid_s: float = 5.0         # flying on the estimate: no visual fix this long -> land (EKF2_NOAID_TOUT)
    nav_range_lost_s: float = 1.0    # flying on the estimate: no laser reading this long -> land

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.control_rate_hz


_SUP = SupervisorConfig()
# Parameters (docs/parameters.md) beside the config they drive; two tuples so the vehicle's table
# keeps its order (the loop's after the controller's, the failsafes last).
LOOP_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("CTRL_RATE_HZ", _SUP.control_rate_hz, 10, 2000, "Hz",
              "Control rate: one step per simulator frame (HIL lockstep step); the first step of a "
              "flight integrates the observers over 1/CTRL_RATE_HZ", INT32, "control_rate_hz", read_only=True,
              effect="the simulator's frame rate (marscoax-sim --hil-rate-hz), measured from its first frames"),
)
FAILSAFE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("LND_DISARM_S", _SUP.land_disarm_s, 0.0, 60.0, "s", "Auto-disarm delay after touchdown (0 = never)",
              field="land_disarm_s", effect="at once (counted from the touchdown)"),
    ParamSpec("FS_HIL_TIMEOUT", _SUP.hil_timeout_s, 0.05, 60.0, "s",
              "No HIL data for this long -> failsafe (sim link lost); starts at --hil-timeout-s",
              field="hil_timeout_s"),
    ParamSpec("FS_GCS_TIMEOUT", _SUP.gcs_timeout_s, 0.0, 600.0, "s",
              "No GCS heartbeat for this long -> FS_GCS_ACTION (0 = off)", field="gcs_timeout_s"),
    ParamSpec("FS_GCS_ACTION", _SUP.gcs_action, 0, 3, "enum", "Ground-link loss action: 0 none, 1 hold, 2 rtl, 3 land",
              INT32, "gcs_action"),
    ParamSpec("FS_NAV_NOAID_S", _SUP.nav_noaid_s, 0.5, 60.0, "s",
              "Flying on the estimate: dead-reckon without a visual fix at most this long, then land "
              "vertically (PX4 EKF2_NOAID_TOUT)", field="nav_noaid_s"),
    ParamSpec("FS_NAV_RNG_S", _SUP.nav_range_lost_s, 0.1, 60.0, "s",
              "Flying on the estimate: no laser reading for this long -> land", field="nav_range_lost_s"),
)
BINDING = Binding.of(SupervisorConfig, LOOP_PARAMS + FAILSAFE_PARAMS)

# The vehicle's parameters in PARAM_VALUE index order, and every config they drive.
VEHICLE_PARAMS: tuple[ParamSpec, ...] = (*ctl.PARAMS, *LOOP_PARAMS, *telemetry.PARAMS, *cmd.PARAMS,
                                         *mission_items.PARAMS, *nav_params.PARAMS, *FAILSAFE_PARAMS,
                                         *offboard.PARAMS)
BINDINGS: tuple[Binding, ...] = (ctl.BINDING, BINDING, telemetry.BINDING, cmd.BINDING, mission_items.BINDING,
                                 nav_params.BINDING, offboard.BINDING)
_SETPOINT_MSGS = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"})
_UNFLOWN_SETPOINT_MSGS = frozenset({"SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET"})
SETPOINT_TEXT_PERIOD_S = 2.0  # at most one STATUSTEXT per this many wall s about refused setpoints
SETPOINT_IDLE_TELL_S = 2.0    # a setpoint stream outside OFFBOARD this long (wall) is told it is not flown


def vehicle_registry(controller: ControllerConfig | None = None, preset: str = "paper",
                     values: Mapping[str, float] | None = None) -> ParamRegistry:
    """The vehicle's parameters: controller-mapped defaults from ``controller`` (the ``preset``
    it was built from), others from their declarations, ``values`` overriding (start-up flags)."""
    start = ctl.BINDING.values(controller or ControllerConfig(), ctl.PARAMS)
    start["CTRL_PRESET"] = float(ctl.PRESETS.index(preset))
    return ParamRegistry(VEHICLE_PARAMS, {**start, **(values or {})})


@dataclass(frozen=True, slots=True)
class FlightPhase:
    """What the control loop should do this step."""

    flying: bool                      # close the loop (else idle: zero thrust)
    reference: Reference | None


class Supervisor:
    """See the module docstring. ``on_controller_config`` receives every parameter-driven change;
    ``param_values`` sets start values of parameters (e.g. FS_HIL_TIMEOUT from --hil-timeout-s).

    Parameters: every consumer subscribes to the registry (``self.registry``) and rebuilds its
    config from it the moment a change is accepted (docs/parameters.md, "Takes effect")."""

    def __init__(self, sysid: int, compid: int, base_controller: ControllerConfig, preset: str,
                 on_controller_config: Callable[[ControllerConfig], None],
                 say: Callable[[str, int], None], home: GeoPoint = JEZERO_HOME,
                 param_values: Mapping[str, float] | None = None) -> None:
        self.sysid = sysid
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.encoder = TelemetryEncoder(self.mav, capabilities=CAPABILITIES)
        self.status = VehicleStatus(origin=home)
        self._home = home
        self._say = say
        self.registry = reg = vehicle_registry(base_controller, preset, param_values)
        self.params = ParamProtocol(self.mav, reg, encoder=self.encoder)
        self.config: SupervisorConfig = BINDING.apply(SupervisorConfig(), reg)
        self.controller_config: ControllerConfig = ctl.BINDING.apply(base_controller, reg)
        self.commander = cmd.Commander(self.mav, cmd.BINDING.apply(cmd.CommanderConfig(), reg), encoder=self.encoder)
        self.mission = MissionProtocol(sysid, compid, mission_items.BINDING.apply(MissionLimits(), reg),
                                       lambda: self._home, on_mission_changed=self._mission_changed,
                                       on_current_changed=self._current_changed,
                                       clear_refusal=self._clear_refusal)
        self.scheduler = StreamScheduler(telemetry.BINDING.apply(TelemetryConfig(), reg).intervals_s())
        self.navigator = self._new_navigator()
        self.offboard_config: offboard.OffboardConfig = offboard.BINDING.apply(offboard.OffboardConfig(), reg)
        self.offboard = offboard.OffboardStream()
        self._offb_loss_stage = 0
        self._offb_loss_since_s = 0.0
        self._setpoint_text_at_s = -math.inf
        self._stream_since_s = 0.0
        self._stream_told = False

        def controller_changed(_: frozenset[str]) -> None:
            self.controller_config = ctl.BINDING.apply(base_controller, reg)
            on_controller_config(self.controller_config)

        def commander_changed(_: frozenset[str]) -> None:
            self.commander.config = cmd.BINDING.apply(self.commander.config, reg)

        def limits_changed(_: frozenset[str]) -> None:
            self.mission.limits = mission_items.BINDING.apply(self.mission.limits, reg)
            self._check_mission()

        def streams_changed(_: frozenset[str]) -> None:
            self.scheduler.set_defaults(telemetry.BINDING.apply(TelemetryConfig(), reg).intervals_s())

        def navigator_changed(_: frozenset[str]) -> None:
            self.navigator.set_config(self._navigator_config(), self.status.t_s)

        def own_changed(_: frozenset[str]) -> None:
            self.config = BINDING.apply(self.config, reg)

        def offboard_changed(_: frozenset[str]) -> None:
            self.offboard_config = offboard.BINDING.apply(self.offboard_config, reg)

        for binding, callback in ((ctl.BINDING, controller_changed), (cmd.BINDING, commander_changed),
                                  (mission_items.BINDING, limits_changed), (telemetry.BINDING, streams_changed),
                                  (nav_params.BINDING, navigator_changed), (BINDING, own_changed),
                                  (offboard.BINDING, offboard_changed)):
            reg.subscribe(binding.names, callback)
        self.outbox: list[Out] = []
        self.mission_version = 0
        self.touchdowns = 0
        self.encode_errors = 0
        self._last_gcs_hb_s: float | None = None
        self._gcs_failsafe_stage = 0
        self._last_sensor_s: float | None = None
        self._last_gps_s: float | None = None
        self._was_flying_mode = False
        self._landed: tuple[float, Vec3, Vec3] | None = None  # (sim time, where, planned) of a touchdown still armed
        self.internal_errors = 0
        self.ignored_unsigned_heartbeats = 0
        self._fault_land_at_s: float | None = None   # internal-error failsafe: land at this sim time
        self._nav_dead_reckoning = False              # vision lost in flight (warned)
        self._fault_text_at_s = -math.inf

    # ---------------------------------------------------------------- helpers
    def _navigator_config(self) -> NavigatorConfig:
        return nav_params.BINDING.apply(NavigatorConfig(), self.registry)

    def _new_navigator(self) -> Navigator:
        return Navigator(self._navigator_config(), self._home)

    def note_control_period(self, period_s: float) -> None:
        """The simulator's frame period, learned by the app: CTRL_RATE_HZ reports it (read-only;
        a changed value is broadcast as PARAM_VALUE, as PX4 does for a parameter it changes)."""
        spec = self.registry.spec("CTRL_RATE_HZ")
        if not (period_s > 0.0 and math.isfinite(period_s)):
            return
        hz = min(spec.max, max(spec.min, round(1.0 / period_s)))
        _, changed = self.registry.set("CTRL_RATE_HZ", hz, owner=True)
        if changed:
            self.outbox.append((self.params.param_value(self.registry.index("CTRL_RATE_HZ")), None))

    def hil_link_alive(self, now_s: float, last_rx_s: float) -> bool:
        """The simulator link is up: a HIL frame within FS_HIL_TIMEOUT (wall clock; ``last_rx_s``
        < 0 = never heard)."""
        return last_rx_s >= 0 and now_s - last_rx_s < self.config.hil_timeout_s

    def text(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO) -> None:
        """A STATUSTEXT to every ground peer (and the process log through ``say``)."""
        self._say(text, severity)
        self.text_to(None, text, severity)

    def text_to(self, dest: Any, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO) -> None:
        """A STATUSTEXT to ``dest`` only (None: every ground peer), e.g. to the sender whose frames
        were refused; not in the process log (``text`` logs, then calls this)."""
        for m in self.encoder.statustext(text, severity):
            self.outbox.append((m, dest))

    def drain(self) -> list[Out]:
        out, self.outbox = self.outbox, []
        return out

    def _check_mission(self) -> None:
        """The stored mission against today's MIS_MAX_* limits (the limits may have been lowered
        since the upload): the commander refuses arming and mission start while it fails."""
        items = self.mission.items
        res = validate_mission(items, self.mission.limits, self._home) if items else None
        self.status.mission_problem = None if res is None or res.ok else res.reason

    def _mission_running(self) -> bool:
        return self.status.armed and self.navigator.mode == FlightMode.MISSION

    def _clear_refusal(self) -> str | None:
        """Why a MISSION_CLEAR_ALL (or a MISSION_COUNT of 0) is refused now: while a mission is
        being flown (ArduPilot's rule), so MISSION_CURRENT never shows no mission while one flies."""
        return "mission running (hold, land or RTL first)" if self._mission_running() else None

    def _mission_changed(self, items: list[MissionItem]) -> None:
        self.mission_version += 1
        self.status.mission_total = len(flight_items(items))
        self._check_mission()
        self.text(f"mission accepted: {self.status.mission_total} items" if items else "mission cleared")
        if items and self._mission_running():
            # A new mission uploaded while one is flown replaces it at once, from its first item
            # (design §5.4), so what MISSION_CURRENT reports is what the vehicle flies.
            st = self.status
            first = first_flight_seq(items)
            self.navigator.start_mission(items, st.t_s, st.state.pos_enu_m, start_seq=first)
            self.mission.mission_state = mavlink2.MISSION_STATE_ACTIVE
            st.mission_seq = first
            self.text(f"new mission in flight: flying it from item {first}", mavlink2.MAV_SEVERITY_NOTICE)

    def _current_changed(self, seq: int) -> None:
        self.status.mission_seq = seq
        if self.navigator.mode == FlightMode.MISSION:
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
        st.throttle_pct = max(0.0, min(100.0, 100.0 * u1 / self.controller_config.u1_max_mps2))
        nav = self.navigator
        if self._fault_land_at_s is not None and st.t_s >= self._fault_land_at_s and st.armed:
            self._fault_land_at_s = None
            if nav.mode not in (FlightMode.LAND, FlightMode.IDLE):
                nav.land(st.t_s, state.pos_enu_m)
                self.text("failsafe: internal error, landing", mavlink2.MAV_SEVERITY_CRITICAL)
        if not st.armed or nav.mode == FlightMode.IDLE:
            self._sync_mode()
            st.landed_state = (mavlink2.MAV_LANDED_STATE_ON_GROUND if state.pos_enu_m[2] < 0.05
                               else mavlink2.MAV_LANDED_STATE_IN_AIR)
            self._landed_disarm(state.t_s)
            return FlightPhase(False, None)
        self._landed = None
        ref = nav.update(state.t_s, state.pos_enu_m, state.vel_enu_mps)
        for ev in nav.pop_events():
            self._on_nav_event(ev)
        self._sync_mode()
        if not st.armed or nav.mode == FlightMode.IDLE:
            return FlightPhase(False, None)
        mode = nav.mode
        st.landed_state = (mavlink2.MAV_LANDED_STATE_TAKEOFF if mode == FlightMode.TAKEOFF
                           else mavlink2.MAV_LANDED_STATE_LANDING if mode == FlightMode.LAND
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
            self.text("armed")  # said as a commanded arming says it: the log's outcome reads it

    def _sync_mode(self) -> None:
        mode = self.navigator.mode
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
            # where the vehicle is, not where the leg ended (that is "planned")
            self._landed = (ev.t_s, ev.measured_enu_m or ev.pos_enu_m, ev.pos_enu_m)
            st.landed_state = mavlink2.MAV_LANDED_STATE_ON_GROUND
            if self.config.land_disarm_s <= 0:
                x, y, _z = self._landed[1]
                self.text(f"landed at E{x:.2f} N{y:.2f}: staying armed (LND_DISARM_S 0)")
            self._landed_disarm(ev.t_s)

    @property
    def landed_disarm_pending(self) -> bool:
        """Touched down, armed, and LND_DISARM_S > 0 still counting (sim time)."""
        return self._landed is not None and self.status.armed and self.config.land_disarm_s > 0

    def _landed_disarm(self, t_s: float) -> None:
        """Disarm LND_DISARM_S (sim time) after a touchdown, unless it is 0 (PX4's COM_DISARM_LAND)."""
        if self._landed is None or not self.status.armed:
            return
        t_down, (x, y, _z), (px, py, _pz) = self._landed
        delay = self.config.land_disarm_s
        if delay > 0 and t_s - t_down >= delay:
            self.disarm(f"landed at E{x:.2f} N{y:.2f} (planned E{px:.2f} N{py:.2f}): disarmed")

    # ------------------------------------------------------------ execution
    def arm(self) -> None:
        self.status.armed = True
        self.status.mission_state = None
        self.text("armed")

    def internal_fault(self, where: str, exc: BaseException) -> None:
        """An exception escaped ``where`` (navigation, control, service): count it, say so
        (CRITICAL STATUSTEXT, rate-limited while it repeats) and, in the air, fail safe: hold
        where the reference is (a fresh navigator if the current one cannot), then land after
        FAULT_HOLD_S (design §8). The app sends the controller's safe command for the step."""
        st = self.status
        self.internal_errors += 1
        first = st.failsafe is None or not st.failsafe.startswith("internal error")
        if first or st.t_s - self._fault_text_at_s >= FAULT_TEXT_PERIOD_S:
            self._fault_text_at_s = st.t_s
            action = "hold, then land" if st.armed and not st.on_ground else "no flight"
            self.text(f"internal error #{self.internal_errors} in {where}: {type(exc).__name__}: {exc}; "
                      f"failsafe: {action}", mavlink2.MAV_SEVERITY_CRITICAL)
        if not first:
            return
        st.failsafe = f"internal error in {where}"
        if not st.armed or st.on_ground:
            return
        t, pos = st.t_s, st.state.pos_enu_m
        try:
            self.navigator.hold(t, pos)
        except Exception:  # the navigator itself is what failed: start a fresh one here
            self.navigator = self._new_navigator()
            self.navigator.hold(t, pos)
        self.navigator.pop_events()
        self._sync_mode()
        self._fault_land_at_s = t + FAULT_HOLD_S

    def nav_failsafe(self, vision_lost_s: float, range_lost_s: float, diverged: bool,
                     desync: bool = False) -> None:
        """Flying on the estimate (design §10), every control step: vision lost -> dead-reckon
        (WARNING) for at most FS_NAV_NOAID_S, then land vertically where the estimate is; no laser
        reading for FS_NAV_RNG_S -> land; the estimator diverged (its visual position test ratios
        above 1 for NavConfig.divergence_s, like ArduPilot's FS_EKF_THRESH) -> land; the camera out
        of sync with the IMU (``desync``, Ingenuity flight 53) -> land at once, without waiting for
        FS_NAV_NOAID_S: its frames cannot be placed in time, so none will be fused again. CRITICAL
        STATUSTEXT when the failsafe acts; once per flight."""
        st = self.status
        nav = self.navigator
        if not st.armed or nav.mode in (FlightMode.IDLE, FlightMode.LAND) or st.on_ground:
            self._nav_dead_reckoning = False
            return
        cfg = self.config
        if vision_lost_s > _VISION_LOST_WARN_S and not self._nav_dead_reckoning:
            self._nav_dead_reckoning = True
            self.text(f"vision lost: dead-reckoning on IMU and laser, landing in {cfg.nav_noaid_s:g}s "
                      "without a fix", mavlink2.MAV_SEVERITY_WARNING)
        elif vision_lost_s <= _VISION_LOST_WARN_S:
            self._nav_dead_reckoning = False
        if desync:
            reason = "visual odometry out of sync with the IMU"
        elif diverged:
            reason = "estimator diverged"
        elif vision_lost_s > cfg.nav_noaid_s:
            reason = f"no visual fix for {vision_lost_s:.1f}s"
        elif range_lost_s > cfg.nav_range_lost_s:
            reason = f"rangefinder lost for {range_lost_s:.1f}s"
        else:
            return
        st.failsafe = f"navigation: {reason}"
        nav.land(st.t_s, st.state.pos_enu_m)
        nav.pop_events()
        self._sync_mode()
        self.text(f"failsafe: {reason}, landing vertically", mavlink2.MAV_SEVERITY_CRITICAL)

    def disarm(self, why: str = "disarmed") -> None:
        if self.status.failsafe is not None and self.status.failsafe.startswith("navigation: "):
            self.status.failsafe = None  # on the ground: the preflight check decides about the next flight
        if self.status.failsafe is not None and self.status.failsafe.startswith("internal error"):
            self.status.failsafe = None  # on the ground again: the operator may re-arm
        self._fault_land_at_s = None
        self.status.armed = False
        self._landed = None
        self.navigator = self._new_navigator()
        self.status.landed_state = mavlink2.MAV_LANDED_STATE_ON_GROUND
        self._sync_mode()
        self.text(why)

    def _execute(self, action: Any, sender: Hashable) -> None:
        st = self.status
        t, pos = st.t_s, st.state.pos_enu_m
        nav = self.navigator
        if isinstance(action, (cmd.Takeoff, cmd.Land, cmd.ReturnToLaunch, cmd.SetMode, cmd.Reposition,
                               cmd.StartMission)):
            self._offb_loss_stage = 0  # the operator took over: no second offboard-loss stage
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
        elif isinstance(action, cmd.SetMode) and action.mode is FlightMode.OFFBOARD:
            latest = self.offboard.latest
            nav.offboard(t, pos, latest.setpoint if latest is not None else None)
            self._offb_loss_stage = 0
        elif isinstance(action, cmd.SetMode):
            nav.hold(t, pos)
        elif isinstance(action, cmd.Reposition):
            nav.goto(action.target_enu_m, t, pos, action.speed_mps, action.yaw_rad)
            self.text(f"going to E{action.target_enu_m[0]:.1f} N{action.target_enu_m[1]:.1f} "
                      f"U{action.target_enu_m[2]:.1f}, then holding")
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
            nav.set_speed(action.speed_mps if action.speed_mps is not None else nav.config.cruise_speed_mps)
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
    def handle_ground(self, msg: Any, now_s: float, sender: Hashable, trusted: bool = True) -> None:
        """One decoded message from a ground peer; replies land in the outbox. ``trusted`` False:
        an unsigned frame on a signing link (only the read-only set gets here): its HEARTBEAT
        does not count as the ground station's, so a stranger cannot hold off the ground-link
        failsafe (design §8)."""
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            if msg.type == MAV_TYPE_GCS and not trusted:
                self.ignored_unsigned_heartbeats += 1
            elif msg.type == MAV_TYPE_GCS:
                self._last_gcs_hb_s = now_s
                if self._gcs_failsafe_stage:
                    self._gcs_failsafe_stage = 0
                    self.status.failsafe = None
                    self.text(f"ground link regained; staying in {self.status.mode.name}")
            return
        if mtype in _SETPOINT_MSGS:
            self._setpoint(msg, now_s)
            return
        if mtype in _UNFLOWN_SETPOINT_MSGS:  # MAVSDK set_attitude / set_actuator_control: said, never silent
            if msg.target_system in (0, self.sysid):
                self.offboard.rejected += 1
                self._setpoint_refused(f"{mtype} unsupported (position/velocity setpoints only)", now_s)
            return
        if mtype in ("COMMAND_LONG", "COMMAND_INT", "SET_MODE"):
            self.status.offboard_streaming = self.offboard.streaming(now_s)
            outcome = (self.commander.handle_set_mode(msg, self.status, now_s) if mtype == "SET_MODE"
                       else self.commander.handle(msg, self.status, now_s))
            if outcome.result is None:
                return
            for m in outcome.messages:
                self.outbox.append((m, sender))
                if m.get_type() == "STATUSTEXT" and not outcome.duplicate:  # refusals in the process log too
                    self._say(m.text if isinstance(m.text, str) else bytes(m.text).decode(errors="replace"),
                              m.severity)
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

    def _setpoint(self, msg: Any, now_s: float) -> None:
        """One SET_POSITION_TARGET_* (docs/guided.md §3): decoded to ENU, remembered for the
        stream-rate rule, and flown at once in OFFBOARD. A refused one is counted and explained
        (one STATUSTEXT per SETPOINT_TEXT_PERIOD_S while they keep coming)."""
        if msg.target_system not in (0, self.sysid):
            return
        st = self.status
        nav = self.navigator
        shaper = nav.shaper
        hold = shaper.target.pos_enu_m if shaper is not None and shaper.target.pos_enu_m is not None \
            else st.state.pos_enu_m
        raw = offboard.decode_setpoint(msg, st.state.pos_enu_m, st.state.euler_rad[2], hold, self._home)
        if not isinstance(raw, str):
            c = self.commander.config
            raw = offboard.check_limits(raw, c.max_alt_m, c.max_distance_m)
        if isinstance(raw, str):
            self.offboard.rejected += 1
            self._setpoint_refused(raw, now_s)
            return
        if self.offboard.silent_s(now_s) > self.offboard_config.loss_timeout_s:
            self._stream_since_s, self._stream_told = now_s, False  # a new stream begins
        self.offboard.note(raw, now_s)
        if nav.set_setpoint(raw.setpoint):
            self._stream_told = True  # flown: nothing to tell

    def _setpoint_refused(self, why: str, now_s: float) -> None:
        if now_s - self._setpoint_text_at_s >= SETPOINT_TEXT_PERIOD_S:
            self._setpoint_text_at_s = now_s
            self.text(f"setpoint refused: {why}", mavlink2.MAV_SEVERITY_WARNING)

    def _offboard_failsafe(self, now_s: float) -> None:
        """Setpoints silent for OFFB_LOSS_T in OFFBOARD: hold (CRITICAL STATUSTEXT); still silent
        as long again and still in that hold: OFFB_LOSS_ACT (docs/guided.md §3)."""
        st = self.status
        cfg = self.offboard_config
        silent = self.offboard.silent_s(now_s)
        # Setpoints outside OFFBOARD are kept for the switch (PX4's rule); SETPOINT_IDLE_TELL_S
        # after a stream (or a lone setpoint) began without one, say so once, so an
        # ArduPilot-style client (MAVProxy's `guided forward`, MAVROS in GUIDED) is not
        # silently ignored (docs/guided.md §3).
        if (not self._stream_told and self.offboard.last_s is not None and st.armed
                and now_s - self._stream_since_s >= SETPOINT_IDLE_TELL_S):
            self._stream_told = True
            if self.navigator.mode != FlightMode.OFFBOARD:
                self.text(f"setpoints held, not flown: mode {st.mode.name}; switch to OFFBOARD "
                          "(PX4 main mode 6) to fly them", mavlink2.MAV_SEVERITY_NOTICE)
        if self.navigator.mode == FlightMode.OFFBOARD and st.armed:
            if silent > cfg.loss_timeout_s:
                self._offb_loss_stage = 1
                self._offb_loss_since_s = now_s
                self.navigator.hold(st.t_s, st.state.pos_enu_m)
                self._sync_mode()
                self.text(f"failsafe: offboard setpoints lost {silent:.2f}s, holding", mavlink2.MAV_SEVERITY_CRITICAL)
            return
        if self._offb_loss_stage != 1:
            return
        if self.navigator.mode != FlightMode.HOLD or not st.armed:
            self._offb_loss_stage = 0  # the operator took over
            return
        if now_s - self._offb_loss_since_s > cfg.loss_timeout_s and cfg.loss_action in (2, 3):
            self._offb_loss_stage = 2
            t, pos = st.t_s, st.state.pos_enu_m
            if cfg.loss_action == 2:
                self.navigator.rtl(t, pos)
            else:
                self.navigator.land(t, pos)
            self._sync_mode()
            self.text(f"failsafe: offboard still lost, {'RTL' if cfg.loss_action == 2 else 'LAND'}",
                      mavlink2.MAV_SEVERITY_CRITICAL)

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
        self._offboard_failsafe(now_s)

    def _ground_failsafe(self, now_s: float) -> None:
        timeout = self.config.gcs_timeout_s
        st = self.status
        if timeout <= 0 or self._last_gcs_hb_s is None or not st.armed or st.mode is FlightMode.IDLE:
            return
        silent = now_s - self._last_gcs_hb_s
        action = _FS_ACTIONS.get(self.config.gcs_action)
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
