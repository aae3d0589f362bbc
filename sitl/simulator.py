"""The simulated world, pure: airframe (A1) + gusts + ground, advanced one control period at a time.

This is the one place that fixes the discretisation shared by the SITL process and the
in-process co-simulation (gcs_tools/research/cosim.py): a control period of ``n_substeps`` RK4
steps of ``dt_s`` each, input held, substep k starting at ``t_s + k * dt_s``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from marscoax_base.airframe import AirframeParams
from sitl.ground import GroundParams, apply_ground
from sitl.gusts import SinusoidalGust, sinusoidal_accel
from sitl.plant import Gust, derivative, rk4_core, rk4_step


def advance(state: list[float], u: tuple[float, ...], first_substep: int, n_substeps: int,
            plant_rate_hz: int, params: AirframeParams, gust: Gust,
            ground: GroundParams | None = None, core: Callable[..., tuple[float, ...]] | None = None
            ) -> list[float]:
    """Integrate (A1) over one control period: ``n_substeps`` RK4 steps of 1/plant_rate_hz, u held.

    Substep j starts at t = (first_substep + j) / plant_rate_hz: computed from integers, so
    the SITL and the co-simulation evaluate gusts at bit-identical times. With ``ground``
    given, the ground constraint is applied after every substep. ``core``: see ``rk4_step``.
    """
    dt_s = 1.0 / plant_rate_hz
    for j in range(n_substeps):
        state = rk4_step(state, u, (first_substep + j) / plant_rate_hz, dt_s, params, gust, core)
        if ground is not None and state[2] <= ground.ground_z_m:
            apply_ground(state, ground)
    return state


def advance_sine(state: list[float], u: tuple[float, ...], first_substep: int, n_substeps: int,
                 plant_rate_hz: int, params: AirframeParams, gust: SinusoidalGust,
                 ground: GroundParams | None, period: Callable[..., tuple[Any, ...]]) -> list[float]:
    """``advance`` for a ``SinusoidalGust`` through ``sine_period`` (or its compiled twin, the SITL's
    ``World.period``): the same substeps, times, gust samples and ground, in runs between contacts."""
    k_x, k_y, k_z, k_phi, k_theta, k_psi = params.effective_damping()
    ground_z = ground.ground_z_m if ground is not None else -math.inf
    j = 0
    while j < n_substeps:
        s, done = period(tuple(state), u[0], u[1], u[2], u[3], first_substep + j, n_substeps - j, plant_rate_hz,
                         gust.amp_enu_mps2, gust.freq_enu_radps, params.g_mps2, k_x, k_y, k_z, k_phi, k_theta,
                         k_psi, ground_z)
        state = list(s)
        j += done
        if ground is not None and state[2] <= ground_z:
            apply_ground(state, ground)
    return state


def sine_period(s: tuple[float, ...], u1: float, u2: float, u3: float, u4: float, first: int, n: int, pr: int,
                amp: tuple[float, float, float], freq: tuple[float, float, float], g: float, k_x: float,
                k_y: float, k_z: float, k_phi: float, k_theta: float, k_psi: float, ground_z: float
                ) -> tuple[tuple[float, ...], int]:
    """Up to ``n`` of ``rk4_step``'s substeps from substep ``first`` under a sinusoidal gust
    (``sinusoidal_accel`` at the stage times ``rk4_step`` uses), pure: stops after a substep that
    ends at or below ``ground_z`` (the caller applies the ground). Returns (state, substeps done).
    One loop, so the SITL compiles a whole control period at once (docs/design.md §4.1)."""
    h = 1.0 / pr
    for j in range(n):
        t = (first + j) / pr
        d0 = sinusoidal_accel(amp, freq, t)
        dm = sinusoidal_accel(amp, freq, t + 0.5 * h)
        d1 = sinusoidal_accel(amp, freq, t + h)
        s = rk4_core(s, u1, u2, u3, u4, d0[0], d0[1], d0[2], dm[0], dm[1], dm[2], d1[0], d1[1], d1[2], h, g,
                     k_x, k_y, k_z, k_phi, k_theta, k_psi)
        if s[2] <= ground_z:
            return s, j + 1
    return s, n


def coordinate_accel_enu_mps2(state: list[float], u: tuple[float, float, float, float], t_s: float,
                              params: AirframeParams, gust: Gust,
                              ground: GroundParams | None = None) -> tuple[float, float, float]:
    """Coordinate acceleration of the body (A1) at ``t_s`` under ``u``; zero while resting on ``ground``."""
    if ground is not None and state[2] <= ground.ground_z_m and state[5] <= 0.0:
        return (0.0, 0.0, 0.0)
    d = derivative(state, u, gust.accel_enu_mps2(t_s), params)
    return (d[3], d[4], d[5])


def finite_state(state: tuple[float, ...]) -> bool:
    """A plant step's result is all finite (what the compiled twin's result must be to be kept:
    where numba gives inf or NaN, CPython's math may have raised; marscoax_base.jit.HotPath)."""
    return math.isfinite(sum(state))


def finite_period(out: tuple[tuple[float, ...], int]) -> bool:
    """``sine_period``'s state all finite (``finite_state``)."""
    return math.isfinite(sum(out[0]))


def sample_period_args(world: World) -> tuple[Any, ...]:
    """Arguments of ``sine_period`` with the types ``advance_sine`` passes (to build its twin)."""
    gust = world.gust
    amp, freq = ((gust.amp_enu_mps2, gust.freq_enu_radps) if isinstance(gust, SinusoidalGust)
                 else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    k = world.params.effective_damping()
    return (tuple(float(v) for v in world.state), *(0.0,) * 4, 0, 4, 1000, tuple(float(v) for v in amp),
            tuple(float(v) for v in freq), float(world.params.g_mps2), *(float(v) for v in k), -math.inf)


def sample_core_args(world: World) -> tuple[Any, ...]:
    """Arguments of ``rk4_core`` with the types ``rk4_step`` passes (to build its compiled twin)."""
    k = world.params.effective_damping()
    return (tuple(float(v) for v in world.state), *(0.0,) * 13, 0.001, float(world.params.g_mps2),
            *(float(v) for v in k))


@dataclass(slots=True)
class World:
    """Mutable world state of one simulated vehicle (the SITL process owns one)."""

    state: list[float]
    params: AirframeParams
    gust: Gust
    ground: GroundParams = field(default_factory=GroundParams)
    t_us: int = 0
    last_touchdown_mps: float = 0.0
    max_touchdown_mps: float = 0.0     # the fastest touchdown so far (downward m/s just before contact)
    hard_landings: int = 0
    # what computes sitl.plant.rk4_core: None for the function itself, or its compiled twin
    # (marscoax_base.jit.HotPath, the same numbers to the bit; the SITL process sets it)
    core: Callable[..., tuple[float, ...]] | None = None
    # with a SinusoidalGust: what computes sine_period (its compiled twin), a whole period per call
    period: Callable[..., tuple[Any, ...]] | None = None

    def step(self, u: tuple[float, float, float, float], step_us: int, plant_rate_hz: int) -> None:
        """Advance one control period of ``step_us`` microseconds (a whole number of plant steps)."""
        n_substeps = step_us * plant_rate_hz // 1_000_000
        first = self.t_us * plant_rate_hz // 1_000_000
        was_airborne = self.state[2] > self.ground.ground_z_m
        vz_before = self.state[5]
        if self.period is not None and isinstance(self.gust, SinusoidalGust):
            self.state = advance_sine(self.state, u, first, n_substeps, plant_rate_hz, self.params, self.gust,
                                      self.ground, self.period)
        else:
            self.state = advance(self.state, u, first, n_substeps, plant_rate_hz, self.params, self.gust,
                                 self.ground, self.core)
        if was_airborne and self.state[2] <= self.ground.ground_z_m:
            self.last_touchdown_mps = max(0.0, -vz_before)
            self.max_touchdown_mps = max(self.max_touchdown_mps, self.last_touchdown_mps)
            if self.last_touchdown_mps > self.ground.hard_landing_mps:
                self.hard_landings += 1
        self.t_us += step_us

    @property
    def on_ground(self) -> bool:
        return self.state[2] <= self.ground.ground_z_m

    def accel_enu_mps2(self, u: tuple[float, float, float, float]) -> tuple[float, float, float]:
        """Coordinate acceleration of the body now (zero while resting on the ground)."""
        return coordinate_accel_enu_mps2(self.state, u, self.t_us / 1e6, self.params, self.gust, self.ground)
