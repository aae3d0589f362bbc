"""Simulated sensors: HIL_SENSOR (IMU, baro, mag) and HIL_GPS field values, with optional seeded noise.

Mars specifics, stated as assumptions:
- Barometer: isothermal atmosphere with surface pressure 6.5 hPa at the home elevation
  (Jezero, Perseverance MEDA typical) and scale height 11.1 km; temperature 223 K.
- Magnetometer: Mars has no global dynamo field; crustal fields near Jezero are weak. A
  fixed nominal local field of 300 nT (0.003 gauss) pointing north, dipping 45 deg down, is
  reported so that magnetometer code paths see a non-zero vector. Heading comes from the
  truth state, not from this field.
- HIL_GPS: Mars has no GNSS. The areographic fix stands in for a navigation fix (Ingenuity
  used visual odometry); it is the standard HIL interface ground stations understand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from marscoax_base.frames import quat_from_euler_zyx
from marscoax_base.geo import GeoPoint, enu_to_geo, to_e7
from marscoax_base.numeric import clamp_i16, clamp_i32
from sitl.hil_encode import body_rates_flu
from sitl.imu import Imu

# HIL_SENSOR fields_updated bits: acc(0-2), gyro(3-5), mag(6-8), abs_p(9), diff_p(10), p_alt(11), temp(12)
FIELDS_ALL = 0x1FFF
# The barometer is meaningless for flight at Mars' ~6 hPa (a metre of height is ~0.6 Pa): its
# fields stay in the message (values as the model gives them) but their bits are cleared.
FIELDS_NO_BARO = FIELDS_ALL & ~0x0E00


@dataclass(frozen=True, slots=True)
class SensorParams:
    """Noise standard deviations (0 = noise-free) and the Mars constants above."""

    accel_noise_mps2: float = 0.0
    gyro_noise_radps: float = 0.0
    baro_noise_hpa: float = 0.0
    gps_noise_m: float = 0.0
    surface_pressure_hpa: float = 6.5
    scale_height_m: float = 11_100.0
    temperature_degc: float = -50.0
    mag_field_ned_gauss: tuple[float, float, float] = (0.00212, 0.0, 0.00212)
    g_mps2: float = 3.71


def _rot_enu_from_flu(phi: float, theta: float, psi: float) -> tuple[tuple[float, ...], ...]:
    cph, sph, cth, sth, cps, sps = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                                    math.cos(psi), math.sin(psi))
    return ((cps * cth, cps * sth * sph - sps * cph, cps * sth * cph + sps * sph),
            (sps * cth, sps * sth * sph + cps * cph, sps * sth * cph - cps * sph),
            (-sth, cth * sph, cth * cph))


def _to_body(r: tuple[tuple[float, ...], ...], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """R^T v: world (ENU) vector in the FLU body frame."""
    return (r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
            r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
            r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2])


def true_imu_frd(state: list[float], accel_enu_mps2: tuple[float, float, float],
                 g_mps2: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Ideal specific force (m/s^2) and body rates (rad/s), both FRD, of the plant state."""
    r = _rot_enu_from_flu(state[6], state[7], state[8])
    fx, fy, fz = _to_body(r, (accel_enu_mps2[0], accel_enu_mps2[1], accel_enu_mps2[2] + g_mps2))
    p, q, rr = body_rates_flu(state[6], state[7], state[9], state[10], state[11])
    return (fx, -fy, -fz), (p, -q, -rr)


