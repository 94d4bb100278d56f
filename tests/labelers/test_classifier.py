"""Learned classifier: trains on labelled frames only, trajectory split, writes value + confidence; suggest."""

from __future__ import annotations

import csv
import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from datatools.dataset import Dataset
from labelers.classifier.config import ClassifierConfig
from labelers.classifier.evaluation import binary_metrics, split_trajectories
from labelers.classifier.labeler import MODEL_FILE, TRAINING_FRAMES_FILE, run_classifier
from labelers.classifier.network import decode_frames_bgr, predict
from labelers.classifier.stored import load_classifier, run_classifier_from
from labelers.errors import ClassifierError, LabelSetError
from labelers.label_studio import export_tasks, suggest
from revind.cli import main
from tests.labelers.helpers import grass_pattern_dataset, make_dataset

FAST = ClassifierConfig(epochs=6, batch_size=32, threads=1, min_labelled=10)


def write_labels(ds: Dataset, name: str, values: np.ndarray) -> None:
    w = ds.column_set_writer("labels", name, {"labeler": "test", "values": np.nan_to_num(values, nan=-1).tolist()})
    offsets = ds.shard_offsets()
    for i in range(ds.num_shards):
        w.write_shard(i, pa.table({"value": pa.array(values[offsets[i] : offsets[i + 1]], pa.float32())}))
    w.commit({"labeler": "test"})


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> tuple[Dataset, np.ndarray]:
    ds, truth = grass_pattern_dataset(tmp_path_factory.mktemp("c") / "ds", num_traj=8, steps=42, size=(64, 48))
    truth_arr = np.array([truth[k] for k in sorted(truth)], np.float32)
    partial = np.full(len(truth_arr), np.nan, np.float32)
    partial[::3] = truth_arr[::3]  # a person labelled every third frame
    write_labels(ds, "side", partial)
    return ds, truth_arr


def test_trains_on_labelled_frames_and_labels_every_frame(labelled: tuple[Dataset, np.ndarray]) -> None:
    ds, truth = labelled
    res = run_classifier(ds, "side_cnn", "side", FAST, workers=1, progress=False)
    t = ds.read_column_set("labels", "side_cnn")
    p = t.column("value").to_numpy()
    c = t.column("confidence").to_numpy()
    assert np.isfinite(p).all() and np.all((p >= 0) & (p <= 1))
    np.testing.assert_allclose(c, np.maximum(p, 1 - p))
    meta = ds.column_set("labels", "side_cnn").meta
    assert meta["labeler"] == "classifier" and meta["train_on"] == "side"
    assert meta["labelled_frames"] == len(range(0, len(truth), 3))
    held = meta["heldout"]
    assert len(meta["heldout_trajectories"]) == 2 and meta["train_trajectories"] == 6
    assert held["frames"] + meta["train_frames"] == meta["labelled_frames"]
    assert held["accuracy"] >= 0.9 and held["f1"] is not None
    assert binary_metrics(truth, p)["balanced_accuracy"] >= 0.9  # the patterns are easy: it must learn them
    assert res.meta["params"]["config"]["epochs"] == 6
    assert run_classifier(ds, "side_cnn", "side", FAST, workers=1, progress=False).skipped
    # Suggest: unlabelled frames only, most uncertain first, spread within trajectories.
    picks = suggest(ds, "side_cnn", 10, min_gap=4)
    assert len(picks) == 10
    rows = [s.row for s in picks]
    assert all(r % 3 != 0 for r in rows)
    u = [s.uncertainty for s in picks]
    assert u == sorted(u, reverse=True)
    by_traj: dict[str, list[int]] = {}
    for s in picks:
        by_traj.setdefault(s.traj_id, []).append(s.step)
    assert all(abs(a - b) >= 4 for steps in by_traj.values() for a in steps for b in steps if a != b)
    predictions = {s.row: s.probability for s in picks}
    out = export_tasks(ds, "side", Path(ds.path).parent / "next", np.array(rows), predictions=predictions)
    tasks = json.loads((out.path / "tasks.json").read_text())
    assert tasks[0]["predictions"][0]["result"][0]["value"]["choices"][0] in ("yes", "no")
    # The same through the command line: a ranking CSV, and tasks ready for Label Studio.
    tmp = Path(ds.path).parent
    argv = ["label", "suggest", str(ds.path), "--name", "side_cnn", "-k", "10", "--min-gap", "4"]
    assert main([*argv, "-o", str(tmp / "next.csv"), "--export", str(tmp / "next_cli")]) == 0
    lines = (tmp / "next.csv").read_text().splitlines()
    assert lines[0] == "traj_id,step,row,probability,uncertainty" and [int(x.split(",")[2]) for x in lines[1:]] == rows
    assert len(json.loads((tmp / "next_cli" / "tasks.json").read_text())) == 10
    sel = ["--frames", f"@{tmp / 'next.csv'}", "--predictions", "side_cnn"]
    assert main(["label", "export-tasks", str(ds.path), "--name", "side", "-o", str(tmp / "again"), *sel]) == 0
    again = json.loads((tmp / "again" / "tasks.json").read_text())
    assert sorted(t["data"]["row"] for t in again) == sorted(rows) and all("predictions" in t for t in again)


