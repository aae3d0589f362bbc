"""Error-state EKF for the Mars coaxial UAV: IMU propagation, laser height, visual odometry. Pure.

Frames (design §1): world ENU, body FLU, the attitude R = Rz(psi) Ry(theta) Rx(phi) of (A1).
Nominal state: position p, velocity v (ENU), attitude quaternion q (FLU -> ENU), accelerometer
bias b_a and gyro bias b_g (FLU), and the terrain's height t under the laser (ENU up, the take-off
point's ground is 0). Error state (16): dp, dv, dtheta (world-frame small angle,
R_true = exp([dtheta]x) R), db_a, db_g, dt. The design is the classic indirect (error-state)
Kalman filter of an INS, as MAVeN and PX4's EKF2 are (design §10):

    nominal state (every IMU sample, dt; f, w the interval means):  q <- q (x) exp((w - b_g) dt),
        a = (R_start + R_end) / 2 (f - b_a) - g e_z,  p += v dt + a dt^2 / 2,  v += a dt;
    covariance (over the samples accumulated since its last propagation, T = sum dt, at least
        ``cov_period_s`` and before every update; PX4's EKF2 likewise runs its covariance at
        100 Hz on down-sampled IMU data): P <- F P F^T + Q with F = I + A T + (A T)^2 / 2,
        A T [dp, dv] = T I,  A T [dv, dtheta] = -[dV]x,  A T [dv, db_a] = A T [dtheta, db_g] = -C,
        dV = sum R (f - b_a) dt (world delta velocity without gravity), C = sum R dt;
        Q = diag(0, sa^2 sum dt^2, sg^2 sum dt^2, ra^2 T, rg^2 T, .); the terrain a first-order
        Gauss-Markov process along the laser spot's track: t <- phi t, phi = exp(-d / L) for the
        spot's travel d, P_tt += sd^2 (1 - phi^2) (EkfParams.terrain_sd_m, terrain_corr_m; PX4's
        EKF2 estimates its terrain height likewise, with a process noise growing with speed);
    updates (scalar, sequential): y = z - h(x) - H dx,  S = H P H^T + r,
        test ratio = y^2 / (gate^2 S) (rejected when > 1), K = P H^T / S,  dx += K y,
        P <- P - K H P; the error dx of one measurement set (one laser reading, one VIO frame)
        is injected into the nominal state once, after its last scalar update.

Measurements: laser range to the terrain (range = (p_z - t) / R22, R22 = cos(phi) cos(theta); H on
p_z and t only, the tilt taken from the estimate, see range_row; ``terrain_sd_m`` 0 is MAVeN's
flat ground, the filter of 15 states in a 16-state covariance), visual
position x, y (H = e_px, e_py) and velocity x, y (H = e_vx, e_vy) against the state at the
frame's capture time (kept for ``history_s``: the correction found there is applied now, the
usual delayed-measurement approximation), visual heading (H from the ZYX kinematics, exact at
any tilt below 90 deg). Each IMU sample is the mean over the period ending at its stamp (what an
integrating IMU reports) and is integrated over that period.
The covariance is a fixed-size 16 x 16 numpy array, touched only at its own rate and in the
updates (numpy on 16 x 16 costs its call overhead, so few, whole-matrix operations); the nominal
state and the accumulators are plain floats. ``P`` between two propagations is the covariance as
of the last one (at most ``cov_period_s`` old): reading it never propagates it, so what the
ground side reads cannot change the filter's numbers.

Cost (design §10; every control step runs ``predict`` and the state handed to the controller):
the per-sample path keeps everything in locals and writes one tuple or list per quantity (R flat
as ``R9``, the accumulators and the history as tuples); F's varying entries enter as one packed
buffer and F P F^T goes into preallocated arrays; a row on one state (a height over flat
ground) is fused in closed form; a set's recursion runs unrolled. Each of these computes the same floats
as the plain form it replaced (benchmarks/navigation.py --baseline compares the estimates step
by step).
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from marscoax_base.frames import quat_from_euler_zyx

Vec3 = tuple[float, float, float]

IP, IV, ITH, IBA, IBG, ITR = 0, 3, 6, 9, 12, 15
N = 16   # error-state size: 15 of the INS and the terrain's height under the laser (ITR)
Row = tuple[tuple[int, float], ...]   # a measurement row: (error-state index, coefficient) pairs


def _block(r0: int, c0: int, diagonal: bool = False) -> list[int]:
    if diagonal:
        return [(r0 + i) * N + c0 + i for i in range(3)]
    return [(r0 + i) * N + c0 + j for i in range(3) for j in range(3)]


def _skew_off(r0: int, c0: int) -> list[int]:
    """The off-diagonal (non-zero) entries of a 3 x 3 skew block, row-major."""
    return [(r0 + i) * N + c0 + j for i in range(3) for j in range(3) if i != j]


# flat indices into F (N x N, row-major) that _propagate_cov fills, in its order:
# dp/dv (T I), dp/dtheta (skew: its zero diagonal stays from the identity), dp/db_a,
# dv/dtheta (skew), dv/db_a, dv/db_g, dtheta/db_g
_F_IDX = np.array(_block(IP, IV, True) + _skew_off(IP, ITH) + _block(IP, IBA) + _skew_off(IV, ITH)
                  + _block(IV, IBA) + _block(IV, IBG) + _block(ITH, IBG) + [ITR * N + ITR])
_F_PACK = struct.Struct(f"{len(_F_IDX)}d").pack   # floats -> bytes -> one array: 2x cheaper than np.array
_Q_COUNT = 12   # the process noise on P's diagonal: dv, dtheta, db_a, db_g (diagonal entries 3 .. 14)
_ZERO_ACC = (0.0,) * 14

@dataclass(frozen=True, slots=True)
class EkfParams:
    g_mps2: float = 3.71
    accel_noise_mps2: float = 0.03        # per sample, a little above the sensor model's 0.02
    gyro_noise_radps: float = 2.0e-3
    accel_bias_rw: float = 2.0e-3         # m/s^2 / sqrt(s)
    gyro_bias_rw: float = 2.0e-4          # rad/s / sqrt(s)
    init_pos_sd_m: float = 0.05
    init_vel_sd_mps: float = 0.05
    init_tilt_sd_rad: float = 0.02
    init_yaw_sd_rad: float = 0.02
    init_accel_bias_sd: float = 0.05
    init_gyro_bias_sd: float = 0.005
    range_clearance_m: float = 0.13       # the laser's reading with the vehicle on its legs (sitl.rangefinder)
    range_noise_m: float = 0.03           # sensor noise plus unmodelled terrain
    vision_pos_noise_floor_m: float = 0.005
    vision_vel_noise_floor_mps: float = 0.02
    vision_yaw_noise_floor_rad: float = 0.005
    gate_sigma: float = 5.0               # innovation gate (EKF2's EKF2_EV_POS_GATE is 5)
    history_s: float = 0.25               # delayed measurements older than this are rejected
    cov_period_s: float = 0.02            # covariance propagated once this much IMU time accumulated, s
    # the output predictor (PX4's EKF2_TAU_POS / EKF2_TAU_VEL, ArduPilot EKF3's output observer):
    # the position and velocity handed to the controller take each update's correction over this
    # time constant instead of as a step; 0 hands over the filter's state itself
    output_tau_s: float = 0.25
    # the terrain under the laser as a state (design §10): heights relative to the take-off
    # point's ground, a Gauss-Markov process along the laser spot's track with this standard
    # deviation and correlation length (assumptions, set when the state was first written: the
    # sim's default ripples are 2 cm, 1.5 m); 0 = flat ground (MAVeN's assumption)
    terrain_sd_m: float = 0.02
    terrain_corr_m: float = 0.5


def euler_from_rot(r: tuple[tuple[float, float, float], ...]) -> Vec3:
    """(phi, theta, psi) of (A1) from R = Rz(psi) Ry(theta) Rx(phi)."""
    return (math.atan2(r[2][1], r[2][2]), -math.asin(max(-1.0, min(1.0, r[2][0]))),
            math.atan2(r[1][0], r[0][0]))


class Ekf:
    """The filter. Feed ``initialise`` once, then ``predict`` every IMU sample and the updates
    (``update`` / ``update_row`` for one scalar, ``fuse`` for a set fused together).

    ``R9`` is the attitude matrix flat, row-major (R[i][j] = R9[3 i + j]); ``R`` the nested view.
    ``P`` is always one C-contiguous N x N (16 x 16) array, updated in place (assigning it copies);
    ``p_version`` counts its changes (a reader may keep what it computed from it until it moves)."""

    def __init__(self, params: EkfParams) -> None:
        self.p = params
        self.initialised = False
        self.t_us = 0
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self.ba = [0.0, 0.0, 0.0]
        self.bg = [0.0, 0.0, 0.0]
        self.terrain_m = 0.0                 # the terrain's height under the laser, m (ENU up; home's is 0)
        self._spot: tuple[float, float] | None = None   # the laser's spot (x, y) at the last propagation
        self.P = np.zeros((N, N))
        self._F = np.eye(N)
        self._Fflat = self._F.reshape(N * N)   # a view: F's entries by flat index
        self._Ft = self._F.T
        self._FP = np.empty((N, N))        # F P, the propagation's intermediate
        self._q_noise: dict[tuple[float, float], np.ndarray] = {}   # Q's diagonal by (T, sum dt^2)
        self._H: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # by sparsity
        # accumulated since the covariance's last propagation: T, sum dt^2, dV (3), C (9, row-major)
        self._acc = _ZERO_ACC
        self.cov_propagations = 0
        self.R9 = _rot9(self.q)
        # the delayed-measurement memory: (t_us, x, y, z, vx, vy, vz, R10, R00) per sample
        self.history: deque[tuple[float, ...]] = deque()
        # the output predictor's lag behind the filter (x, y, z, vx, vy, vz): the corrections not
        # yet handed over; decays by exp(-dt / output_tau_s) every sample (output_pos_vel)
        self.out_lag = [0.0] * 6
        self._out_dt = -1.0
        self._out_k = 0.0
        self.last_gyro_flu: Vec3 = (0.0, 0.0, 0.0)
        self._keep_us = int(params.history_s * 1e6)
        self._g = params.g_mps2
        self._cov_period_s = params.cov_period_s - 1e-9   # a period of whole samples is reached
        self._gate2 = params.gate_sigma ** 2
        self._qa = params.accel_noise_mps2 ** 2
        self._qg = params.gyro_noise_radps ** 2
        self._qba = params.accel_bias_rw ** 2
        self._qbg = params.gyro_bias_rw ** 2
        self._terrain_var = params.terrain_sd_m ** 2
        self._inv_terrain_l = 1.0 / params.terrain_corr_m if params.terrain_sd_m > 0.0 else 0.0

    @property
    def P(self) -> np.ndarray:
        return self._P

    @P.setter
    def P(self, value: np.ndarray) -> None:
        self.p_version = getattr(self, "p_version", 0) + 1
        self._P = np.array(value, dtype=np.float64, order="C")
        # a view: Q's diagonal entries (dv .. db_g; the terrain's is added on its own)
        self._P_noise = self._P.reshape(N * N)[(N + 1) * (15 - _Q_COUNT):(N + 1) * 15:N + 1]

    def __getstate__(self) -> dict[str, object]:
        """Copies and pickles without the views and caches (rebuilt by __setstate__)."""
        state = dict(self.__dict__)
        for k in ("_Fflat", "_Ft", "_P_noise", "_H", "_q_noise"):
            del state[k]
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._Fflat = self._F.reshape(N * N)
        self._Ft = self._F.T
        self.P = self._P
        self._H, self._q_noise = {}, {}

    @property
    def R(self) -> tuple[tuple[float, float, float], ...]:
        r = self.R9
        return ((r[0], r[1], r[2]), (r[3], r[4], r[5]), (r[6], r[7], r[8]))

    # ---------------------------------------------------------------- init
    def initialise(self, t_us: int, pos: Vec3, vel: Vec3, euler: Vec3, f_flu: Vec3) -> None:
        """Start at this state (``f_flu``, the latest accelerometer sample, is not needed: each
        sample is integrated over its own period)."""
        pp = self.p
        self.t_us = t_us
        self.pos, self.vel = list(pos), list(vel)
        self.q = quat_from_euler_zyx(*euler)
        self.R9 = _rot9(self.q)
        self.ba, self.bg = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        d = ([pp.init_pos_sd_m ** 2] * 3 + [pp.init_vel_sd_mps ** 2] * 3
             + [pp.init_tilt_sd_rad ** 2] * 2 + [pp.init_yaw_sd_rad ** 2]
             + [pp.init_accel_bias_sd ** 2] * 3 + [pp.init_gyro_bias_sd ** 2] * 3
             + [0.0])   # the terrain under the take-off point is the height's datum: known, 0
        self.terrain_m = 0.0
        self._spot = None
        self.P = np.diag(d)
        self._acc = _ZERO_ACC
        self.history.clear()
        self._remember()
        self.out_lag = [0.0] * 6
        self.initialised = True

    @staticmethod
    def tilt_from_accel(f_flu: Vec3) -> tuple[float, float]:
        """(phi, theta) at rest from the specific force (it points along the body's up axis)."""
        fx, fy, fz = f_flu
        return (math.atan2(fy, fz), math.atan2(-fx, math.hypot(fy, fz)))

    # ---------------------------------------------------------- propagation
    def predict(self, t_us: int, f_flu: Vec3, w_flu: Vec3) -> None:
        """One IMU sample (FLU means over the period ending at ``t_us``: f m/s^2, w rad/s).

        Every control step: plain floats in locals, one tuple per quantity read and written
        (the rotation matrix and the list updates inlined; the same expressions as before, so the same
        floats)."""
        dt = (t_us - self.t_us) / 1e6
        self.t_us = t_us
        self.last_gyro_flu = w_flu
        if dt <= 0.0:
            return
        bgx, bgy, bgz = self.bg
        # each sample is the mean over the interval ending at its stamp (delta velocity / delta
        # angle, sitl.sensors.interval_imu_frd): attitude first, then the specific force rotated
        # with the mean of the interval's start and end attitudes
        rx, ry, rz = (w_flu[0] - bgx) * dt, (w_flu[1] - bgy) * dt, (w_flu[2] - bgz) * dt
        a = math.sqrt(rx * rx + ry * ry + rz * rz)
        if a < 1e-9:
            bw, bx, by, bz = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
        else:
            ha = 0.5 * a
            s = math.sin(ha) / a
            bw, bx, by, bz = math.cos(ha), rx * s, ry * s, rz * s
        aw, ax_, ay_, az_ = self.q
        qw = aw * bw - ax_ * bx - ay_ * by - az_ * bz
        qx = aw * bx + ax_ * bw + ay_ * bz - az_ * by
        qy = aw * by - ax_ * bz + ay_ * bw + az_ * bx
        qz = aw * bz + ax_ * by - ay_ * bx + az_ * bw
        n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        w, x, y, z = qw * n, qx * n, qy * n, qz * n
        self.q = (w, x, y, z)
        # R(q) at the interval's end (_rot9's expressions)
        xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
        s00, s01, s02 = 1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)
        s10, s11, s12 = 2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)
        s20, s21, s22 = 2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self.R9
        self.R9 = (s00, s01, s02, s10, s11, s12, s20, s21, s22)
        bax, bay, baz = self.ba
        fx, fy, fz = f_flu[0] - bax, f_flu[1] - bay, f_flu[2] - baz
        ax = 0.5 * ((r00 + s00) * fx + (r01 + s01) * fy + (r02 + s02) * fz)
        ay = 0.5 * ((r10 + s10) * fx + (r11 + s11) * fy + (r12 + s12) * fz)
        az = 0.5 * ((r20 + s20) * fx + (r21 + s21) * fy + (r22 + s22) * fz)
        px, py, pz = self.pos
        vx, vy, vz = self.vel
        dt2 = dt * dt
        h = 0.5 * dt2   # = 0.5 * dt * dt to the bit (a power of two)
        azg = az - self._g
        axt, ayt = ax * dt, ay * dt
        px += vx * dt + ax * h
        py += vy * dt + ay * h
        pz += vz * dt + azg * h
        vx += axt
        vy += ayt
        vz += azg * dt
        self.pos = [px, py, pz]
        self.vel = [vx, vy, vz]
        o = self.out_lag
        if o[0] or o[1] or o[2] or o[3] or o[4] or o[5]:
            if dt != self._out_dt:
                tau = self.p.output_tau_s
                self._out_dt, self._out_k = dt, (math.exp(-dt / tau) if tau > 0.0 else 0.0)
            k = self._out_k
            self.out_lag = [o[0] * k, o[1] * k, o[2] * k, o[3] * k, o[4] * k, o[5] * k]
        # the covariance's accumulators: T, sum dt^2, dV = sum a dt, C = sum R_start dt
        T, T2, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12, c13 = self._acc
        T += dt
        self._acc = (T, T2 + dt2, c2 + axt, c3 + ayt, c4 + az * dt,
                     c5 + r00 * dt, c6 + r01 * dt, c7 + r02 * dt, c8 + r10 * dt, c9 + r11 * dt,
                     c10 + r12 * dt, c11 + r20 * dt, c12 + r21 * dt, c13 + r22 * dt)
        if T >= self._cov_period_s:
            self._propagate_cov()
        # the delayed-measurement memory (see at)
        hist = self.history
        hist.append((t_us, px, py, pz, vx, vy, vz, s10, s00))
        oldest = t_us - self._keep_us
        while hist[0][0] < oldest:
            hist.popleft()

    def _propagate_cov(self) -> None:
        """P <- F P F^T + Q over the accumulated samples (module docstring), then restart them.

        F's 51 varying entries go in as one packed buffer (converting a tuple of floats costs
        ~65 ns a float, packing ~15), F P F^T into preallocated arrays, Q's diagonal from a cache
        (T and sum dt^2 take few values): the same floats as F @ P @ F.T + diag(Q)."""
        T, T2, dvx, dvy, dvz, c00, c01, c02, c10, c11, c12, c20, c21, c22 = self._acc
        self._acc = _ZERO_ACC
        # the terrain under the laser: a first-order Gauss-Markov process along the track of the
        # laser's spot (correlation length L, standard deviation sd: it decorrelates by the spot's
        # travel / L). The spot is range x the body's down axis from the vehicle, so it moves with
        # the tilt as well as with the vehicle (at 4 m and 60 deg it lies 6.9 m off the ground
        # track): along the ground track alone, the state lagged the terrain the laser saw and the
        # demo mission flew worse with it than without (docs/design.md §10)
        r9 = self.R9
        c = max(r9[8], 0.05)
        slant = max(self.pos[2] - self.terrain_m, 0.0) / c
        sx, sy = self.pos[0] - slant * r9[2], self.pos[1] - slant * r9[5]
        last = self._spot
        self._spot = (sx, sy)
        v = self.vel
        moved = math.hypot(sx - last[0], sy - last[1]) if last is not None else math.hypot(v[0], v[1]) * T
        kt = moved * self._inv_terrain_l
        phi_t = math.exp(-kt) if kt > 0.0 else 1.0
        self.terrain_m *= phi_t   # its mean reverts to the datum as its covariance says
        ht = 0.5 * T
        n00, n01, n02, n10, n11, n12, n20, n21, n22 = -c00, -c01, -c02, -c10, -c11, -c12, -c20, -c21, -c22
        mx, my, mz = -dvx, -dvy, -dvz   # (-a * b is (-a) * b: the same floats as writing it out)
        # S = [dV]x; the second-order terms: dp/dtheta = -S T/2, dp/db_a = -C T/2, dv/db_g = S C/2
        self._Fflat[_F_IDX] = np.frombuffer(_F_PACK(
            T, T, T,
            dvz * ht, my * ht, mz * ht, dvx * ht, dvy * ht, mx * ht,
            n00 * ht, n01 * ht, n02 * ht, n10 * ht, n11 * ht, n12 * ht, n20 * ht, n21 * ht, n22 * ht,
            dvz, my, mz, dvx, dvy, mx,
            n00, n01, n02, n10, n11, n12, n20, n21, n22,
            0.5 * (mz * c10 + dvy * c20), 0.5 * (mz * c11 + dvy * c21), 0.5 * (mz * c12 + dvy * c22),
            0.5 * (dvz * c00 + mx * c20), 0.5 * (dvz * c01 + mx * c21), 0.5 * (dvz * c02 + mx * c22),
            0.5 * (my * c00 + dvx * c10), 0.5 * (my * c01 + dvx * c11), 0.5 * (my * c02 + dvx * c12),
            n00, n01, n02, n10, n11, n12, n20, n21, n22, phi_t))
        P = self._P
        np.dot(self._F, P, out=self._FP)
        np.dot(self._FP, self._Ft, out=P)
        key = (T, T2)
        q = self._q_noise.get(key)
        if q is None:
            qa, qg, qba, qbg = self._qa * T2, self._qg * T2, self._qba * T, self._qbg * T
            q = np.array((qa, qa, qa, qg, qg, qg, qba, qba, qba, qbg, qbg, qbg))
            if len(self._q_noise) < 64:
                self._q_noise[key] = q
        self._P_noise += q
        if kt > 0.0 and self._terrain_var > 0.0:
            P[ITR, ITR] += self._terrain_var * (1.0 - phi_t * phi_t)
        self.cov_propagations += 1
        self.p_version += 1

    def flush(self) -> None:
        """Propagate the covariance to the nominal state's time (done before every update)."""
        if self._acc[0] > 0.0:
            self._propagate_cov()

    def _remember(self) -> None:
        p, v, r = self.pos, self.vel, self.R9
        self.history.append((self.t_us, p[0], p[1], p[2], v[0], v[1], v[2], r[3], r[0]))

    def at(self, stamp_us: int) -> tuple[float, ...] | None:
        """The remembered (x, y, z, vx, vy, vz, psi) at ``stamp_us`` (nearest sample), None outside."""
        hist = self.history
        if not hist or stamp_us > self.t_us or stamp_us < hist[0][0]:
            return None
        i = min(len(hist) - 1, int((stamp_us - hist[0][0]) * len(hist) / max(1, self.t_us - hist[0][0] + 1)))
        while i > 0 and hist[i][0] > stamp_us:
            i -= 1
        while i + 1 < len(hist) and hist[i + 1][0] <= stamp_us:
            i += 1
        s = hist[i]
        return s[1:7] + (math.atan2(s[7], s[8]),)

    # --------------------------------------------------------------- updates
    def fuse(self, rows: list[tuple[Row, float, float]]) -> list[float]:
        """Sequential scalar updates of one measurement set, then one injection of their error.

        Each row is (h: the measurement row as (error-state index, coefficient) pairs; innovation
        y = z - h(x) against the nominal state before this set, m, m/s or rad; noise variance r).
        Returns the test ratios in order (> 1: that scalar was rejected, the others still fused).

        The m scalar updates are done on the set's m x m projection (module docstring): with
        U = P H^T and M = H P H^T, every intermediate covariance is P - U A U^T and every
        intermediate error dx = U d, so the sequential recursion runs on A (m x m) and d (m) in
        plain floats: c = e_j - A M e_j (so P_j-1 h_j = U c), s = M_j . c + r,
        y' = y - M_j . d, then A += c c^T / s, d += c y' / s; the N x N covariance is touched
        once at the end, P <- P - U A U^T. Exactly the sequential recursion, in few numpy calls
        (H kept per sparsity pattern, its coefficients written in place; one row on one state,
        the laser's height, in closed form: _fuse_one)."""
        self.flush()
        m = len(rows)
        if m == 1 and len(rows[0][0]) == 1:
            ((i, a),), y, r = rows[0]
            return [self._fuse_one(i, a, y, r)]
        flat, coef = [], []
        for j, (h, _y, _r) in enumerate(rows):
            for i, a in h:
                flat.append(j * N + i)
                coef.append(a)
        key = tuple(flat)
        cached = self._H.get(key)
        if cached is None:
            H = np.zeros((m, N))
            cached = (H, H.reshape(m * N), H.T)
            if len(self._H) < 16:
                self._H[key] = cached
        H, Hf, Ht = cached
        for k, a in zip(flat, coef, strict=True):
            Hf[k] = a
        P = self._P
        U = np.dot(P, Ht)
        M = np.dot(H, U).tolist()
        gate2 = self._gate2
        straight = _straight_recursion(m)
        out = straight(M, rows, gate2) if straight is not None else None
        ratios, Ad = out if out is not None else _recursion(M, rows, gate2)
        if Ad:                     # [A | d] in one array: one product gives U A and U d
            W = np.dot(U, np.frombuffer(_pack(m * (m + 1))(*Ad)).reshape(m, m + 1))
            P -= np.dot(W[:, :m], U.T)
            self.p_version += 1
            self._inject(W[:, m].tolist())
        return ratios

    def _fuse_one(self, i: int, a: float, y: float, r: float) -> float:
        """``fuse`` of one row on one state (h = a e_i) in closed form: U = a P e_i, s = a U_i + r,
        P <- P - (U / s) U^T, dx = U y / s (the same floats as the general path); the test ratio."""
        P = self._P
        U = P[:, i] * a
        s = a * float(U[i]) + r
        ratio = y * y / (self._gate2 * s) if s > 0.0 else math.inf
        if ratio <= 1.0:
            inv = 1.0 / s
            P -= np.multiply.outer(U * inv, U)
            self.p_version += 1
            self._inject((U * (y * inv)).tolist())
        return ratio

    def update(self, index: int, innovation: float, var: float) -> float:
        """Scalar update of error-state component ``index``; returns the test ratio (> 1: rejected)."""
        self.flush()
        return self._fuse_one(index, 1.0, innovation, var)

    def update_row(self, h: Row, innovation: float, var: float) -> float:
        """Scalar update with a measurement row ``h`` ((index, coefficient) pairs); the test ratio."""
        if len(h) == 1:   # the laser's height: fuse's closed form, without building a set
            self.flush()
            ((i, a),) = h
            return self._fuse_one(i, a, innovation, var)
        return self.fuse([(h, innovation, var)])[0]

    def yaw_row(self) -> Row:
        """d psi / d dtheta (world-frame error): psi_dot = [0, sin phi / cos theta, cos phi / cos theta] R^T w."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self.R9
        phi = math.atan2(r21, r22)            # euler_from_rot's roll and pitch
        theta = -math.asin(max(-1.0, min(1.0, r20)))
        ct = max(math.cos(theta), 1e-3)
        a1, a2 = math.sin(phi) / ct, math.cos(phi) / ct
        return ((ITH, a1 * r01 + a2 * r02), (ITH + 1, a1 * r11 + a2 * r12), (ITH + 2, a1 * r21 + a2 * r22))

    def output_pos_vel(self) -> tuple[Vec3, Vec3]:
        """The controller's position and velocity: the filter's, less the corrections not yet
        handed over (``out_lag``, EkfParams.output_tau_s)."""
        p, v, o = self.pos, self.vel, self.out_lag
        return ((p[0] - o[0], p[1] - o[1], p[2] - o[2]), (v[0] - o[3], v[1] - o[4], v[2] - o[5]))

    def range_row(self) -> tuple[Row, float]:
        """Laser range to the terrain, range = (p_z - t) / R22 + the sensor's clearance, m (the
        sensor sits that far above the reference point along the body axis), and its row: p_z and
        t only (1 / R22, -1 / R22; over flat ground, terrain_sd_m 0, p_z alone).

        The tilt dependence is taken from the estimate and not fused into the attitude (PX4's
        EKF2 likewise fuses the range as a height, range x R22, with its tilt estimate): with
        the tilt terms in the row, every reading corrected the attitude and, through their
        correlation, which grows while there is no visual fix, the horizontal velocity and
        position; over 2 cm ripples a dead-reckoned hover at 3 m went unstable after ~7 s (a
        58 deg tilt; design §10, tests/integration/test_nav_faults.py)."""
        c = max(self.R9[8], 0.05)
        return tuple((i, a / c) for i, a in self.height_row()), self.height_m / c + self.p.range_clearance_m

    def height_row(self) -> Row:
        """The row of the height above the terrain (p_z - t; p_z alone over flat ground)."""
        return ((IP + 2, 1.0), (ITR, -1.0)) if self._terrain_var > 0.0 else ((IP + 2, 1.0),)

    @property
    def height_m(self) -> float:
        """Height above the terrain under the laser, m (p_z over flat ground: the terrain stays 0,
        its variance and every correction to it being 0)."""
        return self.pos[2] - self.terrain_m

    def _inject(self, d: list[float]) -> None:
        """Add the error state ``d`` (N, module docstring) to the nominal state: q <- exp(dtheta) (x) q
        (the quaternion exponential, product and rotation matrix inlined)."""
        d0, d1, d2, d3, d4, d5, rx, ry, rz, d9, d10, d11, d12, d13, d14, d15 = d
        self.terrain_m += d15
        p, v, ba, bg = self.pos, self.vel, self.ba, self.bg
        if self.p.output_tau_s > 0.0:   # the output predictor hands this correction over smoothly
            o = self.out_lag
            self.out_lag = [o[0] + d0, o[1] + d1, o[2] + d2, o[3] + d3, o[4] + d4, o[5] + d5]
        self.pos = [p[0] + d0, p[1] + d1, p[2] + d2]
        self.vel = [v[0] + d3, v[1] + d4, v[2] + d5]
        self.ba = [ba[0] + d9, ba[1] + d10, ba[2] + d11]
        self.bg = [bg[0] + d12, bg[1] + d13, bg[2] + d14]
        a = math.sqrt(rx * rx + ry * ry + rz * rz)
        if a < 1e-9:
            aw, ax, ay, az = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
        else:
            s = math.sin(0.5 * a) / a
            aw, ax, ay, az = math.cos(0.5 * a), rx * s, ry * s, rz * s
        bw, bx, by, bz = self.q
        qw = aw * bw - ax * bx - ay * by - az * bz
        qx = aw * bx + ax * bw + ay * bz - az * by
        qy = aw * by - ax * bz + ay * bw + az * bx
        qz = aw * bz + ax * by - ay * bx + az * bw
        n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self.q = q = (qw * n, qx * n, qy * n, qz * n)
        self.R9 = _rot9(q)

    # ---------------------------------------------------------------- output
    def euler(self) -> Vec3:
        return euler_from_rot(self.R)

    def body_rates_flu(self) -> Vec3:
        w, bg = self.last_gyro_flu, self.bg
        return (w[0] - bg[0], w[1] - bg[1], w[2] - bg[2])

    def sd(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self._P), 0.0))


def _rot9(q: tuple[float, ...]) -> tuple[float, ...]:
    """R(q) (FLU -> ENU) flat, row-major: R[i][j] = _rot9(q)[3 i + j]."""
    w, x, y, z = q
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy))


_PACKS: dict[int, Callable[..., bytes]] = {}


def _pack(n: int) -> Callable[..., bytes]:
    """struct's packer of n doubles (a list of floats into one array cheaply: np.frombuffer)."""
    f = _PACKS.get(n)
    if f is None:
        f = _PACKS[n] = struct.Struct(f"{n}d").pack
    return f


