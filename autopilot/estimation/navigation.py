"""The estimated state source: HIL_SENSOR, DISTANCE_SENSOR and VIO ODOMETRY -> EKF -> VehicleState.

Pure (no I/O): the app hands it the decoded messages in arrival order and asks for the state at
each control step (design §10). It never sees the simulator's truth. MAVLink is NED/FRD; the
filter (autopilot.estimation.ekf) is ENU/FLU, converted here (design §1). Alongside the state it
keeps what the ground side reports as PX4 does: health of IMU, rangefinder and vision,
innovation test ratios, accuracies, counters of rejected measurements and a converged flag
for the preflight check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

from autopilot.estimation.ekf import IBA, IP, ITH, ITR, IV, Ekf, EkfParams
from autopilot.mavlink.hil_decode import euler_zyx_from_quat
from autopilot.records import VehicleState
from marscoax_base.frames import wrap_pi

MAV_ESTIMATOR_TYPE_VIO = 3
_TILT_INIT_SAMPLES = 50  # accelerometer samples averaged for the initial roll/pitch
# VehicleState (frozen, slots) built as its dataclass __init__ builds it, field by field through
# its slots, without the __init__ call: ~0.7 us of the ~2.5 us estimate() costs every control step
# (tests/unit/test_navigation.py checks it equals the constructor's result)
assert not hasattr(VehicleState, "__post_init__")
_NEW_STATE = object.__new__
_SET_T, _SET_POS, _SET_VEL, _SET_EULER, _SET_RATES = (VehicleState.__dict__[f.name].__set__
                                                      for f in fields(VehicleState))
# the visual position and velocity rows (error-state index, coefficient)
_ROW_PX, _ROW_PY, _ROW_VX, _ROW_VY = ((IP, 1.0),), ((IP + 1, 1.0),), ((IV, 1.0),), ((IV + 1, 1.0),)


@dataclass(frozen=True, slots=True)
class NavConfig:
    ekf: EkfParams = field(default_factory=EkfParams)
    vision_timeout_s: float = 0.3       # no accepted visual fix for this long = vision lost
    range_timeout_s: float = 0.3
    imu_timeout_s: float = 0.05
    converge_tilt_sd_rad: float = math.radians(2.0)
    converge_pos_sd_m: float = 0.2
    converge_min_s: float = 1.0         # aligned for at least this long before arming
    # the laser is not fused beyond this tilt: past the envelope's 65 deg (docs/envelope.md), so it
    # is fused wherever the controller flies; the tilt's uncertainty enters its variance (on_range)
    range_max_tilt_rad: float = math.radians(70.0)
    ground_height_m: float = 0.3        # laser below its minimum and estimate below this: on the ground
    divergence_s: float = 1.0           # all visual position innovations rejected this long = diverged
    reanchor_after_s: float = 1.0       # a fix after this long without one starts a new visual frame
    # this many visual frames in a row stamped outside the filter's memory (from the future, or
    # older than it keeps) while frames keep arriving: the camera is out of sync with the IMU
    # (Ingenuity flight 53), not merely lost; ~0.17 s at 30 Hz
    desync_frames: int = 5


@dataclass(slots=True)
class NavCounters:
    imu: int = 0
    range: int = 0
    range_invalid: int = 0
    range_rejected: int = 0
    vision: int = 0
    vision_no_fix: int = 0
    vision_stamp_rejected: int = 0
    vision_rejected: int = 0
    vision_resets: int = 0


class NavigationSource:
    """EKF fed by the HIL sensor messages (same role as state_source.StateSource: the controller's state)."""

    def __init__(self, cfg: NavConfig) -> None:
        self.cfg = cfg
        self._cos_max_tilt = math.cos(cfg.range_max_tilt_rad)
        pe = cfg.ekf   # squares of the noise figures, once (the same floats as squaring them per message)
        self._range_var = pe.range_noise_m ** 2
        self._floor_var = (pe.vision_pos_noise_floor_m ** 2, pe.vision_vel_noise_floor_mps ** 2,
                           pe.vision_yaw_noise_floor_rad ** 2)
        self._reanchor_us = cfg.reanchor_after_s * 1e6
        # the timeouts in microseconds (asked every control step: the same products, once)
        self._imu_timeout_us = cfg.imu_timeout_s * 1e6
        self._range_timeout_us = cfg.range_timeout_s * 1e6
        self._vision_timeout_us = cfg.vision_timeout_s * 1e6
        self._divergence_us = cfg.divergence_s * 1e6
        self._converge_min_us = cfg.converge_min_s * 1e6
        self.reset()

    def reset(self) -> None:
        self.ekf = Ekf(self.cfg.ekf)
        self._sd_version = -1          # ekf.p_version of the convergence test below
        self._sd_unconverged = True
        self.counters = NavCounters()
        self._accel_sum = [0.0, 0.0, 0.0]
        self._accel_n = 0
        self._last_f: tuple[float, float, float] | None = None
        self._t_us = 0
        self._init_us: int | None = None
        self._last_imu_us: int | None = None
        self._last_range_us: int | None = None
        self._last_range_rx_us: int | None = None
        self._last_vision_us: int | None = None
        self._last_vision_rx_us: int | None = None
        self._last_fix_rx_us: int | None = None   # the last frame that had a fix (accepted or not)
        self._reject_since_us: int | None = None
        self._stamp_reject_run = 0     # visual frames in a row whose stamp the filter could not place
        self._vio_reset: int | None = None
        self._vio_offset = (0.0, 0.0, 0.0)   # VIO frame minus our frame (x, y, yaw), re-anchored at resets
        self.range_m: float | None = None
        self.range_limits_cm = (10, 4000)   # the laser's (min, max) as its messages state them
        self.in_air = False   # set by the vehicle's side each step: the controller flies (take-off on)
        self.ratios = {"pos": 0.0, "vel": 0.0, "yaw": 0.0, "hgt": 0.0}
        self.innovations = {"pos_x": 0.0, "pos_y": 0.0, "vel_x": 0.0, "vel_y": 0.0, "yaw": 0.0, "hgt": 0.0}

    # ------------------------------------------------------------- inputs
    def on_message(self, msg: Any) -> None:
        mid = msg.get_type()
        if mid == "HIL_SENSOR":
            self.on_imu(msg)
        elif mid == "DISTANCE_SENSOR":
            self.on_range(msg)
        elif mid == "ODOMETRY" and msg.estimator_type == MAV_ESTIMATOR_TYPE_VIO:
            self.on_vision(msg)

    def on_imu(self, msg: Any) -> None:
        # the fields are floats as pymavlink unpacks them (float32 widened); FRD -> FLU
        f = (msg.xacc, -msg.yacc, -msg.zacc)
        w = (msg.xgyro, -msg.ygyro, -msg.zgyro)
        # one test for all six: a NaN or inf in any makes the sum non-finite, and float32 fields
        # cannot overflow a double sum
        if not math.isfinite(f[0] + f[1] + f[2] + w[0] + w[1] + w[2]):
            return
        t_us = int(msg.time_usec)
        self.counters.imu += 1
        self._last_imu_us = self._t_us = t_us
        ekf = self.ekf
        if ekf.initialised:
            ekf.predict(t_us, f, w)
            return
        self._last_f = f
        ekf.last_gyro_flu = w
        if self._accel_n >= _TILT_INIT_SAMPLES:  # moving average of the latest samples
            self._accel_sum = [s * (1.0 - 1.0 / self._accel_n) for s in self._accel_sum]
            self._accel_n -= 1
        self._accel_sum = [s + v for s, v in zip(self._accel_sum, f, strict=True)]
        self._accel_n += 1

    def on_range(self, msg: Any) -> None:
        self.counters.range += 1
        d_cm, lo, hi = int(msg.current_distance), int(msg.min_distance), int(msg.max_distance)
        self.range_limits_cm = (lo, hi)
        ekf = self.ekf
        if d_cm <= hi:
            self._last_range_rx_us = self._t_us   # the laser answers (in range, or closer than its minimum)
        if not lo <= d_cm <= hi:
            self.counters.range_invalid += 1
            self.range_m = None
            # below the minimum close to the ground, and not flying: the vehicle stands on it
            # (height 0). In the air (a take-off's first centimetres, a landing's last) a reading
            # below the minimum says only "lower than min": fusing 0 there would pull the height,
            # and through its correlation the vertical velocity, down while the vehicle climbs
            lo_m = lo / 100.0
            if ekf.initialised and d_cm < lo and not self.in_air and ekf.height_m < self.cfg.ground_height_m:
                self._fuse_height(0.0)
                self._last_range_us = self._t_us
            elif ekf.initialised and d_cm < lo and ekf.height_m > lo_m and ekf.R9[8] >= self._cos_max_tilt:
                # in the air, closer than the minimum while the estimate is above it: the reading
                # is an inequality (height in [0, min]) the estimate breaks, so it is fused as
                # min/2 with that interval's uniform variance (min^2 / 12); an estimate already
                # inside [0, min] (a take-off's first centimetres) agrees with it and is left
                # alone. Not fused at all, a landing's touchdown went unseen: the estimate, on
                # the IMU alone from 0.13 m, climbed to 8 m over 40 s with the vehicle on the
                # ground (10 cm ripples, 30 % dropouts: test_nav_faults)
                self._fuse_height(0.5 * lo_m, lo_m * lo_m / 12.0)
                self._last_range_us = self._t_us
            return
        self.range_m = d_cm / 100.0
        self._last_range_us = self._t_us
        c = ekf.R9[8]
        if ekf.initialised and c >= self._cos_max_tilt:
            h, predicted = ekf.range_row()    # to the terrain state (flat ground: MAVeN's assumption)
            y = self.range_m - predicted
            self.innovations["hgt"] = y * c
            # the row leaves the tilt out (ekf.range_row), so the tilt's uncertainty is the
            # reading's: d(range)/d(tilt) = p_z sin(tilt) / cos^2(tilt), times the larger of the
            # roll and pitch variances (0 when level; 7 m/rad at 2 m and 60 deg)
            P = ekf.P
            k = max(ekf.height_m, 0.0) * math.sqrt(max(0.0, 1.0 - c * c)) / (c * c)
            var = self._range_var + k * k * max(P[ITH, ITH], P[ITH + 1, ITH + 1])
            r = ekf.update_row(h, y, var)
            self.ratios["hgt"] = r
            if r > 1.0:
                self.counters.range_rejected += 1

    def _fuse_height(self, height_m: float, var_m2: float | None = None) -> None:
        ekf = self.ekf
        y = height_m - ekf.height_m
        self.innovations["hgt"] = y
        r = ekf.update_row(ekf.height_row(), y, self._range_var if var_m2 is None else var_m2)
        self.ratios["hgt"] = r
        if r > 1.0:
            self.counters.range_rejected += 1

    def on_vision(self, msg: Any) -> None:
        c = self.counters
        c.vision += 1
        self._last_vision_rx_us = self._t_us
        x_e, y_n = float(msg.y), float(msg.x)
        vx_e, vy_n = float(msg.vy), float(msg.vx)
        # one test for the four (a NaN or inf in any makes the sum non-finite, as in on_imu)
        if int(msg.quality) == 0 or not math.isfinite(x_e + y_n + vx_e + vy_n):
            c.vision_no_fix += 1
            return
        roll, pitch, yaw_ned = euler_zyx_from_quat(*msg.q)
        psi = wrap_pi(0.5 * math.pi - yaw_ned)
        pc, vc = msg.pose_covariance, msg.velocity_covariance
        pe = self.cfg.ekf
        fp, fv, fy = self._floor_var
        pos_var = max(float(pc[0]), float(pc[6]), fp)
        vel_var = max(float(vc[0]), float(vc[6]), fv)
        yaw_var = max(float(pc[20]), fy)
        ekf = self.ekf
        stamp = int(msg.time_usec)
        reset = int(msg.reset_counter)
        if not ekf.initialised:
            self._initialise(x_e, y_n, vx_e, vy_n, psi)
            self._vio_reset = reset
            self._last_vision_us = self._t_us
            return
        # a frame with a fix after more than reanchor_after_s without one (see the gap below)
        gap = self._last_fix_rx_us is not None and self._t_us - self._last_fix_rx_us > self._reanchor_us
        self._last_fix_rx_us = self._t_us
        past = ekf.at(stamp)
        if past is None:
            c.vision_stamp_rejected += 1   # from the future or older than the filter remembers
            self._stamp_reject_run += 1
            self._note_rejection()
            return
        self._stamp_reject_run = 0
        ox, oy, opsi = self._vio_offset
        ins = self.innovations
        ix, iy, ipsi = x_e - ox - past[0], y_n - oy - past[1], wrap_pi(psi - opsi - past[6])
        ekf.flush()   # the covariance now (the reset test below reads it)
        if gap:
            # the camera had no fix for a while (featureless ground, lost frames): its tracker starts
            # from a new base image, so its frame is re-anchored on our dead-reckoned estimate, as
            # for a reset beyond the gate. Fusing the drift of the dead-reckoning as one step instead
            # (the covariance has grown, the gate lets it through) made a 0.35 m jump of the
            # estimate after a 10 s outage at 3 m, and a 50 deg tilt answering it (design §10).
            # Rejected frames do not count as a gap: the divergence failsafe must still see them.
            self._vio_offset = (x_e - past[0], y_n - past[1], wrap_pi(psi - past[6]))
            ix = iy = ipsi = 0.0
            self._vio_reset = reset
            c.vision_resets += 1
        elif reset != self._vio_reset:
            # a new base image: the odometry frame may have jumped. A jump inside the gate is fused
            # as an ordinary measurement; a larger one re-anchors the frame on our estimate then
            self._vio_reset = reset
            c.vision_resets += 1
            gate2 = pe.gate_sigma ** 2
            P = ekf.P
            if max(ix * ix / (P[IP, IP] + pos_var), iy * iy / (P[IP + 1, IP + 1] + pos_var)) > gate2:
                self._vio_offset = (x_e - past[0], y_n - past[1], opsi)
                ix = iy = 0.0
            if ipsi * ipsi / (P[ITH + 2, ITH + 2] + yaw_var) > gate2:
                self._vio_offset = (self._vio_offset[0], self._vio_offset[1], wrap_pi(psi - past[6]))
                ipsi = 0.0
        ivx, ivy = vx_e - past[3], vy_n - past[4]
        ins["pos_x"], ins["pos_y"], ins["yaw"], ins["vel_x"], ins["vel_y"] = ix, iy, ipsi, ivx, ivy
        # one set: sequential scalar updates, one injection (autopilot.estimation.ekf)
        r = ekf.fuse([(_ROW_PX, ix, pos_var), (_ROW_PY, iy, pos_var), (_ROW_VX, ivx, vel_var),
                      (_ROW_VY, ivy, vel_var), (ekf.yaw_row(), ipsi, yaw_var)])
        rp, rv, ry = max(r[0], r[1]), max(r[2], r[3]), r[4]
        ratios = self.ratios
        ratios["pos"], ratios["vel"], ratios["yaw"] = rp, rv, ry
        if rp > 1.0:
            c.vision_rejected += 1
            self._note_rejection()
        else:
            self._reject_since_us = None
            self._last_vision_us = self._t_us

    def _note_rejection(self) -> None:
        if self._reject_since_us is None:
            self._reject_since_us = self._t_us

    def _initialise(self, x: float, y: float, vx: float, vy: float, psi: float) -> None:
        if self._accel_n == 0:
            return
        n = self._accel_n
        f = (self._accel_sum[0] / n, self._accel_sum[1] / n, self._accel_sum[2] / n)
        g = self.cfg.ekf.g_mps2
        # at rest the specific force is gravity's reaction along the body's up axis; if it is not
        # (a start in the air before the first command), start level (design §3.8's initial state)
        at_rest = abs(math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]) - g) < 0.2 * g
        phi, theta = Ekf.tilt_from_accel(f) if at_rest else (0.0, 0.0)
        c = math.cos(phi) * math.cos(theta)
        z = (self.range_m - self.cfg.ekf.range_clearance_m) * c if self.range_m is not None else 0.0
        self.ekf.initialise(self._t_us, (x, y, z), (vx, vy, 0.0), (phi, theta, psi), self._last_f or f)
        self._init_us = self._t_us

    # ------------------------------------------------------------ outputs
    def vertical_sd(self) -> tuple[float, float]:
        """Standard deviations of the height above the terrain under the laser (p_z - t) and of the
        vertical velocity (m, m/s), from the covariance."""
        P = self.ekf.P
        var_h = P[IP + 2, IP + 2] + P[ITR, ITR] - 2.0 * P[IP + 2, ITR]
        return math.sqrt(max(0.0, float(var_h))), math.sqrt(max(0.0, P[IV + 2, IV + 2]))

    def terrain_record(self) -> tuple[float, float]:
        """(terrain height under the laser m, its variance m^2) for the log; NaN before alignment."""
        ekf = self.ekf
        if not ekf.initialised:
            return (math.nan, math.nan)
        return (ekf.terrain_m, float(ekf.P[ITR, ITR]))

    @property
    def terrain_m(self) -> float:
        """The terrain's estimated height under the laser, m (ENU up; the take-off point's ground is 0)."""
        return self.ekf.terrain_m

    def estimate(self, t_s: float) -> VehicleState | None:
        """The controller's state now (None until the filter is aligned)."""
        ekf = self.ekf
        if not ekf.initialised:
            return None
        # ekf.euler() and euler_rates_from_body(phi, theta, *ekf.body_rates_flu()) inlined (the
        # same expressions, so the same floats; the clamp of asin's argument as max(-1, min(1, .))
        # would do it, NaN included): this runs every control step
        r00, _, _, r10, _, _, r20, r21, r22 = ekf.R9
        phi = math.atan2(r21, r22)
        s = r20 if r20 < 1.0 else 1.0
        theta = -math.asin(s if s > -1.0 else -1.0)
        w, bg = ekf.last_gyro_flu, ekf.bg
        p, q, r = w[0] - bg[0], w[1] - bg[1], w[2] - bg[2]
        sphi, cphi = math.sin(phi), math.cos(phi)
        t = q * sphi + r * cphi
        pos, vel, o = ekf.pos, ekf.vel, ekf.out_lag   # ekf.output_pos_vel() inlined
        state = _NEW_STATE(VehicleState)
        _SET_T(state, t_s)
        _SET_POS(state, (pos[0] - o[0], pos[1] - o[1], pos[2] - o[2]))
        _SET_VEL(state, (vel[0] - o[3], vel[1] - o[4], vel[2] - o[5]))
        _SET_EULER(state, (phi, theta, math.atan2(r10, r00)))
        _SET_RATES(state, (p + t * math.tan(theta), q * cphi - r * sphi, t / math.cos(theta)))
        return state

    @property
    def imu_ok(self) -> bool:
        last = self._last_imu_us
        return (last is not None and self._t_us - last <= self._imu_timeout_us) or last == self._t_us

    @property
    def range_ok(self) -> bool:
        last = self._last_range_us
        return last is not None and self._t_us - last <= self._range_timeout_us

    @property
    def vision_ok(self) -> bool:
        last = self._last_vision_us
        return last is not None and self._t_us - last <= self._vision_timeout_us

    @property
    def vision_lost_s(self) -> float:
        """Seconds since the last accepted visual fix (inf before the first)."""
        return math.inf if self._last_vision_us is None else (self._t_us - self._last_vision_us) / 1e6

    @property
    def range_lost_s(self) -> float:
        """Seconds since the laser last answered (a reading below its minimum counts: it works, the
        ground is near); inf before the first."""
        r = self._last_range_rx_us
        return math.inf if r is None else (self._t_us - r) / 1e6

    @property
    def diverged(self) -> bool:
        s = self._reject_since_us
        return (s is not None and self.vision_ok is False and self._last_vision_rx_us is not None
                and self._t_us - self._last_vision_rx_us < self._vision_timeout_us
                and self._t_us - s >= self._divergence_us)

    @property
    def vision_desync(self) -> bool:
        """The camera's frames keep arriving but their stamps are off the IMU clock: the last
        ``desync_frames`` frames with a fix were all stamped outside the filter's memory (Ingenuity
        flight 53; flight 6's one-frame shift stays inside it and is fused)."""
        return (self._stamp_reject_run >= self.cfg.desync_frames and self._last_vision_rx_us is not None
                and self._t_us - self._last_vision_rx_us < self._vision_timeout_us)

    def not_converged(self) -> str | None:
        """Why the estimate may not be trusted for take-off (None: converged)."""
        ekf = self.ekf
        c = self.cfg
        if not ekf.initialised:
            return "estimator not aligned (no visual fix yet)"
        if self.vision_desync:
            return "visual odometry out of sync with the IMU"
        if not self.vision_ok:
            return "no visual fix (featureless terrain?)"
        if not self.range_ok:
            return "no rangefinder"
        # the app asks this every control step on the estimate: the covariance test is redone only
        # when P has changed (ekf.p_version), on the standard deviations as ekf.sd() gives them
        # (sqrt of the diagonal, at least 0), in floats (sd()'s numpy calls cost ~5 us)
        if ekf.p_version != self._sd_version:
            self._sd_version = ekf.p_version
            P = ekf.P
            self._sd_unconverged = (max(_sd(P, ITH), _sd(P, ITH + 1)) > c.converge_tilt_sd_rad
                                    or max(_sd(P, IP), _sd(P, IP + 1)) > c.converge_pos_sd_m)
        if self._sd_unconverged:
            return "estimate not converged"
        if self._init_us is not None and self._t_us - self._init_us < self._converge_min_us:
            return "estimator aligning"
        return None

    def flags(self) -> int:
        """ESTIMATOR_STATUS_FLAGS of the solution now (MAVLink common.xml meanings)."""
        if not self.ekf.initialised:
            return 0
        f = 1 | 4                                   # ESTIMATOR_ATTITUDE | ESTIMATOR_VELOCITY_VERT (IMU)
        if self.vision_ok:
            f |= 2 | 8 | 256                        # VELOCITY_HORIZ | POS_HORIZ_REL | PRED_POS_HORIZ_REL
        else:
            f |= 128                                # CONST_POS_MODE: dead-reckoning horizontally
        if self.range_ok:
            f |= 64                                 # POS_VERT_AGL
        return f

    def covariance_diag(self) -> list[float]:
        return self.ekf.P.diagonal()[:15].tolist()   # the INS states (the record's var_* fields)

    def accuracies(self) -> tuple[float, float]:
        """(horizontal, vertical) position 1-sigma, m (ESTIMATOR_STATUS pos_horiz_accuracy/vert)."""
        P = self.ekf.P
        return (math.hypot(_sd(P, IP), _sd(P, IP + 1)), _sd(P, IP + 2))

    def biases(self) -> tuple[list[float], list[float]]:
        return list(self.ekf.ba), list(self.ekf.bg)


def _sd(P: Any, i: int) -> float:
    """Standard deviation of error state ``i`` as Ekf.sd() has it: sqrt(max(P_ii, 0)) (NaN stays NaN)."""
    return math.sqrt(max(P.item(i, i), 0.0))


__all__ = ["IBA", "NavConfig", "NavCounters", "NavigationSource"]