def test_classifier_refuses_unusable_labels(labelled: tuple[Dataset, np.ndarray]) -> None:
    ds, truth = labelled
    few = np.full(len(truth), np.nan, np.float32)
    few[:5] = 1
    write_labels(ds, "few", few)
    with pytest.raises(ClassifierError, match="5 labelled frames"):
        run_classifier(ds, "x", "few", FAST, workers=1, progress=False)
    one = np.full(len(truth), np.nan, np.float32)
    one[:40] = 1
    write_labels(ds, "one", one)
    with pytest.raises(ClassifierError, match="one class"):
        run_classifier(ds, "x", "one", FAST, workers=1, progress=False)
    with pytest.raises(LabelSetError):
        run_classifier(ds, "side", "side", FAST, workers=1, progress=False)
    with pytest.raises(LabelSetError, match="not a classifier"):
        suggest(ds, "side", 5)


def test_trajectory_split_is_seeded_and_disjoint() -> None:
    ids = [f"t{i}" for i in range(10)]
    a, b = split_trajectories(ids * 3, 0.2, 0)
    assert len(b) == 2 and not set(a) & set(b) and sorted(a + b) == ids
    assert split_trajectories(ids, 0.2, 0) == (a, b)
    assert split_trajectories(["only"], 0.2, 0) == (["only"], [])


def test_binary_metrics() -> None:
    m = binary_metrics(np.array([1, 1, 0, 0, 0, 0]), np.array([0.9, 0.2, 0.1, 0.1, 0.7, 0.3]))
    assert m["accuracy"] == pytest.approx(4 / 6)
    assert m["balanced_accuracy"] == pytest.approx((0.5 + 0.75) / 2)
    assert m["f1"] == pytest.approx(2 * 1 / (2 * 1 + 1 + 1))


def test_pool_inference_equals_inline(tmp_path: Path) -> None:
    # Two row-group pieces per shard across two spawned workers give the inline run's values exactly.
    ds, truth = grass_pattern_dataset(tmp_path / "ds", num_traj=2, steps=300, size=(64, 48))
    truth_arr = np.array([truth[k] for k in sorted(truth)], np.float32)
    partial = np.full(len(truth_arr), np.nan, np.float32)
    partial[::10] = truth_arr[::10]
    write_labels(ds, "few", partial)
    config = ClassifierConfig(epochs=1, threads=1, min_labelled=10)
    run_classifier(ds, "inline", "few", config, workers=1, progress=False)
    pooled = run_classifier(ds, "pooled", "few", config, workers=2, progress=False)
    assert pooled.computed == [0]
    a = ds.read_column_set("labels", "inline")
    b = ds.read_column_set("labels", "pooled")
    np.testing.assert_array_equal(a.column("value").to_numpy(), b.column("value").to_numpy())


