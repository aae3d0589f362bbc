"""Simulated downward laser rangefinder (DISTANCE_SENSOR), pure and seeded.

Ingenuity flew a Garmin LIDAR-Lite v3: 0.05-40 m, +-2.5 cm accuracy above 1 m (datasheet).
Model: the beam points along the body's -z (FLU), so the range is measured along the tilted
axis to the terrain (sitl.terrain), from the sensor, which sits ``clearance_m`` above the body's
reference point along the body's up axis: with the vehicle resting on its legs (reference point
at the ground) it reads the clearance, so the laser sees the height from the ground up (0.13 m:
an assumption, the fuselage's underside on Ingenuity's legs; PX4 calls the same figure
EKF2_MIN_RNG). Reading = true range + N(0, sigma^2); outside [min, max] the sensor reports
max + 1 cm (too far) or min - 1 cm (too close: only with a clearance below the minimum, or
above a rock); MAVLink readers treat both as invalid. Dropouts are seeded
independent losses (probability per sample) and scheduled outage windows (no message).
The rate (50 Hz) is this stack's choice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.terrain import Terrain

MAV_DISTANCE_SENSOR_LASER = 0
MAV_SENSOR_ROTATION_PITCH_270 = 25  # facing down


@dataclass(frozen=True, slots=True)
class RangefinderParams:
    rate_hz: int = 50
    min_m: float = 0.1
    max_m: float = 40.0
    noise_m: float = 0.02              # datasheet accuracy +-2.5 cm, taken as 1 sigma 2 cm
    dropout_prob: float = 0.0          # per sample, seeded
    outages_s: tuple[tuple[float, float], ...] = ()   # (start, duration) windows with no message
    seed: int = 0
    clearance_m: float = 0.13          # sensor above the legs' feet, resting (module docstring)


class Rangefinder:
    def __init__(self, params: RangefinderParams, terrain: Terrain) -> None:
        self.p = params
        self.terrain = terrain
        self._rng = np.random.default_rng([params.seed, 0x1A5])

    def measure(self, t_s: float, pos_enu_m: tuple[float, float, float],
                down_enu: tuple[float, float, float]) -> float | None:
        """Range in metres (None = no message this sample: dropout or outage)."""
        p = self.p
        n, u = self._rng.standard_normal(), self._rng.random()  # always drawn: streams stay aligned
        if u < p.dropout_prob or any(t0 <= t_s < t0 + d for t0, d in p.outages_s):
            return None
        c = p.clearance_m
        r = self.terrain.ray_range_m((pos_enu_m[0] - c * down_enu[0], pos_enu_m[1] - c * down_enu[1],
                                      pos_enu_m[2] - c * down_enu[2]), down_enu)
        if not math.isfinite(r) or r > p.max_m:
            return p.max_m + 0.01
        if r < p.min_m:
            return p.min_m - 0.01
        return max(p.min_m, r + p.noise_m * float(n))
