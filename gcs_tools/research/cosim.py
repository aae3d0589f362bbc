"""In-process co-simulation: plant (A1) + controller + reference + gust in one loop.

Timing contract (the SITL lockstep does exactly the same, so a MAVLink flight with the
float32 wire codecs injected gives bit-identical numbers):

    n = plant_rate_hz // control_rate_hz, N = round(duration_s * control_rate_hz)
    controller.reset(state_codec(s0, 0.0))
    for k in 0..N-1:
        t_k = k / control_rate_hz
        vs  = state_codec(s(t_k), t_k)
        ref = reference.sample(t_k)
        u   = command_codec(controller.update(vs, ref, 1 / control_rate_hz))
        tracking.add(ref, vs.pos_enu_m, 1 / control_rate_hz)
        s = sitl.simulator.advance(s, u, k * n, n, plant_rate_hz, airframe, gust)
        # = n RK4 substeps, substep j from t = (k * n + j) / plant_rate_hz, u held

With ``nav_sensors`` set the controller flies on the estimate instead (design §10): before the
controller, ``est = NavWire.step(s(t_k), accel(s(t_k), u_{k-1}), t_k)`` (the SITL's sensor suite
through MAVLink packing into the autopilot's estimator, u_{-1} = 0, the IMU reading the
acceleration under the command held over the last period, as the SITL frame does); the
controller is reset with est at k = 0 and updated with est; the IAE still scores the truth vs.

The plant step is the SITL's own function, so both share one discretisation by construction.
The per-step loop is pure Python floats; arrays are built once at the end. Campaign workers fly the
same contract through the same functions compiled (gcs_tools.research.cosim_compiled, bit-identical;
docs/campaigns.md "Speed"). ``make_controller``
flies any controller with the reset/update interface (the PID baseline) through the same loop;
controller records are kept for FlatnessController only.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from autopilot.control.controller import ControllerConfig, FlatnessController
from autopilot.estimation.navigation import NavConfig
from autopilot.records import Reference, TrackingError, Vec3, VehicleState
from marscoax_base.airframe import AirframeParams
from marscoax_base.controller_record import ControllerRecord
from marscoax_base.frames import tilt_rad
from sitl.ground import GroundParams
from sitl.gusts import SinusoidalGust
from sitl.nav_sensors import NavSensorConfig
from sitl.plant import Gust, hover_state
from sitl.simulator import advance, coordinate_accel_enu_mps2


class ReferenceLike(Protocol):
    duration_s: float

    @property
    def start_position_enu_m(self) -> Vec3: ...

    def sample(self, t_s: float) -> Reference: ...


def exact_state_codec(s: Sequence[float], t_s: float) -> VehicleState:
    """Default state codec: the plant state as float64, no rounding."""
    return VehicleState(t_s, (s[0], s[1], s[2]), (s[3], s[4], s[5]), (s[6], s[7], s[8]),
                        (s[9], s[10], s[11]))


def exact_command_codec(u: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Default command codec: float64 pass-through."""
    return (float(u[0]), float(u[1]), float(u[2]), float(u[3]))


@dataclass(frozen=True)
class CosimConfig:
    """One co-simulated flight. ``initial_state`` None = hover at rest at the reference
    start, zero attitude (design §3.8). ``duration_s`` None = the reference's. ``ground``
    given: the SITL's ground contact after every substep (missions start and end on it).
    A reference with ``update(t, pos, vel)`` (a navigator, gcs_tools.research.mission_flight)
    is called with the state instead of ``sample(t)``, and the flight ends when its ``done``."""

    plant_rate_hz: int = 1000
    control_rate_hz: int = 250
    duration_s: float | None = None
    initial_state: tuple[float, ...] | None = None
    gust: Gust = field(default_factory=SinusoidalGust)
    airframe: AirframeParams = field(default_factory=AirframeParams)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    state_codec: Callable[[list[float], float], VehicleState] = exact_state_codec
    command_codec: Callable[[tuple[float, ...]], tuple[float, ...]] = exact_command_codec
    keep_records: bool = True
    ground: GroundParams | None = None
    make_controller: Callable[[ControllerConfig], Any] | None = None
    # the navigation wire's class (default wire_codec.NavWire; research instruments subclass it,
    # e.g. benchmarks/navigation_gap.py's oracles)
    make_nav: Callable[..., Any] | None = None
    nav_sensors: NavSensorConfig | None = None   # None: fly on the (codec'd) truth, the paper's assumption
    nav: NavConfig = field(default_factory=NavConfig)
    seed: int = 0


