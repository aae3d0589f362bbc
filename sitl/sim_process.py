"""The SITL process loop: the World (pure) wired to one UDP MAVLink HIL link.

Lockstep (default): the sim sends the frame for time t (the navigation sensors of
sitl.nav_sensors while the autopilot's estimator runs: HIL_SENSOR every step, DISTANCE_SENSOR and
VIO ODOMETRY at their rates; otherwise an ideal HIL_SENSOR at ``sensor_rate_hz``; truth for
scoring and logs: HIL_STATE_QUATERNION / HIL_GPS at their rates and the full-precision
ODOMETRY (MAV_ESTIMATOR_TYPE_MOCAP) every step, last; all bundled in one datagram)
and advances only when the HIL_ACTUATOR_CONTROLS echoing that ``time_usec`` arrives.
Sim time comes from the step counter, never from the wall clock; the wall clock only
paces real-time mode and drives link-recovery timeouts (resend, silent autopilot).

Peer (design §5.1): the sim accepts HIL only from the autopilot's configured address
(``--autopilot``, default 127.0.0.1:4660+N) and ``connect()``s its socket to it, so the kernel
drops every other sender's datagrams; a change of the autopilot's session id (its HIL HEARTBEAT
``custom_mode``: a restarted autopilot) is reported. Hold (design §5.2): in lockstep, an answer
flagged ``ACTUATOR_HOLD_FLAG`` (the vehicle waits on the ground for its ground station) keeps the
current frame: sim time stands still, the frame is resent every ``resend_s`` as a keep-alive.
Navigation sensors (design §10): each answer says with ``ACTUATOR_NAV_FLAG`` whether the autopilot
reads them (its estimator runs); the frames after a clear flag carry none of them and draw none of
their noise, so a truth-fed flight costs what it did before they existed. Until the first answer the
sim sends them (an estimator must see the first frame); the flag is the autopilot's configuration,
so the frames stay the same run to run.
"""

from __future__ import annotations

import math
import signal
import socket
import sys
import time
from dataclasses import dataclass
from typing import IO, Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from marscoax_base.airframe import AirframeParams
from marscoax_base.geo import JEZERO_HOME
from marscoax_base.jit import HotPath
from marscoax_base.mavlink_codec import FastMAVLink, ValuesPacker, ValuesUnpacker
from marscoax_base.mavlink_frames import decode_datagram
from marscoax_base.udp_poll import PollingReceiver
from marscoax_base.wire import (
    ACTUATOR_ARMED_FLAG,
    ACTUATOR_HOLD_FLAG,
    ACTUATOR_NAV_FLAG,
    AUTOPILOT_COMPONENT_ID,
    SIM_COMPONENT_ID,
    SIM_LOCKSTEP_BIT,
)
from sitl.gusts import NoGust, SinusoidalGust, StochasticMarsGust
from sitl.hil_encode import hil_state_quaternion_fields, odometry_args
from sitl.lockstep_pace import LockstepPace
from sitl.nav_sensors import NavSensors
from sitl.plant import hover_state, rk4_core
from sitl.sensors import SensorParams, hil_gps_fields, hil_sensor_fields
from sitl.sim_config import SimConfig
from sitl.simulator import (
    World,
    finite_period,
    finite_state,
    sample_core_args,
    sample_period_args,
    sine_period,
)

ZERO_U = (0.0, 0.0, 0.0, 0.0)
LOCKSTEP_SPIN_S = 0.0005  # poll this long for the actuator answer before sleeping
REALTIME_GRACE_S = 0.002  # real time: wait at least this long (wall) for the answer to a frame
AUTOPILOT_COMPID = AUTOPILOT_COMPONENT_ID
MAX_U1_MPS2 = 1000.0       # physical plausibility of HIL_ACTUATOR_CONTROLS (A1 inputs per unit mass)
MAX_U234_RADPS2 = 1.0e4


@dataclass(slots=True)
class SimCounters:
    frames_sent: int = 0
    resends: int = 0
    rx_messages: int = 0
    rx_rejected: int = 0
    rx_foreign: int = 0
    stale_actuators: int = 0
    holds: int = 0              # lockstep: frames kept because the vehicle waited on the ground
    hold_resends: int = 0       # ... and the keep-alive resends sent meanwhile (part of ``resends``)
    late_actuators: int = 0     # real time: periods flown with an older command than the frame's
    invalid_actuators: int = 0
    autopilot_silences: int = 0
    peer_changes: int = 0


