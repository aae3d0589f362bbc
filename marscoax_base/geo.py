"""Areographic coordinates <-> local ENU tangent plane on the Mars sphere (design §1).

A local tangent plane at the home point is accurate to well under a centimetre over
the few hundred metres a Mars rotorcraft sortie covers, which is all this stack needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from marscoax_base.numeric import clamp_i32

MARS_MEAN_RADIUS_M = 3_389_500.0


@dataclass(frozen=True, slots=True)
class GeoPoint:
    """Areographic latitude/longitude in degrees and altitude above home in metres."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


# Wright Brothers Field, Jezero crater (Ingenuity's first flight site).
JEZERO_HOME = GeoPoint(lat_deg=18.4447, lon_deg=77.4508, alt_m=0.0)


def geo_to_enu(p: GeoPoint, home: GeoPoint = JEZERO_HOME) -> tuple[float, float, float]:
    """Local ENU position (m) of ``p`` relative to ``home`` (z = altitude above home)."""
    lat0 = math.radians(home.lat_deg)
    east_m = math.radians(p.lon_deg - home.lon_deg) * MARS_MEAN_RADIUS_M * math.cos(lat0)
    north_m = math.radians(p.lat_deg - home.lat_deg) * MARS_MEAN_RADIUS_M
    return (east_m, north_m, p.alt_m - home.alt_m)


def enu_to_geo(pos_enu_m: tuple[float, float, float], home: GeoPoint = JEZERO_HOME) -> GeoPoint:
    """Inverse of :func:`geo_to_enu`."""
    east_m, north_m, up_m = pos_enu_m
    lat0 = math.radians(home.lat_deg)
    lat_deg = home.lat_deg + math.degrees(north_m / MARS_MEAN_RADIUS_M)
    lon_deg = home.lon_deg + math.degrees(east_m / (MARS_MEAN_RADIUS_M * math.cos(lat0)))
    return GeoPoint(lat_deg, lon_deg, home.alt_m + up_m)


def to_e7(deg: float) -> int:
    """Degrees to MAVLink's scaled int (degE7), clamped to int32 (NaN -> 0)."""
    return clamp_i32(deg * 1e7)
