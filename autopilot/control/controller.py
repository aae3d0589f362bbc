"""The paper's flight controller: FESO + backstepping on the flat chain + inversion.

Composes (design §3): altitude FESO (E2) and law (E4) -> tau_z -> T; per horizontal
axis a 5-state FESO (§2.6) and the position law (§2.5) -> v -> desired a'' ->
inversion (§2.3) -> u2, u3; u1 = T / (c theta c phi); yaw law (F1) -> u4.

Discrete timing (one ``update`` per control step): the command is computed from the
current measurement and the observers' current estimates, then every observer is
advanced one explicit-Euler step with this measurement and the input *as realised*
after saturation (anti-windup: the observer never sees a command the plant did not get).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from autopilot.control import envelope as env
from autopilot.control import feso as fe
from autopilot.control.backstepping import altitude_tau_gains, position_gains, position_v, yaw_u4_gains
from autopilot.control.envelope import (
    AF_CLIPPED,
    AF_CLIPPED_HIGH,
    CF_CLIPPED,
    CF_DEMAND,
    altitude_filter_advance,
    altitude_filter_align,
    altitude_filter_output,
    command_filter_advance,
    command_filter_align,
    command_filter_output,
    thrust_priority,
    tilt_barrier,
)
from autopilot.control.feso import eso3_step, eso5_step
from autopilot.control.flatness import a_xy_accel, a_xy_rate, attitude_from_flat, invert_accel
from autopilot.param_registry import INT32, REAL32, Binding, ParamSpec, field_value
from autopilot.records import Reference, VehicleState
from marscoax_base.airframe import AirframeParams
from marscoax_base.controller_record import ControllerRecord

TAU_DERIVS = ("lumped", "numeric", "extension")
_LUMPED, _EXTENSION = 0, 2  # TAU_DERIVS indices, as control_step takes them
#: The controller's own floor under u1_min_mps2 (design §3.9): the thrust T divides the
#: horizontal law (a'' = v / T) and the attitude inversion, so U1_MIN = 0 (an allowed
#: parameter) is *clamped* here to this positive floor rather than refused.
U1_FLOOR_MPS2 = 0.01
CHAIN_SOURCES = ("feso", "truth")
ENVELOPES = ("off", "on")
_HALF_PI = 0.5 * math.pi


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """All gains (Tables H2-H4), options and limits. Defaults = preset 'paper'.

    tau_derivs (§2.4): 'lumped' leaves 2 tau_z' a' + tau_z'' a to the FESO; 'numeric'
    cancels them with derivatives of a 2nd-order tracking filter of the commanded
    tau_z (applied tau_z unfiltered); 'extension' applies the filter output itself so
    its derivatives are exact. chain_source (§2.5): p2..p4 (and z') from the FESO, or
    from the measured state and the model (p3 = T a + k v, p4 = tau_z' a + T a' + k p3;
    the gust then reaches the chain only through p5).

    Default 'lumped' + 'feso' is measured, not assumed (H.3, 1000/250, preset paper):
    IAE lumped 21.0 / numeric 31.7 / extension 27.5 m s; at 1000/1000 21.1 / 23.8 / 19.4.
    E4's tau_z carries [s]^gamma terms, so its derivatives are rough: cancelling them
    injects that roughness into tau_1, while the FESO absorbs the smooth part; the
    extension only pays off when the control rate is high enough for its 40 rad/s
    filter (held over 4 ms at 250 Hz). chain 'truth' gives 141 m s: the model chain has
    no gust term, and the backstepping law (no integral action) then keeps an offset.

    envelope (design §3.9, docs/envelope.md): 'off' = the paper's unconstrained chain with the
    reactive tilt guard at max_tilt_deg; 'on' = the flat chain is shaped so the realised tilt
    stays within max_tilt_deg and u1 within u1_max_mps2 (altitude priority, env_xy_margin =
    the fraction of U1_MAX always left for horizontal control, env_thrust_min_g = the thrust
    floor T >= 0.3 g that keeps the chain's 1/T bounded), autopilot.control.envelope.

    The controller's model (g, the damping k_x..k_psi of A1) is ``airframe`` (Table H1, the
    one statement of the airframe the plant also uses); ``model_drag_sign`` is the sign the
    *model* gives those dampings (design §2.1: A1 prints +), independent of the plant's
    ``airframe.drag_sign``, so a run can fly a plant and a model that disagree.
    """

    observer_kind: str = "feso"
    pos_l_lin: tuple[float, ...] = fe.TABLE_H2_L_LIN
    pos_l_frac: tuple[float, ...] = fe.TABLE_H2_L_FRAC
    pos_alpha: float = fe.TABLE_H2_ALPHA
    alt_l_lin: tuple[float, ...] = fe.TABLE_H3_L_LIN
    alt_l_frac: tuple[float, ...] = fe.TABLE_H3_L_FRAC
    alt_alpha: float = fe.TABLE_H3_ALPHA
    neso_delta_m: float = 0.01
    observer_substeps: int = 1
    c1: float = 0.5
    c2: float = 1.0
    c3: float = 2.0
    k5: float = 5.0
    k_s: float = 5.0
    gamma: float = 0.6
    c_z1: float = 2.0
    k_z_gain: float = 5.0
    k_sz: float = 2.0
    gamma_z: float = 0.5
    c_psi1: float = 0.5
    c_psi2: float = 1.0
    k_s_psi: float = 0.1
    gamma_psi: float = 0.1
    tau_derivs: str = "lumped"
    tau_filter_omega_radps: float = 40.0
    tau_filter_zeta: float = 0.8
    chain_source: str = "feso"
    max_tilt_deg: float = 75.0
    envelope: str = "off"
    env_xy_margin: float = 0.3
    env_thrust_min_g: float = 0.3
    u1_min_mps2: float = 0.1
    u1_max_mps2: float = 20.0
    u2u3_max_radps2: float = 200.0
    u4_max_radps2: float = 20.0
    airframe: AirframeParams = AirframeParams()
    model_drag_sign: float = 1.0

    def __post_init__(self) -> None:
        if self.observer_kind not in fe.KINDS:
            raise ValueError(f"observer_kind must be one of {fe.KINDS}")
        if self.tau_derivs not in TAU_DERIVS:
            raise ValueError(f"tau_derivs must be one of {TAU_DERIVS}")
        if self.chain_source not in CHAIN_SOURCES:
            raise ValueError(f"chain_source must be one of {CHAIN_SOURCES}")
        if self.envelope not in ENVELOPES:
            raise ValueError(f"envelope must be one of {ENVELOPES}")
        if len(self.pos_l_lin) != 5 or len(self.alt_l_lin) != 3:
            raise ValueError("position observer has 5 states, altitude observer 3")

    @staticmethod
    def preset(name: str) -> ControllerConfig:
        """Named configurations.

        'paper': Tables H2-H4 exactly (l_41 = 2500 as printed), the open choices of design §3 at
        their defaults (tau_derivs 'lumped', chain 'feso', measured best at 250 Hz).
        'paper_h1': the same with l_41 = 3125 (H1 rule, all position-observer poles at -5).
        'mission' (what missions fly): 'tuned' with the envelope on at MISSION_MAX_TILT_DEG.
        'tuned': observer gains only, controller gains unchanged: H1 rule with
        omega_1 = omega_2 = 10 rad/s (all linear poles at -10) and fractional gains
        proportional to the linear ones, l_i2 = 0.01 l_i1. Why: with one exponent alpha = 0.5
        on every line the FESO is not homogeneous, and near zero error its fractional terms
        dominate; with Table H2's l_i2 their limiting polynomial 1.5 s^4 + ... + 5.5 is not
        Hurwitz (roots +0.32 +- 1.32j) and the observer limit-cycles (|p5_hat - p5| swings by
        0.21 at 2.5 rad/s whatever dt). With l_i2 proportional to l_i1 the loop polynomial
        stays Hurwitz for every equivalent gain of the fractional term (docs/convergence.md,
        ``feso_analysis.unstable_gain_band`` = None), so the error settles. The faster linear
        part cuts the gust-estimation lag; 0.01 keeps the finite-time term a small correction
        (0.03 / 0.06 fly slightly worse, measured, not tuned toward any paper number).
        """
        if name == "paper":
            return ControllerConfig()
        if name == "paper_h1":
            return ControllerConfig(pos_l_lin=fe.h1_position_gains(5.0))
        if name == "tuned":
            return ControllerConfig(
                pos_l_lin=fe.h1_position_gains(TUNED_OMEGA_RADPS),
                pos_l_frac=tuple(TUNED_FRAC_RATIO * v for v in fe.h1_position_gains(TUNED_OMEGA_RADPS)),
                alt_l_lin=fe.h1_altitude_gains(TUNED_OMEGA_RADPS),
                alt_l_frac=tuple(TUNED_FRAC_RATIO * v for v in fe.h1_altitude_gains(TUNED_OMEGA_RADPS)))
        if name == "mission":
            return replace(ControllerConfig.preset("tuned"), envelope="on", max_tilt_deg=MISSION_MAX_TILT_DEG)
        raise ValueError(f"unknown preset {name!r} ({', '.join(PRESETS)})")


TUNED_OMEGA_RADPS = 10.0
TUNED_FRAC_RATIO = 0.01  # l_i2 / l_i1 of the 'tuned' preset
# Missions' tilt limit (docs/envelope.md §4): one axis of 2 m/s^2 needs atan(2 / 3.71) = 28 deg,
# but the paper's gust (the sim's default) reaches |w_xy| = 2.8 m/s^2 while its vertical part
# cuts hover thrust to 1.71 m/s^2: holding station needs atan(2.83 / 1.71) = 59 deg. At 35 deg
# the demo mission is blown 15-20 m off and never lands; 65 deg flies it at 1.05x the
# unconstrained IAE (measured, benchmarks/envelope.py). Calmer skies: set MAX_TILT_DEG lower.
MISSION_MAX_TILT_DEG = 65.0
ENV_Z_MARGIN_G = 0.1  # vertical acceleration (in g) the altitude filter leaves to E4
PRESETS = ("paper", "paper_h1", "tuned", "mission")

# ---------------------------------------------------------------- parameters (docs/parameters.md)
# Declared beside the config they drive; defaults are the 'paper' preset's (the app overrides
# them with the preset it starts with). A change takes effect at the next control step
# (FlatnessController.set_config keeps observer and filter states).
_PAPER = ControllerConfig()
_NEXT_STEP = "next control step"


def _c(name: str, path: str, lo: float, hi: float, unit: str, desc: str) -> ParamSpec:
    return ParamSpec(name, float(field_value(_PAPER, path)), lo, hi, unit, desc, REAL32, path, effect=_NEXT_STEP)


def _enum(name: str, path: str, choices: tuple[str, ...], desc: str) -> ParamSpec:
    return ParamSpec(name, float(choices.index(field_value(_PAPER, path))), 0, len(choices) - 1, "enum", desc,
                     INT32, path, choices, effect=_NEXT_STEP)


def _feso(prefix: str, axis: str, ref: str, gains: list[tuple[str, str, str, str]]) -> tuple[ParamSpec, ...]:
    """One observer's linear gains, then its fractional gains: ``gains`` = (linear name, symbol,
    fractional name, symbol) per state, fields ``{prefix}_l_lin[i]`` / ``{prefix}_l_frac[i]``."""
    lin = [_c(n, f"{prefix}_l_lin[{i}]", 0.0, 1e6, "-", f"{axis} FESO linear gain {g} ({ref})")
           for i, (n, g, _, _) in enumerate(gains)]
    frac = [_c(n, f"{prefix}_l_frac[{i}]", 0.0, 1e4, "-", f"{axis} FESO fractional gain {g} ({ref})")
            for i, (_, _, n, g) in enumerate(gains)]
    return (*lin, *frac)


def _preset_values(index: int) -> dict[str, float]:
    return BINDING.values(ControllerConfig.preset(PRESETS[index]), PARAMS)


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("CTRL_PRESET", 0, 0, len(PRESETS) - 1, "enum",
              "Controller preset; setting it loads all controller-mapped parameters from that preset "
              "(" + ", ".join(f"{i} {p}" for i, p in enumerate(PRESETS)) + ")", INT32, None, PRESETS,
              effect=_NEXT_STEP, loads=_preset_values),
    _enum("OBS_KIND", "observer_kind", fe.KINDS, "Observer kind: 0 feso (paper), 1 leso, 2 neso (design §3.6)"),
    ParamSpec("OBS_SUBSTEPS", 1, 1, 20, "-", "Euler substeps per control step of the observers",
              INT32, "observer_substeps", effect=_NEXT_STEP),
    _c("OBS_NESO_DELTA", "neso_delta_m", 1e-6, 10.0, "m", "Linear zone half-width of the neso baseline"),
    *_feso("pos", "Position", "2.6, H2", [(f"POS_L{i + 1}1", f"l_{i + 1}1", f"POS_L{i + 1}2", f"l_{i + 1}2")
                                            for i in range(5)]),
    _c("POS_ALPHA", "pos_alpha", 0.01, 0.99, "-", "Position FESO exponent alpha (H2)"),
    *(_c(name, path, 0.0, 100.0, unit, desc) for name, path, unit, desc in (
        ("POS_C1", "c1", "1/s", "Position backstepping gain c_1 (2.5, H2)"),
        ("POS_C2", "c2", "1/s", "Position backstepping gain c_2 (2.5, H2)"),
        ("POS_C3", "c3", "1/s", "Position backstepping gain c_3 (2.5, H2)"),
        ("POS_K5", "k5", "1/s", "Position sliding-surface gain k_5 (2.5, H2)"),
        ("POS_KS", "k_s", "-", "Position switching gain k_s (2.5, H2)"),
    )),
    _c("POS_GAMMA", "gamma", 0.01, 0.99, "-", "Position switching exponent gamma (2.5, H2)"),
    *_feso("alt", "Altitude", "E2, H3", [(f"ALT_LZ{2 * i + 1}", f"l_z{2 * i + 1}", f"ALT_LZ{2 * i + 2}",
                                           f"l_z{2 * i + 2}") for i in range(3)]),
    _c("ALT_ALPHA", "alt_alpha", 0.01, 0.99, "-", "Altitude FESO exponent alpha_z (E2, H3)"),
    *(_c(name, path, 0.0, 100.0, unit, desc) for name, path, unit, desc in (
        ("ALT_C1", "c_z1", "1/s", "Altitude backstepping gain c_z1 (E4, H3)"),
        ("ALT_KZ", "k_z_gain", "1/s", "Altitude gain k_z of E4 (a controller gain, not drag; H3)"),
        ("ALT_KSZ", "k_sz", "-", "Altitude switching gain k_sz (E4, H3)"),
    )),
    _c("ALT_GAMMA", "gamma_z", 0.01, 0.99, "-", "Altitude switching exponent gamma_z (E4, H3)"),
    *(_c(name, path, 0.0, 100.0, unit, desc) for name, path, unit, desc in (
        ("YAW_C1", "c_psi1", "1/s", "Yaw backstepping gain c_psi1 (F1, H4)"),
        ("YAW_C2", "c_psi2", "1/s", "Yaw backstepping gain c_psi2 (F1, H4)"),
        ("YAW_KS", "k_s_psi", "-", "Yaw switching gain k_s_psi (F1, H4)"),
    )),
    _c("YAW_GAMMA", "gamma_psi", 0.01, 0.99, "-", "Yaw switching exponent gamma_psi (F1, H4)"),
    _enum("TAU_OPT", "tau_derivs", TAU_DERIVS,
          "tau_z derivative handling: 0 lumped, 1 numeric, 2 extension (design §3.3)"),
    _c("TAU_WF", "tau_filter_omega_radps", 1.0, 1000.0, "rad/s", "tau_z filter natural frequency omega_f (2.4)"),
    _c("TAU_ZETA", "tau_filter_zeta", 0.1, 2.0, "-", "tau_z filter damping zeta (2.4)"),
    _enum("CHAIN_SRC", "chain_source", CHAIN_SOURCES,
          "Source of p2..p4: 0 feso, 1 truth (measured + model; design §3.4)"),
    _c("MAX_TILT_DEG", "max_tilt_deg", 1.0, 89.0, "deg",
       "Tilt limit (acos(cos phi cos theta)): a hard bound with ENV_MODE on, a reactive guard off"),
    _enum("ENV_MODE", "envelope", ENVELOPES,
          "Flight envelope: 0 off (the paper's unconstrained chain), 1 on (tilt, thrust shaped on the "
          "flat chain, altitude priority; design §3.9)"),
    _c("ENV_XY_MARG", "env_xy_margin", 0.0, 0.9, "-",
       "ENV_MODE on: fraction of U1_MAX kept for horizontal control when altitude takes priority"),
    ParamSpec("U1_MIN", _PAPER.u1_min_mps2, 0.0, 100.0, "m/s^2", "Minimum thrust per unit mass u1", REAL32,
              "u1_min_mps2", at_most="U1_MAX", effect=_NEXT_STEP),
    _c("U1_MAX", "u1_max_mps2", 0.1, 100.0, "m/s^2", "Maximum thrust per unit mass u1"),
    _c("U23_MAX", "u2u3_max_radps2", 0.1, 1e4, "rad/s^2", "Roll/pitch input limit |u2|, |u3|"),
    _c("U4_MAX", "u4_max_radps2", 0.1, 1e4, "rad/s^2", "Yaw input limit |u4|"),
)
BINDING = Binding.of(ControllerConfig, PARAMS)


# fault_code values (bit flags)
FAULT_NONFINITE_STATE = 1
FAULT_TILT_90 = 2
FAULT_NONFINITE_REF = 4
FAULT_THRUST_NONPOSITIVE = 8
FAULT_SINGULAR = 16
FAULT_EXCEPTION = 32  # the app caught an exception in the step (safe_command)


def _second_order_zoh(omega: float, zeta: float, dt_s: float) -> tuple[float, ...]:
    """Exact ZOH discretisation of tau'' = w^2 (u - tau) - 2 zeta w tau' as
    (a11, a12, a21, a22, b1, b2), by the series of the augmented 3x3 exponential."""
    m = [[0.0, dt_s, 0.0], [-omega * omega * dt_s, -2.0 * zeta * omega * dt_s, omega * omega * dt_s],
         [0.0, 0.0, 0.0]]
    squarings = 6
    sc = 0.5 ** squarings
    a = [[v * sc for v in row] for row in m]
    e = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
    term = [row[:] for row in e]
    for k in range(1, 25):
        term = [[sum(term[i][p] * a[p][j] for p in range(3)) / k for j in range(3)] for i in range(3)]
        e = [[e[i][j] + term[i][j] for j in range(3)] for i in range(3)]
    for _ in range(squarings):
        e = [[sum(e[i][p] * e[p][j] for p in range(3)) for j in range(3)] for i in range(3)]
    return (e[0][0], e[0][1], e[1][0], e[1][1], e[0][2], e[1][2])


def _clip(v: float, lo: float, hi: float) -> tuple[float, bool]:
    if v > hi:
        return hi, True
    if v < lo:
        return lo, True
    return v, False


class FlatnessController:
    """FESO + flatness + backstepping controller (design §3). See module docstring.

    The step itself is the pure function :func:`control_step` (floats and tuples in and out); this
    class holds its state between steps, and the fault path (``_safe``). The campaign's compiled
    flight runs the same function (docs/campaigns.md).
    """

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self._cfg = config or ControllerConfig()
        c = self._cfg
        self._obs_x = fe.ExtendedStateObserver(c.pos_l_lin, c.pos_l_frac, c.pos_alpha)
        self._obs_y = fe.ExtendedStateObserver(c.pos_l_lin, c.pos_l_frac, c.pos_alpha)
        self._obs_z = fe.ExtendedStateObserver(c.alt_l_lin, c.alt_l_frac, c.alt_alpha)
        self._zoh: dict[float, tuple[float, ...]] = {}
        self._tau_f = 0.0
        self._tau_fd = 0.0
        self._prev_cmd: tuple[float, float, float, float] = (c.airframe.g_mps2, 0.0, 0.0, 0.0)
        self.record = ControllerRecord()
        self.fault_count = 0
        self._cf = env.command_filter_reset((0.0, 0.0), (0.0, 0.0))
        self._af = env.altitude_filter_reset(0.0, 0.0)
        self._env_fresh = True
        self._env_gains = env.EnvelopeGains()
        self.envelope_steps = 0      # steps on which the envelope shaped the command
        # what computes control_step: the function, or its compiled twin (marscoax_base.jit.HotPath,
        # the same numbers to the bit; the autopilot sets it in lockstep, docs/design.md §4.1)
        self.step_fn: Callable[..., tuple[Any, ...]] = control_step
        self.set_config(c)

    @property
    def config(self) -> ControllerConfig:
        return self._cfg

    def set_config(self, config: ControllerConfig) -> None:
        """New gains take effect on the next ``update``; observer and filter states are kept."""
        self._cfg = c = config
        for obs, ll, lf, al in ((self._obs_x, c.pos_l_lin, c.pos_l_frac, c.pos_alpha),
                                (self._obs_y, c.pos_l_lin, c.pos_l_frac, c.pos_alpha),
                                (self._obs_z, c.alt_l_lin, c.alt_l_frac, c.alt_alpha)):
            obs.set_gains(ll, lf, al, kind=c.observer_kind, delta=c.neso_delta_m,
                          substeps=c.observer_substeps)
        self._k = replace(c.airframe, drag_sign=c.model_drag_sign).effective_damping()
        self._u1_lo = max(c.u1_min_mps2, U1_FLOOR_MPS2)  # T > 0: every division by it is defined
        self._u1_hi = max(c.u1_max_mps2, self._u1_lo)
        if c.envelope != "on":
            self._env_fresh = True   # re-align the command filter when it is switched on
        self._zoh.clear()
        self.step_params = self._step_params()

    def _step_params(self) -> tuple[Any, ...]:
        """The configuration as :func:`control_step` takes it (see there)."""
        c = self._cfg
        ox, oz = self._obs_x, self._obs_z
        k_vec, m4 = position_gains(c.c1, c.c2, c.c3, c.k5)
        tilt_max = math.radians(c.max_tilt_deg)
        eg = self._env_gains
        return (fe.KIND_CODES[c.observer_kind], ox._substeps,
                (ox._l_lin, ox._l_frac, ox._alpha, ox._fal_alpha, ox._fal_scale, ox._delta),
                (oz._l_lin, oz._l_frac, oz._alpha, oz._fal_alpha, oz._fal_scale, oz._delta),
                k_vec, m4, c.k_s, c.gamma, (c.c_z1, c.k_z_gain, c.k_sz, c.gamma_z),
                (c.c_psi1, c.c_psi2, c.k_s_psi, c.gamma_psi), self._k, c.airframe.g_mps2,
                c.chain_source == "truth", c.envelope == "on", TAU_DERIVS.index(c.tau_derivs),
                c.tau_filter_omega_radps, c.tau_filter_zeta, tilt_max, self._u1_lo, self._u1_hi, math.tan(tilt_max),
                c.env_thrust_min_g, c.env_xy_margin, c.u2u3_max_radps2, c.u4_max_radps2,
                eg.barrier_omega, eg.accel_frac, env.command_filter_gains(eg), env.altitude_filter_gains(eg))

    def reset(self, state: VehicleState) -> None:
        """Observers start at the measurement (derivatives and disturbances at zero,
        velocities at the measured ones); tau_z filter at hover (tau_z = 0)."""
        (x, y, z), (vx, vy, vz) = state.pos_enu_m, state.vel_enu_mps
        self._obs_x.reset(x, (vx,))
        self._obs_y.reset(y, (vy,))
        self._obs_z.reset(z, (vz,))
        self._tau_f = 0.0
        self._tau_fd = 0.0
        self._prev_cmd = (self._cfg.airframe.g_mps2, 0.0, 0.0, 0.0)
        self.record = ControllerRecord(t_s=state.t_s)
        self.fault_count = 0
        self._cf = env.command_filter_reset((x, y), (vx, vy))
        self._af = env.altitude_filter_reset(z, vz)
        self._env_fresh = True
        self.envelope_steps = 0

    def step_state(self) -> tuple[Any, ...]:
        """The state :func:`control_step` carries between steps: (obs_x, obs_y, obs_z, tau_f, tau_fd,
        command filter, altitude filter, env_fresh)."""
        return (self._obs_x.xhat, self._obs_y.xhat, self._obs_z.xhat, self._tau_f, self._tau_fd, self._cf, self._af,
                self._env_fresh)

    def sample_step_args(self, dt_s: float) -> tuple[Any, ...]:
        """Arguments of :func:`control_step` with the types ``update`` passes (vehicle and
        reference at rest at the origin; to build its compiled twin)."""
        z5, z3 = (0.0,) * 5, (0.0,) * 3
        return (self.step_params, *self.step_state(), *(0.0,) * 12, z5, z5, z3, z3, float(dt_s),
                self.filter_matrix(dt_s))

    # -- fault path ---------------------------------------------------------------
    def _safe(self, state: VehicleState, code: int) -> tuple[float, float, float, float]:
        """Safe command: level-attitude hold (PD, 5 rad/s, critically damped) with hover
        thrust when the attitude is usable, else the previous finite command, else hover."""
        c = self._cfg
        self.fault_count += 1
        phi, theta, _psi = state.euler_rad
        p, q, r = state.euler_rate_radps
        vals = (phi, theta, p, q, r)
        if all(math.isfinite(v) for v in vals):
            ct = math.cos(theta) * math.cos(phi)
            u1 = self._u1_lo if ct <= 0.1 else _clip(c.airframe.g_mps2 / ct, self._u1_lo, self._u1_hi)[0]
            lim = c.u2u3_max_radps2
            u2 = _clip(-25.0 * phi - (10.0 + self._k[3]) * p, -lim, lim)[0]
            u3 = _clip(-25.0 * theta - (10.0 + self._k[4]) * q, -lim, lim)[0]
            u4 = _clip(-(2.0 + self._k[5]) * r, -c.u4_max_radps2, c.u4_max_radps2)[0]
            cmd = (u1, u2, u3, u4)
        elif all(math.isfinite(v) for v in self._prev_cmd):
            cmd = self._prev_cmd
        else:
            cmd = (c.airframe.g_mps2, 0.0, 0.0, 0.0)
        rec = ControllerRecord(t_s=state.t_s if math.isfinite(state.t_s) else self.record.t_s,
                               fault=1.0, fault_code=float(code), u1=cmd[0], u2=cmd[1], u3=cmd[2],
                               u4=cmd[3])
        self.record = rec
        self._prev_cmd = cmd
        return cmd

    def safe_command(self, state: VehicleState) -> tuple[float, float, float, float]:
        """The documented safe command (``_safe``) for a step the app could not compute
        (an exception in navigation, control or a service; design §8): never raises."""
        try:
            return self._safe(state, FAULT_EXCEPTION)
        except Exception:  # the state itself is unusable: hover thrust, no torques
            return (self._cfg.airframe.g_mps2, 0.0, 0.0, 0.0)

    def filter_matrix(self, dt_s: float) -> tuple[float, ...]:
        """The tau_z filter's ZOH matrix for ``dt_s`` (zeros with tau_derivs 'lumped', which needs none)."""
        if self._cfg.tau_derivs == "lumped":
            return _NO_ZOH
        m = self._zoh.get(dt_s)
        if m is None:
            m = _second_order_zoh(self._cfg.tau_filter_omega_radps, self._cfg.tau_filter_zeta, dt_s)
            self._zoh[dt_s] = m
        return m

    # -- main step ------------------------------------------------------------------
    def update(self, state: VehicleState, ref: Reference, dt_s: float
               ) -> tuple[float, float, float, float]:
        """One control step: returns (u1, u2, u3, u4) of (A1). Never NaN (see ``_safe``)."""
        x, y, z = state.pos_enu_m
        vx, vy, vz = state.vel_enu_mps
        phi, theta, psi = state.euler_rad
        p, q, r = state.euler_rate_radps
        (status, cmd, ox, oy, oz, self._tau_f, self._tau_fd, self._cf, self._af, self._env_fresh, env_step, code,
         rec) = self.step_fn(self.step_params, self._obs_x.xhat, self._obs_y.xhat, self._obs_z.xhat, self._tau_f,
                             self._tau_fd, self._cf, self._af, self._env_fresh, x, y, z, vx, vy, vz, phi, theta,
                             psi, p, q, r, ref.x_m, ref.y_m, ref.z_m, ref.psi_rad, dt_s,
                             self.filter_matrix(dt_s) if dt_s > 0.0 else _NO_ZOH)
        if status:
            return self._safe(state, status)
        self._obs_x._x = list(ox)
        self._obs_y._x = list(oy)
        self._obs_z._x = list(oz)
        if env_step:
            self.envelope_steps += 1
        self._prev_cmd = cmd
        if code:
            self.fault_count += 1
        self.record = ControllerRecord(state.t_s, *rec)
        return cmd


