"""Latitude/longitude ↔ local NWU metres: PX4's azimuthal-equidistant map projection.

PX4 (``lib/geo``, ``MapProjection``) projects geodetic coordinates onto the plane tangent
to a sphere of radius 6 371 000 m at a reference ("home") point, keeping distances from
home exact along great circles (azimuthal equidistant). For an angular distance c from
home::

    cos c = sin φ₀ sin φ + cos φ₀ cos φ cos Δλ,        k = c / sin c
    north = k (cos φ₀ sin φ − sin φ₀ cos φ cos Δλ) R
    east  = k cos φ sin Δλ R

and the inverse (``reproject``) with x = north/R, y = east/R, c = √(x² + y²)::

    φ = asin(cos c sin φ₀ + x sin c cos φ₀ / c)
    λ = λ₀ + atan2(y sin c, c cos φ₀ cos c − x sin φ₀ sin c)

The project's world frame is NWU, so y_local = −east.

One projection serves both sides: the plant's GPS model (``sim_plant.sensors``) encodes
with it and the flight controller decodes HIL_GPS with it, so it lives in ``ams_common``,
below both: the sensor models need not import the wire package for it
(``tests/test_mavlink_bridge.py`` checks the round trip).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "EARTH_RADIUS_M",
    "PX4_SITL_HOME",
    "Home",
    "geodetic_to_local",
    "local_to_geodetic",
    "reproject",
]


@dataclass(frozen=True)
class Home:
    """The geodetic point of the local frame's origin (HOME_POSITION, GLOBAL_POSITION_INT)."""

    lat_deg: float
    lon_deg: float
    alt_m: float  # m AMSL


#: PX4 SITL's default home (Zürich Irchel park), also the plant's world origin.
PX4_SITL_HOME = Home(47.397742, 8.545594, 488.0)

#: Mean Earth radius of PX4's projection (``CONSTANTS_RADIUS_OF_EARTH``), m.
EARTH_RADIUS_M = 6_371_000.0


def reproject(
    x_n: float, y_e: float, lat0: float, lon0: float, s0: float, c0: float
) -> tuple[float, float]:
    """PX4 ``MapProjection::reproject``: north/east metres → (lat, lon) in radians.

    Takes the home latitude's sine and cosine so that a sensor sampling at 10 Hz around a
    fixed home computes them once.
    """
    xr = x_n / EARTH_RADIUS_M
    yr = y_e / EARTH_RADIUS_M
    c = math.hypot(xr, yr)
    if c == 0.0:
        return lat0, lon0
    sc, cc = math.sin(c), math.cos(c)
    lat = math.asin(cc * s0 + xr * sc * c0 / c)
    lon = lon0 + math.atan2(yr * sc, c * c0 * cc - xr * s0 * sc)
    return lat, lon


def local_to_geodetic(
    position_nwu: Sequence[float] | np.ndarray,
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_m: float,
) -> tuple[float, float, float]:
    """World NWU position (m, relative to home) → ``(lat_deg, lon_deg, alt_m AMSL)``.

    Exact inverse of :func:`geodetic_to_local` to far below a millimetre within tens of
    kilometres of home. A positive y (west) lowers the longitude.
    """
    x, y, z = (float(v) for v in position_nwu)
    lat0, lon0 = math.radians(home_lat_deg), math.radians(home_lon_deg)
    lat, lon = reproject(x, -y, lat0, lon0, math.sin(lat0), math.cos(lat0))
    return math.degrees(lat), math.degrees(lon), home_alt_m + z


def geodetic_to_local(
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_m: float,
) -> np.ndarray:
    """``(lat_deg, lon_deg, alt_m AMSL)`` → (3,) world NWU position in m relative to home.

    PX4 ``MapProjection::project``; the argument of ``acos`` is clamped to [−1, 1] because
    rounding can push it just past 1 at home itself.
    """
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    lat0, lon0 = math.radians(home_lat_deg), math.radians(home_lon_deg)
    s, c = math.sin(lat), math.cos(lat)
    s0, c0 = math.sin(lat0), math.cos(lat0)
    cdl = math.cos(lon - lon0)
    arg = min(1.0, max(-1.0, s0 * s + c0 * c * cdl))
    ang = math.acos(arg)
    k = ang / math.sin(ang) if ang != 0.0 else 1.0
    north = k * (c0 * s - s0 * c * cdl) * EARTH_RADIUS_M
    east = k * c * math.sin(lon - lon0) * EARTH_RADIUS_M
    return np.array([north, -east, alt_m - home_alt_m])
