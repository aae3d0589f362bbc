"""The co-simulation's timing contract (gcs_tools.research.cosim) as one compiled loop.

For the flights a campaign flies (docs/campaigns.md, "Speed"): the MAVLink wire's float32 numerics,
the paper's controller with the envelope off, no ground, no navigation sensors, an open-loop
reference (h3, h5), NoGust / SinusoidalGust / StochasticMarsGust. The loop calls the project's own
pure functions, compiled unchanged by gcs_tools.research.jit: ``sitl.plant.rk4_core`` (what
``sitl.simulator.advance`` steps), ``autopilot.control.controller.control_step`` (what
``FlatnessController.update`` runs), ``wire_codec.wire_state_values`` (what ``wire_state_codec``
runs) and the gusts' ``sinusoidal_accel`` / ``grid_point`` / ``lerp3``. It gives
:func:`gcs_tools.research.cosim.run_cosim`'s numbers bit for bit (tests/unit/test_cosim_compiled.py).

Anything unusual leaves the compiled path: :func:`run_compiled` returns None (and the caller flies
the flight with ``run_cosim``) for a configuration it does not cover, and also when the flight
meets a controller fault, a non-finite value or an exception (the Python code's own fault path and
exceptions then decide, exactly as in the two processes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import fields
from functools import lru_cache
from typing import Any

import numpy as np

from autopilot.control.controller import FlatnessController, control_step
from gcs_tools.research.cosim import CosimConfig, CosimResult, ReferenceLike, result_from_arrays
from gcs_tools.research.wire_codec import f32, wire_command_codec, wire_state_codec, wire_state_values
from marscoax_base.frames import tilt_rad
from sitl.gusts import NoGust, SinusoidalGust, StochasticMarsGust, grid_point, lerp3, sinusoidal_accel
from sitl.plant import hover_state, rk4_core

OK = 0
LEFT = 1  # the flight left the compiled path (fault, non-finite value): fly it with run_cosim

GUST_NONE, GUST_SINE, GUST_TABLE = 0, 1, 2


def gust_at(kind: int, amp: tuple[float, float, float], freq: tuple[float, float, float], table: np.ndarray,
            grid_dt_s: float, chunk_len: int, t_s: float) -> tuple[float, float, float]:
    """The gust models' accel_enu_mps2 (sitl.gusts) by kind, for the compiled loop."""
    if kind == GUST_SINE:
        return sinusoidal_accel(amp, freq, t_s)
    if kind == GUST_TABLE:
        ci, j, frac = grid_point(t_s, grid_dt_s, chunk_len)
        return lerp3(table[ci, 0], table[ci, 1], table[ci, 2], j, frac)
    return (0.0, 0.0, 0.0)