def test_the_set_keeps_its_weights_and_frame_list_and_from_rescores_with_them(
    labelled: tuple[Dataset, np.ndarray], tmp_path: Path
) -> None:
    ds, truth = labelled
    run_classifier(ds, "kept", "side", FAST, workers=1, progress=False)
    root = ds.column_set_dir("labels", "kept")
    meta = ds.column_set("labels", "kept").meta
    assert not any((Path(ds.path) / ".staging" / "labels").glob("kept-*"))  # the staging copy is gone
    assert meta["weights_sha256"] == hashlib.sha256((root / MODEL_FILE).read_bytes()).hexdigest()
    rows = list(csv.DictReader((root / TRAINING_FRAMES_FILE).read_text().splitlines()))
    assert len(rows) == meta["labelled_frames"]
    assert sum(r["split"] == "heldout" for r in rows) == meta["heldout"]["frames"]
    assert {r["traj_id"] for r in rows if r["split"] == "heldout"} == set(meta["heldout_trajectories"])
    index = {(t, s): i for i, (t, s) in enumerate(zip(*_traj_steps(ds), strict=True))}
    assert all(float(r["target"]) == truth[index[(r["traj_id"], int(r["step"]))]] for r in rows)
    # The committed weights alone reproduce every value the set holds.
    model, size = load_classifier(root)
    frames = decode_frames_bgr(ds.read_images(np.arange(ds.num_frames)), size, ds.image_size)
    values = ds.read_column_set("labels", "kept").column("value").to_numpy()
    np.testing.assert_allclose(predict(model, frames), values, rtol=0, atol=1e-6)
    # Another dataset (two of the trajectories, re-written) re-scored through the CLI with the same weights.
    other = make_dataset(tmp_path / "other", {t: _images_of(ds, t) for t in ("traj01", "traj05")}, max_shard_rows=50)
    argv = ["label", "classifier", str(other.path), "--name", "again", "--from", str(root), "--workers", "1"]
    assert main(argv) == 0
    again = Dataset(other.path)
    got = again.read_column_set("labels", "again").column("value").to_numpy()
    sel = [i for i, t in enumerate(_traj_steps(ds)[0]) if t in ("traj01", "traj05")]
    np.testing.assert_array_equal(got, values[sel])
    m2 = again.column_set("labels", "again").meta
    assert m2["weights_sha256"] == meta["weights_sha256"] and m2["weights_from"]["heldout"] == meta["heldout"]
    assert (again.column_set_dir("labels", "again") / TRAINING_FRAMES_FILE).read_bytes() == (
        root / TRAINING_FRAMES_FILE
    ).read_bytes()
    assert main(argv) == 0 and run_classifier_from(again, "again", root, workers=1, progress=False).skipped
    assert again.check() == []


def test_from_refuses_what_is_not_a_classifier_set(labelled: tuple[Dataset, np.ndarray], capsys) -> None:
    ds, _ = labelled
    bad = ["label", "classifier", str(ds.path), "--name", "x", "--from"]
    assert main([*bad, str(ds.column_set_dir("labels", "side"))]) == 1
    assert "not a classifier label set" in capsys.readouterr().err
    assert main([*bad, str(Path(ds.path) / "nowhere")]) == 1
    assert "no meta.json" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # --from and --train-on together
        main([*bad, "a", "--train-on", "side"])


def _traj_steps(ds: Dataset) -> tuple[list[str], list[int]]:
    t = ds.read_columns(["traj_id", "step"])
    return t.column("traj_id").to_pylist(), t.column("step").to_pylist()


def _images_of(ds: Dataset, traj: str) -> list[bytes]:
    trajs, _ = _traj_steps(ds)
    return ds.read_images([i for i, t in enumerate(trajs) if t == traj])
