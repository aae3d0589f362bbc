"""The autopilot process: the one wiring file.

Owns the loop and connects the pure parts: HIL link -> state source (the EKF on the simulated
IMU, laser and visual odometry, or the sim's truth: design §10) -> reference (navigator
or the paper's trajectory) -> FlatnessController -> HIL_ACTUATOR_CONTROLS; the ground link
-> ground-station services (autopilot.ground); the Zenoh bridge (telemetry, raw tap for the
MCAP logger). Time is the simulator's ``time_usec`` (lockstep: nobody reads the wall clock
for the flight); the wall clock only drives link timeouts and ground-station pacing.

Reproducible missions (design §5.2): while the vehicle waits on the ground for its ground station
(disarmed, or armed with nothing to fly), every answer to the simulator carries
``ACTUATOR_HOLD_FLAG``: a lockstep sim keeps that frame, so sim time stands still until the
ground station's arm + start has been taken, and the mission starts at the same sim time and from
the same state whenever the commands arrive on the wall clock. The ground link, HEARTBEATs and
the mission protocol keep running on the wall clock meanwhile.
"""

from __future__ import annotations

import dataclasses
import json
import math
import secrets
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field, replace
from typing import IO, Any

from pymavlink.dialects.v20 import common as mavlink2

from autopilot import __version__
from autopilot.ap_config import AutopilotConfig
from autopilot.control.controller import ControllerConfig, FlatnessController, control_step, usable_step
from autopilot.control.ground_contact import TakeoffContact
from autopilot.estimation.est_error import EstimationError
from autopilot.estimation.navigation import MAV_ESTIMATOR_TYPE_VIO, NavigationSource
from autopilot.estimation.state_source import StateSource
from autopilot.guidance.navigator import FlightMode
from autopilot.guidance.reference import CircleReference, H3Reference
from autopilot.io.links import GroundLink, HilLink
from autopilot.io.log_pacer import LogPacer
from autopilot.mavlink.hil_decode import sim_is_lockstep, state_from_odometry
from autopilot.mavlink.signing import GroundSigning, RejectNotices
from autopilot.records import Reference, TrackingError, VehicleState
from autopilot.services.offboard import SETPOINT_FIELDS, SETPOINT_TOPIC, setpoint_values
from autopilot.services.supervisor import Supervisor
from autopilot.services.vehicle_status import NavStatus
from marscoax_base.controller_record import CONTROLLER_FIELDS, ControllerRecord, controller_values
from marscoax_base.controller_record import TOPIC as CONTROLLER_TOPIC
from marscoax_base.frames import tilt_rad
from marscoax_base.jit import HotPath
from marscoax_base.mavlink_codec import ValuesPacker
from marscoax_base.wire import (
    ACTUATOR_ARMED_FLAG,
    ACTUATOR_HOLD_FLAG,
    ACTUATOR_LOCKSTEP_FLAG,
    ACTUATOR_NAV_FLAG,
    AUTOPILOT_COMPONENT_ID,
    SIM_COMPONENT_ID,
    shared_api_port_warning,
)

SIM_RESTART_BACKSTEP_US = 1_000_000  # time going back further than this (or to 0) = a new sim run
GROUND_BUDGET = 64       # ground datagrams read per service (HIL polled between them), and at most
GROUND_BUDGET_S = 0.0005  # this much wall time of ground work: a ground flood cannot starve the HIL link
# In lockstep no period has a deadline, so the ground may take half of each service period: a
# flood at most halves the flight's speed, and a fuzzer's 33k ground datagrams fit in an H.3 flight
# (at 0.5 ms the ground took ~1,250 datagrams/s and most of them were still queued at landing).
GROUND_BUDGET_LOCKSTEP_S = 0.0025
ZERO16 = [0.0] * 16
GROUND_PERIOD_S = 0.005  # service the ground link at least this often (wall)
ZENOH_PERIOD_S = 0.05    # live JSON telemetry on Zenoh (wall)
# The bridge's batch period (wall): 20 ms in real time (a live view follows within 20 ms); 100 ms
# in lockstep, where a batch then holds ~1-3 s of sim time: a fifth of the batches, so a fifth of
# the Zenoh puts, thread wake-ups and logger runs that the lockstep step waits behind on two
# cores (docs/logging.md §6b)
TAP_PERIOD_S = 0.02
TAP_PERIOD_LOCKSTEP_S = 0.1
# Pacing happens only in lockstep: 5 batches of 100 ms keep the logger at most ~0.5 s of wall
# time behind, the bound 25 batches of 20 ms gave (autopilot.io.log_pacer)
LOG_PACE_WINDOW_BATCHES = 5
NAV_REPORT_EVERY = 25    # control steps between refreshes of the estimator's ground report (10 Hz at 250 Hz)
HIL_SPIN_S = 0.0005      # poll the HIL socket this long before sleeping (lockstep answers come fast)
# Layout of the 'estimator' record (MCAP /estimator, design §10): truth (scoring only) beside
# the estimate, the EKF's covariance diagonal (error state: dp, dv, dtheta, db_a, db_g),
# innovations and test ratios, the laser range and the aiding flags, then the terrain state
# under the laser (its height, m, and variance, m^2).
_AXES = ("x", "y", "z")
ESTIMATOR_FIELDS = (tuple(f"truth_{n}" for n in ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps",
                                                  "phi_rad", "theta_rad", "psi_rad"))
                    + tuple(f"est_{n}" for n in ("x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps",
                                                 "phi_rad", "theta_rad", "psi_rad"))
                    + tuple(f"var_{g}_{a}" for g in ("pos", "vel", "att", "accel_bias", "gyro_bias") for a in _AXES)
                    + ("innov_pos_x_m", "innov_pos_y_m", "innov_vel_x_mps", "innov_vel_y_mps", "innov_yaw_rad",
                       "innov_hgt_m", "ratio_pos", "ratio_vel", "ratio_yaw", "ratio_hgt", "range_m",
                       "vision_ok", "range_ok", "terrain_m", "var_terrain"))


