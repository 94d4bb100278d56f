"""Small datasets for the labeler tests: frames of known colour, written through DatasetWriter."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa

from datatools.dataset import Dataset, DatasetWriter
from datatools.images import encode_jpeg

GREEN_BGR = (40, 160, 60)
GREY_BGR = (128, 128, 128)
DARK_BGR = (30, 30, 40)


def frame_jpeg(ground_bgr: Sequence[int], *, size: tuple[int, int] = (160, 120), seed: int = 0) -> bytes:
    """A frame whose lower half is ``ground_bgr`` plus noise and whose upper half is a blue-grey sky."""
    w, h = size
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.float32)
    img[: h // 2] = (200, 170, 150)
    img[h // 2 :] = ground_bgr
    img += rng.normal(0, 12, img.shape)
    return encode_jpeg(np.clip(img, 0, 255).astype(np.uint8), quality=90)


def trajectory_table(traj_id: str, jpegs: Sequence[bytes], *, t0: float = 1.6e9) -> pa.Table:
    n = len(jpegs)
    steps = np.arange(n)
    return pa.table(
        {
            "traj_id": [traj_id] * n,
            "step": pa.array(steps, pa.int32()),
            "timestamp": t0 + 0.28 * steps,
            "image": pa.array(list(jpegs), pa.binary()),
            "lat": 37.915 + 1e-6 * steps,
            "lon": np.full(n, -122.335),
            "x": 0.3 * steps.astype(float),
            "y": np.zeros(n),
            "yaw": np.zeros(n),
            "linear_velocity": pa.array(np.full(n, 1.0), pa.float32()),
            "angular_velocity": pa.array(np.zeros(n), pa.float32()),
            "collision": np.zeros(n, bool),
        }
    )


def make_dataset(path: Path, trajectories: dict[str, Sequence[bytes]], *, max_shard_rows: int = 8192) -> Dataset:
    with DatasetWriter(path, max_shard_rows=max_shard_rows) as w:
        for traj_id in sorted(trajectories):
            w.add_trajectory(trajectory_table(traj_id, trajectories[traj_id]))
    return Dataset(path)


def grass_pattern_dataset(
    path: Path, *, num_traj: int = 4, steps: int = 40, max_shard_rows: int = 8192, size: tuple[int, int] = (160, 120)
) -> tuple[Dataset, dict[tuple[str, int], int]]:
    """Trajectories that alternate stretches on grass and on pavement; returns the truth per (traj, step)."""
    trajs: dict[str, list[bytes]] = {}
    truth: dict[tuple[str, int], int] = {}
    for t in range(num_traj):
        name = f"traj{t:02d}"
        frames = []
        for s in range(steps):
            on_grass = ((s // 7) + t) % 2 == 0
            truth[(name, s)] = int(on_grass)
            colour = GREEN_BGR if on_grass else GREY_BGR
            frames.append(frame_jpeg(colour, size=size, seed=1000 * t + s))
        trajs[name] = frames
    return make_dataset(path, trajs, max_shard_rows=max_shard_rows), truth


def resize_like(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)
