"""Error-state EKF for the Mars coaxial UAV: IMU propagation, laser height, visual odometry. Pure.

Frames (design §1): world ENU, body FLU, the attitude R = Rz(psi) Ry(theta) Rx(phi) of (A1).
Nominal state: position p, velocity v (ENU), attitude quaternion q (FLU -> ENU), accelerometer
bias b_a and gyro bias b_g (FLU). Error state (15): dp, dv, dtheta (world-frame small angle,
R_true = exp([dtheta]x) R), db_a, db_g. The design is the classic indirect (error-state)
Kalman filter of an INS, as MAVeN and PX4's EKF2 are:

    propagation (every IMU sample, dt; f, w the interval means):  q <- q (x) exp((w - b_g) dt),
        a = (R_start + R_end) / 2 (f - b_a) - g e_z,  p += v dt + a dt^2 / 2,  v += a dt;
        P <- F P F^T + Q with F = I + A dt,
        A[dp, dv] = I,  A[dv, dtheta] = -[R (f - b_a)]x,  A[dv, db_a] = -R,  A[dtheta, db_g] = -R;
    updates (scalar, sequential): y = z - h(x),  S = H P H^T + r,  test ratio = y^2 / (gate^2 S)
        (rejected when > 1), K = P H^T / S, inject dx = K y, P <- P - K H P.

Measurements: laser range over flat ground (range = p_z / R22, R22 = cos(phi) cos(theta), with its
tilt terms in H), visual
position x, y (H = e_px, e_py) and velocity x, y (H = e_vx, e_vy) against the state at the
frame's capture time (kept for ``history_s``: the correction found there is applied now, the
usual delayed-measurement approximation), visual heading (H from the ZYX kinematics, exact at
any tilt below 90 deg). Each IMU sample is the mean over the period ending at its stamp (what an
integrating IMU reports) and is integrated over that period.
The covariance is fixed-size 15 x 15 numpy (propagated through the non-zero block of A dt only);
the nominal state is plain floats.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from marscoax_base.frames import quat_from_euler_zyx

Vec3 = tuple[float, float, float]

IP, IV, ITH, IBA, IBG = 0, 3, 6, 9, 12

# flat indices into the 9 x 12 block Gs = (F - I)[0:9, 3:15] that predict() fills, in its order:
# dp/dv (dt I), dv/dtheta (-[a]x dt), dv/db_a (-R dt), dtheta/db_g (-R dt)
_G_IDX = np.array([r * 12 + c for r, c in
                   [(i, i) for i in range(3)] + [(3 + i, 3 + j) for i in range(3) for j in range(3)]
                   + [(3 + i, 6 + j) for i in range(3) for j in range(3)]
                   + [(6 + i, 9 + j) for i in range(3) for j in range(3)]])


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
    range_noise_m: float = 0.03           # sensor noise plus unmodelled terrain
    vision_pos_noise_floor_m: float = 0.005
    vision_vel_noise_floor_mps: float = 0.02
    vision_yaw_noise_floor_rad: float = 0.005
    gate_sigma: float = 5.0               # innovation gate (EKF2's EKF2_EV_POS_GATE is 5)
    history_s: float = 0.25               # delayed measurements older than this are rejected


def quat_mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_exp(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """Unit quaternion of the rotation vector (rx, ry, rz) rad."""
    a = math.sqrt(rx * rx + ry * ry + rz * rz)
    if a < 1e-9:
        return (1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz)
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), rx * s, ry * s, rz * s)


def rot(q: tuple[float, ...]) -> tuple[tuple[float, float, float], ...]:
    w, x, y, z = q
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def euler_from_rot(r: tuple[tuple[float, float, float], ...]) -> Vec3:
    """(phi, theta, psi) of (A1) from R = Rz(psi) Ry(theta) Rx(phi)."""
    return (math.atan2(r[2][1], r[2][2]), -math.asin(max(-1.0, min(1.0, r[2][0]))),
            math.atan2(r[1][0], r[0][0]))


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Ekf:
    """The filter. Feed ``initialise`` once, then ``predict`` every IMU sample and the updates."""

    def __init__(self, params: EkfParams) -> None:
        self.p = params
        self.initialised = False
        self.t_us = 0
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self.ba = [0.0, 0.0, 0.0]
        self.bg = [0.0, 0.0, 0.0]
        self.P = np.zeros((15, 15))
        self._Gs = np.zeros((9, 12))       # rows 0:9, columns 3:15 of F - I (see predict)
        self._Q = np.zeros((15, 15))
        self._qdt = -1.0
        self.R = rot(self.q)
        self.history: deque[tuple[int, tuple[float, ...]]] = deque()
        self.last_gyro_flu: Vec3 = (0.0, 0.0, 0.0)
        self._last_f: Vec3 = (0.0, 0.0, 0.0)

    # ---------------------------------------------------------------- init
    def initialise(self, t_us: int, pos: Vec3, vel: Vec3, euler: Vec3, f_flu: Vec3) -> None:
        """Start at this state; ``f_flu`` = the latest accelerometer sample (the first trapezoid end)."""
        pp = self.p
        self._last_f = f_flu
        self.t_us = t_us
        self.pos, self.vel = list(pos), list(vel)
        self.q = quat_from_euler_zyx(*euler)
        self.R = rot(self.q)
        self.ba, self.bg = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        d = ([pp.init_pos_sd_m ** 2] * 3 + [pp.init_vel_sd_mps ** 2] * 3
             + [pp.init_tilt_sd_rad ** 2] * 2 + [pp.init_yaw_sd_rad ** 2]
             + [pp.init_accel_bias_sd ** 2] * 3 + [pp.init_gyro_bias_sd ** 2] * 3)
        self.P = np.diag(d)
        self.history.clear()
        self._remember()
        self.initialised = True

    @staticmethod
    def tilt_from_accel(f_flu: Vec3) -> tuple[float, float]:
        """(phi, theta) at rest from the specific force (it points along the body's up axis)."""
        fx, fy, fz = f_flu
        return (math.atan2(fy, fz), math.atan2(-fx, math.hypot(fy, fz)))

    # ---------------------------------------------------------- propagation
    def predict(self, t_us: int, f_flu: Vec3, w_flu: Vec3) -> None:
        dt = (t_us - self.t_us) / 1e6
        self.t_us = t_us
        self.last_gyro_flu = w_flu
        self._last_f = f_flu
        if dt <= 0.0:
            return
        ba, bg, R = self.ba, self.bg, self.R
        # each sample is the mean over the interval ending at its stamp (delta velocity / delta
        # angle, sitl.sensors.interval_imu_frd): attitude first, then the specific force rotated
        # with the mean of the interval's start and end attitudes
        q = quat_mul(self.q, quat_exp((w_flu[0] - bg[0]) * dt, (w_flu[1] - bg[1]) * dt, (w_flu[2] - bg[2]) * dt))
        n = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        self.q = (q[0] * n, q[1] * n, q[2] * n, q[3] * n)
        Rn = rot(self.q)
        fx, fy, fz = f_flu[0] - ba[0], f_flu[1] - ba[1], f_flu[2] - ba[2]
        r0, r1, r2 = R
        s0, s1, s2 = Rn
        ax = 0.5 * ((r0[0] + s0[0]) * fx + (r0[1] + s0[1]) * fy + (r0[2] + s0[2]) * fz)
        ay = 0.5 * ((r1[0] + s1[0]) * fx + (r1[1] + s1[1]) * fy + (r1[2] + s1[2]) * fz)
        az = 0.5 * ((r2[0] + s2[0]) * fx + (r2[1] + s2[1]) * fy + (r2[2] + s2[2]) * fz)
        p, v = self.pos, self.vel
        h = 0.5 * dt * dt
        p[0] += v[0] * dt + ax * h
        p[1] += v[1] * dt + ay * h
        p[2] += v[2] * dt + (az - self.p.g_mps2) * h
        v[0] += ax * dt
        v[1] += ay * dt
        v[2] += (az - self.p.g_mps2) * dt
        # covariance, P <- F P F^T + Q with F = I + G: G is non-zero only in rows 0:9, columns 3:15
        # (the A dt of the docstring), so F P F^T = X + (X G^T) with X = P + G P, both products
        # with the 9 x 12 block Gs (two small matrix products instead of two 15 x 15 ones)
        mr = (-r0[0] * dt, -r0[1] * dt, -r0[2] * dt, -r1[0] * dt, -r1[1] * dt, -r1[2] * dt,
              -r2[0] * dt, -r2[1] * dt, -r2[2] * dt)
        Gs = self._Gs
        Gs.flat[_G_IDX] = (dt, dt, dt, 0.0, az * dt, -ay * dt, -az * dt, 0.0, ax * dt, ay * dt, -ax * dt, 0.0) + mr + mr
        if dt != self._qdt:
            self._qdt = dt
            pp = self.p
            qd = np.zeros(15)
            qd[3:6] = (pp.accel_noise_mps2 * dt) ** 2
            qd[6:9] = (pp.gyro_noise_radps * dt) ** 2
            qd[9:12] = pp.accel_bias_rw ** 2 * dt
            qd[12:15] = pp.gyro_bias_rw ** 2 * dt
            self._Q = np.diag(qd)
        P = self.P
        X = P.copy()
        X[:9] += Gs @ P[3:]
        X[:, :9] += X[:, 3:] @ Gs.T
        X += self._Q
        self.P = X
        self.R = Rn
        self._remember()

    def _remember(self) -> None:
        hist = self.history
        p, v = self.pos, self.vel
        hist.append((self.t_us, (p[0], p[1], p[2], v[0], v[1], v[2], math.atan2(self.R[1][0], self.R[0][0]))))
        oldest = self.t_us - int(self.p.history_s * 1e6)
        while hist and hist[0][0] < oldest:
            hist.popleft()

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
        return hist[i][1]

    # --------------------------------------------------------------- updates
    def update(self, index: int, innovation: float, var: float) -> float:
        """Scalar update of error-state component ``index``; returns the test ratio (> 1: rejected)."""
        P = self.P
        s = P[index, index] + var
        ratio = innovation * innovation / (self.p.gate_sigma ** 2 * s)
        if ratio > 1.0 or not math.isfinite(ratio):
            return ratio
        k = P[:, index] / s
        dx = k * innovation
        self.P = P - np.outer(k, P[index, :])
        self._inject(dx)
        return ratio

    def update_row(self, h: np.ndarray, innovation: float, var: float) -> float:
        """Scalar update with a general measurement row ``h`` (15,); returns the test ratio."""
        ph = self.P @ h
        s = float(h @ ph) + var
        ratio = innovation * innovation / (self.p.gate_sigma ** 2 * s)
        if ratio > 1.0 or not math.isfinite(ratio):
            return ratio
        k = ph / s
        self.P = self.P - np.outer(k, ph)
        self._inject(k * innovation)
        return ratio

    def yaw_row(self) -> np.ndarray:
        """d psi / d dtheta (world-frame error): psi_dot = [0, sin phi / cos theta, cos phi / cos theta] R^T w."""
        phi, theta, _ = self.euler()
        ct = max(math.cos(theta), 1e-3)
        a1, a2 = math.sin(phi) / ct, math.cos(phi) / ct
        R = self.R
        h = np.zeros(15)
        h[ITH:ITH + 3] = (a1 * R[0][1] + a2 * R[0][2], a1 * R[1][1] + a2 * R[1][2], a1 * R[2][1] + a2 * R[2][2])
        return h

    def range_row(self) -> tuple[np.ndarray, float]:
        """Laser range over flat ground, range = p_z / R22, and its row (p_z and the tilt)."""
        R = self.R
        c = max(R[2][2], 0.05)
        pz = self.pos[2]
        b = (R[0][2], R[1][2])   # body z axis in the world; d R22 / d dtheta = (b_y, -b_x, 0)
        h = np.zeros(15)
        h[IP + 2] = 1.0 / c
        k = -pz / (c * c)
        h[ITH], h[ITH + 1] = k * b[1], -k * b[0]
        return h, pz / c

    def _inject(self, dx: np.ndarray) -> None:
        d = dx.tolist()
        p, v, ba, bg = self.pos, self.vel, self.ba, self.bg
        for i in range(3):
            p[i] += d[i]
            v[i] += d[3 + i]
            ba[i] += d[9 + i]
            bg[i] += d[12 + i]
        q = quat_mul(quat_exp(d[6], d[7], d[8]), self.q)
        n = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        self.q = (q[0] * n, q[1] * n, q[2] * n, q[3] * n)
        self.R = rot(self.q)

    # ---------------------------------------------------------------- output
    def euler(self) -> Vec3:
        return euler_from_rot(self.R)

    def body_rates_flu(self) -> Vec3:
        w, bg = self.last_gyro_flu, self.bg
        return (w[0] - bg[0], w[1] - bg[1], w[2] - bg[2])

    def sd(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.P), 0.0))