def flight_loop(s: tuple[float, ...], n_steps: int, n_sub: int, pr: int, cr: int, g: float,
                kd: tuple[float, ...], gust_kind: int, amp: tuple[float, float, float],
                freq: tuple[float, float, float], table: np.ndarray, grid_dt_s: float, chunk_len: int,
                prm: tuple[Any, ...], st: tuple[Any, ...], refs: np.ndarray, div: tuple[float, float, float, float],
                zoh: tuple[float, ...], out_state: np.ndarray, out_u: np.ndarray, out_gust: np.ndarray
                ) -> tuple[Any, ...]:
    """cosim.run_cosim's loop (its module docstring) for the configurations above; fills the
    out_* arrays row k at t_k. Returns (status, iae x/y/z, faults, saturated steps, max tilt rad,
    final state)."""
    xh, yh, zh, tau_f, tau_fd, cf, af, fresh = st
    dt_c = 1.0 / cr
    h = 1.0 / pr
    k_x, k_y, k_z, k_phi, k_theta, k_psi = kd
    iae_x = 0.0
    iae_y = 0.0
    iae_z = 0.0
    faults = 0
    sat = 0
    max_tilt = 0.0
    last_t = -1.0  # the time of last_d (none yet: every t here is >= 0)
    last_d = (0.0, 0.0, 0.0)
    for k in range(n_steps):
        t = k / cr
        pos, vel, eul, rates = wire_state_values(s)
        rx = (refs[k, 0], refs[k, 1], refs[k, 2], refs[k, 3], refs[k, 4])
        ry = (refs[k, 5], refs[k, 6], refs[k, 7], refs[k, 8], refs[k, 9])
        rz = (refs[k, 10], refs[k, 11], refs[k, 12])
        rpsi = (refs[k, 13], refs[k, 14], refs[k, 15])
        (status, cmd, xh, yh, zh, tau_f, tau_fd, cf, af, fresh, _env, code, rec) = control_step(
            prm, xh, yh, zh, tau_f, tau_fd, cf, af, fresh, pos[0], pos[1], pos[2], vel[0], vel[1], vel[2],
            eul[0], eul[1], eul[2], rates[0], rates[1], rates[2], rx, ry, rz, rpsi, dt_c, zoh)
        if status != 0:
            return (LEFT, iae_x, iae_y, iae_z, faults, sat, max_tilt, s)
        for v in rec:
            if not math.isfinite(v):
                return (LEFT, iae_x, iae_y, iae_z, faults, sat, max_tilt, s)
        if code:
            faults += 1
        u = (f32(cmd[0]) / div[0], f32(cmd[1]) / div[1], f32(cmd[2]) / div[2], f32(cmd[3]) / div[3])
        iae_x += abs(rx[0] - pos[0]) * dt_c
        iae_y += abs(ry[0] - pos[1]) * dt_c
        iae_z += abs(rz[0] - pos[2]) * dt_c
        if rec[2] or rec[3] or rec[4] or rec[5] or rec[6]:
            sat += 1
        for i in range(12):
            out_state[k, i] = s[i]
        for i in range(4):
            out_u[k, i] = u[i]
        # the gust is a function of t alone: a time asked for again (t_k is substep 0's start, and
        # a substep's end is often the next one's start, bit for bit) takes the value already had
        gk = last_d if t == last_t else gust_at(gust_kind, amp, freq, table, grid_dt_s, chunk_len, t)
        out_gust[k, 0] = gk[0]
        out_gust[k, 1] = gk[1]
        out_gust[k, 2] = gk[2]
        last_t, last_d = t, gk
        max_tilt = max(max_tilt, tilt_rad(s[6], s[7]))
        for j in range(n_sub):
            ts = (k * n_sub + j) / pr
            d0 = last_d if ts == last_t else gust_at(gust_kind, amp, freq, table, grid_dt_s, chunk_len, ts)
            dm = gust_at(gust_kind, amp, freq, table, grid_dt_s, chunk_len, ts + 0.5 * h)
            last_t = ts + h
            d1 = last_d = gust_at(gust_kind, amp, freq, table, grid_dt_s, chunk_len, last_t)
            s = rk4_core(s, u[0], u[1], u[2], u[3], d0[0], d0[1], d0[2], dm[0], dm[1], dm[2], d1[0], d1[1], d1[2],
                         h, g, k_x, k_y, k_z, k_phi, k_theta, k_psi)
        for v in s:
            if not math.isfinite(v):
                return (LEFT, iae_x, iae_y, iae_z, faults, sat, max_tilt, s)
    return (OK, iae_x, iae_y, iae_z, faults, sat, max_tilt, s)


def unsupported(config: CosimConfig, reference: Any) -> str | None:
    """Why the compiled loop cannot fly this flight (None: it can)."""
    if config.state_codec is not wire_state_codec or config.command_codec is not wire_command_codec:
        return "codecs other than the MAVLink wire's"
    if config.make_controller is not None or config.controller.envelope != "off":
        return "a controller other than FlatnessController with the envelope off"
    if config.nav_sensors is not None or config.ground is not None:
        return "navigation sensors or ground contact"
    if getattr(reference, "update", None) is not None:
        return "a closed-loop reference (mission navigator)"
    if type(config.gust) not in (NoGust, SinusoidalGust, StochasticMarsGust):
        return f"gust model {type(config.gust).__name__}"
    if config.keep_records:
        return "controller records (keep_records)"
    if config.plant_rate_hz % config.control_rate_hz:
        return "plant rate not a multiple of the control rate"
    return None


_GUST_TABLES: dict[tuple[Any, ...], np.ndarray] = {}
GUST_TABLES_KEPT = 8


