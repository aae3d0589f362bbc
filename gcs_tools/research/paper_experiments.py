"""The paper's experiments (Appendix H) as pure functions returning plain dicts.

Each function returns JSON-ready numbers; keys starting with ``_`` hold arrays or
result objects for the plots and are dropped by :func:`public`. Every value the paper
prints sits beside ours under a ``paper_`` name.

* :func:`h2`  - H.2: FESO (H2) vs linear ESO vs Guo-Zhao-class NESO on x1' = x2,
  x2' = u + d(t).
* :func:`h3`  - H.3 flight (cosim), plus the reconstruction variants of design §3
  (:func:`h3_variants`).
* :func:`h4`  - Tables H5 (FESO parameters x0.6 / x1.4) and H6 (controller x0.8 / x1.2).
* :func:`h5`  - H.5 circle.
* :func:`pid` - proposed controller vs the high-order PID baseline (autopilot.control.baselines.pid_flat).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from autopilot.control.baselines.pid_flat import PidConfig, PidFlatController
from autopilot.control.controller import ControllerConfig, FlatnessController
from autopilot.control.feso import ExtendedStateObserver, h2_comparison_gains
from autopilot.guidance.reference import CircleReference, H3Reference
from gcs_tools.research.cosim import CosimConfig, CosimResult, run_cosim
from gcs_tools.research.wire_codec import wire_command_codec, wire_state_codec

# The MAVLink HIL wire's numerics (float32 state and commands), injected into every flight.
WIRE: dict[str, Any] = {"state_codec": wire_state_codec, "command_codec": wire_command_codec}

PAPER_H3_IAE_M_S = 17.4885
# Table H5 (FESO parameters) and H6 (controller parameters): factor -> IAE (m s)
PAPER_TABLE_H5 = {1.0: 17.4885, 0.6: 17.5807, 1.4: 17.5697}
PAPER_TABLE_H6 = {1.0: 17.4885, 0.8: 30.9789, 1.2: 15.1056}
# Table H6's list: c_i (i = 1..3), k5, k_s, c_z1, k_z, k_sz
H6_FIELDS = ("c1", "c2", "c3", "k5", "k_s", "c_z1", "k_z_gain", "k_sz")


def public(result: Mapping[str, Any]) -> dict[str, Any]:
    """Drop the ``_``-prefixed (array/object) entries, recursively."""
    out: dict[str, Any] = {}
    for k, v in result.items():
        if k.startswith("_"):
            continue
        out[k] = public(v) if isinstance(v, Mapping) else v
    return out


# --------------------------------------------------------------------------- H.2
def h2_disturbance(t_s: float) -> float:
    """H.2: d(t) = 0.3 cos 1.5t - 0.5 sin 1.2t."""
    return 0.3 * math.cos(1.5 * t_s) - 0.5 * math.sin(1.2 * t_s)


H2_INPUTS: dict[str, Callable[[float, float, float], float]] = {
    # u(t, x1, x2): the paper does not say which u drove H.2
    "zero": lambda t, x1, x2: 0.0,
    "sine": lambda t, x1, x2: math.sin(t),
    "pd": lambda t, x1, x2: -x1 - 2.0 * x2,  # a stabilising loop; keeps x bounded
}


def h2(u_input: str = "zero", a: float = 60.0, dt_s: float = 0.001, t_end_s: float = 10.0,
       plant_substeps: int = 10, neso_delta: float = 0.01, settle_s: float = 1.0,
       neso_sweep: bool = True) -> dict[str, Any]:
    """H.2 comparison. The plant is RK4 at dt_s/plant_substeps with u held over dt_s;
    every observer (explicit Euler at dt_s, autopilot.control.feso) starts at (x1(0), 0, 0) and
    sees the same samples of x1 and u. Linear ESO: same l1, l3, l5, no fractional terms.
    NESO: autopilot.control.feso kind 'neso' (Han's fal with exponents 1, alpha, alpha^2 and
    linear zone ``neso_delta``, a member of the Guo-Zhao 2011 class), same linear gains.

    u cancels from every observer's error dynamics (it is known and enters plant and
    observer alike), so the choice of ``u_input`` changes the numbers only through the
    plant's discretisation: compare 'zero', 'sine', 'pd'.

    With the normalised fal, the NESO equals the linear ESO while |x1 - xh1| < delta;
    here that error is ~1e-6, so at delta = 0.01 the two coincide. ``neso_delta_sweep``
    reruns the NESO alone at smaller delta so that its nonlinearity is exercised.
    """
    if u_input not in H2_INPUTS:
        raise ValueError(f"u_input must be one of {tuple(H2_INPUTS)}")
    u_fn = H2_INPUTS[u_input]
    l_lin, l_frac, alpha = h2_comparison_gains(a)
    obs = {
        "feso": ExtendedStateObserver(l_lin, l_frac, alpha, kind="feso"),
        "leso": ExtendedStateObserver(l_lin, None, alpha, kind="leso"),
        "neso": ExtendedStateObserver(l_lin, None, alpha, kind="neso", delta=neso_delta),
    }
    x1, x2 = 0.0, 0.0
    for o in obs.values():
        o.reset(x1)
    n = int(round(t_end_s / dt_s))
    h = dt_s / plant_substeps
    t = np.arange(1, n + 1) * dt_s
    d_true = np.empty(n)
    est = {k: np.empty(n) for k in obs}
    for k in range(n):
        tk = k * dt_s
        u = u_fn(tk, x1, x2)
        for o in obs.values():
            o.update(x1, u, dt_s)
        for j in range(plant_substeps):  # RK4 of (x1' = x2, x2' = u + d)
            ts = tk + j * h
            d0, dm, d1 = h2_disturbance(ts), h2_disturbance(ts + 0.5 * h), h2_disturbance(ts + h)
            k1 = (x2, u + d0)
            k2 = (x2 + 0.5 * h * k1[1], u + dm)
            k3 = (x2 + 0.5 * h * k2[1], u + dm)
            k4 = (x2 + h * k3[1], u + d1)
            x1 += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            x2 += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        d_true[k] = h2_disturbance(float(t[k]))
        for name, o in obs.items():
            est[name][k] = o.xhat[2]
    after = t > settle_s
    per: dict[str, dict[str, float]] = {}
    for name, e in est.items():
        err = d_true[after] - e[after]
        per[name] = {"rms_err_after_1s": float(np.sqrt(np.mean(err ** 2))),
                     "max_abs_err_after_1s": float(np.abs(err).max()),
                     "rms_err_first_1s": float(np.sqrt(np.mean((d_true[~after] - e[~after]) ** 2)))}
    ranking = sorted(per, key=lambda k: per[k]["rms_err_after_1s"])
    sweep = {}
    if neso_sweep:
        for delta in (1e-4, 1e-5, 1e-6, 1e-7):
            sub = h2(u_input, a, dt_s, t_end_s, plant_substeps, delta, settle_s, neso_sweep=False)
            sweep[f"{delta:g}"] = sub["observers"]["neso"]["rms_err_after_1s"]
    return {
        "u_input": u_input, "a": a, "dt_s": dt_s, "t_end_s": t_end_s, "neso_delta": neso_delta,
        "observers": per,
        "ranking_by_rms": ranking,
        "neso_delta_sweep_rms_err_after_1s": sweep,
        "feso_beats_leso": per["feso"]["rms_err_after_1s"] < per["leso"]["rms_err_after_1s"],
        "paper_claim": "FESO has a smaller convergence error than the traditional ESOs (Fig. H1)",
        "_t_s": t, "_d_true": d_true, "_estimates": est,
    }


# --------------------------------------------------------------------------- flights
def fly(make_controller: Any, reference: Any, config: CosimConfig) -> dict[str, Any]:
    """Fly any controller (reset/update interface, built by ``make_controller(ControllerConfig)``)
    through run_cosim's loop, so the PID baseline flies the identical plant, rates, gust, wire
    numerics and IAE rule as the proposed controller."""
    res = run_cosim(replace(config, make_controller=make_controller, keep_records=False), reference)
    return {**_summary(res), "_t_s": res.t_s, "_pos_enu_m": res.pos_enu_m, "_ref_enu_m": res.ref_enu_m,
            "_euler_rad": res.euler_rad, "_u": res.u}


def _summary(res: CosimResult) -> dict[str, Any]:
    return {k: float(v) for k, v in res.summary().items()}


def _cosim(controller: ControllerConfig, reference: Any, **cosim: Any) -> CosimResult:
    """run_cosim with the MAVLink wire's float32 numerics (WIRE), so every number here is the
    one the two-process flight (``marscoax demo --paper h3``) gives, to the last digit."""
    return run_cosim(CosimConfig(controller=controller, **{**WIRE, **cosim}), reference)


def h3(preset: str = "paper", **cosim: Any) -> dict[str, Any]:
    """H.3 flight (H3Reference, sinusoidal gusts, design §3.8 initial state)."""
    t0 = time.perf_counter()
    res = _cosim(ControllerConfig.preset(preset), H3Reference(), **cosim)
    return {"preset": preset, **_summary(res), "paper_iae_m_s": PAPER_H3_IAE_M_S,
            "wall_s": time.perf_counter() - t0, "_result": res}


def h3_variants(preset: str = "paper") -> dict[str, Any]:
    """H.3 IAE under each reconstruction choice of design §3 (one change at a time)."""
    base = ControllerConfig.preset(preset)
    ref = H3Reference()
    r0 = ref.sample(0.0)
    moving = (r0.x_m[0], r0.y_m[0], r0.z_m[0], r0.x_m[1], r0.y_m[1], r0.z_m[1],
              0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    from marscoax_base.airframe import AirframeParams

    variants: dict[str, tuple[ControllerConfig, dict[str, Any]]] = {
        "baseline": (base, {}),
        "tau_derivs=lumped": (replace(base, tau_derivs="lumped"), {}),
        "tau_derivs=numeric": (replace(base, tau_derivs="numeric"), {}),
        "tau_derivs=extension": (replace(base, tau_derivs="extension"), {}),
        "chain_source=truth": (replace(base, chain_source="truth"), {}),
        "pos_l_lin=Table H2 (l41=2500)": (
            replace(base, pos_l_lin=ControllerConfig.preset("paper").pos_l_lin), {}),
        "pos_l_lin=H1 rule w=5 (l41=3125)": (
            replace(base, pos_l_lin=ControllerConfig.preset("paper_h1").pos_l_lin), {}),
        "drag_sign=-1 (plant and model)": (replace(base, model_drag_sign=-1.0),
                                           {"airframe": AirframeParams(drag_sign=-1.0)}),
        "initial_state=on reference, moving": (base, {"initial_state": moving}),
        "control_rate=1000 Hz": (base, {"control_rate_hz": 1000}),
        "observer_substeps=10": (replace(base, observer_substeps=10), {}),
        "observer=leso": (replace(base, observer_kind="leso"), {}),
        "observer=neso": (replace(base, observer_kind="neso"), {}),
    }
    out: dict[str, Any] = {"preset": preset, "paper_iae_m_s": PAPER_H3_IAE_M_S}
    for name, (cfg, kw) in variants.items():
        out[name] = _cosim(cfg, ref, **kw).iae_m_s
    return out


def scale_feso(config: ControllerConfig, factor: float) -> ControllerConfig:
    """Table H5 row: omega_1, omega_2, l_j2 (j = 1..5) and l_zk (k = 2, 4, 6) times ``factor``.

    The linear gains follow the bandwidth rule (H1): each is a power of omega, l_i1 ~
    omega^i, so scaling omega by f scales l_i1 by f^i. Applied to the *printed* gains
    this keeps Table H2's l_41 = 2500 as 2500 f^4 (it is 4 omega^4, not H1's 5 omega^4):
    the nominal row is the table itself; preset 'paper_h1' gives the pure H1 rule.
    """
    return replace(
        config,
        pos_l_lin=tuple(v * factor ** (i + 1) for i, v in enumerate(config.pos_l_lin)),
        pos_l_frac=tuple(v * factor for v in config.pos_l_frac),
        alt_l_lin=tuple(v * factor ** (i + 1) for i, v in enumerate(config.alt_l_lin)),
        alt_l_frac=tuple(v * factor for v in config.alt_l_frac),
    )


def scale_controller(config: ControllerConfig, factor: float) -> ControllerConfig:
    """Table H6 row: c_1..c_3, k5, k_s, c_z1, k_z (E4's gain) and k_sz times ``factor``."""
    return replace(config, **{f: getattr(config, f) * factor for f in H6_FIELDS})


def h4(preset: str = "paper") -> dict[str, Any]:
    """Tables H5 and H6: every row the paper prints, ours beside the paper's."""
    base = ControllerConfig.preset(preset)
    ref = H3Reference()
    nominal = _cosim(base, ref).iae_m_s
    table_h5 = []
    for f, paper in PAPER_TABLE_H5.items():
        iae = nominal if f == 1.0 else _cosim(scale_feso(base, f), ref).iae_m_s
        table_h5.append({"factor": f, "iae_m_s": iae, "paper_iae_m_s": paper})
    table_h6 = []
    for f, paper in PAPER_TABLE_H6.items():
        res = None if f == 1.0 else _cosim(scale_controller(base, f), ref)
        iae = nominal if res is None else res.iae_m_s
        table_h6.append({"factor": f, "iae_m_s": iae, "paper_iae_m_s": paper})
    return {"preset": preset, "table_h5_feso": table_h5, "table_h6_controller": table_h6,
            "h5_scaled": "omega_1, omega_2 (l_i1 ~ omega^i), l_j2, l_zk",
            "h6_scaled": ", ".join(H6_FIELDS)}


def h5(preset: str = "paper") -> dict[str, Any]:
    """H.5 circle (r = 3 m, 0.4 rad/s, z = 1 m, same gusts). The paper prints no number."""
    res = _cosim(ControllerConfig.preset(preset), CircleReference())
    return {"preset": preset, **_summary(res), "paper_iae_m_s": None, "_result": res}


def pid(preset: str = "paper", pid_config: PidConfig | None = None) -> dict[str, Any]:
    """Proposed controller vs the high-order PID baseline on H.3 and H.5 (same loop)."""
    cfg = CosimConfig(controller=ControllerConfig.preset(preset), **WIRE)
    out: dict[str, Any] = {"preset": preset}
    pc = pid_config or PidConfig(airframe=cfg.airframe)
    out["pid_omega_xy_z_psi_radps"] = [pc.omega_xy_radps, pc.omega_z_radps, pc.omega_psi_radps]
    for name, ref in (("h3", H3Reference()), ("h5", CircleReference())):
        prop = fly(FlatnessController, ref, cfg)
        base = fly(lambda _cfg: PidFlatController(pc), ref, cfg)
        out[name] = {
            "proposed": {k: v for k, v in prop.items() if not k.startswith("_")},
            "pid": {k: v for k, v in base.items() if not k.startswith("_")},
            "proposed_beats_pid": prop["iae_m_s"] < base["iae_m_s"],
            "_proposed": prop, "_pid": base,
        }
    out["paper_claim"] = "proposed: higher accuracy and faster convergence than high-order PID (Fig. H3)"
    return out


EXPERIMENTS: dict[str, Callable[..., dict[str, Any]]] = {
    "h2": h2, "h3": h3, "h4": h4, "h5": h5, "pid": pid,
}
