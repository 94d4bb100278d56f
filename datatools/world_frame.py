"""World-frame columns shared by every converter: ``east``, ``north`` and ``heading``.

Odometry (x, y, yaw) is locally consistent but its frame is arbitrary; GPS is global but noisy. Per
trajectory we fit a rigid 2-D transform (rotation + translation, no scale) from the odometry track to
the GPS track in a local tangent plane. Where the GPS spread allows a fit with a small residual, the
world heading is ``yaw + rotation`` (ENU: radians counter-clockwise from east). Where it does not, the
compass is used, but only when it agrees with the robot's own rotation (and with a weak fit, if any);
otherwise the heading is NaN. ``east``/``north`` come straight from the GPS fix about the dataset origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from datatools.geo import latlon_to_en, wrap_angle


@dataclass(frozen=True)
class WorldFrameConfig:
    """Thresholds of the per-trajectory heading derivation."""

    min_fixes: int = 3
    """Fewer valid GPS fixes than this: no fit."""
    min_spread_m: float = 5.0
    """The GPS track must span at least this (largest extent, metres) for the rotation to be trusted."""
    max_residual_m: float = 2.5
    """RMS distance between the fitted odometry and the GPS fixes above which the fit is rejected."""
    compass_max_std_rad: float = np.radians(20.0)
    """The compass 'holds' when compass - yaw stays within this circular std along the trajectory."""
    compass_fit_tolerance_rad: float = np.radians(45.0)
    """With a weak fit, the compass is used only when its offset is this close to the fit's rotation."""


@dataclass(frozen=True)
class HeadingFit:
    """Result of the per-trajectory derivation."""

    heading: NDArray[np.float64]
    source: str
    """'gps_fit', 'compass' or 'none'."""
    rotation: float
    """Rotation from odometry frame to ENU (radians); NaN when not fitted."""
    residual_m: float
    """RMS fit residual in metres (NaN when no fit was possible)."""
    spread_m: float


def rigid_fit_2d(src: NDArray, dst: NDArray) -> tuple[float, NDArray, float]:
    """Least-squares rotation ``theta`` and translation ``t`` with ``R(theta) @ src + t ~ dst``.

    Returns ``(theta, t, rms_residual)``. ``src`` and ``dst`` are (N, 2).
    """
    src_mean = src.mean(axis=0)
    dst_mean = dst.mean(axis=0)
    a = src - src_mean
    b = dst - dst_mean
    cross = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    dot = float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    theta = float(np.arctan2(cross, dot))
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    translation = dst_mean - rot @ src_mean
    residual = float(np.sqrt(np.mean(np.sum((a @ rot.T - b) ** 2, axis=1))))
    return theta, translation, residual


def _circular_mean_std(angles: NDArray) -> tuple[float, float]:
    z = np.exp(1j * angles)
    mean = z.mean()
    r = min(float(np.abs(mean)), 1.0)
    std = float(np.sqrt(-2.0 * np.log(max(r, 1e-12))))
    return float(np.angle(mean)), std


def derive_heading(
    lat: NDArray,
    lon: NDArray,
    x: NDArray,
    y: NDArray,
    yaw: NDArray,
    compass_enu: NDArray | None = None,
    config: WorldFrameConfig = WorldFrameConfig(),
) -> HeadingFit:
    """World heading of one trajectory; see the module docstring for the rules.

    ``compass_enu`` is the compass as an ENU heading (radians CCW from east), NaN where absent.
    """
    n = len(yaw)
    nan = np.full(n, np.nan)
    valid = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(x) & np.isfinite(y)
    theta = float("nan")
    residual = float("nan")
    spread = 0.0
    if valid.sum() >= config.min_fixes:
        origin = (float(lat[valid][0]), float(lon[valid][0]))
        east, north = latlon_to_en(lat[valid], lon[valid], origin)
        gps = np.stack([east, north], axis=1)
        spread = float(np.max(np.ptp(gps, axis=0)))
        odo = np.stack([x[valid], y[valid]], axis=1)
        theta, _, residual = rigid_fit_2d(odo, gps)
        if spread >= config.min_spread_m and residual <= config.max_residual_m:
            return HeadingFit(wrap_angle(yaw + theta), "gps_fit", theta, residual, spread)

    if compass_enu is not None:
        ok = np.isfinite(compass_enu) & np.isfinite(yaw)
        if ok.sum() >= 1:
            offset, std = _circular_mean_std(wrap_angle(compass_enu[ok] - yaw[ok]))
            agrees_with_fit = (
                np.isnan(theta)
                or spread < 1.0
                or (abs(float(wrap_angle(offset - theta))) <= config.compass_fit_tolerance_rad)
            )
            if std <= config.compass_max_std_rad and agrees_with_fit:
                return HeadingFit(wrap_angle(yaw + offset), "compass", offset, residual, spread)
    return HeadingFit(nan, "none", theta, residual, spread)
