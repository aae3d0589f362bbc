"""The simulated world, pure: airframe (A1) + gusts + ground, advanced one control period at a time.

This is the one place that fixes the discretisation shared by the SITL process and the
in-process co-simulation (gcs_tools/research/cosim.py): a control period of ``n_substeps`` RK4
steps of ``dt_s`` each, input held, substep k starting at ``t_s + k * dt_s``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from marscoax_base.airframe import AirframeParams
from sitl.ground import GroundParams, apply_ground
from sitl.plant import Gust, derivative, rk4_step


def advance(state: list[float], u: tuple[float, ...], first_substep: int, n_substeps: int,
            plant_rate_hz: int, params: AirframeParams, gust: Gust,
            ground: GroundParams | None = None) -> list[float]:
    """Integrate (A1) over one control period: ``n_substeps`` RK4 steps of 1/plant_rate_hz, u held.

    Substep j starts at t = (first_substep + j) / plant_rate_hz: computed from integers, so
    the SITL and the co-simulation evaluate gusts at bit-identical times. With ``ground``
    given, the ground constraint is applied after every substep.
    """
    dt_s = 1.0 / plant_rate_hz
    for j in range(n_substeps):
        state = rk4_step(state, u, (first_substep + j) / plant_rate_hz, dt_s, params, gust)
        if ground is not None and state[2] <= ground.ground_z_m:
            apply_ground(state, ground)
    return state


def coordinate_accel_enu_mps2(state: list[float], u: tuple[float, float, float, float], t_s: float,
                              params: AirframeParams, gust: Gust,
                              ground: GroundParams | None = None) -> tuple[float, float, float]:
    """Coordinate acceleration of the body (A1) at ``t_s`` under ``u``; zero while resting on ``ground``."""
    if ground is not None and state[2] <= ground.ground_z_m and state[5] <= 0.0:
        return (0.0, 0.0, 0.0)
    d = derivative(state, u, gust.accel_enu_mps2(t_s), params)
    return (d[3], d[4], d[5])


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

    def step(self, u: tuple[float, float, float, float], step_us: int, plant_rate_hz: int) -> None:
        """Advance one control period of ``step_us`` microseconds (a whole number of plant steps)."""
        n_substeps = step_us * plant_rate_hz // 1_000_000
        first = self.t_us * plant_rate_hz // 1_000_000
        was_airborne = self.state[2] > self.ground.ground_z_m
        vz_before = self.state[5]
        self.state = advance(self.state, u, first, n_substeps, plant_rate_hz, self.params, self.gust,
                             self.ground)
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
