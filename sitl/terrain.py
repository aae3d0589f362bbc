"""Terrain under the vehicle: a seeded height field (sand ripples) for the rangefinder, pure.

The plant's contact model stays the flat ground of sitl/ground.py (the landing site is a flat
patch); this field is what the downward laser sees, so the estimator's flat-ground assumption
(Ingenuity flight 9: altitude oscillations over sand ripples) can be exercised.

Model (an assumption, not a measurement): h(x, y) = A sin(2 pi (x cos a + y sin a) / lambda + phi0)
+ A/3 sin(2 pi (x cos b + y sin b) / (lambda / 2.3) + phi1), the second term breaking the
periodicity; directions a, b and phases from the seed. A = 0 is flat ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class TerrainParams:
    ripple_amplitude_m: float = 0.02    # assumption: small ripples at the field (0 = flat)
    ripple_wavelength_m: float = 1.5    # assumption: decimetre-scale aeolian ripples are 0.5-3 m
    seed: int = 0


class Terrain:
    """h(x, y) in metres above the ENU origin's ground plane, and the laser ray's hit."""

    def __init__(self, params: TerrainParams) -> None:
        self.params = params
        rng = np.random.default_rng([params.seed, 0x7E44])
        a, b, self._p0, self._p1 = (float(v) for v in rng.uniform(0.0, 2.0 * math.pi, 4))
        lam = max(params.ripple_wavelength_m, 1e-6)
        k0, k1 = 2.0 * math.pi / lam, 2.0 * math.pi * 2.3 / lam
        self._k0 = (k0 * math.cos(a), k0 * math.sin(a))
        self._k1 = (k1 * math.cos(b), k1 * math.sin(b))
        self._amp = params.ripple_amplitude_m

    def height_m(self, x_m: float, y_m: float) -> float:
        if self._amp == 0.0:
            return 0.0
        k0, k1 = self._k0, self._k1
        return self._amp * (math.sin(k0[0] * x_m + k0[1] * y_m + self._p0)
                            + math.sin(k1[0] * x_m + k1[1] * y_m + self._p1) / 3.0)

    def ray_range_m(self, pos_enu_m: tuple[float, float, float],
                    dir_enu: tuple[float, float, float]) -> float:
        """Distance along the unit ray ``dir_enu`` (pointing down, d_z < 0) to the terrain; inf if none.

        Fixed-point iteration r <- (z - h(p + r d)) / -d_z: converges when the terrain slope
        along the ray is below the ray's elevation (true for ripples under a near-vertical beam).
        """
        x, y, z = pos_enu_m
        dx, dy, dz = dir_enu
        if dz >= -1e-3:
            return math.inf
        r = (z - self.height_m(x, y)) / -dz
        for _ in range(4):
            r = (z - self.height_m(x + r * dx, y + r * dy)) / -dz
        return r
