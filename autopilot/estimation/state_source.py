"""The controller's state source: decoded truth, optionally degraded by seeded noise and latency.

The interface (``observe(truth) -> VehicleState``) leaves room for an estimator fed by
HIL_SENSOR/HIL_GPS later; today the paper's full-state assumption holds by default.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from autopilot.ap_config import StateSourceConfig
from autopilot.records import VehicleState


class StateSource:
    def __init__(self, cfg: StateSourceConfig) -> None:
        self.cfg = cfg
        self._noisy = any(v > 0.0 for v in (cfg.pos_noise_m, cfg.vel_noise_mps, cfg.att_noise_rad,
                                            cfg.rate_noise_radps))
        self._rng = np.random.default_rng(cfg.seed)
        self._queue: deque[VehicleState] = deque()

    def reset(self) -> None:
        self._queue.clear()
        self._rng = np.random.default_rng(self.cfg.seed)

    def observe(self, truth: VehicleState) -> VehicleState:
        s = truth
        if self._noisy:
            c = self.cfg
            n = self._rng.standard_normal(12)

            def add(v: tuple[float, float, float], sd: float, i: int) -> tuple[float, float, float]:
                return (v[0] + sd * n[i], v[1] + sd * n[i + 1], v[2] + sd * n[i + 2])

            s = VehicleState(truth.t_s, add(truth.pos_enu_m, c.pos_noise_m, 0),
                             add(truth.vel_enu_mps, c.vel_noise_mps, 3),
                             add(truth.euler_rad, c.att_noise_rad, 6),
                             add(truth.euler_rate_radps, c.rate_noise_radps, 9))
        if self.cfg.latency_steps <= 0:
            return s
        self._queue.append(s)
        if len(self._queue) > self.cfg.latency_steps:
            return self._queue.popleft()
        return self._queue[0]
