"""Geodesy: WGS84 latitude/longitude <-> local east/north metres about an origin (tangent plane)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def _radii(lat0_rad: float) -> tuple[float, float]:
    """Meridional and prime-vertical radii of curvature at ``lat0``."""
    s2 = np.sin(lat0_rad) ** 2
    denom = np.sqrt(1.0 - WGS84_E2 * s2)
    prime_vertical = WGS84_A / denom
    meridional = WGS84_A * (1.0 - WGS84_E2) / denom**3
    return float(meridional), float(prime_vertical)


def latlon_to_en(lat: ArrayLike, lon: ArrayLike, origin: tuple[float, float]) -> tuple[NDArray, NDArray]:
    """East/north metres of ``(lat, lon)`` degrees about ``origin`` (lat0, lon0).

    Uses the local radii of curvature at the origin, accurate to millimetres over the few kilometres of a
    navigation dataset. NaN in, NaN out.
    """
    lat0, lon0 = origin
    lat0_rad = np.radians(lat0)
    m, n = _radii(lat0_rad)
    lat = np.asarray(lat, dtype=np.float64)
    lon = np.asarray(lon, dtype=np.float64)
    dlon = (lon - lon0 + 180.0) % 360.0 - 180.0
    east = np.radians(dlon) * n * np.cos(lat0_rad)
    north = np.radians(lat - lat0) * m
    return east, north


def en_to_latlon(east: ArrayLike, north: ArrayLike, origin: tuple[float, float]) -> tuple[NDArray, NDArray]:
    """Inverse of :func:`latlon_to_en`."""
    lat0, lon0 = origin
    lat0_rad = np.radians(lat0)
    m, n = _radii(lat0_rad)
    lat = lat0 + np.degrees(np.asarray(north, dtype=np.float64) / m)
    lon = lon0 + np.degrees(np.asarray(east, dtype=np.float64) / (n * np.cos(lat0_rad)))
    return lat, lon


def wrap_angle(angle: ArrayLike) -> NDArray:
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi
