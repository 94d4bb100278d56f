"""A bag's trajectories stream to the dataset in pieces and give the dataset their whole tables give."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from datatools import conversion
from datatools.bags.convert import BagOptions, convert_bags
from datatools.bags.sync import NS, Candidate, SyncConfig, SyncStats, trajectory_pieces
from datatools.dataset import Dataset, DatasetWriter
from tests.datatools.bags.bagfiles import bag_path, make_drive, write_bag


def whole_trajectories_again(ds: Dataset, out: Path, max_shard_bytes: int) -> Dataset:
    """The dataset's trajectories read back and written whole, each its own table."""
    table = ds.read_columns(list(ds.meta.columns))
    ids = table.column("traj_id").to_pylist()
    with DatasetWriter(out, max_shard_bytes=max_shard_bytes, origin=tuple(ds.meta.origin)) as writer:
        for traj in sorted(set(ids)):
            rows = [i for i, t in enumerate(ids) if t == traj]
            writer.add_trajectory(table.slice(rows[0], len(rows)).combine_chunks())
    return Dataset(out)


@pytest.mark.parametrize(("image", "max_frames"), [("jpeg", 8), ("jpeg", 10_000), ("png", 12)])
def test_streamed_bags_cut_shards_where_whole_trajectories_do(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, image: str, max_frames: int
) -> None:
    src = write_bag(make_drive(12.0, image=image), bag_path(tmp_path, "rosbag1"), "rosbag1")
    limit = 9_000  # a few of the 64x48 test images: the byte limit cuts inside trajectories
    monkeypatch.setattr(conversion, "DatasetWriter", functools.partial(DatasetWriter, max_shard_bytes=limit))
    options = BagOptions(sync=SyncConfig(rate_hz=0, max_frames=max_frames))
    convert_bags([src], tmp_path / "ds", options, progress=False)
    streamed = Dataset(tmp_path / "ds")
    whole = whole_trajectories_again(streamed, tmp_path / "whole", limit)
    if streamed.meta.num_trajectories > 1:  # (one trajectory fills its first shard whatever its bytes)
        assert len(streamed.meta.shard_rows) > 2
    assert streamed.meta.shard_rows == whole.meta.shard_rows
    assert streamed.fingerprint == whole.fingerprint
    assert streamed.check() == []


def stream(n: int, seed: int) -> list[Candidate]:
    rng = np.random.default_rng(seed)
    new = rng.random(n) < 0.05
    return [Candidate(i * NS, i * NS, None, (0.0,) * 5, new_segment=bool(new[i] or i == 0)) for i in range(n)]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(("min_frames", "max_frames", "piece"), [(2, 2000, 16), (9, 40, 4), (30, 50, 7), (1, 3, 2)])
def test_pieces_join_into_the_trajectories(seed: int, min_frames: int, max_frames: int, piece: int) -> None:
    config = SyncConfig(min_frames=min_frames, max_frames=max_frames)
    frames = stream(400, seed)
    expected: list[list[int]] = [[]]
    for c in frames:  # the rule, written out: split at new_segment and after max_frames; drop short ones
        if c.new_segment and expected[-1] or len(expected[-1]) >= max_frames:
            expected.append([])
        expected[-1].append(c.stamp)
    expected = [t for t in expected if len(t) >= min_frames]
    stats = SyncStats()
    got: list[list[int]] = []
    for p in trajectory_pieces(frames, config, stats, piece):
        assert len(p.frames) <= max(piece, min_frames)
        if p.first:
            got.append([])
        got[-1] += [c.stamp for c in p.frames]
        assert p.last or len(p.frames) >= piece
    assert got == expected
    assert stats.dropped_short == len(frames) - sum(map(len, expected))