def make_gust(cfg: SimConfig) -> Any:
    if cfg.gust == "paper":
        return SinusoidalGust()
    if cfg.gust == "stochastic":
        return StochasticMarsGust(seed=cfg.seed)
    return NoGust()


class SimProcess:
    """One simulated vehicle on UDP ``bind_host:4560+instance``."""

    def __init__(self, cfg: SimConfig, log: IO[str] = sys.stderr) -> None:
        cfg.validate()
        self.cfg = cfg
        self.log = log
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((cfg.bind_host, cfg.hil_port))
        except OSError as exc:
            raise SystemExit(f"marscoax-sitl: cannot bind HIL port UDP {cfg.bind_host}:{cfg.hil_port}: {exc}") from exc
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        ap_host, ap_port = cfg.autopilot_addr
        self.autopilot_addr = (socket.gethostbyname(ap_host), ap_port)
        self.sock.connect(self.autopilot_addr)  # from now on the kernel delivers only its datagrams
        # pymavlink's codec with table-driven pack/decode on the hot path (docs/logging.md §6)
        self.tx = FastMAVLink(None, srcSystem=cfg.sysid, srcComponent=SIM_COMPONENT_ID)
        self.rx = FastMAVLink(None, srcSystem=cfg.sysid, srcComponent=SIM_COMPONENT_ID)
        # the frame's messages and the answer without pymavlink message objects (same bytes and
        # values, proven against pymavlink by tests/contract/test_mavlink_codec.py; docs/logging.md
        # §6a); the navigation sensors' messages still go through FastMAVLink.pack
        self._pack_odometry = ValuesPacker(self.tx, mavlink2.MAVLink_odometry_message).pack
        self._pack_hil_sensor = ValuesPacker(self.tx, mavlink2.MAVLink_hil_sensor_message).pack
        self._pack_hil_state = ValuesPacker(self.tx, mavlink2.MAVLink_hil_state_quaternion_message).pack
        self._pack_hil_gps = ValuesPacker(self.tx, mavlink2.MAVLink_hil_gps_message).pack
        self._parse_actuator = ValuesUnpacker(mavlink2.MAVLink_hil_actuator_controls_message)
        params = AirframeParams()
        state = hover_state(cfg.initial_pos_enu_m, cfg.initial_psi_rad)
        self.world = World(state=state, params=params, gust=make_gust(cfg))
        # the plant's hot path, Python until its compiled twin is loaded (run; docs/design.md §4.1): a
        # whole control period per call under the paper's sinusoidal gust, else the RK4 substep
        if isinstance(self.world.gust, SinusoidalGust):
            self.plant_jit = HotPath(sine_period, usable=finite_period)
            self.world.period = self.plant_jit
            self._plant_sample = sample_period_args
        else:
            self.plant_jit = HotPath(rk4_core, usable=finite_state)
            self.world.core = self.plant_jit
            self._plant_sample = sample_core_args
        self.sensor_params = SensorParams(
            accel_noise_mps2=0.05 if cfg.sensor_noise else 0.0,
            gyro_noise_radps=0.005 if cfg.sensor_noise else 0.0,
            baro_noise_hpa=0.001 if cfg.sensor_noise else 0.0,
            gps_noise_m=0.05 if cfg.sensor_noise else 0.0,
            g_mps2=params.g_mps2)
        self.rng = np.random.default_rng(cfg.seed) if cfg.sensor_noise else None
        self.nav = NavSensors(cfg.nav.seeded(cfg.seed), self.sensor_params)
        self.peer: tuple[str, int] | None = None
        self.u = ZERO_U
        self.armed = False
        self.last_actuator_t_us = -1
        self.nav_wanted = True          # the last answer's ACTUATOR_NAV_FLAG (sent until told otherwise)
        self.held = False               # the answer to the current frame asked to hold it
        self.session: int | None = None  # the autopilot's session id (its HIL HEARTBEAT custom_mode)
        self._answer_wall = 0.0
        self.counters = SimCounters()
        self.stop = False
        self._sensor_every = max(1, cfg.hil_rate_hz // cfg.sensor_rate_hz)
        self._gps_every = max(1, cfg.hil_rate_hz // cfg.gps_rate_hz)
        self._step = 0
        self._last_heartbeat_wall = 0.0
        self._rx = PollingReceiver(self.sock)

    # ----------------------------------------------------------------- output
    def say(self, text: str) -> None:
        print(f"[sitl {self.cfg.instance}] {text}", file=self.log, flush=True)
        if self.peer is not None:
            msg = self.tx.statustext_encode(mavlink2.MAV_SEVERITY_WARNING, text[:50].encode())
            self._send(self.tx.pack(msg))

    def _send(self, data: bytes) -> None:
        if self.peer is None:
            return
        try:
            self.sock.send(data)
        except OSError:
            pass  # autopilot not (yet) listening; lockstep will resend

    def build_frame(self) -> bytes:
        """The datagram for the current time: slower messages first, ODOMETRY (the step trigger) last."""
        w = self.world
        tx = self.tx
        t_us = w.t_us
        slow = self._step % self._sensor_every == 0
        acc = (w.accel_enu_mps2(self.u if self.armed else ZERO_U) if self.nav_wanted or slow
               else (0.0, 0.0, 0.0))  # (then unused)
        if self.nav_wanted:
            parts = [tx.pack(m) for m in self.nav.messages(tx, w.state, acc, t_us, self.rng)]
        elif slow:  # nobody reads the IMU model: the ideal HIL_SENSOR keeps the sensor link alive
            parts = [self._pack_hil_sensor(**hil_sensor_fields(w.state, acc, t_us, self.sensor_params, self.rng))]
        else:
            parts = []
        if slow:
            parts.append(self._pack_hil_state(**hil_state_quaternion_fields(w.state, acc, t_us, JEZERO_HOME)))
        if self._step % self._gps_every == 0:
            parts.append(self._pack_hil_gps(**hil_gps_fields(w.state, t_us, JEZERO_HOME, self.sensor_params, self.rng)))
        parts.append(self._pack_odometry(*odometry_args(w.state, t_us)))
        return b"".join(parts)

    # ------------------------------------------------------------------ input
    def _receive(self, timeout_s: float, spin_s: float = 0.0) -> None:
        """Handle whatever arrives within ``timeout_s`` (0 = poll once); ``spin_s``: poll that
        long before sleeping (marscoax_base.udp_poll: a lockstep answer beats an idle vCPU's wake-up)."""
        got = self._rx.recvfrom(timeout_s, spin_s)
        if got is not None:
            self.handle_datagram(*got)

    def handle_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """One datagram from ``addr``: counted, filtered, and actuator answers taken."""
        fast = self._parse_actuator(data)
        if fast is not None:  # the lockstep answer: one HIL_ACTUATOR_CONTROLS frame, its values
            _seq, sysid, compid, (time_usec, controls, mode, flags) = fast
            if sysid != self.cfg.sysid or compid != AUTOPILOT_COMPONENT_ID or addr != self.autopilot_addr:
                self.counters.rx_foreign += 1  # (the same rules as below, for one message)
                return
            if self.peer is None:
                self._connected(addr)
            self.counters.rx_messages += 1
            self._on_actuator(time_usec, controls, mode, flags)
            return
        msgs, _raws, bad = decode_datagram(self.rx, data)
        self.counters.rx_rejected += bad
        for msg in msgs:
            # only the vehicle's autopilot component may drive the sim
            if msg.get_srcSystem() != self.cfg.sysid or msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID:
                self.counters.rx_foreign += 1
                continue
            if addr != self.autopilot_addr:
                self.counters.rx_foreign += 1  # (a connected socket gets none: belt and braces)
                continue
            if self.peer is None:
                self._connected(addr)
            if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
                self._on_session(int(msg.custom_mode))
            self.counters.rx_messages += 1
            if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                self._on_actuator(msg.time_usec, msg.controls, msg.mode, msg.flags)

    def _connected(self, addr: tuple[str, int]) -> None:
        self.peer = addr
        print(f"[sitl {self.cfg.instance}] autopilot connected from {addr[0]}:{addr[1]}",
              file=self.log, flush=True)

    def _on_actuator(self, time_usec: int, controls: list[float], mode: int, flags: int) -> None:
        t_us = self.world.t_us
        if time_usec < t_us and self.cfg.lockstep:
            self.counters.stale_actuators += 1
            return
        if time_usec > t_us:
            self.counters.invalid_actuators += 1  # from the future: not ours
            return
        u0, u1, u2, u3 = float(controls[0]), float(controls[1]), float(controls[2]), float(controls[3])
        fin = math.isfinite
        if not (fin(u0) and fin(u1) and fin(u2) and fin(u3) and 0.0 <= u0 <= MAX_U1_MPS2
                and abs(u1) <= MAX_U234_RADPS2 and abs(u2) <= MAX_U234_RADPS2 and abs(u3) <= MAX_U234_RADPS2):
            # not a command any controller of ours sends: ignore it and keep waiting for a valid
            # one (lockstep does not advance on it)
            self.counters.invalid_actuators += 1
            return
        self.u = (u0, u1, u2, u3)
        self.armed = bool(mode & ACTUATOR_ARMED_FLAG)
        self.last_actuator_t_us = time_usec
        self.held = self.cfg.lockstep and bool(flags & ACTUATOR_HOLD_FLAG)
        self.nav_wanted = bool(flags & ACTUATOR_NAV_FLAG)
        self._answer_wall = time.monotonic()

    def _on_session(self, session: int) -> None:
        if self.session is not None and session != self.session:
            self.counters.peer_changes += 1
            self.say(f"autopilot restarted: session {self.session:08x} -> {session:08x}")
        self.session = session

    # ------------------------------------------------------------------- loop
    def _heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._last_heartbeat_wall >= 1.0:
            self._last_heartbeat_wall = now
            # custom_mode says how time runs: the autopilot may wait for its logger only in lockstep
            mode = SIM_LOCKSTEP_BIT if self.cfg.lockstep else 0
            hb = self.tx.heartbeat_encode(mavlink2.MAV_TYPE_GENERIC, mavlink2.MAV_AUTOPILOT_INVALID,
                                          0, mode, mavlink2.MAV_STATE_ACTIVE)
            self._send(self.tx.pack(hb))

    def wait_for_autopilot(self) -> None:
        print(f"[sitl {self.cfg.instance}] listening on UDP {self.cfg.bind_host}:{self.cfg.hil_port} "
              f"({'lockstep' if self.cfg.lockstep else f'real time x{self.cfg.speed:g}'})",
              file=self.log, flush=True)
        while self.peer is None and not self.stop:
            self._receive(0.2)

    def _lockstep_wait(self, frame: bytes) -> None:
        """Until the autopilot answered the current frame without asking to hold it.

        Resends are rate-limited: at most one per ``resend_s`` of wall time for this frame, however
        many datagrams arrive meanwhile (a flood must not turn into a resend storm).
        """
        t_us = self.world.t_us
        last_tx = sent_wall = time.monotonic()
        silent_reported = False
        held_counted = False
        self.held = False
        resend_s = self.cfg.resend_s
        while not self.stop:
            if self.last_actuator_t_us == t_us:
                if not self.held:
                    break
                if not held_counted:
                    held_counted = True
                    self.counters.holds += 1
            wait_s = last_tx + resend_s - time.monotonic()
            if wait_s > 0.0:
                self._receive(wait_s, LOCKSTEP_SPIN_S)
                continue
            now = time.monotonic()
            # datagram lost, autopilot restarted, or (held) the keep-alive that keeps the
            # autopilot's sensor data fresh while sim time stands still
            self._send(frame)
            last_tx = now
            self.counters.resends += 1
            if self.held:
                self.counters.hold_resends += 1
            self._heartbeat()
            if not silent_reported and now - max(sent_wall, self._answer_wall) > self.cfg.autopilot_timeout_s:
                silent_reported = True
                self.counters.autopilot_silences += 1
                self.say(f"autopilot silent >{self.cfg.autopilot_timeout_s:g}s; sim time frozen")

    def _pace(self, pace: LockstepPace) -> None:
        """Lockstep at ``max_speed``: the next frame waits for its wall-clock slot, still serving
        what arrives (a stranger's datagrams are counted meanwhile as ever)."""
        while not self.stop:
            left = pace.claim(time.monotonic())
            if left <= 0.0:
                break
            self._receive(left)

    def answered(self) -> bool:
        """Lockstep: the current frame has its answer, and it did not ask to hold."""
        return self.last_actuator_t_us == self.world.t_us and not self.held

    def lockstep_input(self) -> tuple[float, float, float, float]:
        return self.u if self.armed else ZERO_U

    def advance(self, u: tuple[float, float, float, float]) -> None:
        """Step the world one control period with ``u`` (the next frame is built from it)."""
        self.world.step(u, self.cfg.step_us, self.cfg.plant_rate_hz)
        self._step += 1

    def _realtime_inputs(self, wall_start: float) -> tuple[float, float, float, float]:
        t_s = self.world.t_us / 1e6
        t_us = self.world.t_us
        now = time.monotonic()
        period_end = wall_start + (t_s + self.cfg.step_us / 1e6) / self.cfg.speed
        # Wait for the answer to the frame just sent (normally ~100 µs away) so it flies this
        # very period: until the period's wall-clock end, but at least REALTIME_GRACE_S even when
        # behind schedule (a hiccup must not make every following period fly a stale command);
        # then, if early, pace to the period's end, still collecting inputs.
        answer_by = max(period_end, now + REALTIME_GRACE_S)
        while not self.stop and self.last_actuator_t_us != t_us:
            left = answer_by - time.monotonic()
            if left <= 0:
                break
            self._receive(left, LOCKSTEP_SPIN_S)
        while not self.stop:
            left = period_end - time.monotonic()
            if left <= 0:
                break
            self._receive(left)
        if 0 <= self.last_actuator_t_us < self.world.t_us:
            self.counters.late_actuators += 1  # this period flies the previous command (one step of delay)
        age_s = (self.world.t_us - self.last_actuator_t_us) / 1e6 if self.last_actuator_t_us >= 0 else math.inf
        if age_s > self.cfg.hold_last_command_s:
            if self.armed:
                self.counters.autopilot_silences += 1
                self.say(f"no actuator for {self.cfg.hold_last_command_s:g}s: thrust cut")
                self.armed = False
            return ZERO_U
        return self.u if self.armed else ZERO_U

    def run(self) -> int:
        cfg = self.cfg
        if cfg.jit:
            # loaded from the disk cache before the loop when an earlier build left it there (design
            # §4.1); with --jit-build, in lockstep, built beside the flight and swapped in when ready
            self.plant_jit.load(*self._plant_sample(self.world))
            if cfg.lockstep and cfg.jit_build:
                self.plant_jit.start(*self._plant_sample(self.world))
        self.wait_for_autopilot()
        wall_start = time.monotonic()
        end_us = None if cfg.duration_s is None else int(round(cfg.duration_s * 1e6))
        pace = LockstepPace(cfg.step_us / 1e6 / cfg.max_speed) if cfg.lockstep and cfg.max_speed else None
        while not self.stop:
            if end_us is not None and self.world.t_us >= end_us:
                break
            if pace is not None:
                self._pace(pace)
            self._heartbeat()
            frame = self.build_frame()
            self._send(frame)
            self.counters.frames_sent += 1
            if cfg.lockstep:
                self._lockstep_wait(frame)
                u = self.lockstep_input()
            else:
                u = self._realtime_inputs(wall_start)
            if self.stop:
                break
            self.advance(u)
        c = self.counters
        print(f"[sitl {cfg.instance}] stopped at t={self.world.t_us / 1e6:.3f}s frames={c.frames_sent} "
              f"resends={c.resends} rx={c.rx_messages} rejected={c.rx_rejected} foreign={c.rx_foreign} "
              f"stale={c.stale_actuators} holds={c.holds} hold_resends={c.hold_resends} "
              f"late={c.late_actuators} invalid={c.invalid_actuators} "
              f"peer_changes={c.peer_changes} "
              f"autopilot_silences={c.autopilot_silences} hard_landings={self.world.hard_landings} "
              f"max_touchdown_mps={self.world.max_touchdown_mps:.3f} "
              f"truth_enu={','.join(f'{v:.3f}' for v in self.world.state[:3])} "
              f"plant_jit={self.plant_jit.brief()}",
              file=self.log, flush=True)
        self.sock.close()
        return 0

    def install_signal_handlers(self) -> None:
        def _stop(_signum: int, _frame: object) -> None:
            self.stop = True
        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)