def interval_imu_frd(prev: list[float], state: list[float], dt_s: float,
                     g_mps2: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Mean specific force and body rates (FRD) over the sample interval from ``prev`` to ``state``.

    What an integrating IMU reports (delta velocity and delta angle over its sample period, as
    PX4's EKF2 consumes them): rates = rotation vector of R_prev^T R / dt (body frame), specific
    force = the mean of R_prev^T and R^T applied to (v - v_prev) / dt + g e_z. Unlike the
    instantaneous values this keeps every impulse of the interval, e.g. the ground contact that
    stops and levels the body within one plant step (sitl/ground.py): the estimator sees it.
    """
    qa = quat_from_euler_zyx(prev[6], prev[7], prev[8])
    qb = quat_from_euler_zyx(state[6], state[7], state[8])
    aw, ax, ay, az = qa[0], -qa[1], -qa[2], -qa[3]   # conj(qa) (x) qb: the body-frame rotation
    bw, bx, by, bz = qb
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    k = (2.0 * math.atan2(n, w) / n if n > 1e-12 else 2.0) / dt_s
    p, q, rr = x * k, y * k, z * k
    a = ((state[3] - prev[3]) / dt_s, (state[4] - prev[4]) / dt_s, (state[5] - prev[5]) / dt_s + g_mps2)
    fa = _to_body(_rot_enu_from_flu(prev[6], prev[7], prev[8]), a)
    fb = _to_body(_rot_enu_from_flu(state[6], state[7], state[8]), a)
    fx, fy, fz = 0.5 * (fa[0] + fb[0]), 0.5 * (fa[1] + fb[1]), 0.5 * (fa[2] + fb[2])
    return (fx, -fy, -fz), (p, -q, -rr)


def hil_sensor_fields(state: list[float], accel_enu_mps2: tuple[float, float, float], time_usec: int,
                      params: SensorParams, rng: np.random.Generator | None,
                      imu: Imu | None = None, dt_s: float = 0.0,
                      true_frd: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None,
                      ) -> dict[str, object]:
    """HIL_SENSOR (107): specific force and rates in FRD, baro (bits cleared: unused), mag.

    With ``imu`` the accelerometer and gyro readings come from its error model (sitl.imu),
    advanced by ``dt_s``, applied to ``true_frd`` (specific force, rates) when given, else to the
    instantaneous values of ``state``; otherwise ideal, plus the optional white noise of ``params``.
    """
    r = _rot_enu_from_flu(state[6], state[7], state[8])
    f_frd, w_frd = true_frd if true_frd is not None else true_imu_frd(state, accel_enu_mps2, params.g_mps2)
    mn, me, md = params.mag_field_ned_gauss
    mx, my, mz = _to_body(r, (me, mn, -md))  # NED -> ENU world vector, then FLU body
    pressure = params.surface_pressure_hpa * math.exp(-state[2] / params.scale_height_m)
    if imu is not None:
        f_frd, w_frd = imu.sample(f_frd, w_frd, dt_s)
    acc = list(f_frd)
    gyro = list(w_frd)
    if rng is not None:
        acc = [a + params.accel_noise_mps2 * float(rng.standard_normal()) for a in acc]
        gyro = [g + params.gyro_noise_radps * float(rng.standard_normal()) for g in gyro]
        pressure += params.baro_noise_hpa * float(rng.standard_normal())
    return {
        "time_usec": time_usec,
        "xacc": acc[0], "yacc": acc[1], "zacc": acc[2],
        "xgyro": gyro[0], "ygyro": gyro[1], "zgyro": gyro[2],
        "xmag": mx, "ymag": -my, "zmag": -mz,
        "abs_pressure": pressure, "diff_pressure": 0.0,
        "pressure_alt": state[2], "temperature": params.temperature_degc,
        "fields_updated": FIELDS_NO_BARO, "id": 0,
    }


def hil_gps_fields(state: list[float], time_usec: int, home: GeoPoint, params: SensorParams,
                   rng: np.random.Generator | None) -> dict[str, object]:
    """HIL_GPS (113): areographic fix (lat/lon degE7, alt mm, NED velocity cm/s)."""
    x, y, z = state[0], state[1], state[2]
    if rng is not None and params.gps_noise_m > 0.0:
        x += params.gps_noise_m * float(rng.standard_normal())
        y += params.gps_noise_m * float(rng.standard_normal())
        z += params.gps_noise_m * float(rng.standard_normal())
    geo = enu_to_geo((x, y, z), home)
    vn, ve, vd = state[4], state[3], -state[5]
    ground_speed = math.hypot(vn, ve)
    cog = math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0
    cog_cdeg = int(round(cog)) % 36000 if math.isfinite(cog) else 65535
    return {
        "time_usec": time_usec, "fix_type": 3,
        "lat": to_e7(geo.lat_deg), "lon": to_e7(geo.lon_deg), "alt": clamp_i32(geo.alt_m * 1000.0),
        "eph": 30, "epv": 50,
        "vel": int(min(65534, round(ground_speed * 100.0))) if math.isfinite(ground_speed) else 65534,
        "vn": clamp_i16(vn * 100.0), "ve": clamp_i16(ve * 100.0), "vd": clamp_i16(vd * 100.0),
        "cog": cog_cdeg if ground_speed > 0.05 else 65535,
        "satellites_visible": 255, "id": 0, "yaw": 0,
    }


