"""The synthetic world's closed loop as a navigation environment, and start poses on free ground.

Only the scoring reads the world's truth (``true_xy``, ``true_distance``, ``path_truth``); the navigator
sees the observations.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from datatools.paper_rewards import DISTANCE, PAPER_REWARDS
from planner.graph.errors import GraphError
from planner.navigation.navigator import Observation


class SynthEnv:
    """The synthetic world's closed loop (``datatools.synth.sim.SimEnv``) as a :class:`NavEnv`.

    The robot sees what a recording would hold: the camera's JPEG, GPS with the drives' noise model (NaN
    during a dropout) and the compass heading; the true pose is used only for scoring.
    """

    def __init__(
        self,
        world: Any,
        start_pose: np.ndarray,
        image_size: tuple[int, int] = (160, 120),
        seed: int = 0,
        sensors: Any = None,
        to_en: Any = None,
    ) -> None:
        """``to_en(lat, lon) -> (east, north)``: the graph's frame, for :meth:`true_en` (scoring only)."""
        from datatools.synth.sim import SimEnv

        self.world = world
        self.to_en = to_en
        self.start_xy = np.asarray(start_pose, dtype=np.float64)[:2].copy()
        self.sim = SimEnv(world, image_size, seed=seed, sensors=sensors)
        self._last = self.sim.reset(np.asarray(start_pose, dtype=np.float64))

    def _observation(self) -> Observation:
        o = self._last
        return Observation(o.lat, o.lon, o.heading, o.jpeg, bool(o.collision or o.outside), o.time)

    def observe(self) -> Observation:
        return self._observation()

    def step(self, linear: float, angular: float) -> Observation:
        self._last = self.sim.step(linear, angular)
        return self._observation()

    def true_pose(self) -> np.ndarray:
        """(x, y, yaw) in world metres and radians (scoring and hop goals only)."""
        return np.asarray(self._last.true_pose, dtype=np.float64).copy()

    def true_xy(self) -> np.ndarray:
        return np.asarray(self._last.true_pose[:2], dtype=np.float64).copy()

    def true_en(self) -> np.ndarray | None:
        """The true position in the graph's east/north (scoring only; None without ``to_en``)."""
        if self.to_en is None:
            return None
        lat, lon = self.world.world_to_latlon(self.true_xy())
        return np.asarray(self.to_en(lat, lon), dtype=np.float64).ravel()

    def shortest_path_m(self, latlon: tuple[float, float]) -> float:
        """Length of the shortest collision-free path from the episode's start to ``latlon`` (the oracle)."""
        from datatools.synth.errors import SynthInputError
        from datatools.synth.oracle import optimal_path

        goal = self.world.latlon_to_world(np.asarray(latlon, dtype=np.float64))
        try:
            return float(optimal_path(self.world, self.start_xy, goal, PAPER_REWARDS[DISTANCE].terrain)[4])
        except SynthInputError:
            return float(np.hypot(*(goal - self.start_xy)))

    def true_distance(self, latlon: tuple[float, float]) -> float:
        goal = self.world.latlon_to_world(np.asarray(latlon, dtype=np.float64))
        return float(np.hypot(*(goal - self.true_xy())))

    def path_truth(self, path_xy: np.ndarray) -> dict[str, float]:
        from datatools.synth.oracle import path_stats

        length, grass, sunny = path_stats(self.world, path_xy)
        # length-weighted sums can overshoot 1 by a rounding error
        return {"length_m": length, "grass": min(grass, 1.0), "sunny": min(sunny, 1.0)}


def free_start(world: Any, latlon: tuple[float, float], heading: float, radius_m: float = 0.3) -> np.ndarray:
    """A start pose at a node: its GPS position (noisy when recorded) moved to the nearest free ground."""
    from datatools.synth.oracle import nearest_free_cell

    xy = world.latlon_to_world(np.asarray(latlon, dtype=np.float64))
    free = ~world.blocked(radius_m + 0.1)
    cell = nearest_free_cell(world, xy, free, max_snap_m=5.0)
    rc = np.array([cell // world.shape[1], cell % world.shape[1]])
    return np.r_[world.cell_to_world(rc), heading]


def load_world(path: str | Path) -> Any:
    try:
        from datatools.synth.world import World
    except ImportError as err:
        raise GraphError("the synthetic world package is not available", field="--world") from err
    path = Path(path)
    if not path.exists():
        raise GraphError("no such world", path=path, field="--world")
    return World.load(path)
