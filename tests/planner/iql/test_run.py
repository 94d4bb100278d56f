"""The run directory class: run.json checked and round-tripped in its key order, typed links, freshness."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pytest

from datatools.dataset import Dataset
from planner.iql.errors import RunError
from planner.iql.run import DatasetLink, EncoderLink, RunDir, RunMeta
from planner.iql.train import train
from tests.planner.iql.test_train_run import tiny_config
from tests.planner.iql.toy_data import make_dataset, write_reward


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    ds = make_dataset(tmp_path_factory.mktemp("rundir") / "ds", [30, 25])
    write_reward(ds, "grass")
    return ds


def iql_json(ds: Dataset) -> dict:
    """A run.json laid out as the IQL trainer writes it."""
    return {
        "format": "revind-iql-run",
        "version": 1,
        "created_at": "2026-01-01T00:00:00Z",
        "status": "training",
        "step": 10,
        "config": {"seed": 3},
        "reward_names": ["grass"],
        "head_names": ["grass", "distance"],
        "rewards": {"grass": {"params": {"test": "grass"}, "key": ds.column_set("rewards", "grass").key}},
        "dataset": {"path": str(ds.path), "fingerprint": ds.fingerprint, "num_frames": ds.num_frames, "name": "toy"},
        "max_training_rho": 4.5,
        "encoder_from": {"run": "/somewhere/base", "fingerprint": "ab" * 32},
        "image_size": [64, 48],
        "target_network": "a sentence",
        "awr_convention": "another",
        "method": "iql",
    }


def baseline_json(ds: Dataset) -> dict:
    """A run.json laid out as the baselines' trainer writes it (method after created_at, filter after rewards)."""
    data = iql_json(ds)
    out = {"format": "revind-iql-run", "version": 2, "created_at": data["created_at"], "method": "fbc"}
    for key in ("status", "step", "config", "reward_names", "head_names", "rewards"):
        out[key] = data[key]
    out["filter"] = {"kept_trajectories": 1}
    for key in ("dataset", "max_training_rho"):
        out[key] = data[key]
    out.update(encoder_from=None, image_size=[64, 48], actor_loss="a sentence")
    return out


@pytest.mark.parametrize("make", [iql_json, baseline_json])
def test_run_json_round_trips_with_its_key_order(dataset: Dataset, make, tmp_path: Path) -> None:
    data = make(dataset)
    meta = RunMeta.from_json(data, tmp_path / "run.json")
    assert json.dumps(meta.to_json()) == json.dumps(data)
    assert meta.dataset == DatasetLink(str(dataset.path), dataset.fingerprint, dataset.num_frames, "toy")
    assert meta.config.seed == 3 and meta.step == 10 and [r.name for r in meta.reward_sets] == ["grass"]


def test_iql_run_json_without_method_reads_as_iql(dataset: Dataset, tmp_path: Path) -> None:
    data = iql_json(dataset)
    del data["method"]
    meta = RunMeta.from_json(data, tmp_path / "run.json")
    assert meta.method == "iql" and meta.encoder_from == EncoderLink("/somewhere/base", "ab" * 32)


@pytest.mark.parametrize(
    ("change", "message", "field"),
    [
        ({"version": 7}, "is not 'revind-iql-run' v1 or v2", "format"),
        ({"format": "revind-graph"}, "is not 'revind-iql-run'", "format"),
        ({"method": "ppo"}, "unknown method 'ppo'", "method"),
        ({"method": "bc"}, "not a version 1 run", "method"),
    ],
)
def test_an_unknown_version_or_method_is_one_line_naming_the_file_and_field(
    dataset: Dataset, tmp_path: Path, change: dict, message: str, field: str
) -> None:
    (tmp_path / "run.json").write_text(json.dumps({**iql_json(dataset), **change}))
    with pytest.raises(RunError) as err:
        _ = RunDir(tmp_path).meta
    text = str(err.value)
    assert message in text and str(tmp_path / "run.json") in text and field in text and "\n" not in text


def test_a_missing_field_is_named(dataset: Dataset, tmp_path: Path) -> None:
    data = iql_json(dataset)
    del data["max_training_rho"]
    (tmp_path / "run.json").write_text(json.dumps(data))
    with pytest.raises(RunError, match="no 'max_training_rho'"):
        _ = RunDir(tmp_path).meta


def test_status_is_none_before_run_json_exists(tmp_path: Path) -> None:
    assert RunDir(tmp_path / "nothing").status() is None
    with pytest.raises(RunError, match="no run.json"):
        _ = RunDir(tmp_path / "nothing").meta


def test_a_run_is_fresh_until_its_frames_or_reward_sets_change(tmp_path: Path) -> None:
    ds = make_dataset(tmp_path / "ds", [30, 25])
    write_reward(ds, "grass")
    directory = RunDir(tmp_path / "run")
    directory.path.mkdir()
    directory.write_meta(RunMeta.from_json(iql_json(ds), directory.meta_path))
    assert RunDir(directory.path).is_fresh(ds)
    other = make_dataset(tmp_path / "other", [30, 26])
    write_reward(other, "grass")
    assert not RunDir(directory.path).is_fresh(other)
    writer = ds.column_set_writer("rewards", "grass", {"test": "recomputed"})
    writer.write_shard(0, pa.table({"reward": [-1.0] * ds.num_frames}))
    writer.commit({"spec": {"expression": "-1"}})
    assert not RunDir(directory.path).is_fresh(ds)


def test_loading_reads_each_file_once(dataset: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run_dir = train(dataset.path, ["grass"], tmp_path / "run", tiny_config(steps=2))
    reads: list[str] = []
    real_read_bytes, real_read_text = Path.read_bytes, Path.read_text
    monkeypatch.setattr(Path, "read_bytes", lambda p: reads.append(p.name) or real_read_bytes(p))
    monkeypatch.setattr(Path, "read_text", lambda p, *a, **k: reads.append(p.name) or real_read_text(p, *a, **k))
    run = RunDir(run_dir).load()
    assert sorted(reads) == ["checkpoint.pt", "run.json"]
    assert run.fingerprint == RunDir(run_dir).fingerprint() and run.meta.dataset.fingerprint == dataset.fingerprint