def _recursion(M: list[list[float]], rows: list[tuple[Row, float, float]],
               gate2: float) -> tuple[list[float], list[float]]:
    """The sequential recursion of ``Ekf.fuse`` on M = H P H^T, any rows rejected: the test ratios
    and [A | d] row-major (empty when every row was rejected)."""
    m = len(rows)
    A = [[0.0] * m for _ in range(m)]
    d = [0.0] * m
    c = [0.0] * m
    ratios = []
    done: list[int] = []       # accepted rows so far (A, d and c are zero elsewhere)
    for j in range(m):
        _h, y, r = rows[j]
        Mj = M[j]
        s = Mj[j] + r
        for a in done:         # c = e_j - A M_j, s = M_j . c + r, y' = y - M_j . d
            Aa = A[a]
            acc = 0.0
            for b in done:
                acc += Aa[b] * Mj[b]
            c[a] = -acc
            s -= Mj[a] * acc
            y -= Mj[a] * d[a]
        ratio = y * y / (gate2 * s) if s > 0.0 else math.inf
        ratios.append(ratio)
        if not ratio <= 1.0:   # rejected (also a NaN ratio)
            continue
        c[j] = 1.0
        done.append(j)
        inv = 1.0 / s
        g = y * inv
        for a in done:         # A += c c^T / s, d += c y' / s
            ca = c[a]
            cs = ca * inv
            Aa = A[a]
            for b in done:
                Aa[b] += cs * c[b]
            d[a] += ca * g
    Ad: list[float] = []
    if done:
        for a in range(m):
            Ad += A[a]
            Ad.append(d[a])
    return ratios, Ad