_NO_ZOH = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_NO_CMD = (0.0, 0.0, 0.0, 0.0)
_NO_REC = (0.0,) * (len(ControllerRecord.FIELDS) - 1)


def usable_step(out: tuple[Any, ...]) -> bool:
    """A :func:`control_step` result without a fault and finite: what the compiled twin's result must
    be to be kept (else the step is computed again in Python, which decides: where numba gives inf
    or NaN, CPython's math may raise; marscoax_base.jit.HotPath). Status 0 means the command is
    finite; the record holds the observers' new estimates, then the carried filter states."""
    return not out[0] and math.isfinite(sum(out[12]) + out[5] + out[6] + sum(out[7]) + sum(out[8]))


def control_step(prm: tuple[Any, ...], xh: tuple[float, ...], yh: tuple[float, ...], zh: tuple[float, ...],
                 tau_f: float, tau_fd: float, cf: tuple[float, ...], af: tuple[float, ...], env_fresh: bool,
                 x: float, y: float, z: float, vx: float, vy: float, vz: float, phi: float, theta: float,
                 psi: float, p: float, q: float, r: float, rx: tuple[float, float, float, float, float],
                 ry: tuple[float, float, float, float, float], rz: tuple[float, float, float],
                 rpsi: tuple[float, float, float], dt_s: float, zoh: tuple[float, ...]
                 ) -> tuple[Any, ...]:
    """One control step of :class:`FlatnessController` as a pure function (module docstring, design §3).

    ``prm`` = ``FlatnessController.step_params`` (the configuration), the state = ``step_state()``
    (observer estimates, tau_z filter, envelope filters), the measurement, the reference, dt and the
    tau_z filter's ZOH matrix (``filter_matrix``). Returns (status, (u1..u4), the new state as
    ``step_state`` orders it, envelope_step, fault code, the record's values after ``t_s``).
    status != 0 asks for the safe command with that fault code (the class's ``_safe``); the state
    it returns then is the one the class keeps (the observers are not advanced).
    Floats, ints, bools and tuples only, so the function also compiles unchanged (docs/campaigns.md).
    """
    (kind, substeps, (pl, pf, pa, pfa, pfs, pdl), (al, af_, aa, afa, afs, adl), k_vec, m4, k_s, gamma,
     (c_z1, k_zg, k_sz, gamma_z), (c_psi1, c_psi2, k_s_psi, gamma_psi), kd, g, truth, shaped, mode,
     w_f, zeta_f, tm, u1_lo, u1_hi, tan_tilt, thrust_min_g, xy_margin, lim, u4_max, barrier_omega,
     accel_frac, cf_gains, af_gains) = prm
    # x * 0 is 0 for every finite x and NaN for NaN/Inf: one cheap test for all twelve
    # (a sum overflowing past 1e308 is also treated as bad input)
    if (x + y + z + vx + vy + vz + phi + theta + psi + p + q + r) * 0.0 != 0.0:
        return (FAULT_NONFINITE_STATE, _NO_CMD, xh, yh, zh, tau_f, tau_fd, cf, af, env_fresh, False, 0, _NO_REC)
    if abs(phi) >= _HALF_PI or abs(theta) >= _HALF_PI:
        return (FAULT_TILT_90, _NO_CMD, xh, yh, zh, tau_f, tau_fd, cf, af, env_fresh, False, 0, _NO_REC)
    if ((rx[0] + rx[1] + rx[2] + rx[3] + rx[4] + ry[0] + ry[1] + ry[2] + ry[3] + ry[4] + rz[0] + rz[1] + rz[2]
         + rpsi[0] + rpsi[1] + rpsi[2]) * 0.0 != 0.0 or not dt_s > 0.0):
        return (FAULT_NONFINITE_REF, _NO_CMD, xh, yh, zh, tau_f, tau_fd, cf, af, env_fresh, False, 0, _NO_REC)
    k_x, k_y, _k_z, k_phi, k_theta, k_psi = kd
    code = 0

    # altitude (E2 estimates, E4 law) -> tau_z, T
    t_floor = 0.0
    t_cap = 0.0
    if shaped:
        if env_fresh:
            cf = command_filter_align(cf, rx, ry)
            af = altitude_filter_align(af, rz)
            env_fresh = False
        # E4 tracks z_f, whose acceleration stays inside what the thrust range allows
        t_floor = thrust_min_g * g
        t_cap = thrust_priority(math.inf, u1_hi, xy_margin, cf[CF_DEMAND])[0]
        m_z = ENV_Z_MARGIN_G * g
        af, rz = altitude_filter_output(af, rz, zh[2] + t_floor - g + m_z, zh[2] + t_cap - g - m_z, af_gains)
    tau_c, e_z1, s_z = altitude_tau_gains(c_z1, k_zg, k_sz, gamma_z, rz, z, vz if truth else zh[1], zh[2])
    if mode == _LUMPED:
        tau, tau_d, tau_dd = tau_c, 0.0, 0.0
    else:
        tau_d = tau_fd
        tau_dd = w_f * w_f * (tau_c - tau_f) - 2.0 * zeta_f * w_f * tau_d
        tau = tau_f if mode == _EXTENSION else tau_c
    cph, cth = math.cos(phi), math.cos(theta)
    ct = cph * cth
    thrust = tau + g
    t_lo, t_hi = u1_lo * ct, u1_hi * ct
    r_max = math.inf
    if shaped:
        # altitude priority: vertical thrust first, the tilt gets what remains (envelope.py)
        # and a thrust floor that keeps the flat chain's 1/T (horizontal authority) bounded
        # z_f at its climb limit: all the vertical thrust there is (E4's margin is not tilt)
        t_dem = t_cap if af[AF_CLIPPED_HIGH] else max(thrust, t_floor)
        thrust_v, r_thr = thrust_priority(t_dem, u1_hi, xy_margin, cf[CF_DEMAND])
        r_max = min(tan_tilt, r_thr)
        thrust, sat_u1 = _clip(thrust_v, max(t_lo, min(t_floor, t_hi)), t_hi)
        sat_u1 = sat_u1 or thrust_v != tau + g
    else:
        thrust, sat_u1 = _clip(thrust, t_lo, t_hi)
    if tau + g <= 0.0:
        code |= FAULT_THRUST_NONPOSITIVE

    # horizontal axes (FESO + §2.5) -> desired a''
    ax, ay, axd, ayd = a_xy_rate(phi, theta, psi, p, q, r)
    if truth:
        p3x = thrust * ax + k_x * vx
        p3y = thrust * ay + k_y * vy
        cx = (vx, p3x, tau_d * ax + thrust * axd + k_x * p3x)
        cy = (vy, p3y, tau_d * ay + thrust * ayd + k_y * p3y)
    else:
        cx = (xh[1], xh[2], xh[3])
        cy = (yh[1], yh[2], yh[3])
    rfx, rfy = rx, ry
    if shaped:
        # the law tracks the constrained command filter's x_f (compensated error x_f - p)
        w_hat = (xh[2] - thrust * ax, yh[2] - thrust * ay)
        cf, rfx, rfy = command_filter_output(cf, rx, ry, w_hat, thrust * r_max, cf_gains)
    v_x, s_x = position_v(rfx, x, cx[0], cx[1], cx[2], xh[4], k_vec, m4, k_s, gamma)
    v_y, s_y = position_v(rfy, y, cy[0], cy[1], cy[2], yh[4], k_vec, m4, k_s, gamma)
    axdd = (v_x - 2.0 * tau_d * axd - tau_dd * ax) / thrust
    aydd = (v_y - 2.0 * tau_d * ayd - tau_dd * ay) / thrust

    # yaw (F1)
    u4, e_psi1, s_psi = yaw_u4_gains(c_psi1, c_psi2, k_s_psi, gamma_psi, rpsi, psi, r, k_psi)
    u4, sat_u4 = _clip(u4, -u4_max, u4_max)
    psi_dd = u4 + k_psi * r

    # inversion (§2.3) and limits
    sat_tilt = False
    axdd_c, aydd_c = axdd, aydd
    if shaped:
        (axdd, aydd), sat_tilt = tilt_barrier((ax, ay), (axd, ayd), (axdd, aydd), r_max, barrier_omega,
                                                  accel_frac * lim)
    phi_dd, theta_dd = invert_accel(axdd, aydd, phi, theta, psi, p, q, r, psi_dd)
    # Tilt guard (envelope off): past max_tilt, a critically damped pull-back replaces
    # the command whenever the command would tilt further.
    if not shaped and abs(theta) > tm and theta * theta_dd > 0.0:
        theta_dd = -100.0 * (theta - math.copysign(tm, theta)) - 20.0 * q
        sat_tilt = True
    if not shaped and abs(phi) > tm and phi * phi_dd > 0.0:
        phi_dd = -100.0 * (phi - math.copysign(tm, phi)) - 20.0 * p
        sat_tilt = True
    u2, sat_u2 = _clip(phi_dd - k_phi * p, -lim, lim)
    u3, sat_u3 = _clip(theta_dd - k_theta * q, -lim, lim)
    u1 = thrust / ct
    if not (math.isfinite(u1) and math.isfinite(u2) and math.isfinite(u3) and math.isfinite(u4)):
        return (FAULT_SINGULAR | code, _NO_CMD, xh, yh, zh, tau_f, tau_fd, cf, af, env_fresh, False, 0, _NO_REC)

    # observers with the inputs as realised (anti-windup)
    if sat_u2 or sat_u3 or sat_tilt:
        axdd_r, aydd_r = a_xy_accel(phi, theta, psi, p, q, r, u2 + k_phi * p, u3 + k_theta * q, psi_dd)
    else:
        axdd_r, aydd_r = axdd, aydd
    vx_known = thrust * axdd_r + 2.0 * tau_d * axd + tau_dd * ax
    vy_known = thrust * aydd_r + 2.0 * tau_d * ayd + tau_dd * ay
    env_step = False
    if shaped:
        # what the limits removed from x^(4) moves x_f with the vehicle (no wind-up)
        cf = command_filter_advance(cf, dt_s, (thrust * (axdd_r - axdd_c), thrust * (aydd_r - aydd_c)))
        af = altitude_filter_advance(af, dt_s, thrust - (tau + g))
        env_step = bool(sat_tilt or sat_u1 or cf[CF_CLIPPED] or af[AF_CLIPPED])
    nxh = eso5_step(xh, x, vx_known, dt_s, substeps, kind, pl, pf, pa, pfa, pfs, pdl, False)
    nyh = eso5_step(yh, y, vy_known, dt_s, substeps, kind, pl, pf, pa, pfa, pfs, pdl, False)
    nzh = eso3_step(zh, z, thrust - g, dt_s, substeps, kind, al, af_, aa, afa, afs, adl, False)
    if mode != _LUMPED:
        a11, a12, a21, a22, b1, b2 = zoh
        tf, tfd = tau_f, tau_fd
        tau_f = a11 * tf + a12 * tfd + b1 * tau_c
        tau_fd = a21 * tf + a22 * tfd + b2 * tau_c

    wx_hat = xh[2] - thrust * ax
    wy_hat = yh[2] - thrust * ay
    phi_des, theta_des = attitude_from_flat(rx[2] - wx_hat, ry[2] - wy_hat, thrust, rpsi[0])
    # in pieces: CPython builds a tuple display of more than 30 items through a list, which numba cannot compile
    # (1.0 if b else 0.0): float(b) of a bool, which numba does not compile
    rec = ((1.0 if code else 0.0, float(code), 1.0 if sat_u1 else 0.0, 1.0 if sat_u2 else 0.0,
            1.0 if sat_u3 else 0.0, 1.0 if sat_u4 else 0.0, 1.0 if sat_tilt else 0.0, xh[0], xh[1], xh[2], xh[3], xh[4],
            yh[0], yh[1], yh[2], yh[3], yh[4], zh[0], zh[1], zh[2])
           + (rx[0] - x, s_x, ry[0] - y, s_y, e_z1, s_z,
              e_psi1, s_psi, v_x, v_y, axdd, -aydd, thrust - g, tau_d, tau_dd, thrust, phi_des, theta_des,
              u1, u2, u3, u4))
    return (0, (u1, u2, u3, u4), nxh, nyh, nzh, tau_f, tau_fd, cf, af, env_fresh, env_step, code, rec)
