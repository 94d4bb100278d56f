"""From the policy's waypoints to velocity commands: pure pursuit on a look-ahead point."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from planner.navigation.navigator import NavConfig


class WaypointTracker:
    """Turns the policy's 10 numbers (5 robot-frame waypoints) into (linear, angular) velocity."""

    def __init__(self, config: NavConfig) -> None:
        self.config = config

    def command(self, action: np.ndarray) -> tuple[float, float]:
        cfg = self.config
        pts = np.asarray(action, dtype=np.float64).reshape(-1, 2)
        dist = np.hypot(pts[:, 0], pts[:, 1])
        far = np.flatnonzero(dist >= cfg.lookahead_m)
        x, y = pts[far[0]] if far.size else pts[-1]
        reach = math.hypot(x, y)
        if reach < 1e-3:
            return 0.0, 0.0
        bearing = math.atan2(y, x)
        if abs(bearing) > math.pi / 2:  # behind: turn on the spot towards it
            return 0.0, math.copysign(cfg.max_angular, bearing)
        curvature = 2.0 * y / (reach * reach)  # pure pursuit arc through the look-ahead point
        v = min(cfg.max_linear, float(dist[0]) / cfg.step_dt)  # the policy's first waypoint sets the pace
        w = v * curvature
        if abs(w) > cfg.max_angular:
            v *= cfg.max_angular / abs(w)
            w = math.copysign(cfg.max_angular, w)
        return float(v), float(w)


def straight_waypoints(goal: np.ndarray, count: int = 5, spacing_m: float = 0.3) -> np.ndarray:
    """Waypoints on the straight line to a goal vector ``[sin φ, cos φ, ρ]``: the policy-free baseline."""
    s, c, rho = (float(v) for v in goal)
    reach = np.minimum(np.arange(1, count + 1) * spacing_m, rho)
    return np.stack([reach * c, reach * s], axis=1).ravel()