def controller_sample(state: VehicleState, ref: Reference, iae_dt_s: float, rec: ControllerRecord
                      ) -> tuple[float, ...]:
    """The values of the record published each control step (``CONTROLLER_FIELDS`` order)."""
    return controller_values(state.pos_enu_m, state.vel_enu_mps, state.euler_rad,
                             (ref.x_m[0], ref.y_m[0], ref.z_m[0], ref.psi_rad[0]), iae_dt_s, rec)


@dataclass(slots=True)
class FlightStats:
    """What the summary reports (all from sim time and the decoded state)."""

    control_steps: int = 0
    flight_steps: int = 0
    max_tilt_rad: float = 0.0      # marscoax_base.frames.tilt_rad: body z axis from world up
    max_abs_phi_rad: float = 0.0
    max_abs_theta_rad: float = 0.0
    u1_min: float = math.inf
    u1_max: float = -math.inf
    faults: int = 0
    saturated_steps: int = 0
    sim_restarts: int = 0
    stale_frames: int = 0          # HIL frames older than the last step (reordered, replayed)
    bad_frames: int = 0            # HIL truth with non-finite fields
    hil_losses: int = 0
    step_errors: int = 0           # exceptions caught at the step boundary (navigation, control)
    service_errors: int = 0        # exceptions caught in the ground services
    tracking: TrackingError = field(default_factory=TrackingError)   # of the truth, whatever was flown
    flown: TrackingError = field(default_factory=TrackingError)      # of the state flown (the estimate's)
    estimation: EstimationError = field(default_factory=EstimationError)
    wall_start_s: float = 0.0
    first_t_us: int | None = None
    last_t_us: int = 0


