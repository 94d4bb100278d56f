"""Fixtures of the graph tests: small datasets drawn in the test, and a closed-form double of the run API.

:class:`ClosedFormRun` implements the IQL/graph contract with known answers: the step estimate is the
distance over 0.3 m per step plus a turning term, ``V_dist`` is the discounted return of that many -1
steps, and under the ``grass`` reward the per-step cost of a frame is ``1 - 0.75 * green`` (green = the
fraction of green pixels in its image), so an edge's undiscounted cost is exactly ``d * k(source frame)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pytest

from datatools.dataset import Dataset, DatasetWriter
from datatools.geo import en_to_latlon
from planner.geometry import value_from_steps

ORIGIN = (37.8715, -122.2590)
STEP_M = 0.3
DT = 0.28
GREEN_RGB = (60, 170, 60)
GREY_RGB = (128, 128, 128)


def jpeg(rgb: tuple[int, int, int], size: tuple[int, int] = (64, 48)) -> bytes:
    img = np.empty((size[1], size[0], 3), np.uint8)
    img[:] = rgb[::-1]  # OpenCV is BGR
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


def polyline(points: Sequence[tuple[float, float]], step: float = STEP_M) -> np.ndarray:
    """Positions every ``step`` metres along the polyline through ``points``."""
    pts = np.asarray(points, dtype=np.float64)
    seg = np.diff(pts, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.r_[0.0, np.cumsum(lengths)]
    s = np.arange(0.0, cum[-1] + 1e-9, step)
    return np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])


def trajectory_table(
    traj_id: str,
    en: np.ndarray,
    *,
    green: np.ndarray | None = None,
    heading_nan: bool = False,
    gaps: Sequence[int] = (),
    no_fix: Sequence[int] = (),
    t0: float = 1.6e9,
) -> pa.Table:
    """One trajectory over positions ``en`` (east, north); ``gaps``: steps before which 5 s pass."""
    n = len(en)
    green = np.zeros(n, bool) if green is None else np.asarray(green, bool)
    lat, lon = en_to_latlon(en[:, 0], en[:, 1], ORIGIN)
    lat, lon = lat.copy(), lon.copy()
    lat[list(no_fix)] = np.nan
    lon[list(no_fix)] = np.nan
    dt = np.full(n, DT)
    dt[0] = 0.0
    for g in gaps:
        dt[g] = 5.0
    t = t0 + np.cumsum(dt)
    d = np.diff(en, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    heading = np.r_[heading, heading[-1:]] if n > 1 else np.zeros(1)
    if heading_nan:
        heading = np.full(n, np.nan)
    imgs = {True: jpeg(GREEN_RGB), False: jpeg(GREY_RGB)}
    return pa.table(
        {
            "traj_id": [traj_id] * n,
            "step": pa.array(np.arange(n), pa.int32()),
            "timestamp": t,
            "image": pa.array([imgs[bool(g)] for g in green], pa.binary()),
            "lat": lat,
            "lon": lon,
            "x": en[:, 0],
            "y": en[:, 1],
            "yaw": heading if not heading_nan else np.zeros(n),
            "linear_velocity": pa.array(np.full(n, 1.0), pa.float32()),
            "angular_velocity": pa.array(np.zeros(n), pa.float32()),
            "collision": np.zeros(n, bool),
            "heading": heading,
        }
    )


def write_dataset(path: Path, tables: Sequence[pa.Table], grass_reward: bool = True) -> Dataset:
    with DatasetWriter(path, origin=ORIGIN) as writer:
        for t in sorted(tables, key=lambda t: t.column("traj_id")[0].as_py()):
            writer.add_trajectory(t)
    ds = Dataset(path)
    if grass_reward:
        writer_ = ds.column_set_writer("rewards", "grass", {"expression": "-1 + 0.75 * green"})
        for i, shard in ds.iter_shards(["image"]):
            green = np.array([_is_green(b) for b in shard.column("image").to_pylist()], np.float32)
            writer_.write_shard(i, pa.table({"reward": -1.0 + 0.75 * green}))
        writer_.commit({"spec": {"expression": "-1 + 0.75 * green"}})
    return ds


def _is_green(jpeg_bytes: bytes) -> bool:
    img = cv2.imdecode(np.frombuffer(jpeg_bytes, np.uint8), cv2.IMREAD_COLOR)
    return bool(img[..., 1].mean() > img[..., 2].mean() + 40)


class ClosedFormRun:
    """Double of ``planner.iql.trained.TrainedRun`` with closed-form heads (see the module docstring)."""

    reward_names = ["grass"]
    gamma = 0.99
    fingerprint = "closed-form-run"
    dataset_fingerprint = "none"
    image_size = (64, 48)

    def __init__(self, max_training_rho: float = 10.0, turn_steps: float = 4.0) -> None:
        self.max_training_rho = max_training_rho
        self.turn_steps = turn_steps
        self.encode_calls = 0
        self.encoded_frames = 0

    # frames are RGB (the frames cache's order)
    def preprocess(self, jpegs: Sequence[bytes]) -> np.ndarray:
        out = []
        for b in jpegs:
            img = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError("not a JPEG")
            out.append(cv2.cvtColor(cv2.resize(img, self.image_size, interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB))
        return np.stack(out)

    def preprocess_bgr(self, images: Sequence[np.ndarray]) -> np.ndarray:
        return np.stack(
            [
                cv2.cvtColor(cv2.resize(i, self.image_size, interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
                for i in images
            ]
        )

    def encode(self, frames: np.ndarray) -> np.ndarray:
        self.encode_calls += 1
        self.encoded_frames += len(frames)
        f = frames.astype(np.float32)
        green = (f[..., 1] > f[..., 0] + 40).mean(axis=(1, 2))
        return np.column_stack([green, np.ones_like(green)]).astype(np.float32)

    def steps(self, features: np.ndarray, goals: np.ndarray) -> np.ndarray:
        return goals[:, 2] / STEP_M + self.turn_steps * (1.0 - goals[:, 1])

    def distance_value(self, features: np.ndarray, goals: np.ndarray) -> np.ndarray:
        return value_from_steps(self.steps(features, goals), self.gamma)

    def per_step_cost(self, features: np.ndarray) -> np.ndarray:
        return 1.0 - 0.75 * features[:, 0]

    def value(self, features: np.ndarray, goals: np.ndarray, reward: str) -> np.ndarray:
        assert reward == "grass", reward
        return self.distance_value(features, goals) * self.per_step_cost(features)

    def policy(self, features: np.ndarray, goals: np.ndarray, reward: str | None = None) -> np.ndarray:
        phi = np.arctan2(goals[:, 0], goals[:, 1])
        reach = np.minimum(goals[:, 2], 5 * STEP_M)
        s = np.linspace(0.2, 1.0, 5)[None, :] * reach[:, None]
        return np.stack([s * np.cos(phi)[:, None], s * np.sin(phi)[:, None]], axis=-1).reshape(len(goals), 10)


@pytest.fixture
def closed_form_run() -> ClosedFormRun:
    return ClosedFormRun()


def two_route_tables() -> list[pa.Table]:
    """Two ways from A (0, 0) to B (60, 0): straight across pavement, or a longer arc over grass."""
    straight = polyline([(0, 0), (60, 0)])
    arc = polyline([(0, 0), (0, 14), (60, 14), (60, 0)])
    on_grass = arc[:, 1] > 4
    # A second pass over each route in the opposite direction, so both directions have temporal edges.
    return [
        trajectory_table("a_straight", straight),
        trajectory_table("b_arc", arc, green=on_grass, t0=1.7e9),
        trajectory_table("c_straight_back", straight[::-1].copy(), t0=1.8e9),
        trajectory_table("d_arc_back", arc[::-1].copy(), green=on_grass[::-1], t0=1.9e9),
    ]


@pytest.fixture
def two_route_dataset(tmp_path: Path) -> Dataset:
    return write_dataset(tmp_path / "two_routes", two_route_tables())
