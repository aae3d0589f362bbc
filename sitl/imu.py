"""Simulated IMU (accelerometer + gyroscope) for HIL_SENSOR, pure and seeded.

Error model per axis (FRD body, as HIL_SENSOR carries it), sampled once per control period:
    meas = true + b + n,  n ~ N(0, sigma^2) white,  b(t+dt) = b(t) + N(0, rw^2 dt)  (random walk)
with the initial bias b(0) ~ N(0, b0^2), and an optional scale error (1 + s) per axis.

Figures: Ingenuity's flight IMU was a Bosch BMI-160 class cellphone part. Its datasheet gives
gyro noise 0.007 deg/s/sqrt(Hz) and accelerometer noise 180 ug/sqrt(Hz); at a 250 Hz sample rate
(125 Hz bandwidth) that is ~1.4e-3 rad/s and ~0.02 m/s^2 per sample. The initial biases (after
the on-ground calibration) and random walks below are assumptions of this stack, chosen one
order of magnitude above the datasheet's bias stability so the estimator's bias states matter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class ImuParams:
    accel_noise_mps2: float = 0.02          # white, per sample (datasheet density x sqrt(125 Hz))
    gyro_noise_radps: float = 1.4e-3
    accel_bias0_mps2: float = 0.02          # assumption: residual after calibration, 1 sigma
    gyro_bias0_radps: float = 2.0e-3        # assumption (~0.1 deg/s)
    accel_bias_rw_mps2_sqrts: float = 1.0e-3   # assumption
    gyro_bias_rw_radps_sqrts: float = 1.0e-4   # assumption
    scale_error: float = 0.0                # 1 sigma per axis (0 = none)
    seed: int = 0

    @staticmethod
    def ideal() -> ImuParams:
        return ImuParams(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class Imu:
    """One IMU. ``sample`` advances the bias random walks by ``dt_s`` and returns FRD readings."""

    def __init__(self, params: ImuParams) -> None:
        self.p = params
        self._rng = np.random.default_rng([params.seed, 0x1E0])
        r = self._rng
        self.accel_bias_frd = [float(v) * params.accel_bias0_mps2 for v in r.standard_normal(3)]
        self.gyro_bias_frd = [float(v) * params.gyro_bias0_radps for v in r.standard_normal(3)]
        self._accel_scale = [1.0 + float(v) * params.scale_error for v in r.standard_normal(3)]
        self._gyro_scale = [1.0 + float(v) * params.scale_error for v in r.standard_normal(3)]

    def sample(self, specific_force_frd: Vec3, rate_frd: Vec3, dt_s: float) -> tuple[Vec3, Vec3]:
        p = self.p
        n = self._rng.standard_normal(12).tolist()
        sa, sg = p.accel_bias_rw_mps2_sqrts * math.sqrt(dt_s), p.gyro_bias_rw_radps_sqrts * math.sqrt(dt_s)
        ab, gb = self.accel_bias_frd, self.gyro_bias_frd
        acc = [0.0, 0.0, 0.0]
        gyr = [0.0, 0.0, 0.0]
        for i in range(3):
            ab[i] += sa * n[6 + i]
            gb[i] += sg * n[9 + i]
            acc[i] = self._accel_scale[i] * specific_force_frd[i] + ab[i] + p.accel_noise_mps2 * n[i]
            gyr[i] = self._gyro_scale[i] * rate_frd[i] + gb[i] + p.gyro_noise_radps * n[3 + i]
        return (acc[0], acc[1], acc[2]), (gyr[0], gyr[1], gyr[2])