class Autopilot:
    def __init__(self, cfg: AutopilotConfig, log: IO[str] = sys.stderr) -> None:
        self.cfg = cfg
        self.log = log
        self.sysid = cfg.sysid
        self.stop = False
        self.bridge: Any = None
        self.logger_alive: Any = lambda: False
        self.pacer: LogPacer | None = None
        self.sim_lockstep = False      # from the simulator's HEARTBEAT (hil_decode.sim_is_lockstep)
        tap_hil = tap_gcs = None
        if cfg.zenoh:
            from autopilot.io.zenoh_bridge import ZenohBridge
            from autopilot.io.zenoh_config import config_from_args

            zcfg = config_from_args(cfg.zenoh_args, cfg.instance) if cfg.zenoh_args is not None else None
            self.bridge = ZenohBridge(self.sysid, zcfg, status_provider=self.status_dict).start()
            self.logger_alive = self.bridge.watch_token("logger")
            bridge = self.bridge
            if cfg.log_pacing:
                self.pacer = LogPacer(window_batches=LOG_PACE_WINDOW_BATCHES)
                self.bridge.on_logger_ack(self.pacer.on_ack)

            def tap_hil(direction: str, raw: bytes) -> None:
                bridge.tap(self.t_us, "hil", direction, raw)

            def tap_gcs(direction: str, raw: bytes) -> None:
                bridge.tap(self.t_us, "gcs", direction, raw)
        self.signing: GroundSigning | None = None
        codec = before = None
        if cfg.signing_key is not None:
            self.signing = GroundSigning(cfg.signing_key, self.sysid, AUTOPILOT_COMPONENT_ID,
                                         frozenset(cfg.allow_unsigned))
            codec, before = self.signing.mav, self.signing.set_sender
        self.hil = HilLink(cfg.sim_addr, self.sysid, AUTOPILOT_COMPONENT_ID, tap_hil, bind=cfg.hil_bind_addr)
        # the per-step answer packed from its values, without a pymavlink message object (the same
        # bytes: tests/contract/test_mavlink_codec.py; docs/logging.md §6)
        self._pack_actuator = ValuesPacker(self.hil.mav, mavlink2.MAVLink_hil_actuator_controls_message).pack
        # announced in our HIL HEARTBEAT's custom_mode: the sim reports a change (a restart)
        self.session_id = secrets.randbits(32)
        self.holding = False           # our answer to the current frame asked the sim to hold it
        self.held_frames = 0
        self.ground = GroundLink(cfg.ground_addr, list(cfg.targets), self.sysid, AUTOPILOT_COMPONENT_ID, tap_gcs,
                                 codec=codec, before_decode=before)
        self._reported_rejects = 0
        self._next_reject_report = 0.0
        self.reject_notices = RejectNotices()
        base = ControllerConfig.preset(cfg.preset)
        self.controller = FlatnessController(base)
        # Python until its twin is loaded (run; built only with cfg.jit_build: docs/design.md §4.1)
        self.control_jit = HotPath(control_step, usable=usable_step)
        self.controller.step_fn = self.control_jit
        self.sup = Supervisor(self.sysid, AUTOPILOT_COMPONENT_ID, base, cfg.preset,
                              on_controller_config=self.controller.set_config, say=self._log_line,
                              param_values={"FS_HIL_TIMEOUT": cfg.hil_timeout_s})
        self.source = StateSource(cfg.state_source)
        self.state_kind = cfg.state_source.resolved(cfg.paper)
        self.nav = NavigationSource(cfg.nav)
        # The estimator runs when it is flown, or beside the truth on request (--nav-monitor): it
        # costs 1.3-1.6x the controller's CPU per step (README Navigation), so truth-fed flights skip it.
        self.nav_on = self.state_kind == "estimate" or cfg.nav_monitor
        self.takeoff_contact = TakeoffContact(cfg.ground_contact)
        self.truth: VehicleState | None = None   # scoring and logs only (design §10)
        self.t_us = 0
        self.last_step_t_us = -1
        self.last_actuator_raw: bytes | None = None
        self.state: VehicleState | None = None
        self.flying = False            # controller closing the loop (vs. idle on the ground)
        self.last_u = (0.0, 0.0, 0.0, 0.0)
        self.period_s: float | None = None
        self._next_zenoh = 0.0
        self._path_version = -1
        self._published_params: dict[str, float] | None = None
        self._published_armed = False
        self._params_for_logger = False
        self.paper_ref: Any = None
        self.paper_done = False
        if cfg.paper == "h3":
            self.paper_ref = H3Reference()
        elif cfg.paper == "h5":
            self.paper_ref = CircleReference()
        if self.paper_ref is not None and cfg.paper_duration_s is not None:
            self.paper_ref = replace(self.paper_ref, duration_s=cfg.paper_duration_s)
        self.stats = FlightStats()
        self._layer = "navigation"     # the part of the step running now (for error reports)
        self.hil_alive = False
        self._last_sim_hb = 0.0
        self._next_ground = 0.0
        if self.bridge is not None:

            self.bridge.declare_record(CONTROLLER_TOPIC, CONTROLLER_FIELDS)
            self.bridge.declare_record("estimator", ESTIMATOR_FIELDS)
            self.bridge.declare_record(SETPOINT_TOPIC, SETPOINT_FIELDS)

    # ------------------------------------------------------------------ status
    @property
    def armed(self) -> bool:
        return self.sup.status.armed

    def _log_line(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO) -> None:
        print(f"[autopilot {self.cfg.instance}] {text}", file=self.log, flush=True)

    def say(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO) -> None:
        """A STATUSTEXT to every ground peer, and a line in the process log."""
        self.sup.text(text, severity)

    def status_dict(self) -> dict[str, Any]:
        s = self.state
        return {
            **self.sup.status_dict(),
            "software_version": __version__, "preset": self.cfg.preset, "seed": self.cfg.state_source.seed,
            "sysid": self.sysid, "flying": self.flying, "logger": self.logger_alive(),
            "t_s": self.t_us / 1e6, "hil_alive": self.hil_alive,
            "pos_enu_m": list(s.pos_enu_m) if s else None,
            "paper": self.cfg.paper, "paper_done": self.paper_done,
            "iae_m_s": self.stats.tracking.iae_m_s,
        }

    def summary(self) -> dict[str, Any]:
        st = self.stats
        tr = st.tracking
        sim_s = (st.last_t_us - (st.first_t_us or 0)) / 1e6
        wall_s = time.monotonic() - st.wall_start_s if st.wall_start_s else 0.0
        return {
            "sysid": self.sysid, "version": __version__, "preset": self.cfg.preset, "paper": self.cfg.paper,
            "state_source": self.state_kind, **st.estimation.summary(), "nav": self.nav_dict(),
            "iae_m_s": tr.iae_m_s, "iae_x_m_s": tr.iae_x_m_s, "iae_y_m_s": tr.iae_y_m_s,
            "iae_z_m_s": tr.iae_z_m_s, "flown_iae_m_s": st.flown.iae_m_s,
            "flight_steps": st.flight_steps, "control_steps": st.control_steps,
            "max_tilt_deg": math.degrees(st.max_tilt_rad),
            "max_abs_phi_deg": math.degrees(st.max_abs_phi_rad),
            "max_abs_theta_deg": math.degrees(st.max_abs_theta_rad),
            "u1_min_mps2": st.u1_min if st.flight_steps else None,
            "u1_max_mps2": st.u1_max if st.flight_steps else None,
            "controller_faults": st.faults, "saturated_steps": st.saturated_steps,
            "envelope_steps": self.controller.envelope_steps,
            "ground_contact_steps": self.takeoff_contact.contact_steps,
            "sim_s": sim_s, "wall_s": wall_s, "rtf": sim_s / wall_s if wall_s > 0 else None,
            "sim_restarts": st.sim_restarts, "hil_losses": st.hil_losses,
            "step_errors": st.step_errors, "service_errors": st.service_errors,
            "ground_peers": self.ground.peers.counts(),
            "hil_stale_frames": st.stale_frames, "hil_bad_frames": st.bad_frames,
            "armed": self.armed, "paper_done": self.paper_done,
            "final_pos_enu_m": list(self.state.pos_enu_m) if self.state is not None else None,
            "touchdowns": self.sup.touchdowns, "mode": self.sup.status.mode.name,
            "hil_link": _link_dict(self.hil), "ground_link": _link_dict(self.ground),
            "zenoh": self.bridge.stats() if self.bridge is not None else None,
            "log_pacing": self.pacer.stats() if self.pacer is not None else None,
            "sim_lockstep": self.sim_lockstep, "held_frames": self.held_frames,
            "signing": self.signing.counters() if self.signing is not None else None,
            "control_jit": self.control_jit.report(),
        }

    # -------------------------------------------------------------- HIL link
    def on_hil(self, msg: Any, resent: bool = False) -> None:
        """One HIL message; ``resent``: its frame was taken already (the estimator skips its samples)."""
        mid = msg.get_msgId()
        nav = self.nav_on and not resent
        if mid == mavlink2.MAVLINK_MSG_ID_ODOMETRY:
            if msg.estimator_type == MAV_ESTIMATOR_TYPE_VIO:
                if nav:
                    self.nav.on_message(msg)
            else:
                self.control_step(msg)   # the truth (MOCAP) closes every step
        elif mid == mavlink2.MAVLINK_MSG_ID_HIL_SENSOR:
            self.sup.on_hil_sensor(time.monotonic(), gps=False)
            if nav:
                self.nav.on_message(msg)
        elif mid == mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR:
            if nav:
                self.nav.on_message(msg)
        elif mid == mavlink2.MAVLINK_MSG_ID_HIL_GPS:
            self.sup.on_hil_sensor(time.monotonic(), gps=True)
        elif mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            lockstep = sim_is_lockstep(msg)
            if lockstep != self.sim_lockstep and self.bridge is not None:
                self.bridge.set_period(TAP_PERIOD_LOCKSTEP_S if lockstep else TAP_PERIOD_S)
            self.sim_lockstep = lockstep
            if lockstep and self.cfg.jit and self.cfg.jit_build:
                # built beside the flight, swapped in when ready (design §4.1; a no-op once loaded)
                self.control_jit.start(*self.controller.sample_step_args(self.sup.config.control_period_s))

    def on_hil_datagram(self, msgs: list[Any], addr: tuple[str, int]) -> None:
        """The messages of one HIL datagram from ``addr``."""
        hil = self.hil
        # only our simulator may drive the HIL link: its address, our system, its component
        from_sim = addr == hil.sim_addr
        # A frame the sim sent again (answer lost, or the keep-alive of a held frame) carries sensor
        # samples the estimator took already: fusing them once per wall-clock resend would make the
        # estimate depend on the wall clock (design §5.2: lockstep flights are reproducible)
        last = msgs[-1] if msgs and self.nav_on else None
        resent = (last is not None and self.last_actuator_raw is not None
                  and last.get_msgId() == mavlink2.MAVLINK_MSG_ID_ODOMETRY
                  and last.estimator_type != MAV_ESTIMATOR_TYPE_VIO and int(last.time_usec) == self.last_step_t_us)
        for msg in msgs:
            if from_sim and msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == SIM_COMPONENT_ID:
                hil.stats.note_seq(msg)
                self.on_hil(msg, resent)
            else:
                hil.stats.rx_foreign += 1

    def control_step(self, msg: Any) -> None:
        t_us = int(msg.time_usec)
        if t_us == self.last_step_t_us and self.last_actuator_raw is not None:
            if self.holding:
                # the held frame's keep-alive: sim time stands still, so its data stays current
                now = time.monotonic()
                self.sup.on_hil_sensor(now, gps=False)
                self.sup.on_hil_sensor(now, gps=True)
                self.answer_held()
            else:
                self.hil.resend(self.last_actuator_raw)  # the sim resent its frame: answer the same
            return
        if not _finite_odometry(msg):
            self.stats.bad_frames += 1  # never let a non-finite state near the controller
            return
        if t_us < self.last_step_t_us:
            if t_us == 0 or self.last_step_t_us - t_us > SIM_RESTART_BACKSTEP_US:
                self.on_sim_restart(t_us)
            else:
                self.stats.stale_frames += 1  # reordered or duplicated on the way: not a restart
                return
        dt_s = (t_us - self.last_step_t_us) / 1e6 if self.last_step_t_us >= 0 else 0.0
        if self.last_step_t_us >= 0 and self.period_s is None:
            self.period_s = dt_s  # the sim's control period, learned from its first two frames
            self.sup.note_control_period(dt_s)
        self.t_us = t_us
        st = self.stats
        if st.first_t_us is None:
            st.first_t_us = t_us
            st.wall_start_s = time.monotonic()
        st.last_t_us = t_us
        truth = state_from_odometry(msg)   # scoring and logs; flown only with --state-source truth
        self.truth = truth
        est = self.nav.estimate(truth.t_s) if self.nav_on else None
        self.nav.in_air = self.flying   # (the land detector's role for the estimator: from the next frame)
        if self.nav_on and self.stats.control_steps % NAV_REPORT_EVERY == 0:
            self.sup.status.nav = self.nav_status(t_us)
        if self.state_kind == "estimate":
            self.sup.status.nav_problem = self.nav.not_converged()
            state = est if est is not None else _resting(truth.t_s)
        else:
            state = self.source.observe(truth)
        self.state = state
        st.control_steps += 1
        try:
            u = self.step_command(state, t_us, dt_s, truth, est)
        except Exception as exc:  # the step boundary (design §8): the loop never dies
            u = self.step_fault(state, exc)
        self.last_u = u
        self.last_step_t_us = t_us
        self.holding = self.waiting_on_ground()
        if self.holding:
            self.held_frames += 1
        self._answer(t_us, u)
        if self.pacer is not None and self.sim_lockstep and self.logger_alive():
            # after the answer went out: the sim integrates its step while we wait for the logger
            if self.pacer.pace(self.bridge.last_frame_seq):
                self.say(f"logger {self.pacer.stall_s:g}s behind without progress: no longer waiting "
                         "for it, the log may lose data", mavlink2.MAV_SEVERITY_WARNING)

    def step_command(self, state: VehicleState, t_us: int, dt_s: float, truth: VehicleState,
                     est: VehicleState | None) -> tuple[float, ...]:
        """Navigation (supervisor or the paper's reference), then control: this step's command."""
        u: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        self._layer = "navigation"
        if self.paper_ref is not None:
            ref: Reference | None = None
            if self.armed or t_us == 0:
                self.sup.paper_step(state)
                ref = self.reference(state)
        else:
            if self.state_kind == "estimate":
                nav = self.nav
                self.sup.nav_failsafe(nav.vision_lost_s, nav.range_lost_s, nav.diverged, nav.vision_desync)
            on_ground = self.sup.status.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
            phase = self.sup.step(state, self.last_u[0])
            ref = phase.reference if phase.flying else None
            if ref is not None and not self.flying:
                self.takeoff_contact.start(state.pos_enu_m[2], on_ground)
        if ref is None:
            self.flying = False
        else:
            if not self.flying:
                self.start_flight(state)
                # the first step of a flight integrates the observers over one nominal period
                dt_s = self.period_s if self.period_s is not None else self.sup.config.control_period_s
            self._layer = "control"
            if self.takeoff_contact.active and self._on_legs(state):
                self.controller.reset(state)   # no learning the ground's reaction (control/ground_contact.py)
            u = self.controller.update(state, ref, dt_s)
            self._layer = "accounting"
            self.account(state, ref, u, dt_s, truth, est)
        return u

    def step_fault(self, state: VehicleState, exc: Exception) -> tuple[float, ...]:
        """An exception escaped this step: count and report it (CRITICAL STATUSTEXT, process
        log with the traceback of the first few), fail safe (the supervisor holds, then lands)
        and answer with the controller's safe command in the air, zero thrust on the ground."""
        self.stats.step_errors += 1
        self._report_exception(self._layer, exc, self.stats.step_errors)
        self._fail_safe(self._layer, exc, self.stats.step_errors)
        self.flying = False  # the next good step restarts the controller from the measurement
        if not self.armed:
            return (0.0, 0.0, 0.0, 0.0)
        return self.controller.safe_command(state)

    def _report_exception(self, where: str, exc: BaseException, count: int) -> None:
        if count <= 3 or count % 1000 == 0:
            tb = "".join(traceback.format_exception(exc)).rstrip().replace("\n", "\n    ")
            self._log_line(f"CRITICAL internal error #{count} in {where}: {tb}")

    def _answer(self, t_us: int, u: tuple[float, ...]) -> None:
        mode = ACTUATOR_ARMED_FLAG if self.armed else 0
        controls = [u[0], u[1], u[2], u[3]] + ZERO16[4:]
        flags = (ACTUATOR_LOCKSTEP_FLAG | (ACTUATOR_HOLD_FLAG if self.holding else 0)
                 | (ACTUATOR_NAV_FLAG if self.nav_on else 0))
        raw = self._pack_actuator(t_us, controls, mode, flags)
        self.hil.resend(raw)
        self.last_actuator_raw = raw

    def waiting_on_ground(self) -> bool:
        """The vehicle waits on the ground for its ground station: disarmed, or armed with nothing
        to fly (design §5.2). Never in --paper mode (armed from t = 0) nor in the air, nor while
        a touchdown's LND_DISARM_S (sim time) runs: holding then would keep the vehicle armed forever."""
        if self.paper_ref is not None or self.flying or self.state is None or self.sup.landed_disarm_pending:
            return False
        if self.state_kind == "estimate" and self.sup.status.nav_problem is not None:
            # the estimator aligns and converges in sim time: the vehicle sits on the ground while
            # it does, and holds its frame for the ground station only once it may arm (design §10)
            return False
        st = self.sup.status
        return (st.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
                and (not st.armed or self.sup.navigator.mode == FlightMode.IDLE))

    def answer_held(self) -> None:
        """Answer the held frame again: hold on, or (armed and started) release it with the idle
        command, so the sim steps and the next frame flies. The released state only depends on
        the held frame and the ground commands taken, never on when they came."""
        self.holding = self.waiting_on_ground()
        self._answer(self.last_step_t_us, (0.0, 0.0, 0.0, 0.0))

    def _on_legs(self, state: VehicleState) -> bool:
        """The take-off's ground-contact test on this step's state (autopilot.control.ground_contact)."""
        z = state.pos_enu_m[2]
        if self.state_kind == "estimate":
            # the height above the ground the laser sees (its spot is under the legs while they
            # may hold the vehicle), as PX4's land detector uses the distance to the bottom
            sd_z, sd_vz = self.nav.vertical_sd()
            z -= self.nav.terrain_m
        else:
            sd_z, sd_vz = self.cfg.state_source.pos_noise_m, self.cfg.state_source.vel_noise_mps
        phi, theta, _psi = state.euler_rad
        return self.takeoff_contact.on_legs(z, state.vel_enu_mps[2], phi, theta, self.last_u[0], sd_z, sd_vz)

    def start_flight(self, state: VehicleState) -> None:
        self.controller.reset(state)
        self.flying = True

    def reference(self, state: VehicleState) -> Reference:
        """The paper's reference at sim time (held at its end once it is over)."""
        t_s = self.t_us / 1e6
        if t_s >= self.paper_ref.duration_s:
            if not self.paper_done:
                self.paper_done = True
                self.say(f"paper {self.cfg.paper} done: IAE {self.stats.tracking.iae_m_s:.4f} m*s")
            return self.paper_ref.sample(self.paper_ref.duration_s)
        return self.paper_ref.sample(t_s)

    def account(self, state: VehicleState, ref: Reference, u: tuple[float, ...], dt_s: float,
                truth: VehicleState, est: VehicleState | None) -> None:
        st = self.stats
        rec = self.controller.record
        scored = self.paper_ref is None or not self.paper_done
        if scored:
            st.tracking.add(ref, truth.pos_enu_m, dt_s)
            st.flown.add(ref, state.pos_enu_m, dt_s)
            st.flight_steps += 1
            if est is not None:
                st.estimation.add(est, truth, dt_s)
            phi, theta, _ = truth.euler_rad
            tilt = tilt_rad(phi, theta)
            if tilt > st.max_tilt_rad:
                st.max_tilt_rad = tilt
            if abs(phi) > st.max_abs_phi_rad:
                st.max_abs_phi_rad = abs(phi)
            if abs(theta) > st.max_abs_theta_rad:
                st.max_abs_theta_rad = abs(theta)
            if u[0] < st.u1_min:
                st.u1_min = u[0]
            if u[0] > st.u1_max:
                st.u1_max = u[0]
        if rec.fault:
            st.faults += 1
        if rec.sat_u1 or rec.sat_u2 or rec.sat_u3 or rec.sat_u4 or rec.sat_tilt:
            st.saturated_steps += 1
        if self.bridge is not None:
            self.bridge.record(CONTROLLER_TOPIC, self.t_us, controller_sample(state, ref, dt_s if scored else 0.0, rec))
            if self.nav_on:
                self.bridge.record("estimator", self.t_us, self.estimator_record(truth, est))
            shaper = self.sup.navigator.shaper
            if shaper is not None:  # offboard: raw and shaped setpoints (docs/guided.md §3)
                latest = self.sup.offboard.latest
                raw = latest if latest is not None and latest.setpoint is shaper.target else None
                self.bridge.record(SETPOINT_TOPIC, self.t_us, setpoint_values(raw, shaper.target, ref))

    def estimator_record(self, truth: VehicleState, est: VehicleState | None) -> tuple[float, ...]:
        """ESTIMATOR_FIELDS: the truth beside the estimate, its covariance diagonal, innovations."""
        nav = self.nav
        e = est if est is not None else _NAN_STATE
        ins = nav.innovations
        ratios = nav.ratios
        p = nav.covariance_diag() if nav.ekf.initialised else [math.nan] * 15
        return (truth.pos_enu_m + truth.vel_enu_mps + truth.euler_rad + e.pos_enu_m + e.vel_enu_mps + e.euler_rad
                + tuple(p) + (ins["pos_x"], ins["pos_y"], ins["vel_x"], ins["vel_y"], ins["yaw"], ins["hgt"],
                              ratios["pos"], ratios["vel"], ratios["yaw"], ratios["hgt"],
                              nav.range_m if nav.range_m is not None else math.nan,
                              float(nav.vision_ok), float(nav.range_ok)) + nav.terrain_record())

    def nav_status(self, t_us: int) -> NavStatus:
        """The estimator's report for the ground side (ESTIMATOR_STATUS, DISTANCE_SENSOR, SYS_STATUS)."""
        n = self.nav
        r = n.ratios
        h, v = n.accuracies() if n.ekf.initialised else (0.0, 0.0)
        lo, hi = n.range_limits_cm
        return NavStatus(t_us, n.flags(), r["vel"], r["pos"], r["hgt"], r["hgt"], h, v,
                         int(round(n.range_m * 100)) if n.range_m is not None else None, lo, hi,
                         n.imu_ok, n.range_ok, n.vision_ok)

    def nav_dict(self) -> dict[str, Any]:
        n = self.nav
        h, v = n.accuracies() if n.ekf.initialised else (None, None)
        return {"aligned": n.ekf.initialised, "not_converged": n.not_converged(), "vision_ok": n.vision_ok,
                "range_ok": n.range_ok, "pos_horiz_accuracy_m": h, "pos_vert_accuracy_m": v,
                "counters": {k: getattr(n.counters, k) for k in n.counters.__slots__}}

    def on_sim_restart(self, t_us: int) -> None:
        self.stats.sim_restarts += 1
        self.sup.disarm(f"simulator restarted (t {self.last_step_t_us}us -> {t_us}us): disarmed")
        self.flying = False
        self.source.reset()
        self.nav.reset()
        self.last_actuator_raw = None

    # ------------------------------------------------------------ main loop
    def service_ground(self, now: float) -> None:
        sup = self.sup
        ground = self.ground
        hil = self.hil
        budget_s = GROUND_BUDGET_LOCKSTEP_S if self.sim_lockstep else GROUND_BUDGET_S
        spent_s = 0.0  # wall time of ground work only: the HIL steps taken in between do not count
        for _ in range(GROUND_BUDGET):
            # the HIL link first: a lockstep answer must not wait behind a flood on the ground port
            while (h := hil.recv(0.0)) is not None:
                self.on_hil_datagram(h[0], h[2])
            if spent_s > budget_s:
                break  # a flood: the rest waits in the socket (or the kernel drops it), we sleep
            t0 = time.monotonic()
            refused_before = self.signing.refused() if self.signing is not None else 0
            r = ground.recv(0.0)
            if r is None:
                break
            msgs, _raws, addr = r
            if self.signing is not None and self.signing.refused() > refused_before \
                    and self.reject_notices.should_tell(addr, now):
                sup.text_to(addr, "signing: rejected your unsigned/bad msgs; this vehicle needs a signed link",
                            mavlink2.MAV_SEVERITY_WARNING)
            # Signing on: only a signed (or --allow-unsigned) sender is trusted; an unsigned
            # stranger's read-only frames still get answers, and telemetry from a bounded,
            # evictable share of the peer table (design §8).
            trusted = self.signing is None or addr in self.signing.trusted_peers \
                or any(m.get_signed() for m in msgs)
            if msgs:
                ground.heard(addr, trusted and self.signing is not None, now)
            for msg in msgs:
                ground.stats.note_seq(msg)
                try:
                    sup.handle_ground(msg, now, addr, trusted)
                except Exception as exc:  # a service's bug: this message is dropped, the loop lives
                    self.service_fault(exc)
            spent_s += time.monotonic() - t0
        gs = ground.stats
        sup.on_link_counters(gs.rx_messages, gs.rx_seq_gaps, gs.rx_rejected)
        if self.signing is not None:
            self.signing.maybe_save(now)
            rejected = self.signing.refused()
            if rejected > self._reported_rejects and now >= self._next_reject_report:
                self._next_reject_report = now + 5.0
                self.say(f"signing: rejected {rejected - self._reported_rejects} unsigned/bad msgs",
                         mavlink2.MAV_SEVERITY_WARNING)
                self._reported_rejects = rejected
        try:
            sup.tick(now, self.hil_alive)
        except Exception as exc:
            self.service_fault(exc)
        for msg, dest in sup.drain():
            ground.send(msg, dest)  # type: ignore[arg-type]
        if self.bridge is not None and now >= self._next_zenoh:
            self._next_zenoh = now + ZENOH_PERIOD_S
            self.publish_telemetry()
        if now - self._last_sim_hb >= (1.0 if self.hil_alive else 0.5):
            self._last_sim_hb = now
            hb = self.hil.mav.heartbeat_encode(mavlink2.MAV_TYPE_COAXIAL, mavlink2.MAV_AUTOPILOT_GENERIC,
                                               mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0,
                                               self.session_id,
                                               mavlink2.MAV_STATE_ACTIVE)
            self.hil.send(hb)
        alive = self.sup.hil_link_alive(now, self.hil.stats.last_rx_wall_s)
        if alive != self.hil_alive:
            self.hil_alive = alive
            if alive:
                self.say("simulator link up")
            else:
                self.stats.hil_losses += 1
                self.say(f"simulator silent >{self.sup.config.hil_timeout_s:g}s: failsafe",
                         mavlink2.MAV_SEVERITY_CRITICAL)

    def service_fault(self, exc: Exception) -> None:
        """An exception escaped a ground service (commander, missions, parameters, streams)."""
        self.stats.service_errors += 1
        self._report_exception("service", exc, self.stats.service_errors)
        self._fail_safe("service", exc, self.stats.service_errors)

    def _fail_safe(self, where: str, exc: Exception, count: int) -> None:
        self.paper_ref = None  # a paper flight is over: the supervisor's failsafe flies from here
        try:
            self.sup.internal_fault(where, exc)
        except Exception as again:  # never let the failsafe itself end the loop
            self._report_exception("failsafe", again, count)

    def publish_telemetry(self) -> None:
        """Low-rate JSON telemetry for live tools (marscoax monitor, Foxglove over Zenoh)."""
        b = self.bridge
        st = self.sup.status
        s = st.state
        b.publish("pose", self.t_us, {"pos_enu_m": list(s.pos_enu_m), "vel_enu_mps": list(s.vel_enu_mps),
                                      "euler_rad": list(s.euler_rad)})
        b.publish("status", self.t_us, self.status_dict())
        if self.sup.mission_version != self._path_version:
            self._path_version = self.sup.mission_version
            b.publish("path", self.t_us, {"poses_enu_m": [list(p) for p in self.sup.mission_path_enu()]})
        self._publish_params(b, st.armed)

    def _publish_params(self, b: Any, armed: bool) -> None:
        """``params``: every parameter value and the controller's gains as used, at boot, when a
        logger appears (Zenoh keeps no history: it missed the boot sample), at each arming and
        whenever a value changed (the logger keeps them in the log's metadata)."""
        store = self.sup.registry
        values = {n: store.get(n) for n in store.names()}
        prev = self._published_params
        arming = armed and not self._published_armed
        self._published_armed = armed
        logger = bool(self.logger_alive())
        new_logger = logger and not self._params_for_logger
        self._params_for_logger = logger
        if prev is not None and values == prev and not arming and not new_logger:
            return
        changed = {n: v for n, v in values.items() if prev is None or prev.get(n) != v}
        event = ("arming" if arming else "boot" if prev is None else "change" if changed else "snapshot")
        self._published_params = values
        b.publish("params", self.t_us, {"event": event, "changed": changed, "values": values,
                                        "gains": dataclasses.asdict(self.controller.config)})

    def run(self) -> int:
        sim_host, sim_port = self.cfg.sim_addr
        g_host, g_port = self.ground.local_addr
        print(f"[autopilot {self.cfg.instance}] sysid {self.sysid}; HIL -> {sim_host}:{sim_port} from UDP port "
              f"{self.hil.local_addr[1]}; ground link on {g_host}:{g_port}", file=self.log, flush=True)
        shared = shared_api_port_warning(self.cfg.instance) if self.cfg.gcs_targets is None else None
        if shared is not None:
            self._log_line(f"warning: {shared}")
        hil = self.hil
        if self.cfg.jit:  # before the loop, where no step waits (design §4.1): only what a build left
            self.control_jit.load(*self.controller.sample_step_args(self.sup.config.control_period_s))
        if self.bridge is not None and self.cfg.wait_logger_s > 0:
            if self.bridge.wait_for_token("logger", self.cfg.wait_logger_s):
                self._log_line("logger linked")
            else:
                self._log_line(f"no logger after {self.cfg.wait_logger_s:g}s; flying without one")
        try:
            while not self.stop:
                r = hil.recv(GROUND_PERIOD_S, HIL_SPIN_S if self.hil_alive else 0.0)
                if r is not None:
                    self.on_hil_datagram(r[0], r[2])
                now = time.monotonic()
                if now >= self._next_ground:
                    self._next_ground = now + GROUND_PERIOD_S
                    self.service_ground(now)
                    if self.holding and not self.waiting_on_ground():
                        self.answer_held()  # released by a ground command: no need to wait for a resend
                if self.paper_done and self.cfg.exit_when_done:
                    break
        finally:
            self.shutdown()
        return 0

    def shutdown(self) -> None:
        summary = self.summary()
        text = json.dumps(summary, default=_jsonable)
        print(f"[autopilot {self.cfg.instance}] summary {text}", file=self.log, flush=True)
        if self.cfg.summary_path is not None:
            self.cfg.summary_path.write_text(text + "\n")
        if self.bridge is not None:
            self.bridge.close()
        if self.signing is not None:
            self.signing.maybe_save(time.monotonic(), force=True)
        self.hil.close()
        self.ground.close()

    def install_signal_handlers(self) -> None:
        def _stop(_signum: int, _frame: object) -> None:
            self.stop = True
        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)


