"""Setpoint shaping: raw offboard / go-to setpoints (steps) -> a smooth flat-output reference.

The flatness chain (design §3.4) feeds x_r..x_r⁽⁴⁾ straight into its virtual input, so a setpoint
that jumps must never reach it as a step: its derivatives would be impulses. :class:`SetpointShaper`
is a chain of saturated, critically damped filters (docs/guided.md §2):

Horizontal (the vector (x, y), norms saturated so the direction is kept), a 4th-order chain with
state (p, v, a, j) driven by the snap s::

    v_c = sat_V( v_ff + e/|e| · min(k_p |e|, sqrt(2 A_b |e|)) ),   e = p_sp − p        (G1)
    a_c = sat_A( a_ff + k_v (v_c − v) )                                                  (G2)
    j_c = sat_J( k_a (a_c − a) )                                                         (G3)
    s   = sat_S( k_j (j_c − j) )                                                         (G4)

With every saturation inactive the chain is p/p_sp = ω⁴/(s + ω)⁴ (k_j = 4ω, k_a = 3ω/2,
k_v = 2ω/3, k_p = ω/4: four poles at −ω), whose step response is monotone: no overshoot. The
square-root term of G1 is the braking law that lets a far setpoint be approached at speed and
still stopped with deceleration A_b < A. Vertical (z) and yaw (ψ) are 2nd-order chains, all
the flatness chain needs of them (design §3.5):

    v_c = sat_Vz( v_ff + sign(e) min(k_pz |e|, sqrt(2 A_bz |e|)) ),  a = sat_Az( a_ff + k_vz (v_c − v) )   (G5)

with k_vz = 2ω_z, k_pz = ω_z/2 (a double pole at −ω_z); ψ likewise with the error wrapped to
[−π, π) and ψ itself kept continuous (unwrapped, as the navigator's heading is).

The state is integrated exactly over each step with the snap (or acceleration) held, so p, v, a
and j are continuous and only the highest derivative is piecewise constant, bounded by its
saturation. Limits come from the MIS_* parameters (navigator speeds and accelerations) and the
envelope's tilt limit: |a| ≤ min(accel, TILT_SHARE · g tan MAX_TILT_DEG) (docs/guided.md §2).

A velocity-only setpoint skips G1's feedback (v_c = sat(v_ff)); an acceleration-only setpoint
skips G1 and G2's feedback. A yaw-rate setpoint replaces ψ's G5 feedback likewise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.records import Reference, Vec3
from marscoax_base.frames import wrap_pi

G_MARS_MPS2 = 3.71
TILT_SHARE = 0.5       # share of g tan(MAX_TILT_DEG) the shaped acceleration may take (docs/guided.md §2)
BRAKE_SHARE = 0.7      # A_b = BRAKE_SHARE · A: the braking law keeps a reserve for the chain's lag
OMEGA_H_RADPS = 2.0    # horizontal bandwidth ω: four poles at −ω (docs/guided.md §2 for its latency)
OMEGA_Z_RADPS = 2.0
OMEGA_YAW_RADPS = 2.0


@dataclass(frozen=True, slots=True)
class ShaperLimits:
    """Saturations of the chains (m, s, rad) and their bandwidths (rad/s). Build it with
    :meth:`of`, which derives the jerk and snap saturations from the bandwidth (G3, G4)."""

    speed_h_mps: float = 1.0           # position setpoints (G1 feedback): MIS_SPEED
    max_speed_h_mps: float = 5.0       # with feed-forward / velocity setpoints: MIS_MAX_SPEED
    accel_h_mps2: float = 1.0
    jerk_h_mps3: float = 3.0           # k_a A (G3): see `of`
    snap_h_mps4: float = 24.0          # k_j J (G4)
    speed_z_mps: float = 1.0
    accel_z_mps2: float = 0.5
    yaw_rate_radps: float = 0.5
    yaw_accel_radps2: float = 0.5
    omega_h_radps: float = OMEGA_H_RADPS
    omega_z_radps: float = OMEGA_Z_RADPS
    omega_yaw_radps: float = OMEGA_YAW_RADPS

    @staticmethod
    def of(speed_h_mps: float, max_speed_h_mps: float, accel_h_mps2: float, speed_z_mps: float,
           accel_z_mps2: float, yaw_rate_radps: float, yaw_accel_radps2: float, max_tilt_deg: float,
           omega_h_radps: float = OMEGA_H_RADPS) -> ShaperLimits:
        """Limits from the navigator's (MIS_*) values and the envelope's tilt limit: the
        horizontal acceleration is at most TILT_SHARE of what MAX_TILT_DEG allows at hover
        (|a| = g tan(tilt) for a level thrust T = g, docs/envelope.md §1). Jerk and snap are
        not chosen but follow from the bandwidth, J = k_a A and S = k_j J (docs/guided.md §2):
        smaller saturations of the inner stages than their loops ask for make a chain of
        integrators this long limit-cycle (a 1 m step overshot by 0.78 m with the mission's
        2 m/s^3 and 4 m/s^4)."""
        speed = min(speed_h_mps, max_speed_h_mps)
        accel = min(accel_h_mps2, TILT_SHARE * G_MARS_MPS2 * math.tan(math.radians(max_tilt_deg)))
        jerk = 1.5 * omega_h_radps * accel
        snap = 4.0 * omega_h_radps * jerk
        return ShaperLimits(speed, max_speed_h_mps, accel, jerk, snap, speed_z_mps, accel_z_mps2,
                            yaw_rate_radps, yaw_accel_radps2, omega_h_radps)


@dataclass(frozen=True, slots=True)
class Setpoint:
    """One target in ENU (design §1); None = that part is not given (type_mask ignores it).

    ``yaw_rad`` is the ENU yaw ψ (0 = east, counter-clockwise), ``yaw_rate_radps`` its rate."""

    pos_enu_m: Vec3 | None = None
    vel_enu_mps: Vec3 | None = None
    acc_enu_mps2: Vec3 | None = None
    yaw_rad: float | None = None
    yaw_rate_radps: float | None = None


def _sat2(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > limit > 0.0:
        k = limit / n
        return x * k, y * k
    return x, y


def _sat1(x: float, limit: float) -> float:
    return max(-limit, min(limit, x))


def _fade_outward(a: tuple[float, float], v: tuple[float, float], v_max: float) -> tuple[float, float]:
    """An acceleration feed-forward without its speeding-up part once |v| nears ``v_max``
    (faded out linearly over the last 10 %), so feed-forward cannot pass the speed limit."""
    speed = math.hypot(v[0], v[1])
    if speed < 0.9 * v_max or speed <= 0.0:
        return a
    ux, uy = v[0] / speed, v[1] / speed
    along = a[0] * ux + a[1] * uy
    if along <= 0.0:
        return a
    cut = along * min(1.0, (speed - 0.9 * v_max) / (0.1 * v_max))
    return (a[0] - cut * ux, a[1] - cut * uy)


def _approach(e: float, k_p: float, a_b: float) -> float:
    """Speed toward a target |e| away: min(k_p |e|, sqrt(2 A_b |e|)) (G1's braking law)."""
    return min(k_p * e, math.sqrt(2.0 * a_b * e))


class SetpointShaper:
    """See the module docstring. ``reset`` from the reference state being flown (so entering
    offboard is continuous), ``set_target`` with each new setpoint, ``step(dt)`` every control
    step, ``reference(t)`` for the controller."""

    __slots__ = ("limits", "target", "_x", "_y", "_z", "_psi", "_snap", "_az", "_psi_acc")

    def __init__(self, limits: ShaperLimits, x5: tuple[float, ...] = (0.0,) * 5,
                 y5: tuple[float, ...] = (0.0,) * 5, z3: tuple[float, ...] = (0.0,) * 3,
                 psi3: tuple[float, ...] = (0.0,) * 3) -> None:
        self.limits = limits
        self.target = Setpoint()
        self.reset(x5, y5, z3, psi3)

    def reset(self, x5: tuple[float, ...], y5: tuple[float, ...], z3: tuple[float, ...],
              psi3: tuple[float, ...]) -> None:
        """Start from a reference state (value and derivatives), holding its position and yaw."""
        self._x = [float(v) for v in x5[:4]]
        self._y = [float(v) for v in y5[:4]]
        self._z = [float(z3[0]), float(z3[1])]
        self._psi = [float(psi3[0]), float(psi3[1])]
        self._snap = (float(x5[4]), float(y5[4]))
        self._az = float(z3[2])
        self._psi_acc = float(psi3[2])
        self.target = Setpoint(pos_enu_m=(self._x[0], self._y[0], self._z[0]), yaw_rad=self._psi[0])

    def set_target(self, sp: Setpoint) -> None:
        self.target = sp

    def set_limits(self, limits: ShaperLimits) -> None:
        self.limits = limits

    # -------------------------------------------------------------- one step
    def step(self, dt_s: float) -> None:
        """Advance every chain by ``dt_s`` (the controls G1..G5 held over the step)."""
        if not dt_s > 0.0:
            return
        lim, sp = self.limits, self.target
        self._step_h(dt_s, lim, sp)
        self._step_z(dt_s, lim, sp)
        self._step_yaw(dt_s, lim, sp)

    def _step_h(self, dt: float, lim: ShaperLimits, sp: Setpoint) -> None:
        w = lim.omega_h_radps
        k_j, k_a, k_v, k_p = 4.0 * w, 1.5 * w, 2.0 * w / 3.0, 0.25 * w
        x, y = self._x, self._y
        vff = (sp.vel_enu_mps[0], sp.vel_enu_mps[1]) if sp.vel_enu_mps is not None else (0.0, 0.0)
        aff = (sp.acc_enu_mps2[0], sp.acc_enu_mps2[1]) if sp.acc_enu_mps2 is not None else (0.0, 0.0)
        a_lim = lim.accel_h_mps2
        if sp.pos_enu_m is not None:
            ex, ey = sp.pos_enu_m[0] - x[0], sp.pos_enu_m[1] - y[0]
            d = math.hypot(ex, ey)
            vx, vy = vff
            if d > 1e-12:
                u = _approach(d, k_p, BRAKE_SHARE * a_lim) / d
                fx, fy = _sat2(ex * u, ey * u, lim.speed_h_mps)
                vx, vy = vx + fx, vy + fy
            vcx, vcy = _sat2(vx, vy, lim.max_speed_h_mps)
        elif sp.vel_enu_mps is not None:
            vcx, vcy = _sat2(vff[0], vff[1], lim.max_speed_h_mps)
        else:
            vcx, vcy = x[1], y[1]  # acceleration only: no velocity feedback
        aff = _fade_outward(aff, (x[1], y[1]), lim.max_speed_h_mps)
        acx, acy = _sat2(aff[0] + k_v * (vcx - x[1]), aff[1] + k_v * (vcy - y[1]), a_lim)
        jcx, jcy = _sat2(k_a * (acx - x[2]), k_a * (acy - y[2]), lim.jerk_h_mps3)
        # k_j dt <= 1 keeps j between its value and j_c (no overshoot of the jerk limit)
        gain = min(k_j, 1.0 / dt)
        sx, sy = _sat2(gain * (jcx - x[3]), gain * (jcy - y[3]), lim.snap_h_mps4)
        for c, s in ((x, sx), (y, sy)):
            p, v, a, j = c
            c[0] = p + dt * (v + dt * (a / 2.0 + dt * (j / 6.0 + dt * s / 24.0)))
            c[1] = v + dt * (a + dt * (j / 2.0 + dt * s / 6.0))
            c[2] = a + dt * (j + dt * s / 2.0)
            c[3] = j + dt * s
        self._snap = (sx, sy)

    def _step_z(self, dt: float, lim: ShaperLimits, sp: Setpoint) -> None:
        w = lim.omega_z_radps
        k_v, k_p = 2.0 * w, 0.5 * w
        z = self._z
        vff = sp.vel_enu_mps[2] if sp.vel_enu_mps is not None else 0.0
        aff = sp.acc_enu_mps2[2] if sp.acc_enu_mps2 is not None else 0.0
        if sp.pos_enu_m is not None:
            e = sp.pos_enu_m[2] - z[0]
            vc = vff + math.copysign(_approach(abs(e), k_p, BRAKE_SHARE * lim.accel_z_mps2), e)
        elif sp.vel_enu_mps is not None:
            vc = vff
        else:
            vc = z[1]
        vmax = lim.speed_z_mps
        vc = _sat1(vc, vmax)
        a = _sat1(aff + min(k_v, 1.0 / dt) * (vc - z[1]), lim.accel_z_mps2)
        a = max((-vmax - z[1]) / dt, min((vmax - z[1]) / dt, a))  # feed-forward never passes the speed limit
        z[0] += dt * (z[1] + 0.5 * dt * a)
        z[1] += dt * a
        self._az = a

    def _step_yaw(self, dt: float, lim: ShaperLimits, sp: Setpoint) -> None:
        w = lim.omega_yaw_radps
        k_v, k_p = 2.0 * w, 0.5 * w
        psi = self._psi
        if sp.yaw_rate_radps is not None:
            rc = sp.yaw_rate_radps
        elif sp.yaw_rad is not None:
            e = wrap_pi(sp.yaw_rad - psi[0])
            rc = math.copysign(_approach(abs(e), k_p, BRAKE_SHARE * lim.yaw_accel_radps2), e)
        else:
            rc = 0.0
        rc = _sat1(rc, lim.yaw_rate_radps)
        a = _sat1(min(k_v, 1.0 / dt) * (rc - psi[1]), lim.yaw_accel_radps2)
        psi[0] += dt * (psi[1] + 0.5 * dt * a)
        psi[1] += dt * a
        self._psi_acc = a

    # -------------------------------------------------------------- output
    def reference(self, t_s: float) -> Reference:
        x, y = self._x, self._y
        return Reference(t_s, (x[0], x[1], x[2], x[3], self._snap[0]), (y[0], y[1], y[2], y[3], self._snap[1]),
                         (self._z[0], self._z[1], self._az), (self._psi[0], self._psi[1], self._psi_acc))

    def sample(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """(x5, y5, z5) in the navigator's segment layout (z's 3rd and 4th derivatives 0)."""
        x, y = self._x, self._y
        return ((x[0], x[1], x[2], x[3], self._snap[0]), (y[0], y[1], y[2], y[3], self._snap[1]),
                (self._z[0], self._z[1], self._az, 0.0, 0.0))

    def yaw_state(self) -> tuple[float, float, float]:
        return (self._psi[0], self._psi[1], self._psi_acc)

    @property
    def pos_enu_m(self) -> Vec3:
        return (self._x[0], self._y[0], self._z[0])
