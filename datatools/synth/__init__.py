"""A synthetic RECON-style world with ground truth.

The pieces, each in its own module:

- :mod:`~datatools.synth.world`: :class:`World` (seeded office-park rasters at 0.25 m per cell:
  terrain, obstacles, crowns, sun mask; save/load; world <-> cell <-> lat/lon);
- :mod:`~datatools.synth.texture`: ground colours that meet the paper's HSV thresholds;
- :mod:`~datatools.synth.camera`: :class:`Camera` (egocentric render, JPEG, camera-footprint truth);
- :mod:`~datatools.synth.robot`: unicycle kinematics, collisions, GPS / odometry / compass models;
- :mod:`~datatools.synth.collect`: exploration episodes and scripted traversals;
- :mod:`~datatools.synth.sim`: :class:`SimEnv`, the closed loop;
- :mod:`~datatools.synth.oracle`: :func:`cost_to_go`, :func:`optimal_path` on the true raster;
- :mod:`~datatools.synth.build`: ``revind synth`` (HDF5 files + ground truth; the output layout is
  documented there), :mod:`~datatools.synth.presets` (bench / demo / tiny), :mod:`~datatools.synth.preview`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS = {
    "Camera": "camera",
    "CameraConfig": "camera",
    "Exposure": "camera",
    "cost_to_go": "oracle",
    "optimal_path": "oracle",
    "optimal_paths": "oracle",
    "path_stats": "oracle",
    "SimEnv": "sim",
    "SimObservation": "sim",
    "GRASS": "world",
    "PARKING": "world",
    "PAVEMENT": "world",
    "TERRAIN_NAMES": "world",
    "World": "world",
    "WorldConfig": "world",
}
"""Names re-exported here, and their modules: imported on first use, so that a command that only needs
one piece (``revind synth --help``) does not load the rasters, scipy and OpenCV."""


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'datatools.synth' has no attribute {name!r}")
    return getattr(importlib.import_module(f"datatools.synth.{module}"), name)


if TYPE_CHECKING:
    from datatools.synth.camera import Camera, CameraConfig, Exposure
    from datatools.synth.oracle import cost_to_go, optimal_path, optimal_paths, path_stats
    from datatools.synth.sim import SimEnv, SimObservation
    from datatools.synth.world import GRASS, PARKING, PAVEMENT, TERRAIN_NAMES, World, WorldConfig

__all__ = [
    "GRASS",
    "PARKING",
    "PAVEMENT",
    "TERRAIN_NAMES",
    "Camera",
    "CameraConfig",
    "Exposure",
    "SimEnv",
    "SimObservation",
    "World",
    "WorldConfig",
    "cost_to_go",
    "optimal_path",
    "optimal_paths",
    "path_stats",
]
