"""Colours of the recordings: viridis and two-colour ramps with NaN grey, the label ramp of the GPS track
and the track split into runs of one colour, the fixed colours of each source and series."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

NAN_RGBA = (150, 150, 150, 255)
COLLISION_RGBA = (230, 40, 40, 255)
ROBOT_RGBA = ((0, 0, 0, 255), (255, 255, 255, 255))
"""The robot on the map: a black rim under a white disc (radii :data:`ROBOT_RADII_PX`)."""
TRACK_COLOR_LEVELS = 10
"""A label's [0, 1] range is cut into this many colours; the track is split where the colour changes."""
LABEL_RAMP = ((70, 110, 255), (255, 215, 0))
"""Track colours of label 0 and label 1 (blue, yellow); values between are blended."""
SOURCE_COLORS: dict[str, tuple[int, int, int, int]] = {
    "hsv": (86, 180, 233, 255),
    "manual": (230, 159, 0, 255),
    "classifier": (204, 121, 167, 255),
    "label": (220, 220, 220, 255),
    "footprint": (0, 200, 120, 255),
    "under": (240, 228, 66, 255),
    "truth": (160, 160, 160, 255),
}
"""Colour of each source of a concept plot, the same in every plot: the labeler kinds (``label``: any
other kind), the camera-footprint truth (``fp_<concept>``), the under-robot truth (``under_<concept>``) and
any other truth column of the concept."""
SERIES_COLORS = (
    (86, 180, 233, 255),
    (230, 159, 0, 255),
    (0, 200, 120, 255),
    (204, 121, 167, 255),
    (240, 228, 66, 255),
    (213, 94, 0, 255),
)
"""Colours of the series of other plots (rewards; collision, velocities), in order."""
_VIRIDIS: np.ndarray | None = None


def _viridis() -> np.ndarray:
    """(256, 3) RGB lookup table of OpenCV's viridis (built once: applyColorMap costs ~ms per call)."""
    global _VIRIDIS
    if _VIRIDIS is None:
        bgr = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), cv2.COLORMAP_VIRIDIS)
        _VIRIDIS = np.ascontiguousarray(bgr.reshape(256, 3)[:, ::-1])
    return _VIRIDIS


def colormap(values: np.ndarray, vmin: float = 0.0, vmax: float = 1.0) -> np.ndarray:
    """RGBA uint8 (N, 4) viridis colours of ``values`` scaled to [vmin, vmax]; NaN is grey."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    span = vmax - vmin if vmax > vmin else 1.0
    scaled = np.clip((np.nan_to_num(values, nan=vmin) - vmin) / span, 0.0, 1.0)
    rgba = np.empty((len(values), 4), np.uint8)
    rgba[:, :3] = _viridis()[np.round(scaled * 255).astype(np.intp)]
    rgba[:, 3] = 255
    rgba[~np.isfinite(values)] = NAN_RGBA
    return rgba


def ramp(values: np.ndarray, low: Sequence[int], high: Sequence[int]) -> np.ndarray:
    """RGBA uint8 (N, 4): ``values`` in [0, 1] blended from colour ``low`` to ``high``; NaN is grey."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    t = np.clip(np.nan_to_num(values, nan=0.0), 0.0, 1.0)[:, None]
    rgba = np.empty((len(values), 4), np.uint8)
    rgba[:, :3] = np.round((1 - t) * np.asarray(low[:3], float) + t * np.asarray(high[:3], float))
    rgba[:, 3] = 255
    rgba[~np.isfinite(values)] = NAN_RGBA
    return rgba


def label_colors(values: np.ndarray) -> np.ndarray:
    """Track colours of label values (:data:`LABEL_RAMP`)."""
    return ramp(values, *LABEL_RAMP)


def colored_runs(
    lat: np.ndarray, lon: np.ndarray, traj: np.ndarray, values: np.ndarray | None
) -> tuple[list[np.ndarray], np.ndarray]:
    """Split a track into line strings of one colour each: breaks at a new trajectory, a missing fix, or
    where ``values`` (a label in [0, 1]) moves to another of :data:`TRACK_COLOR_LEVELS` colour bins.

    Consecutive runs share their joining point, so the track has no holes. Returns ``(strips, rgba)``.
    """
    n = len(lat)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if values is None:
        level = np.zeros(n, np.int64)
    else:
        v = np.asarray(values, dtype=np.float64)
        level = np.where(np.isfinite(v), np.floor(np.clip(v, 0, 1) * (TRACK_COLOR_LEVELS - 1e-9)), -1).astype(np.int64)
    if n == 0:
        return [], np.zeros((0, 4), np.uint8)
    same_traj = np.r_[False, traj[1:] == traj[:-1]]
    cut = np.r_[True, ~(ok[1:] & ok[:-1] & same_traj[1:] & (level[1:] == level[:-1]))]
    starts = np.flatnonzero(cut)
    ends = np.r_[starts[1:], n]
    # join the next run of the same trajectory so the colours meet without a gap
    joined = np.zeros(len(ends), bool)
    inside = ends < n
    joined[inside] = ok[ends[inside]] & same_traj[ends[inside]]
    stops = ends + joined
    keep = ok[starts] & (stops - starts >= 2)
    strips = [np.column_stack([lat[a:b], lon[a:b]]) for a, b in zip(starts[keep], stops[keep], strict=True)]
    run_levels = level[starts[keep]]
    if values is None:
        return strips, np.tile(np.array([60, 120, 230, 255], np.uint8), (len(strips), 1))
    lv = np.asarray(run_levels, dtype=np.float64)
    return strips, label_colors(np.where(lv < 0, np.nan, (lv + 0.5) / TRACK_COLOR_LEVELS))


def lighter(color: tuple[int, int, int, int], times: int) -> tuple[int, int, int, int]:
    """The ``times``-th variant of a colour (blended towards white), for a second set of one source."""
    t = min(0.6, 0.3 * times)
    r, g, b = (round(c + (255 - c) * t) for c in color[:3])
    return (r, g, b, color[3])