def _straight_source(m: int) -> str:
    """Python source of ``_recursion`` for m rows while every row is accepted, unrolled: the same
    float operations in the same order (A[a][b] is the local A<a>_<b>, each sum starts at 0.0 as
    the loop's), none of the loop's indexing; it returns None at the first rejected row."""
    out = [f"def straight{m}(M, rows, gate2):",
           f"    {''.join(f'M{j}, ' for j in range(m))}= M",
           f"    {''.join(f'(_h{j}, y{j}, r{j}), ' for j in range(m))}= rows"]
    for j in range(m):
        out += [f"    s = M{j}[{j}] + r{j}", f"    y = y{j}"]
        for a in range(j):
            out += [f"    acc = 0.0{''.join(f' + A{a}_{b} * M{j}[{b}]' for b in range(j))}",
                    f"    c{a} = -acc", f"    s -= M{j}[{a}] * acc", f"    y -= M{j}[{a}] * d{a}"]
        out += [f"    q{j} = y * y / (gate2 * s) if s > 0.0 else math.inf",
                f"    if not q{j} <= 1.0:", "        return None",
                f"    c{j} = 1.0", "    inv = 1.0 / s", "    g = y * inv"]
        for a in range(j + 1):
            out.append(f"    cs = c{a} * inv")
            out += [f"    A{a}_{b} = {'0.0' if j in (a, b) else f'A{a}_{b}'} + cs * c{b}" for b in range(j + 1)]
            out.append(f"    d{a} = {'0.0' if a == j else f'd{a}'} + c{a} * g")
    ad = ", ".join(", ".join([f"A{a}_{b}" for b in range(m)] + [f"d{a}"]) for a in range(m))
    out.append(f"    return [{', '.join(f'q{j}' for j in range(m))}], [{ad}]")
    return "\n".join(out) + "\n"


_STRAIGHT: dict[int, Callable[..., tuple[list[float], list[float]] | None]] = {}
_STRAIGHT_MAX_ROWS = 8   # the unrolled source grows as m^3


def _straight_recursion(m: int) -> Callable[..., tuple[list[float], list[float]] | None] | None:
    """The unrolled recursion for m rows (compiled once), None for sets larger than it is made for.

    A Python loop costs its iteration and indexing, ~3x the arithmetic here: a VIO frame's five
    rows take ~11 us through ``_recursion`` and ~5 us unrolled (tests/unit/test_ekf.py checks the
    two equal, bit for bit)."""
    f = _STRAIGHT.get(m)
    if f is None and 0 < m <= _STRAIGHT_MAX_ROWS:
        namespace: dict[str, object] = {"math": math}
        exec(compile(_straight_source(m), f"<ekf straight recursion, {m} rows>", "exec"), namespace)
        f = _STRAIGHT[m] = namespace[f"straight{m}"]   # type: ignore[assignment]
    return f
