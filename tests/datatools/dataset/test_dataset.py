"""The dataset class: shards, row groups, fingerprints, column sets, validation, info."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from datatools.dataset import ROW_GROUP_ROWS, Dataset, DatasetWriter
from datatools.errors import DatasetError
from datatools.recon import read_trajectory
from tests.datatools.recon_files import write_recon_file


@pytest.fixture(scope="module")
def multi_shard(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    tmp = tmp_path_factory.mktemp("multi")
    out = tmp / "ds"
    with DatasetWriter(out, max_shard_rows=600) as w:
        for i in range(5):
            table, summary, _ = read_trajectory(write_recon_file(tmp / f"t{i}_r01.hdf5", 300, seed=i))
            w.add_trajectory(table, summary)
    return Dataset(out)


def test_shards_and_row_groups_are_bounded(multi_shard: Dataset) -> None:
    ds = multi_shard
    assert ds.num_frames == 1500
    assert ds.meta.shard_rows == [600, 600, 300]
    for i in range(ds.num_shards):
        md = pq.ParquetFile(ds.shard_path(i)).metadata
        assert all(md.row_group(g).num_rows <= ROW_GROUP_ROWS for g in range(md.num_row_groups))
        col = md.row_group(0).column(md.schema.names.index("image"))
        assert col.compression == "UNCOMPRESSED"
    assert ds.check() == []


def test_iteration_and_random_image_access(multi_shard: Dataset) -> None:
    ds = multi_shard
    rows = sum(b.num_rows for b in ds.iter_batches(["step"], batch_size=256))
    assert rows == ds.num_frames
    all_imgs = ds.read_columns(["image"]).column("image").to_pylist()
    pick = [0, 599, 600, 1499, 1000]
    assert ds.read_images(pick) == [all_imgs[i] for i in pick]
    full = ds.decode(all_imgs[0])
    assert full.shape == (480, 640, 3)
    assert ds.decode(all_imgs[0], (64, 48)).shape == (48, 64, 3)
    assert ds.decode(all_imgs[0], (64, 48), reduced=True).shape == (48, 64, 3)


def test_fingerprint_is_deterministic_and_detects_changes(multi_shard: Dataset, tmp_path: Path) -> None:
    ds = multi_shard
    out = tmp_path / "again"
    with DatasetWriter(out, max_shard_rows=600) as w:
        for i in range(5):
            w.add_trajectory(*read_trajectory(write_recon_file(tmp_path / f"t{i}_r01.hdf5", 300, seed=i)))
    assert Dataset(out).fingerprint == ds.fingerprint
    # Tamper with one image: check() notices.
    shard = out / "frames" / "part-00001.parquet"
    t = pq.read_table(shard)
    imgs = t.column("image").to_pylist()
    imgs[3] = imgs[4]
    t = t.set_column(t.column_names.index("image"), "image", pa.array(imgs, pa.binary()))
    pq.write_table(t, shard, row_group_size=ROW_GROUP_ROWS)
    assert any("fingerprint" in p for p in Dataset(out).check())


@pytest.mark.parametrize(
    ("column", "change"),
    [
        ("lat", lambda a: a + 1.0),  # 1 degree on every latitude
        ("x", lambda a: a + 0.01),
        ("heading", lambda a: a + 0.001),
        ("collision", lambda a: ~a),
        ("east", lambda a: a * 1.001),
        ("lidar", None),
    ],
)
def test_fingerprint_covers_gps_poses_heading_collisions_and_extras(
    multi_shard: Dataset, tmp_path: Path, column: str, change
) -> None:
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(multi_shard.path, out)
    shard = out / "frames" / "part-00000.parquet"
    t = pq.read_table(shard)
    col = t.column(column)
    if change is None:  # a list column: one value of one row
        flat = np.asarray(col.combine_chunks().flatten(), np.float32).copy()
        flat[7] = 1.0 if flat[7] != 1.0 else 2.0
        values = pa.FixedSizeListArray.from_arrays(pa.array(flat), col.type.list_size)
    else:
        values = pa.array(change(col.to_numpy(zero_copy_only=False)), col.type)
    t = t.set_column(t.column_names.index(column), column, values)
    pq.write_table(t, shard, row_group_size=ROW_GROUP_ROWS)
    problems = Dataset(out).check()
    assert any("fingerprint differs" in p for p in problems), problems


def test_version_1_dataset_is_refused_with_a_hint(multi_shard: Dataset, tmp_path: Path) -> None:
    import shutil

    out = tmp_path / "old"
    shutil.copytree(multi_shard.path, out)
    meta = json.loads((out / "dataset.json").read_text())
    meta["version"] = 1
    (out / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="version 1: its fingerprint covers neither GPS") as err:
        Dataset(out)
    assert "revind convert" in str(err.value)


def test_writer_refuses_unsorted_and_gapped_input(tmp_path: Path) -> None:
    t1, _, _ = read_trajectory(write_recon_file(tmp_path / "b_r01.hdf5", 10))
    t0, _, _ = read_trajectory(write_recon_file(tmp_path / "a_r01.hdf5", 10))
    with pytest.raises(DatasetError, match="sorted"), DatasetWriter(tmp_path / "ds") as w:
        w.add_trajectory(t1)
        w.add_trajectory(t0)
    assert not (tmp_path / "ds").exists()
    gapped = t0.filter(pa.array(np.arange(10) != 4))
    with pytest.raises(DatasetError, match="steps"), DatasetWriter(tmp_path / "ds2") as w:
        w.add_trajectory(gapped)
    assert not (tmp_path / "ds2").exists()


def _write_labels(ds: Dataset, name: str, values: np.ndarray, params: dict) -> None:
    w = ds.column_set_writer("labels", name, params)
    off = ds.shard_offsets()
    for i in range(ds.num_shards):
        w.write_shard(i, pa.table({"value": values[off[i] : off[i + 1]].astype(np.float32)}))
    w.commit({"labeler": "test"})


def test_label_sets_are_atomic_resumable_and_fingerprinted(multi_shard: Dataset, tmp_path: Path) -> None:
    ds = multi_shard
    values = (np.arange(ds.num_frames) % 3 == 0).astype(np.float32)
    values[7] = np.nan
    w = ds.column_set_writer("labels", "third", {"k": 3})
    w.write_shard(0, pa.table({"value": values[:600]}))
    assert "third" not in ds.labels(), "a half-written set must not be visible"
    w2 = ds.column_set_writer("labels", "third", {"k": 3})
    assert w2.done_shards() == {0}, "a new writer with the same parameters resumes"
    assert ds.column_set_writer("labels", "third", {"k": 4}).done_shards() == set()
    off = ds.shard_offsets()
    for i in (1, 2):
        w2.write_shard(i, pa.table({"value": values[off[i] : off[i + 1]]}))
    w2.commit({"labeler": "test"})
    assert "third" in ds.labels()
    got = ds.read_column_set("labels", "third").column("value").to_numpy(zero_copy_only=False)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(values))
    assert ds.column_set_writer("labels", "third", {"k": 3}).is_current()
    assert not ds.column_set_writer("labels", "third", {"k": 4}).is_current()
    with pytest.raises(DatasetError, match="rows"):
        ds.column_set_writer("labels", "x", {}).write_shard(0, pa.table({"value": values[:10]}))
    with pytest.raises(DatasetError, match="no label set named 'nope'"):
        ds.read_column_set("labels", "nope")
    ds.remove_column_set("labels", "third")


def test_stale_label_set_is_refused(multi_shard: Dataset, tmp_path: Path) -> None:
    ds = multi_shard
    _write_labels(ds, "stale", np.zeros(ds.num_frames), {})
    meta_path = ds.column_set_dir("labels", "stale") / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["frames_fingerprint"] = "0" * 64
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="fingerprint"):
        ds.read_column_set("labels", "stale")
    assert any("stale" in p for p in ds.check(deep=False))
    ds.remove_column_set("labels", "stale")


def test_rewards_must_be_negative_in_check(multi_shard: Dataset) -> None:
    ds = multi_shard
    w = ds.column_set_writer("rewards", "bad", {})
    off = ds.shard_offsets()
    for i in range(ds.num_shards):
        w.write_shard(i, pa.table({"reward": np.zeros(off[i + 1] - off[i], np.float32)}))
    w.commit({})
    assert any("strictly negative" in p for p in ds.check(deep=False))
    ds.remove_column_set("rewards", "bad")


def test_open_errors_are_clear(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not a dataset directory"):
        Dataset(tmp_path / "nothing")
    (tmp_path / "d").mkdir()
    with pytest.raises(DatasetError, match="missing dataset.json"):
        Dataset(tmp_path / "d")
    (tmp_path / "d" / "dataset.json").write_text('{"format": "revind-dataset", "version": 9}')
    with pytest.raises(DatasetError, match="version 9"):
        Dataset(tmp_path / "d")


def test_a_discarded_segment_leaves_no_shards(tmp_path: Path) -> None:
    table, summary, digests = read_trajectory(write_recon_file(tmp_path / "a_r01.hdf5", 700))
    with DatasetWriter(tmp_path / "ds", max_shard_rows=512) as w:
        seg = w.segment_writer(0)
        seg.add_trajectory(table, summary, digests)
        assert seg.result.shards, "the first shard is written as rows arrive"
        seg.discard()
        assert not list(w.frames_dir.iterdir())
        w.add_segment(seg.close())
        w.add_trajectory(table, summary, digests)
    assert Dataset(tmp_path / "ds").num_frames == 700


def test_read_shard_rows_and_extra_files(multi_shard: Dataset) -> None:
    ds = multi_shard
    whole = ds.read_shard(1, ["step", "image"])
    part = ds.read_shard(1, ["step", "image"], rows=(500, 530))
    assert part.equals(whole.slice(500, 30))
    w = ds.column_set_writer("labels", "with_model", {})
    off = ds.shard_offsets()
    for i in range(ds.num_shards):
        w.write_shard(i, pa.table({"value": np.zeros(off[i + 1] - off[i], np.float32)}))
    w.commit({"labeler": "test"}, extra_files={"model.pt": b"weights"})
    assert (ds.column_set_dir("labels", "with_model") / "model.pt").read_bytes() == b"weights"
    assert not w.staging.exists()
    ds.remove_column_set("labels", "with_model")
