"""The Ray engine on a local Ray (``ray.init(num_cpus=2)``, once for the module) gives the local engine's sets.

Labels, classifier probabilities and meta.json are compared with the local engine's on the same frames
(timings, creation time and the engine's name aside); shards staged by one engine are resumed by the
other; converted datasets have the local engine's fingerprint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

from datatools.dataset import Dataset
from datatools.engines import EngineConfig
from labelers import hsv
from labelers.classifier.config import ClassifierConfig
from labelers.classifier.labeler import run_classifier
from labelers.engine import run_column_set
from tests.labelers.helpers import grass_pattern_dataset

ray = pytest.importorskip("ray", reason="the Ray engine needs the ray extra: pip install -e '.[ray]'")
RAY = EngineConfig("ray")
VOLATILE = {"created_at", "engine", "decode_s", "train_s"}


@pytest.fixture(scope="module", autouse=True)
def local_ray() -> Any:
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=100 * 2**20)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def sharded(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    # 5 shards of 512 rows and one of 260: batches of 256 cross no shard edge, but Ray may split blocks anywhere.
    ds, _ = grass_pattern_dataset(tmp_path_factory.mktemp("ray") / "ds", num_traj=6, steps=470, max_shard_rows=512)
    assert ds.num_shards == 6
    return ds


@pytest.fixture(scope="module")
def one_shard(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    ds, _ = grass_pattern_dataset(tmp_path_factory.mktemp("ray1") / "ds", num_traj=2, steps=330)
    assert ds.num_shards == 1 and ds.num_frames == 660
    return ds


def snapshot(ds: Dataset, name: str) -> tuple[pa.Table, dict[str, Any]]:
    meta = ds.column_set("labels", name).meta
    return ds.read_column_set("labels", name), {k: v for k, v in meta.items() if k not in VOLATILE}


def test_hsv_on_ray_equals_the_local_engine_and_resumes_its_staging(sharded: Dataset) -> None:
    config = hsv.preset("grass")
    local = hsv.run_hsv(sharded, "grass", config, workers=2, progress=False)
    assert local.meta["engine"] == "local"
    want_table, want_meta = snapshot(sharded, "grass")
    assert hsv.run_hsv(sharded, "grass", config, progress=False, engine=RAY).skipped  # current: nothing to do

    res = hsv.run_hsv(sharded, "grass", config, force=True, progress=False, engine=RAY)
    assert res.computed == list(range(sharded.num_shards)) and res.meta["engine"] == "ray"
    got_table, got_meta = snapshot(sharded, "grass")
    assert got_table.equals(want_table)
    assert got_meta == want_meta

    # A run killed after two shards (staged by the local engine) is finished on Ray: only the rest is computed.
    params = hsv.job_params(config)
    writer = sharded.column_set_writer("labels", "resumed", params)
    for i in (0, 3):
        writer.write_shard(i, hsv.label_shard(str(sharded.path), i, params))
    res = run_column_set(
        sharded, "labels", "resumed", hsv.label_shard, params, progress=False, batch_job=hsv.BATCH_JOB, engine=RAY
    )
    assert res.resumed == [0, 3] and res.computed == [1, 2, 4, 5]
    assert sharded.read_column_set("labels", "resumed").equals(want_table)


def test_a_shard_is_read_in_row_group_pieces_that_cover_it_once(one_shard: Dataset, sharded: Dataset) -> None:
    from labelers.ray_engine import shard_pieces

    assert shard_pieces(one_shard, [0]) == [(0, 0, 512), (0, 512, 660)]
    assert shard_pieces(one_shard, [0], piece_rows=1024) == [(0, 0, 660)]
    assert shard_pieces(sharded, [1, 5]) == [(1, 0, 512), (5, 0, 260)]
    with pytest.raises(ValueError, match="multiple of the row group"):
        shard_pieces(one_shard, [0], piece_rows=300)


def test_hsv_on_ray_of_a_shard_of_several_pieces_equals_the_local_engine(one_shard: Dataset) -> None:
    config = hsv.preset("grass")
    hsv.run_hsv(one_shard, "local", config, workers=2, progress=False)
    hsv.run_hsv(one_shard, "ray", config, progress=False, engine=RAY)
    assert one_shard.read_column_set("labels", "ray").equals(one_shard.read_column_set("labels", "local"))


def test_classifier_in_a_ray_actor_pool_equals_the_local_engine(sharded: Dataset) -> None:
    truth = sharded.read_column_set("labels", "grass").column("value").to_numpy().copy()
    partial = np.full(len(truth), np.nan, np.float32)
    partial[::5] = truth[::5]
    writer = sharded.column_set_writer("labels", "person", {"labeler": "test", "every": 5})
    offsets = sharded.shard_offsets()
    for i in range(sharded.num_shards):
        writer.write_shard(i, pa.table({"value": pa.array(partial[offsets[i] : offsets[i + 1]], pa.float32())}))
    writer.commit({"labeler": "test"})
    config = ClassifierConfig(epochs=2, batch_size=64, threads=1, min_labelled=10)

    run_classifier(sharded, "cnn", "person", config, workers=1, progress=False)
    want_table, want_meta = snapshot(sharded, "cnn")
    res = run_classifier(sharded, "cnn", "person", config, force=True, progress=False, engine=RAY)
    assert res.meta["engine"] == "ray"
    got_table, got_meta = snapshot(sharded, "cnn")
    assert got_table.column_names == ["value", "confidence"]
    assert got_table.equals(want_table)  # bit for bit: inference runs in fixed-shape passes
    assert got_meta == want_meta


def test_conversions_on_ray_have_the_local_fingerprint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from datatools import recon
    from datatools.bags.convert import convert_bags
    from tests.datatools.bags.bagfiles import bag_path, make_drive, write_bag
    from tests.datatools.recon_files import SAMPLE_FILES

    monkeypatch.setattr(recon, "RUN_BYTES", 1)  # one task per RECON file (the sample's files are small)
    assert len(recon.split_runs(SAMPLE_FILES)) == 3
    recon.convert_recon(SAMPLE_FILES, tmp_path / "r_local", workers=2, progress=False)
    recon.convert_recon(SAMPLE_FILES, tmp_path / "r_ray", progress=False, engine=RAY)
    a, b = Dataset(tmp_path / "r_local"), Dataset(tmp_path / "r_ray")
    assert a.num_shards == 3 and a.fingerprint == b.fingerprint and a.meta.world_frame == b.meta.world_frame
    assert not b.check()

    bags = [
        write_bag(make_drive(2.0), bag_path(tmp_path / stem, container, stem), container)
        for stem, container in (("b_second", "rosbag2-mcap"), ("a_first", "rosbag1"))
    ]
    convert_bags(bags, tmp_path / "b_local", workers=2, progress=False)
    convert_bags(bags, tmp_path / "b_ray", progress=False, engine=RAY)
    a, b = Dataset(tmp_path / "b_local"), Dataset(tmp_path / "b_ray")
    assert a.fingerprint == b.fingerprint and a.meta.converter == b.meta.converter


def test_a_frame_that_does_not_decode_fails_the_ray_job_in_one_line(tmp_path: Path) -> None:
    from datatools.errors import DatasetError
    from tests.labelers.helpers import GREEN_BGR, frame_jpeg, make_dataset

    jpegs = [frame_jpeg(GREEN_BGR, seed=s) for s in range(6)]
    jpegs[4] = b"\xff\xd8 not a jpeg"
    ds = make_dataset(tmp_path / "bad", {"t0": jpegs})
    with pytest.raises(DatasetError, match=r"frame \(t0, step 4\) does not decode") as err:
        hsv.run_hsv(ds, "grass", hsv.preset("grass"), progress=False, engine=RAY)
    assert "\n" not in err.value.one_line() and ds.labels() == []