@dataclass
class CosimResult:
    """Arrays at the control samples t_k (shape (N,) or (N, m)) and the flight's numbers."""

    t_s: np.ndarray
    pos_enu_m: np.ndarray
    vel_enu_mps: np.ndarray
    ref_enu_m: np.ndarray
    euler_rad: np.ndarray
    u: np.ndarray
    gust_enu_mps2: np.ndarray
    lumped_w_true_enu_mps2: np.ndarray
    lumped_w_hat_enu_mps2: np.ndarray
    records: np.ndarray | None
    record_fields: tuple[str, ...]
    iae_m_s: float
    iae_x_m_s: float
    iae_y_m_s: float
    iae_z_m_s: float
    max_abs_phi_deg: float
    max_abs_theta_deg: float
    max_tilt_deg: float  # marscoax_base.frames.tilt_rad, the one definition of tilt
    u1_min_mps2: float
    u1_max_mps2: float
    fault_count: int
    saturated_steps: int
    final_state: list[float]
    est_pos_enu_m: np.ndarray | None = None
    est_vel_enu_mps: np.ndarray | None = None
    est_euler_rad: np.ndarray | None = None

    def iae_parts(self, dt_s: float) -> tuple[float | None, float]:
        """(the estimate's own position error integrated, the flown state's IAE against the
        reference), m*s, rectangle rule at ``dt_s`` as the IAE; the first None without an estimate
        (the autopilot's est_iae_m_s / flown_iae_m_s, README "Navigation")."""
        if self.est_pos_enu_m is None:
            return None, float(np.abs(self.pos_enu_m - self.ref_enu_m[:, :3]).sum() * dt_s)
        return (float(np.abs(self.est_pos_enu_m - self.pos_enu_m).sum() * dt_s),
                float(np.abs(self.est_pos_enu_m - self.ref_enu_m[:, :3]).sum() * dt_s))

    def summary(self) -> dict[str, Any]:
        """The scalar numbers, JSON-ready."""
        keys = ("iae_m_s", "iae_x_m_s", "iae_y_m_s", "iae_z_m_s", "max_abs_phi_deg",
                "max_abs_theta_deg", "max_tilt_deg", "u1_min_mps2", "u1_max_mps2", "fault_count", "saturated_steps")
        return {k: getattr(self, k) for k in keys}

    def record(self, name: str) -> np.ndarray:
        """One controller-record column over time."""
        if self.records is None:
            raise ValueError("run with keep_records=True")
        return self.records[:, self.record_fields.index(name)]


def run_cosim(config: CosimConfig, reference: ReferenceLike) -> CosimResult:
    """Fly ``reference`` with the timing contract of the module docstring."""
    cr = int(config.control_rate_hz)
    pr = int(config.plant_rate_hz)
    if pr % cr:
        raise ValueError("plant_rate_hz must be a multiple of control_rate_hz")
    n_sub = pr // cr
    duration = reference.duration_s if config.duration_s is None else config.duration_s
    n_steps = int(round(duration * cr))
    dt_c = 1.0 / cr
    air = config.airframe
    gust = config.gust
    s: list[float] = (list(config.initial_state) if config.initial_state is not None
                      else hover_state(reference.start_position_enu_m))
    enc = config.state_codec
    dec = config.command_codec
    ctrl = (config.make_controller or FlatnessController)(config.controller)
    nav = None
    if config.nav_sensors is not None:
        from gcs_tools.research.wire_codec import NavWire

        nav = (config.make_nav or NavWire)(config.nav_sensors, config.seed, config.nav, air.g_mps2)
    else:
        ctrl.reset(enc(s, 0.0))
    ground = GroundParams()
    u_prev: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    ests: list[VehicleState] = []
    tracking = TrackingError()
    flatness = isinstance(ctrl, FlatnessController)
    keep = config.keep_records and flatness
    ts: list[float] = []
    states: list[list[float]] = []
    refs: list[tuple[float, float, float]] = []
    us: list[tuple[float, ...]] = []
    gusts: list[tuple[float, float, float]] = []
    recs: list[tuple[float, ...]] = []
    sat = 0
    closed = getattr(reference, "update", None)
    for k in range(n_steps):
        t = k / cr
        vs = enc(s, t)
        flown = vs
        if nav is not None:
            t_us = k * 1_000_000 // cr
            acc = coordinate_accel_enu_mps2(s, u_prev, t_us / 1e6, air, gust, ground)  # type: ignore[arg-type]
            est = nav.step(s, acc, t_us)
            flown = est if est is not None else vs
            if k == 0:
                ctrl.reset(flown)
            ests.append(flown)
        ref = closed(t, flown.pos_enu_m, flown.vel_enu_mps) if closed is not None else reference.sample(t)
        u = dec(ctrl.update(flown, ref, dt_c))
        u_prev = u
        tracking.add(ref, vs.pos_enu_m, dt_c)
        if flatness:
            rec: ControllerRecord = ctrl.record
            if rec.sat_u1 or rec.sat_u2 or rec.sat_u3 or rec.sat_u4 or rec.sat_tilt:
                sat += 1
            if keep:
                recs.append(rec.as_tuple())
        ts.append(t)
        states.append(s)
        refs.append((ref.x_m[0], ref.y_m[0], ref.z_m[0]))
        us.append(u)
        gusts.append(gust.accel_enu_mps2(t))
        s = advance(s, u, k * n_sub, n_sub, pr, air, gust, config.ground)
        if closed is not None and getattr(reference, "done", False):
            break
    return result_from_arrays(
        np.asarray(ts), np.asarray(states, dtype=float).reshape(-1, 12), np.asarray(refs, dtype=float).reshape(-1, 3),
        np.asarray(us, dtype=float).reshape(-1, 4), np.asarray(gusts, dtype=float).reshape(-1, 3),
        np.asarray(recs, dtype=float) if keep else None, (tracking.iae_x_m_s, tracking.iae_y_m_s, tracking.iae_z_m_s),
        getattr(ctrl, "fault_count", 0), sat, list(s), air,
        ests=ests if nav is not None else None)


