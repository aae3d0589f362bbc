"""Ground contact: the airframe rests on its legs at z = ground and never sinks through.

A unilateral constraint applied after every integration substep: when the body reaches
the ground moving down (or rests on it without enough thrust to lift), the vertical motion
stops, friction on the legs stops horizontal motion, and the legs level the body (roll,
pitch and all Euler rates zero, heading kept). Lift-off happens by itself as soon as the
thrust's vertical component exceeds gravity, because the next substep then moves z up.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class GroundParams:
    """Flat ground at ``ground_z_m`` (ENU up), home at the origin."""

    ground_z_m: float = 0.0
    hard_landing_mps: float = 1.0  # touchdown speeds above this are reported as hard landings


def apply_ground(state: list[float], params: GroundParams) -> float | None:
    """Clamp ``state`` (modified in place) to the ground.

    Returns the downward touchdown speed in m/s when the body is in contact (0.0 while
    resting), or None when airborne.
    """
    if state[2] > params.ground_z_m:
        return None
    touchdown_mps = -state[5] if state[5] < 0.0 else 0.0
    state[2] = params.ground_z_m
    if state[5] < 0.0:
        state[5] = 0.0
    state[3] = 0.0
    state[4] = 0.0
    state[6] = 0.0
    state[7] = 0.0
    state[9] = 0.0
    state[10] = 0.0
    state[11] = 0.0
    return touchdown_mps
