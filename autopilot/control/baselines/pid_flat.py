"""High-order PID baseline on the flat chain (design §3.6 "Baselines"; the paper's Fig. H3).

The supplement compares against "a high-order PID controller" without defining it or
giving gains. Our definition, chosen so that the *only* difference from the proposed
controller is the feedback law (same flat outputs, same inversion, no observer):

* x, y (4th-order flat chain, §2.5): a PID^(3) (PID with derivative terms up to the
  3rd, i.e. full state feedback on the chain plus integral action; the "PI^l D^m" family
  of high-order PID / PIDA controllers, e.g. Jung & Dorf 1996 "Analytic PIDA controller
  design technique", Åström & Hägglund "PID Controllers", ch. 3, higher-order generalisation)

      v = x_r^(4) + K_d3 e''' + K_d2 e'' + K_d1 e' + K_p e + K_i int e,   e = x_r - x,

  with e' from the measured velocity and e'', e''' from *filtered derivatives* (the
  textbook D-term, Åström & Hägglund §3.3): x'' and x''' are first-order filtered
  backward differences of v_x and of the filtered x'' (``derivative_omega_radps``,
  default 10x the loop bandwidth). ``derivative_source='model'`` uses instead the
  disturbance-free model x'' ~ T a_x, x''' ~ T' a_x + T a_x'; then w enters through
  K_d2, K_d3 (H.3 IAE about 5x larger, docs/reproducing.md), so
  it is offered only for comparison. No observer either way; the integral rejects what
  is constant. Then, as in §2.5, tau_1 = (v - 2 T' a_x' - T'' a_x) / T, inverted to
  u2, u3 by §2.3.
* z: PID on z'' = tau_z + w_z: tau_z = z_r'' + K_dz e_z' + K_pz e_z + K_iz int e_z.
  tau_z goes through the 2nd-order filter of §2.4 option (c) (omega_f = 40 rad/s,
  zeta = 0.8), so T' and T'' are filter states and the x/y chains stay exact.
* psi: PID on psi'' = u4 + k_psi psi': u4 = psi_r'' + K_dpsi e' + K_ppsi e + K_ipsi int e
  - k_psi psi' (the model damping cancelled, as (F1) does).

Gain rule (documented, not tuned): pole placement at the bandwidth of the backstepping
closed loop it is compared with. The linear part of §2.5 with Table H2 (c = 0.5, 1, 2;
k5 = 5) gives s^4 + K_4 s^3 + K_3 s^2 + K_2 s + K_1 (= s^4 + 8.5 s^3 + 24 s^2 + 32.5 s
+ 19); its roots' geometric-mean magnitude is K_1^(1/4) = 2.09 rad/s. The PID's 5
closed-loop poles (4 chain + integrator) all sit at -omega with that omega:
(s + omega)^5 = s^5 + K_d3 s^4 + K_d2 s^3 + K_d1 s^2 + K_p s + K_i. Likewise z: E4's
linear loop s^2 + (c_z1 + k_z) s + (c_z1 k_z + 1) gives omega_z = sqrt(11) = 3.32 rad/s,
PID poles (s + omega_z)^3; yaw from F1: omega_psi = sqrt(c1 c2 + 1) = 1.22 rad/s.
The fractional terms k_s [s]^gamma are left out of the rule (they vanish in the
linearisation's bandwidth the same way the FESO's do in H1).

Limits as in the proposed controller (u1 in [0.1, 20] m/s^2, |u2|, |u3| <= 200 rad/s^2,
75 deg tilt guard); tau_z is limited *before* its filter so that T, T', T'' stay
consistent. Known limitation (measured): a simultaneous 1 m horizontal and 1 m vertical
*step* drives T to its floor after the z overshoot and diverges (the proposed controller
survives that one; both diverge for a 3 m + 3 m step). The paper's references have no
z steps.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from autopilot.control.backstepping import position_gains
from autopilot.control.flatness import a_xy_rate, invert_accel, thrust_to_u1
from autopilot.records import Reference, VehicleState
from marscoax_base.airframe import AirframeParams
from marscoax_base.frames import wrap_pi


def matched_bandwidths(c1: float = 0.5, c2: float = 1.0, c3: float = 2.0, k5: float = 5.0,
                       c_z1: float = 2.0, k_z: float = 5.0, c_psi1: float = 0.5,
                       c_psi2: float = 1.0) -> tuple[float, float, float]:
    """(omega_xy, omega_z, omega_psi) in rad/s: geometric-mean pole magnitudes of the
    linear backstepping loops of §2.5, (E4) and (F1) (defaults: Tables H2-H4)."""
    k_vec, _ = position_gains(c1, c2, c3, k5)
    return (k_vec[0] ** 0.25, math.sqrt(c_z1 * k_z + 1.0), math.sqrt(c_psi1 * c_psi2 + 1.0))


def binomial(order: int, omega_radps: float) -> tuple[float, ...]:
    """Coefficients of (s + omega)^order below the leading 1, highest power first."""
    return tuple(math.comb(order, i) * omega_radps ** i for i in range(1, order + 1))


_DEFAULT_OMEGAS = matched_bandwidths()


@dataclass(frozen=True, slots=True)
class PidConfig:
    """Baseline gains by bandwidth (rad/s) and the shared plumbing parameters."""

    omega_xy_radps: float = _DEFAULT_OMEGAS[0]
    omega_z_radps: float = _DEFAULT_OMEGAS[1]
    omega_psi_radps: float = _DEFAULT_OMEGAS[2]
    airframe: AirframeParams = field(default_factory=AirframeParams)
    tau_filter_omega_radps: float = 40.0
    tau_filter_zeta: float = 0.8
    integral_limit_m_s: float = 5.0  # anti-windup clamp on each integral of error
    derivative_source: str = "filtered"  # 'filtered' | 'model' (module docstring)
    derivative_omega_radps: float = 10.0 * _DEFAULT_OMEGAS[0]
    min_thrust_fraction: float = 0.1  # T >= this * g_m keeps the inversion defined
    # the proposed controller's actuator limits (ControllerConfig defaults), for a fair race
    u1_min_mps2: float = 0.1
    u1_max_mps2: float = 20.0
    u2u3_max_radps2: float = 200.0
    u4_max_radps2: float = 20.0
    max_tilt_deg: float = 75.0

    def xy_gains(self) -> tuple[float, float, float, float, float]:
        """(K_d3, K_d2, K_d1, K_p, K_i) of (s + omega_xy)^5."""
        k = binomial(5, self.omega_xy_radps)
        return (k[0], k[1], k[2], k[3], k[4])

    def z_gains(self) -> tuple[float, float, float]:
        """(K_dz, K_pz, K_iz) of (s + omega_z)^3."""
        k = binomial(3, self.omega_z_radps)
        return (k[0], k[1], k[2])

    def psi_gains(self) -> tuple[float, float, float]:
        k = binomial(3, self.omega_psi_radps)
        return (k[0], k[1], k[2])


@dataclass(slots=True)
class PidRecord:
    """Internals of the last step (same role as the FlatnessController's record)."""

    t_s: float = 0.0
    err_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    int_err_enu_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    v_xy_mps4: tuple[float, float] = (0.0, 0.0)
    tau_z_cmd_mps2: float = 0.0
    tau_z_mps2: float = 0.0
    thrust_mps2: float = 0.0
    u: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def _clamp(v: float, lim: float) -> float:
    return max(-lim, min(lim, v))


class PidFlatController:
    """Drop-in alternative to FlatnessController: reset(state), update(state, ref, dt_s)."""

    def __init__(self, config: PidConfig | None = None) -> None:
        self.config = config or PidConfig()
        self.record = PidRecord()
        self._ix = self._iy = self._iz = self._ipsi = 0.0
        self._tau = 0.0
        self._tau_d = 0.0
        self._v_prev = (0.0, 0.0)
        self._acc_f = [0.0, 0.0]
        self._jerk_f = [0.0, 0.0]
        if config is not None and config.derivative_source not in ("filtered", "model"):
            raise ValueError("derivative_source must be 'filtered' or 'model'")

    def reset(self, state: VehicleState | None) -> None:
        """Zero the integrals and derivative filters (at rest); tau_z filter at hover."""
        self._ix = self._iy = self._iz = self._ipsi = 0.0
        self._tau = 0.0
        self._tau_d = 0.0
        self._v_prev = (0.0, 0.0) if state is None else (state.vel_enu_mps[0], state.vel_enu_mps[1])
        self._acc_f = [0.0, 0.0]
        self._jerk_f = [0.0, 0.0]
        self.record = PidRecord()

    def _filtered_derivatives(self, vx: float, vy: float, dt_s: float
                              ) -> tuple[tuple[float, float], tuple[float, float]]:
        """First-order filtered backward differences: (x'', y''), (x''', y''')."""
        k = min(1.0, self.config.derivative_omega_radps * dt_s)
        for i, v in enumerate((vx, vy)):
            raw_acc = (v - self._v_prev[i]) / dt_s
            new_acc = self._acc_f[i] + k * (raw_acc - self._acc_f[i])
            raw_jerk = (new_acc - self._acc_f[i]) / dt_s
            self._jerk_f[i] += k * (raw_jerk - self._jerk_f[i])
            self._acc_f[i] = new_acc
        self._v_prev = (vx, vy)
        return (self._acc_f[0], self._acc_f[1]), (self._jerk_f[0], self._jerk_f[1])

    def update(self, state: VehicleState, ref: Reference, dt_s: float
               ) -> tuple[float, float, float, float]:
        cfg = self.config
        g = cfg.airframe.g_mps2
        _, _, _, k_phi, k_theta, k_psi = cfg.airframe.effective_damping()
        x, y, z = state.pos_enu_m
        vx, vy, vz = state.vel_enu_mps
        phi, theta, psi = state.euler_rad
        phi_d, theta_d, psi_d = state.euler_rate_radps

        # z: PID -> commanded tau_z -> 2nd-order filter (design §3.3 (c)).
        kdz, kpz, kiz = cfg.z_gains()
        ez = ref.z_m[0] - z
        self._iz = _clamp(self._iz + ez * dt_s, cfg.integral_limit_m_s)
        tau_cmd = ref.z_m[2] + kdz * (ref.z_m[1] - vz) + kpz * ez + kiz * self._iz
        # Limit the command *before* the filter, so the applied T and the T', T'' used by
        # the x/y chains stay consistent (a clip after the filter would break the chain).
        ct = math.cos(phi) * math.cos(theta)
        t_lo = max(cfg.min_thrust_fraction * g, cfg.u1_min_mps2 * ct)
        t_hi = max(t_lo, cfg.u1_max_mps2 * ct)
        tau_cmd = min(max(tau_cmd, t_lo - g), t_hi - g)
        wf = cfg.tau_filter_omega_radps
        tau_dd = wf * wf * (tau_cmd - self._tau) - 2.0 * cfg.tau_filter_zeta * wf * self._tau_d
        thrust = min(max(self._tau + g, t_lo), t_hi)
        thrust_d = self._tau_d
        thrust_dd = tau_dd

        # yaw: PID, model damping cancelled (as F1).
        kdp, kpp, kip = cfg.psi_gains()
        epsi = wrap_pi(ref.psi_rad[0] - psi)
        self._ipsi = _clamp(self._ipsi + epsi * dt_s, cfg.integral_limit_m_s)
        psi_dd = ref.psi_rad[2] + kdp * (ref.psi_rad[1] - psi_d) + kpp * epsi + kip * self._ipsi
        u4 = _clamp(psi_dd - k_psi * psi_d, cfg.u4_max_radps2)
        psi_dd = u4 + k_psi * psi_d

        # x, y: PID^(3) on the flat chain, derivatives from the model without w.
        ax, ay, axd, ayd = a_xy_rate(phi, theta, psi, phi_d, theta_d, psi_d)
        kd3, kd2, kd1, kp, ki = cfg.xy_gains()

        acc, jerk = self._filtered_derivatives(vx, vy, dt_s)
        use_model = cfg.derivative_source == "model"

        def chain_v(r: tuple[float, ...], p1: float, p2: float, a: float, ad: float,
                    integ: float, axis: int) -> float:
            if use_model:
                p3 = thrust * a
                p4 = thrust_d * a + thrust * ad
            else:
                p3 = acc[axis]
                p4 = jerk[axis]
            return (r[4] + kd3 * (r[3] - p4) + kd2 * (r[2] - p3) + kd1 * (r[1] - p2)
                    + kp * (r[0] - p1) + ki * integ)

        ex = ref.x_m[0] - x
        ey = ref.y_m[0] - y
        self._ix = _clamp(self._ix + ex * dt_s, cfg.integral_limit_m_s)
        self._iy = _clamp(self._iy + ey * dt_s, cfg.integral_limit_m_s)
        v_x = chain_v(ref.x_m, x, vx, ax, axd, self._ix, 0)
        v_y = chain_v(ref.y_m, y, vy, ay, ayd, self._iy, 1)
        # x^(4) = T a'' + 2 T' a' + T'' a + w'': a''_des = (v - 2 T' a' - T'' a) / T
        ax_dd = (v_x - 2.0 * thrust_d * axd - thrust_dd * ax) / thrust
        ay_dd = (v_y - 2.0 * thrust_d * ayd - thrust_dd * ay) / thrust
        phi_dd, theta_dd = invert_accel(ax_dd, ay_dd, phi, theta, psi, phi_d, theta_d, psi_d,
                                        psi_dd)
        # The proposed controller's tilt guard (same limit, same pull-back law): past
        # max_tilt, a critically damped return replaces a command that tilts further.
        tm = math.radians(cfg.max_tilt_deg)
        if abs(theta) > tm and theta * theta_dd > 0.0:
            theta_dd = -100.0 * (theta - math.copysign(tm, theta)) - 20.0 * theta_d
        if abs(phi) > tm and phi * phi_dd > 0.0:
            phi_dd = -100.0 * (phi - math.copysign(tm, phi)) - 20.0 * phi_d
        u1 = min(max(thrust_to_u1(thrust, phi, theta), cfg.u1_min_mps2), cfg.u1_max_mps2)
        u2 = _clamp(phi_dd - k_phi * phi_d, cfg.u2u3_max_radps2)
        u3 = _clamp(theta_dd - k_theta * theta_d, cfg.u2u3_max_radps2)

        # advance the tau_z filter (semi-implicit Euler: stable for wf * dt << 1)
        self._tau_d += tau_dd * dt_s
        self._tau += self._tau_d * dt_s

        self.record = PidRecord(state.t_s, (ex, ey, ez), (self._ix, self._iy, self._iz),
                                (v_x, v_y), tau_cmd, thrust - g, thrust, (u1, u2, u3, u4))
        return (u1, u2, u3, u4)
