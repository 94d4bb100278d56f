"""Trajectories streamed into a segment (begin / append / end) give the shards of whole ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from datatools.dataset import Dataset, DatasetWriter, image_digests
from datatools.errors import DatasetError
from tests.datatools.bags.bagfiles import sample_jpeg


def trajectory(traj_id: str, n: int, seed: int) -> pa.Table:
    """A trajectory whose rows differ in size: JPEGs of several qualities, strings of several lengths."""
    rng = np.random.default_rng(seed)
    jpegs = [sample_jpeg(i, (64, 48), quality=int(q)) for i, q in enumerate(rng.integers(20, 95, n))]
    walk = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    return pa.table(
        {
            "traj_id": pa.array([traj_id] * n),
            "step": pa.array(np.arange(n, dtype=np.int32)),
            "timestamp": pa.array(np.arange(n) / 4.0),
            "image": pa.array(jpegs, pa.binary()),
            "lat": pa.array(48.0 + walk[:, 0] * 1e-5),
            "lon": pa.array(11.0 + walk[:, 1] * 1e-5),
            "x": pa.array(walk[:, 0]),
            "y": pa.array(walk[:, 1]),
            "yaw": pa.array(walk[:, 2]),
            "linear_velocity": pa.array(rng.normal(size=n).astype(np.float32)),
            "angular_velocity": pa.array(rng.normal(size=n).astype(np.float32)),
            "collision": pa.array(rng.random(n) < 0.1),
            "heading": pa.array(walk[:, 2]),
            "heading_source": pa.array(rng.choice(["fused", "none", "compass"], n).tolist(), pa.string()),
            "gps_is_fixed": pa.array(rng.random(n) < 0.5),
        }
    )


TRAJECTORIES = [("a", 130, 0), ("b", 7, 1), ("c", 300, 2), ("d", 1, 3), ("e", 90, 4)]


def write(out: Path, mode: str, max_shard_bytes: int, pieces: int = 17) -> Dataset:
    with DatasetWriter(out, max_shard_rows=520, max_shard_bytes=max_shard_bytes) as writer:
        segment = writer.segment_writer(0)
        for traj_id, n, seed in TRAJECTORIES:
            table = trajectory(traj_id, n, seed)
            jpegs = table.column("image").to_pylist()
            if mode == "whole":
                segment.add_trajectory(table, {"n": n})
                continue
            sizes = [len(j) for j in jpegs] if mode == "planned" else None
            segment.begin(table.drop_columns(["image"]), {"n": n}, sizes)
            for start in range(0, n, pieces):
                part = jpegs[start : start + pieces]
                segment.append(pa.array(part, pa.binary()), image_digests(part))
            segment.end()
        writer.add_segment(segment.close())
    return Dataset(out)


def columns(ds: Dataset) -> pa.Table:
    return ds.read_columns(list(ds.meta.columns)).combine_chunks()


@pytest.mark.parametrize("max_shard_bytes", [40_000, 150_000, 10**9])
def test_streamed_trajectories_are_cut_into_the_shards_of_whole_ones(tmp_path: Path, max_shard_bytes: int) -> None:
    whole = write(tmp_path / "whole", "whole", max_shard_bytes)
    planned = write(tmp_path / "planned", "planned", max_shard_bytes)
    assert planned.meta.shard_rows == whole.meta.shard_rows
    assert planned.meta.shard_fingerprints == whole.meta.shard_fingerprints
    assert planned.fingerprint == whole.fingerprint
    assert planned.meta.duration_s == whole.meta.duration_s
    assert planned.meta.world_frame == whole.meta.world_frame
    assert planned.check() == []
    assert columns(planned).equals(columns(whole))
    if max_shard_bytes == 40_000:  # the byte limit cuts inside trajectories, not only between them
        ends = set(np.cumsum([n for _, n, _ in TRAJECTORIES]).tolist())
        assert set(np.cumsum(whole.meta.shard_rows).tolist()) - ends


def test_without_image_lengths_the_frames_are_the_same(tmp_path: Path) -> None:
    whole = write(tmp_path / "whole", "whole", 40_000)
    streamed = write(tmp_path / "streamed", "streamed", 40_000)
    assert streamed.check() == []
    assert streamed.num_frames == whole.num_frames and streamed.meta.num_trajectories == 5
    assert columns(streamed).equals(columns(whole))
    assert max(streamed.meta.shard_rows) <= 520


def test_a_streamed_trajectory_must_come_whole_and_in_order(tmp_path: Path) -> None:
    table = trajectory("b", 10, 0)
    columns, jpegs = table.drop_columns(["image"]), table.column("image").to_pylist()
    with DatasetWriter(tmp_path / "ds") as writer:
        segment = writer.segment_writer(0)
        with pytest.raises(RuntimeError, match="begin"):
            segment.append(pa.array(jpegs[:2]), image_digests(jpegs[:2]))
        segment.begin(columns)
        with pytest.raises(RuntimeError, match="end"):
            segment.begin(columns)
        segment.append(pa.array(jpegs[:4]), image_digests(jpegs[:4]))
        with pytest.raises(DatasetError, match="begun with 10 frames, 4 came"):
            segment.end()
        with pytest.raises(RuntimeError, match="not ended"):
            segment.close()
        with pytest.raises(DatasetError, match="more came"):
            segment.append(pa.array(jpegs * 2), image_digests(jpegs * 2))
        segment.discard()
        segment.begin(columns)
        segment.append(pa.array(jpegs), image_digests(jpegs))
        segment.end()
        with pytest.raises(DatasetError, match="comes after"):
            segment.begin(trajectory("a", 3, 1).drop_columns(["image"]))
        writer.add_segment(segment.close())
    assert Dataset(tmp_path / "ds").num_frames == 10