def _resting(t_s: float) -> VehicleState:
    """What the services see before the estimator is aligned: at the origin, at rest (no arming then)."""
    return VehicleState(t_s, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


_NAN_STATE = VehicleState(math.nan, (math.nan,) * 3, (math.nan,) * 3, (math.nan,) * 3, (math.nan,) * 3)  # type: ignore[arg-type]


def _finite_odometry(msg: Any) -> bool:
    """Every pose and twist value finite and under 1e6 in magnitude (``-1e6 < v < 1e6`` is false
    for NaN and infinities: one chained comparison per value, no generator per step)."""
    q = msg.q
    if len(q) != 4:  # (ODOMETRY.q is float[4] on the wire)
        return False
    return (-1e6 < msg.x < 1e6 and -1e6 < msg.y < 1e6 and -1e6 < msg.z < 1e6 and -1e6 < msg.vx < 1e6
            and -1e6 < msg.vy < 1e6 and -1e6 < msg.vz < 1e6 and -1e6 < msg.rollspeed < 1e6
            and -1e6 < msg.pitchspeed < 1e6 and -1e6 < msg.yawspeed < 1e6 and -1e6 < q[0] < 1e6
            and -1e6 < q[1] < 1e6 and -1e6 < q[2] < 1e6 and -1e6 < q[3] < 1e6)


def _link_dict(link: Any) -> dict[str, int]:
    s = link.stats
    return {"rx_datagrams": s.rx_datagrams, "rx_messages": s.rx_messages, "rx_rejected": s.rx_rejected,
            "rx_foreign": s.rx_foreign, "rx_seq_gaps": s.rx_seq_gaps, "tx_messages": s.tx_messages,
            "tx_errors": s.tx_errors}


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return str(obj)
