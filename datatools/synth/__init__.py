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
