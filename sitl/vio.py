"""Simulated visual odometry (the navigation camera stand-in), pure and seeded.

Ingenuity's downward OV7251 (640 x 480, 133 x 100 deg field of view) ran at ~30 images/s in
flight; MAVeN tracked features against a "base" image and replaced it when the view had moved.
This model outputs what such a pipeline hands an estimator, as ODOMETRY (MAV_ESTIMATOR_TYPE_VIO):

- frames captured at ``rate_hz`` on the control-step grid, delivered ``latency_s`` later with
  the capture time as ``time_usec`` (the honest stamp);
- horizontal position and velocity: truth + white noise whose sigma grows with the height
  (pixel noise x range / focal length, averaged over the tracked features), plus a slow drift
  (random walk) of the position and of the heading;
- a base-image replacement when the view moved by ``rebase_fraction`` of the footprint: the
  odometry frame jumps by a small offset and ``reset_counter`` increments (MAVLink's meaning);
- faults: random and scheduled lost frames; wrong timestamps (Ingenuity flight 6: after one
  lost image every stamp is ``timestamp_error_frames`` frames off); an out-of-sync stream
  (flight 53: stamps ``desync_s`` away from the IMU clock); featureless terrain (windows with
  ``quality`` 0 and no fix). Figures marked "assumption" are this stack's choice.

The first frame is captured at t = 0 and delivered at once: the camera ran before the
simulation started, and the start state is at rest, so that frame's content is the same.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from marscoax_base.frames import wrap_pi

MAV_ESTIMATOR_TYPE_VIO = 3
MAV_FRAME_LOCAL_NED = 1


@dataclass(frozen=True, slots=True)
class VioParams:
    rate_hz: float = 30.0
    latency_s: float = 0.040                # assumption: exposure + feature tracking
    focal_px: float = 139.0                 # 320 px / tan(133 deg / 2)
    pixel_noise_px: float = 0.5             # assumption, per feature
    features: int = 40                      # assumption: tracked features averaged
    pos_noise_floor_m: float = 0.003
    vel_noise_floor_mps: float = 0.01
    heading_noise_rad: float = 0.004        # assumption (~0.25 deg)
    pos_drift_m_sqrts: float = 0.004        # assumption: slow random walk of the position
    heading_drift_rad_sqrts: float = 0.0005  # assumption
    half_fov_rad: float = math.radians(50.0)  # the narrow (100 deg) axis
    rebase_fraction: float = 0.5            # replace the base image after this part of the footprint
    rebase_jump_per_m: float = 0.003        # assumption: frame jump per metre of height at a rebase
    drop_prob: float = 0.0                  # random lost frames
    lost_frames_s: tuple[float, ...] = ()   # one frame lost at each of these times
    timestamp_fault_s: float | None = None  # flight 6: from here, one frame lost, then wrong stamps
    timestamp_error_frames: int = 1
    desync_s_at: float | None = None        # flight 53: from here stamps are off by desync_s
    desync_s: float = -0.5
    featureless_s: tuple[tuple[float, float], ...] = ()  # (start, duration): quality 0, no fix
    seed: int = 0


@dataclass(frozen=True, slots=True)
class VioFrame:
    """One delivered frame, ENU; ``stamp_us`` is what the message says, ``valid`` False = no fix."""

    stamp_us: int
    pos_enu_m: tuple[float, float, float]
    vel_enu_mps: tuple[float, float, float]
    euler_rad: tuple[float, float, float]
    pos_sd_m: float
    vel_sd_mps: float
    heading_sd_rad: float
    reset_counter: int
    valid: bool


class Vio:
    def __init__(self, params: VioParams) -> None:
        self.p = params
        self._rng = np.random.default_rng([params.seed, 0x510])
        self._pending: deque[tuple[int, VioFrame]] = deque()
        self._frame_index = -1
        self._offset = [0.0, 0.0]
        self._heading_drift = 0.0
        self._base_xy: tuple[float, float] | None = None
        self._reset_counter = 0
        self._last_capture_us = 0
        self._ts_fault_armed = params.timestamp_fault_s is not None
        self._stamp_shift_us = 0
        self.frames_lost = 0

    def step(self, t_us: int, state: list[float]) -> list[VioFrame]:
        """Call every control step with the truth state; returns the frames delivered now."""
        p = self.p
        idx = int(t_us * p.rate_hz // 1_000_000)
        if idx != self._frame_index:
            self._frame_index = idx
            self._capture(t_us, state)
        out = []
        while self._pending and self._pending[0][0] <= t_us:
            out.append(self._pending.popleft()[1])
        return out

    def _capture(self, t_us: int, s: list[float]) -> None:
        p = self.p
        n = self._rng.standard_normal(14)
        u = float(self._rng.random())
        dt = (t_us - self._last_capture_us) / 1e6
        self._last_capture_us = t_us
        t_s = t_us / 1e6
        h = max(s[2], 0.0) + 0.05   # the camera sits ~5 cm above the body's reference point
        # drift: random walks (advance even while the frame is lost: the error is in the world)
        sq = math.sqrt(max(dt, 0.0))
        self._offset[0] += p.pos_drift_m_sqrts * sq * float(n[6])
        self._offset[1] += p.pos_drift_m_sqrts * sq * float(n[7])
        self._heading_drift += p.heading_drift_rad_sqrts * sq * float(n[8])
        # base image replacement when the view moved far enough
        foot_m = h * math.tan(p.half_fov_rad)
        if self._base_xy is None:
            self._base_xy = (s[0], s[1])
        elif math.hypot(s[0] - self._base_xy[0], s[1] - self._base_xy[1]) > p.rebase_fraction * foot_m:
            self._base_xy = (s[0], s[1])
            self._reset_counter = (self._reset_counter + 1) % 256
            jump = p.rebase_jump_per_m * h
            self._offset[0] += jump * float(n[9])
            self._offset[1] += jump * float(n[10])
        lost = (u < p.drop_prob or any(abs(t_s - tl) < 0.5 / p.rate_hz for tl in p.lost_frames_s))
        if self._ts_fault_armed and t_s >= p.timestamp_fault_s:  # type: ignore[operator]
            self._ts_fault_armed = False
            lost = True
            self._stamp_shift_us = -int(round(p.timestamp_error_frames * 1e6 / p.rate_hz))
        if lost:
            self.frames_lost += 1
            return
        stamp_us = t_us + self._stamp_shift_us
        if p.desync_s_at is not None and t_s >= p.desync_s_at:
            stamp_us += int(round(p.desync_s * 1e6))
        featureless = any(t0 <= t_s < t0 + d for t0, d in p.featureless_s)
        geom = p.pixel_noise_px * h / p.focal_px / math.sqrt(max(1, p.features))
        pos_sd = math.hypot(p.pos_noise_floor_m, geom)
        vel_sd = math.hypot(p.vel_noise_floor_mps, geom * p.rate_hz * math.sqrt(2.0))
        psi = s[8] + self._heading_drift + p.heading_noise_rad * float(n[5])
        frame = VioFrame(
            stamp_us=max(0, stamp_us),
            pos_enu_m=(s[0] + self._offset[0] + pos_sd * float(n[0]),
                       s[1] + self._offset[1] + pos_sd * float(n[1]), math.nan),  # height: the laser's job
            vel_enu_mps=(s[3] + vel_sd * float(n[2]), s[4] + vel_sd * float(n[3]), math.nan),
            euler_rad=(s[6] + p.heading_noise_rad * float(n[12]), s[7] + p.heading_noise_rad * float(n[13]),
                       wrap_pi(psi)),
            pos_sd_m=pos_sd, vel_sd_mps=vel_sd, heading_sd_rad=p.heading_noise_rad,
            reset_counter=self._reset_counter, valid=not featureless)
        delay_us = 0 if t_us == 0 else int(round(p.latency_s * 1e6))
        self._pending.append((t_us + delay_us, frame))
