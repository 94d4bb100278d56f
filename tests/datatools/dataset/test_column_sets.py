"""Label and reward sets as typed directories: their format marker, version check and freshness."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from datatools.dataset import SET_FORMAT, SET_VERSION, ColumnSet, ColumnSetVersionError, Dataset, DatasetWriter
from datatools.errors import DatasetError
from datatools.recon import read_trajectory
from tests.datatools.recon_files import write_recon_file


@pytest.fixture()
def dataset(tmp_path: Path) -> Dataset:
    with DatasetWriter(tmp_path / "ds", max_shard_rows=600) as w:
        for i in range(2):
            table, summary, _ = read_trajectory(write_recon_file(tmp_path / f"t{i}_r01.hdf5", 400, seed=i))
            w.add_trajectory(table, summary)
    return Dataset(tmp_path / "ds")


def _commit_labels(ds: Dataset, name: str) -> Path:
    w = ds.column_set_writer("labels", name, {"k": 1})
    off = ds.shard_offsets()
    for i in range(ds.num_shards):
        w.write_shard(i, pa.table({"value": np.zeros(off[i + 1] - off[i], np.float32)}))
    return w.commit({"labeler": "test", "format": "the labeler's own field"})


def _edit_meta(root: Path, **changes: object) -> None:
    path = root / "meta.json"
    meta = json.loads(path.read_text())
    for key, value in changes.items():
        if value is None:
            meta.pop(key, None)
        else:
            meta[key] = value
    path.write_text(json.dumps(meta))


def test_committed_set_names_its_format_and_reads_back_typed(dataset: Dataset) -> None:
    root = _commit_labels(dataset, "g")
    meta = json.loads((root / "meta.json").read_text())
    assert (meta["set_format"], meta["set_version"]) == (SET_FORMAT, SET_VERSION)
    assert meta["format"] == "the labeler's own field", "a labeler's own fields are kept as they are"
    column_set = dataset.column_set("labels", "g")
    assert isinstance(column_set, ColumnSet)
    assert (column_set.path, column_set.kind, column_set.name) == (root, "labels", "g")
    assert column_set.key == meta["key"] and column_set.params == {"k": 1} and column_set.labeler == "test"
    assert column_set.is_fresh(dataset)
    assert dataset.column_set_writer("labels", "g", {"k": 1}).is_current()


def test_set_without_the_marker_is_read_as_version_1(dataset: Dataset) -> None:
    root = _commit_labels(dataset, "old")
    _edit_meta(root, set_format=None, set_version=None)
    assert dataset.column_set("labels", "old").is_fresh(dataset)
    assert dataset.read_column_set("labels", "old").num_rows == dataset.num_frames
    assert dataset.column_set_writer("labels", "old", {"k": 1}).is_current()


@pytest.mark.parametrize(("field", "value"), [("set_version", 99), ("set_format", "someone-else")])
def test_unknown_version_or_format_is_one_line_naming_file_and_field(
    dataset: Dataset, field: str, value: object
) -> None:
    root = _commit_labels(dataset, "future")
    _edit_meta(root, **{field: value})
    with pytest.raises(ColumnSetVersionError) as err:
        dataset.read_column_set("labels", "future")
    line = err.value.one_line()
    assert "\n" not in line and str(root / "meta.json") in line and field in line
    with pytest.raises(ColumnSetVersionError):
        dataset.column_set_writer("labels", "future", {"k": 1}).is_current()


def test_stale_set_is_not_fresh_and_require_fresh_names_it(dataset: Dataset) -> None:
    root = _commit_labels(dataset, "stale")
    _edit_meta(root, frames_fingerprint="0" * 64)
    column_set = dataset.column_set("labels", "stale")
    assert not column_set.is_fresh(dataset)
    assert dataset.info()["labels"]["stale"]["fresh"] is False
    with pytest.raises(DatasetError, match="fingerprint differs") as err:
        column_set.require_fresh(dataset, hint="re-run it")
    assert err.value.field == "frames_fingerprint"
    assert not dataset.column_set_writer("labels", "stale", {"k": 1}).is_current()
