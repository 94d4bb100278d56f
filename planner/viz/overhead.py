"""The overhead map of a synthetic world (picture and its world -> pixel transform), and the routes drawn on it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr

from datatools.images import encode_jpeg
from datatools.viz import (
    entity_part,
)
from planner.viz.routes import RouteSummary, route_world_xy

OVERHEAD_MAX_PX = 1024


@dataclass
class Overhead:
    """A synthetic world's overhead map, north up: pixel (col, row) = (x, size - y) / m_per_px."""

    jpeg: bytes
    m_per_px: float
    size_m: float

    def to_px(self, world_xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(world_xy, dtype=np.float64)
        return np.column_stack([xy[:, 0] / self.m_per_px, (self.size_m - xy[:, 1]) / self.m_per_px])


def overhead_map(world: Any, max_px: int = OVERHEAD_MAX_PX) -> Overhead:
    """Ground texture (with shade), buildings and tree trunks in their colours, crowns half-blended."""
    import cv2

    img = world.texture().bgr.copy()
    solid = world.solid_height > 0
    img[solid] = world.solid_bgr[solid]
    crown = (world.canopy_top > 0) & ~solid
    img[crown] = (0.5 * img[crown] + 0.5 * world.canopy_bgr[crown]).astype(np.uint8)
    img = img[::-1]  # row 0 is the southern edge: flip so north is up
    rows = img.shape[0]
    factor = max(1, math.ceil(rows / max_px))
    if factor > 1:
        img = cv2.resize(img, (img.shape[1] // factor, rows // factor), interpolation=cv2.INTER_AREA)
    m_per_px = world.size_m / img.shape[0]
    return Overhead(encode_jpeg(np.ascontiguousarray(img), quality=85), m_per_px, world.size_m)


def log_overhead(
    rec: rr.RecordingStream,
    overhead: Overhead,
    world: Any,
    key: str,
    routes: Sequence[RouteSummary],
    rewards: Sequence[str],
) -> None:
    rec.log(f"overhead/{key}/image", rr.EncodedImage(contents=overhead.jpeg, media_type="image/jpeg"), static=True)
    for reward in rewards:
        placed = [(r, route_world_xy(r, world)) for r in routes if r.reward == reward]
        drawn = [(r, xy) for r, xy in placed if xy is not None and len(xy) >= 2]
        if drawn:
            rec.log(
                f"overhead/{key}/{entity_part(reward)}/routes",
                rr.LineStrips2D(
                    [overhead.to_px(xy) for _, xy in drawn],
                    colors=[r.color for r, _ in drawn],
                    labels=[r.route_id for r, _ in drawn],
                    show_labels=True,
                    radii=-2.0,
                ),
                static=True,
            )