def result_from_arrays(ts: np.ndarray, st: np.ndarray, refs: np.ndarray, u_arr: np.ndarray, g_arr: np.ndarray,
                       rec_arr: np.ndarray | None, iae_xyz: tuple[float, float, float], fault_count: int, sat: int,
                       final_state: list[float], air: AirframeParams, max_tilt_rad: float | None = None,
                       ests: list[VehicleState] | None = None) -> CosimResult:
    """The flight's arrays (at the control samples) -> :class:`CosimResult` (also the compiled
    flight's, gcs_tools.research.cosim_compiled). ``max_tilt_rad`` None: computed here from ``st``."""
    k_x, k_y, k_z = air.effective_damping()[:3]
    w_true = g_arr + st[:, 3:6] * np.array([k_x, k_y, k_z])
    fields_ = ControllerRecord.FIELDS
    if rec_arr is not None and len(rec_arr):
        # lumped w at 2nd order as the observers see it: p3_hat - T a (x, y), z3_hat (z)
        phi, theta, psi = st[:, 6], st[:, 7], st[:, 8]
        ax = np.cos(psi) * np.tan(theta) + np.sin(psi) * np.tan(phi) / np.cos(theta)
        ay = np.sin(psi) * np.tan(theta) - np.cos(psi) * np.tan(phi) / np.cos(theta)
        thr = rec_arr[:, fields_.index("thrust_T_mps2")]
        w_hat = np.column_stack((rec_arr[:, fields_.index("px3_hat")] - thr * ax,
                                 rec_arr[:, fields_.index("py3_hat")] - thr * ay,
                                 rec_arr[:, fields_.index("z3_hat")]))
    else:
        w_hat = np.full((len(ts), 3), math.nan)
    euler = st[:, 6:9]
    if max_tilt_rad is None:
        max_tilt_rad = max((tilt_rad(a, b) for a, b in euler[:, 0:2]), default=0.0)
    iae_x, iae_y, iae_z = iae_xyz
    return CosimResult(
        t_s=ts, pos_enu_m=st[:, 0:3], vel_enu_mps=st[:, 3:6],
        ref_enu_m=refs, euler_rad=euler, u=u_arr,
        gust_enu_mps2=g_arr, lumped_w_true_enu_mps2=w_true, lumped_w_hat_enu_mps2=w_hat,
        records=rec_arr, record_fields=fields_,
        iae_m_s=iae_x + iae_y + iae_z, iae_x_m_s=iae_x, iae_y_m_s=iae_y, iae_z_m_s=iae_z,
        max_abs_phi_deg=float(np.degrees(np.max(np.abs(euler[:, 0])))) if len(euler) else 0.0,
        max_abs_theta_deg=float(np.degrees(np.max(np.abs(euler[:, 1])))) if len(euler) else 0.0,
        max_tilt_deg=math.degrees(max_tilt_rad),
        u1_min_mps2=float(u_arr[:, 0].min()) if len(u_arr) else math.nan,
        u1_max_mps2=float(u_arr[:, 0].max()) if len(u_arr) else math.nan,
        fault_count=fault_count, saturated_steps=sat, final_state=final_state,
        est_pos_enu_m=np.asarray([e.pos_enu_m for e in ests]) if ests is not None else None,
        est_vel_enu_mps=np.asarray([e.vel_enu_mps for e in ests]) if ests is not None else None,
        est_euler_rad=np.asarray([e.euler_rad for e in ests]) if ests is not None else None)
