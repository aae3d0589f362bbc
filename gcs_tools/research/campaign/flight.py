"""One campaign flight: a pure function of its row (settings and seeds), run in process.

The flight is the co-simulation of ``gcs_tools.research.cosim`` with the MAVLink wire's float32
numerics, the SITL's own plant step and the autopilot's own controller, so a row whose
dispersions are all nominal gives the number the two-process lockstep flight gives
(``marscoax campaign replay``) to the last digit. Dispersions (design §3.8, docs/campaigns.md):

- ``mass_scale`` m/m0 and ``inertia_scale`` I/I0: the controller computes u = U/m0 (A1's inputs
  per unit mass and inertia of Table H1); the true airframe accelerates by U/m, so the plant
  receives u1·m0/m and u2..u4·I0/I. Drag per unit mass, k_i = K_i/m, scales the same way.
- ``drag_scale``: the true K_i relative to Table H1 (the controller's model keeps Table H1).
- ``pos_noise_m`` / ``vel_noise_mps`` / ``att_noise_rad``: seeded white noise on the measured
  state (the autopilot's ``StateSource``), seed ``noise_seed``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from autopilot.ap_config import StateSourceConfig
from autopilot.control.controller import ControllerConfig
from autopilot.estimation.state_source import StateSource
from autopilot.guidance.reference import CircleReference, H3Reference
from autopilot.records import VehicleState
from gcs_tools.research import jit
from gcs_tools.research.cosim import CosimConfig, CosimResult, run_cosim
from gcs_tools.research.paper_experiments import scale_controller, scale_feso
from gcs_tools.research.wire_codec import wire_command_codec, wire_state_codec
from marscoax_base.airframe import AirframeParams
from sitl.gusts import NoGust, SinusoidalGust, StochasticMarsGust

DIVERGED_POS_M = 1e3  # a flight that leaves this box (or goes non-finite) has diverged

RESULT_FIELDS = ("iae_m_s", "iae_x_m_s", "iae_y_m_s", "iae_z_m_s", "max_tilt_deg", "max_abs_phi_deg",
                 "max_abs_theta_deg", "u1_min_mps2", "u1_max_mps2", "fault_count", "saturated_steps",
                 "final_pos_err_m", "diverged", "error")


def effective_key(row: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    """The settings that change the flight: rows with equal keys fly the same flight (a seed is
    irrelevant without stochastic gusts, a noise seed without noise), so a campaign flies it once."""
    eff = {k: v for k, v in row.items() if k != "row_id"}
    if eff.get("gust") != "stochastic":
        eff["seed"], eff["gust_sigma_scale"] = 0, 1.0
    if not (eff.get("pos_noise_m") or eff.get("vel_noise_mps") or eff.get("att_noise_rad")):
        eff["noise_seed"] = 0
    return tuple(sorted(eff.items()))


def controller_config(row: Mapping[str, Any]) -> ControllerConfig:
    cfg = ControllerConfig.preset(row["preset"])
    if row["feso_scale"] != 1.0:
        cfg = scale_feso(cfg, row["feso_scale"])
    if row["controller_scale"] != 1.0:
        cfg = scale_controller(cfg, row["controller_scale"])
    return cfg


def gust_model(row: Mapping[str, Any]) -> Any:
    if row["gust"] == "paper":
        return SinusoidalGust()
    if row["gust"] == "stochastic":
        g = StochasticMarsGust(seed=int(row["seed"]))
        if row["gust_sigma_scale"] != 1.0:
            g = StochasticMarsGust(seed=int(row["seed"]),
                                   sigma_enu_mps2=tuple(row["gust_sigma_scale"] * s for s in g.sigma_enu_mps2))
        return g
    return NoGust()


def true_airframe(row: Mapping[str, Any]) -> AirframeParams:
    a = AirframeParams()
    m, i, d = row["mass_scale"], row["inertia_scale"], row["drag_scale"]
    if m == 1.0 and i == 1.0 and d == 1.0:
        return a
    return replace(a, mass_kg=a.mass_kg * m,
                   inertia_x_kgm2=a.inertia_x_kgm2 * i, inertia_y_kgm2=a.inertia_y_kgm2 * i,
                   inertia_z_kgm2=a.inertia_z_kgm2 * i,
                   k_x_per_s=a.k_x_per_s * d / m, k_y_per_s=a.k_y_per_s * d / m, k_z_per_s=a.k_z_per_s * d / m,
                   k_phi_per_s=a.k_phi_per_s * d / i, k_theta_per_s=a.k_theta_per_s * d / i,
                   k_psi_per_s=a.k_psi_per_s * d / i)


def _codecs(row: Mapping[str, Any]) -> tuple[Callable[..., VehicleState], Callable[..., tuple[float, ...]]]:
    state_codec: Callable[..., VehicleState] = wire_state_codec
    command_codec: Callable[..., tuple[float, ...]] = wire_command_codec
    if _noisy(row):
        src = StateSource(StateSourceConfig(pos_noise_m=row["pos_noise_m"], vel_noise_mps=row["vel_noise_mps"],
                                            att_noise_rad=row["att_noise_rad"], seed=int(row["noise_seed"])))

        def state_codec(s: Any, t_s: float) -> VehicleState:
            return src.observe(wire_state_codec(s, t_s))
    m, i = row["mass_scale"], row["inertia_scale"]
    if m != 1.0 or i != 1.0:
        def command_codec(u: tuple[float, ...]) -> tuple[float, ...]:
            w = wire_command_codec(u)
            return (w[0] / m, w[1] / i, w[2] / i, w[3] / i)
    return state_codec, command_codec


def cosim_for(row: Mapping[str, Any]) -> tuple[CosimConfig, Any]:
    """The co-simulation (config, reference) that flies ``row``."""
    reference = H3Reference() if row["experiment"] == "h3" else CircleReference()
    enc, dec = _codecs(row)
    return CosimConfig(duration_s=row.get("duration_s"), gust=gust_model(row), airframe=true_airframe(row),
                       controller=controller_config(row), state_codec=enc, command_codec=dec,
                       keep_records=False), reference


def _noisy(row: Mapping[str, Any]) -> bool:
    return bool(row["pos_noise_m"] or row["vel_noise_mps"] or row["att_noise_rad"])


def fly(row: Mapping[str, Any], compiled: bool | None = None) -> tuple[CosimResult, bool]:
    """(the co-simulation of ``row``, whether the compiled loop flew it).

    The compiled loop (gcs_tools.research.cosim_compiled: the same plant, controller and wire
    functions compiled; bit-identical) flies it when numba is there (``compiled`` None:
    gcs_tools.research.jit.available()) and the flight is one it covers (no measurement noise;
    it leaves to ``run_cosim`` on faults and non-finite values); else ``run_cosim``.
    """
    cfg, reference = cosim_for(row)
    if compiled is None:
        compiled = jit.available()
    if compiled and not _noisy(row):
        from gcs_tools.research.cosim_compiled import run_compiled

        m, i = row["mass_scale"], row["inertia_scale"]
        res = run_compiled(replace(cfg, state_codec=wire_state_codec, command_codec=wire_command_codec), reference,
                           (m, i, i, i))
        if res is not None:
            return res, True
    return run_cosim(cfg, reference), False


def fly_row(row: Mapping[str, Any], compiled: bool | None = None) -> dict[str, Any]:
    """Fly one row (``fly``); never raises (an exception is a failed flight with its message)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {k: None for k in RESULT_FIELDS}
    out["compiled"] = False
    try:
        res, out["compiled"] = fly(row, compiled)
        phi, theta = res.euler_rad[:, 0], res.euler_rad[:, 1]
        tilt = np.degrees(np.arccos(np.clip(np.cos(phi) * np.cos(theta), -1.0, 1.0)))
        final = res.final_state
        last_ref = res.ref_enu_m[-1] if len(res.ref_enu_m) else np.zeros(3)
        err = float(np.linalg.norm(np.asarray(final[:3]) - last_ref))
        diverged = not (math.isfinite(res.iae_m_s) and all(math.isfinite(v) for v in final)
                        and max(abs(v) for v in final[:3]) < DIVERGED_POS_M)
        out.update(iae_m_s=res.iae_m_s, iae_x_m_s=res.iae_x_m_s, iae_y_m_s=res.iae_y_m_s,
                   iae_z_m_s=res.iae_z_m_s, max_tilt_deg=float(np.nanmax(tilt)) if len(tilt) else 0.0,
                   max_abs_phi_deg=res.max_abs_phi_deg, max_abs_theta_deg=res.max_abs_theta_deg,
                   u1_min_mps2=res.u1_min_mps2, u1_max_mps2=res.u1_max_mps2, fault_count=int(res.fault_count),
                   saturated_steps=int(res.saturated_steps), final_pos_err_m=err, diverged=diverged)
    except Exception as e:  # noqa: BLE001 - a bad row is a failed flight, not a dead campaign
        out.update(diverged=True, error=f"{type(e).__name__}: {e}")
    out["wall_s"] = time.perf_counter() - t0
    return out


def judge(result: Mapping[str, Any], criteria: Any) -> tuple[bool, str]:
    """Pass/fail with the first failed criterion as the reason ('' when passed)."""
    if result.get("error"):
        return False, f"error: {result['error']}"
    if result.get("diverged"):
        return False, "diverged"
    if result["fault_count"] > criteria.max_faults:
        return False, f"controller faults {result['fault_count']} > {criteria.max_faults}"
    if criteria.max_tilt_deg is not None and result["max_tilt_deg"] > criteria.max_tilt_deg:
        return False, f"max tilt {result['max_tilt_deg']:.1f} deg > {criteria.max_tilt_deg:g}"
    if criteria.iae_max_m_s is not None and result["iae_m_s"] > criteria.iae_max_m_s:
        return False, f"IAE {result['iae_m_s']:.2f} m*s > {criteria.iae_max_m_s:g}"
    return True, ""