def gust_table(gust: StochasticMarsGust, duration_s: float) -> np.ndarray:
    """``gust.table(duration_s)``, kept for this process's next flights with the same gust (a gust is
    a function of its fields alone): a campaign that flies one gust seed under several presets or
    gain scales computes its table once per worker (the runner puts such flights side by side)."""
    key = (*(getattr(gust, f.name) for f in fields(gust) if f.init), duration_s)
    got = _GUST_TABLES.get(key)
    if got is None:
        if len(_GUST_TABLES) >= GUST_TABLES_KEPT:
            del _GUST_TABLES[next(iter(_GUST_TABLES))]
        got = _GUST_TABLES[key] = gust.table(duration_s)  # (the loop only reads it)
    return got


@lru_cache(maxsize=16)
def _reference_table(reference: Any, n_steps: int, cr: int) -> np.ndarray:
    """reference.sample(t_k) for every control step, one row (x 0..4, y 0..4, z 0..2, psi 0..2) each."""
    rows = []
    for k in range(n_steps):
        r = reference.sample(k / cr)
        rows.append((*r.x_m, *r.y_m, *r.z_m, *r.psi_rad))
    return np.asarray(rows, dtype=float).reshape(-1, 16)


def run_compiled(config: CosimConfig, reference: ReferenceLike,
                 command_divisors: Sequence[float] = (1.0, 1.0, 1.0, 1.0)) -> CosimResult | None:
    """``run_cosim(config, reference)`` through the compiled loop, or None when the compiled path
    does not cover the flight (``unsupported``) or the flight left it (a fault, a non-finite value,
    an exception): then fly it with ``run_cosim``. ``command_divisors``: the plant receives the
    wire's command divided by these (the campaign's mass and inertia dispersions)."""
    from gcs_tools.research.jit import compiled

    if unsupported(config, reference) is not None:
        return None
    cr = int(config.control_rate_hz)
    pr = int(config.plant_rate_hz)
    n_sub = pr // cr
    duration = reference.duration_s if config.duration_s is None else config.duration_s
    n_steps = int(round(duration * cr))
    air = config.airframe
    gust = config.gust
    s0 = [float(v) for v in (config.initial_state if config.initial_state is not None
                             else hover_state(reference.start_position_enu_m))]
    ctrl = FlatnessController(config.controller)
    ctrl.reset(wire_state_codec(s0, 0.0))
    table = np.zeros((1, 3, 2))
    amp = freq = (0.0, 0.0, 0.0)
    grid_dt, chunk_len = 1.0, 1
    if isinstance(gust, SinusoidalGust):
        kind = GUST_SINE
        amp = tuple(float(v) for v in gust.amp_enu_mps2)  # type: ignore[assignment]
        freq = tuple(float(v) for v in gust.freq_enu_radps)  # type: ignore[assignment]
    elif isinstance(gust, StochasticMarsGust):
        kind = GUST_TABLE
        table = gust_table(gust, n_steps / cr)  # what the loop reads: t in [0, n_steps / cr]
        grid_dt, chunk_len = float(gust.grid_dt_s), int(gust.chunk_len)
    else:
        kind = GUST_NONE
    refs = _reference_table(reference, n_steps, cr)  # type: ignore[arg-type]  # frozen dataclasses
    out_state = np.empty((n_steps, 12))
    out_u = np.empty((n_steps, 4))
    out_gust = np.empty((n_steps, 3))
    try:
        status, ix, iy, iz, faults, sat, max_tilt, s = compiled(flight_loop)(
            tuple(s0), n_steps, n_sub, pr, cr, float(air.g_mps2), tuple(float(v) for v in air.effective_damping()),
            kind, amp, freq, table, grid_dt, chunk_len, ctrl.step_params, ctrl.step_state(), refs,
            tuple(float(v) for v in command_divisors), ctrl.filter_matrix(1.0 / cr), out_state, out_u, out_gust)
    except (ArithmeticError, ValueError):
        return None  # the Python flight raises it (or handles it) itself
    if status != OK:
        return None
    ts = np.arange(n_steps) / cr
    return result_from_arrays(ts, out_state, refs[:, [0, 5, 10]].copy(), out_u, out_gust, None, (ix, iy, iz),
                              int(faults), int(sat), list(s), air, max_tilt_rad=float(max_tilt))
