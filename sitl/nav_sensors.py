"""The navigation sensor suite of one vehicle: IMU, laser rangefinder and visual odometry, pure.

One call per control step turns the truth (plant state and acceleration) into the MAVLink
messages the estimator reads (the IMU's truth: the mean specific force and rates over the interval
since the previous call, sitl.sensors.interval_imu_frd), in the order the simulator sends them: HIL_SENSOR (every step),
DISTANCE_SENSOR (at the rangefinder's rate), ODOMETRY with MAV_ESTIMATOR_TYPE_VIO (the frames
the camera model delivers now). The SITL process and the in-process co-simulation
(gcs_tools.research) both call this, so both see the same numbers for the same seed. Each
sensor owns its seeded generator (sitl.imu, sitl.rangefinder, sitl.vio, sitl.terrain).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from sitl.hil_encode import ned_euler_from_enu, quat_from_euler_zyx
from sitl.imu import Imu, ImuParams
from sitl.rangefinder import MAV_DISTANCE_SENSOR_LASER, MAV_SENSOR_ROTATION_PITCH_270, Rangefinder, RangefinderParams
from sitl.sensors import SensorParams, hil_sensor_fields, interval_imu_frd
from sitl.terrain import Terrain, TerrainParams
from sitl.vio import MAV_ESTIMATOR_TYPE_VIO, MAV_FRAME_LOCAL_NED, Vio, VioFrame, VioParams

_BIG_VAR = 1.0e4  # covariance of a component the sensor does not measure


@dataclass(frozen=True, slots=True)
class NavSensorConfig:
    imu: ImuParams = field(default_factory=ImuParams)
    rangefinder: RangefinderParams = field(default_factory=RangefinderParams)
    vio: VioParams = field(default_factory=VioParams)
    terrain: TerrainParams = field(default_factory=TerrainParams)

    def seeded(self, seed: int) -> NavSensorConfig:
        """The same models with every sensor's generator derived from ``seed``."""
        return NavSensorConfig(replace(self.imu, seed=seed), replace(self.rangefinder, seed=seed),
                               replace(self.vio, seed=seed), replace(self.terrain, seed=seed))


class NavSensors:
    def __init__(self, cfg: NavSensorConfig, sensor_params: SensorParams) -> None:
        self.cfg = cfg
        self.sensor_params = sensor_params
        self.imu = Imu(cfg.imu)
        self.terrain = Terrain(cfg.terrain)
        self.rangefinder = Rangefinder(cfg.rangefinder, self.terrain)
        self.vio = Vio(cfg.vio)
        self._last_imu_us: int | None = None
        self._last_state: list[float] | None = None

    def messages(self, mav: Any, state: list[float], accel_enu_mps2: tuple[float, float, float],
                 t_us: int, rng: Any = None) -> list[Any]:
        """The encoded (not packed) MAVLink messages of this control step, in sending order."""
        dt_s = 0.0 if self._last_imu_us is None else (t_us - self._last_imu_us) / 1e6
        self._last_imu_us = t_us
        prev, self._last_state = self._last_state, list(state)
        # the interval means since the last sample (an integrating IMU); the first sample: instantaneous
        true = interval_imu_frd(prev, state, dt_s, self.sensor_params.g_mps2) if prev is not None and dt_s > 0 else None
        out = [mav.hil_sensor_encode(**hil_sensor_fields(state, accel_enu_mps2, t_us, self.sensor_params,
                                                         rng, self.imu, dt_s, true))]
        rf = self.cfg.rangefinder
        if t_us * rf.rate_hz % 1_000_000 == 0:
            r = self.rangefinder.measure(t_us / 1e6, (state[0], state[1], state[2]), _down_enu(state))
            if r is not None:
                out.append(mav.distance_sensor_encode(**distance_sensor_fields(r, t_us, rf)))
        for frame in self.vio.step(t_us, state):
            out.append(mav.odometry_encode(**vio_odometry_fields(frame)))
        return out


def _down_enu(s: list[float]) -> tuple[float, float, float]:
    """The body's -z axis (FLU) in ENU: minus the third column of R(phi, theta, psi) of (A1)."""
    cph, sph, cth, sth, cps, sps = (math.cos(s[6]), math.sin(s[6]), math.cos(s[7]), math.sin(s[7]),
                                    math.cos(s[8]), math.sin(s[8]))
    return (-(cps * sth * cph + sps * sph), -(sps * sth * cph - cps * sph), -(cth * cph))


def distance_sensor_fields(range_m: float, t_us: int, p: RangefinderParams) -> dict[str, object]:
    """DISTANCE_SENSOR (132): cm, downward laser; out-of-range readings are sent as they are."""
    cm = int(max(0, min(65534, round(range_m * 100.0))))
    valid = p.min_m <= range_m <= p.max_m
    return {
        "time_boot_ms": t_us // 1000, "min_distance": int(round(p.min_m * 100)),
        "max_distance": int(round(p.max_m * 100)), "current_distance": cm,
        "type": MAV_DISTANCE_SENSOR_LASER, "id": 0, "orientation": MAV_SENSOR_ROTATION_PITCH_270,
        "covariance": int(min(254, round((p.noise_m * 100.0) ** 2))),
        "horizontal_fov": 0.0, "vertical_fov": 0.0, "quaternion": [0.0, 0.0, 0.0, 0.0],
        "signal_quality": 100 if valid else 1,
    }


def _cov21(diag: tuple[float, ...]) -> list[float]:
    """Upper triangle (row-major, 21 values) of a 6x6 covariance with the given diagonal."""
    out = [0.0] * 21
    for i, k in enumerate((0, 6, 11, 15, 18, 20)):
        out[k] = diag[i]
    return out


def vio_odometry_fields(f: VioFrame) -> dict[str, object]:
    """ODOMETRY (331) from the camera: NED pose/velocity, covariances, reset_counter, quality."""
    x, y, _ = f.pos_enu_m
    vx, vy, _ = f.vel_enu_mps
    nan = math.nan
    q = quat_from_euler_zyx(*ned_euler_from_enu(*f.euler_rad))
    if not f.valid:  # featureless: the camera runs but has no fix
        x = y = vx = vy = nan
    hv = f.heading_sd_rad ** 2
    return {
        "time_usec": f.stamp_us, "frame_id": MAV_FRAME_LOCAL_NED, "child_frame_id": MAV_FRAME_LOCAL_NED,
        "x": y, "y": x, "z": nan, "q": list(q),
        "vx": vy, "vy": vx, "vz": nan,
        "rollspeed": nan, "pitchspeed": nan, "yawspeed": nan,
        "pose_covariance": _cov21((f.pos_sd_m ** 2, f.pos_sd_m ** 2, _BIG_VAR, hv, hv, hv)),
        "velocity_covariance": _cov21((f.vel_sd_mps ** 2, f.vel_sd_mps ** 2, _BIG_VAR,
                                       _BIG_VAR, _BIG_VAR, _BIG_VAR)),
        "reset_counter": f.reset_counter, "estimator_type": MAV_ESTIMATOR_TYPE_VIO,
        "quality": 100 if f.valid else 0,
    }
