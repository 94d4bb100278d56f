"""Small datasets written with the real DatasetWriter, for the IQL tests (no synthetic world needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from datatools.dataset import Dataset, DatasetWriter
from datatools.images import encode_jpeg

ORIGIN = (37.87, -122.26)


def frame_image(x: float, y: float, size: tuple[int, int] = (80, 60)) -> bytes:
    """A JPEG whose colour depends on the position (so there is something for an encoder to see)."""
    w, h = size
    img = np.zeros((h, w, 3), dtype=np.uint8)
    img[:, :, 0] = int(127 + 100 * np.sin(x / 3.0))
    img[:, :, 1] = int(127 + 100 * np.cos(y / 3.0))
    img[h // 2 :, :, 2] = 200
    return encode_jpeg(img, quality=80)


def trajectory_table(traj_id: str, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, collision: np.ndarray) -> pa.Table:
    n = len(x)
    lat = ORIGIN[0] + y / 111_000.0
    lon = ORIGIN[1] + x / (111_000.0 * np.cos(np.radians(ORIGIN[0])))
    return pa.table(
        {
            "traj_id": [traj_id] * n,
            "step": np.arange(n, dtype=np.int32),
            "timestamp": 1.6e9 + np.arange(n) * 0.28,
            "image": [frame_image(float(a), float(b)) for a, b in zip(x, y, strict=True)],
            "lat": lat,
            "lon": lon,
            "x": x.astype(np.float64),
            "y": y.astype(np.float64),
            "yaw": yaw.astype(np.float64),
            "linear_velocity": np.full(n, 1.0, np.float32),
            "angular_velocity": np.zeros(n, np.float32),
            "collision": collision.astype(bool),
            "heading": yaw.astype(np.float64),
        }
    )


def random_walk(rng: np.random.Generator, n: int, step: float = 0.3) -> tuple[np.ndarray, ...]:
    yaw = np.cumsum(rng.normal(0, 0.15, n))
    x = np.concatenate([[0.0], np.cumsum(step * np.cos(yaw[:-1]))]) + rng.normal(0, 5)
    y = np.concatenate([[0.0], np.cumsum(step * np.sin(yaw[:-1]))]) + rng.normal(0, 5)
    return x, y, yaw


def make_dataset(
    path: Path, lengths: list[int], *, seed: int = 0, collisions: dict[int, list[int]] | None = None
) -> Dataset:
    """Random-walk trajectories of the given lengths; ``collisions`` maps trajectory index -> flagged steps."""
    rng = np.random.default_rng(seed)
    collisions = collisions or {}
    with DatasetWriter(path, origin=ORIGIN) as writer:
        for k, n in enumerate(lengths):
            x, y, yaw = random_walk(rng, n)
            flags = np.zeros(n, dtype=bool)
            flags[collisions.get(k, [])] = True
            writer.add_trajectory(trajectory_table(f"traj{k:03d}", x, y, yaw, flags))
    return Dataset(path)


def write_reward(dataset: Dataset, name: str, fn=None) -> np.ndarray:
    """A reward set computed from (x, y) (default: -1 + 0.75 * [x > 0]); returns the per-frame rewards."""
    t = dataset.read_columns(["x", "y"])
    x = t.column("x").to_numpy()
    y = t.column("y").to_numpy()
    reward = (fn(x, y) if fn else -1.0 + 0.75 * (x > 0)).astype(np.float32)
    writer = dataset.column_set_writer("rewards", name, {"test": name})
    offsets = dataset.shard_offsets()
    for i in range(dataset.num_shards):
        writer.write_shard(i, pa.table({"reward": reward[offsets[i] : offsets[i + 1]]}))
    writer.commit({"spec": {"expression": name}})
    return reward
