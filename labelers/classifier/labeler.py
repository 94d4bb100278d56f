"""``revind label classifier``: train on a label set's labelled frames, then label every frame."""

from __future__ import annotations

import csv
import hashlib
import io
import shutil
import time
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from datatools.atomic import atomic_write_bytes
from datatools.dataset import Dataset
from datatools.engines import LOCAL, EngineConfig
from datatools.threads import keeps_torch_threads, torch_threads
from labelers.classifier.config import ClassifierConfig
from labelers.classifier.evaluation import binary_metrics, split_trajectories
from labelers.classifier.network import (
    MODEL_DESCRIPTION,
    decode_frames_bgr,
    load_state,
    predict,
    state_bytes,
    train_classifier,
)
from labelers.engine import BatchJob, RunResult, read_shard_rows, run_column_set
from labelers.errors import ClassifierError, LabelSetError
from labelers.frames import FrameIndex

MODEL_FILE = "classifier.pt"
TRAINING_FRAMES_FILE = "training_frames.csv"
TIMINGS = ("decode_s", "train_s")
"""Training facts that vary run to run: kept in meta.json, not in the weights file."""
VERSION = 2
"""Part of every classifier set's parameters: bump it when a change alters the model or its output."""


class _BatchClassifier:
    """:func:`classifier_shard`'s work on a batch of frames, for Ray's actor pool: weights load once."""

    def __init__(self, dataset_path: str, params: dict[str, Any]) -> None:
        import torch

        torch.set_num_threads(1)  # one actor per CPU
        ds = Dataset(dataset_path)
        writer = ds.column_set_writer("labels", params["name"], params)
        self.size = tuple(params["config"]["size"])
        self.src_size = ds.image_size
        self.model, _ = load_state((writer.staging / MODEL_FILE).read_bytes(), self.size)

    def __call__(self, batch: pa.Table) -> pa.Table:
        jpegs = batch.column("image").to_pylist()
        prob = predict(self.model, decode_frames_bgr(jpegs, self.size, self.src_size))
        return _label_table(prob)


BATCH_JOB = BatchJob(columns=("image",), make=_BatchClassifier, stateful=True)
"""Classifier labelling as a batch function (for ``--engine ray``)."""


def _label_table(prob: NDArray[np.float32]) -> pa.Table:
    conf = np.maximum(prob, 1 - prob)
    return pa.table({"value": pa.array(prob, pa.float32()), "confidence": pa.array(conf, pa.float32())})


def classifier_shard(
    dataset_path: str, shard: int, params: dict[str, Any], rows: tuple[int, int] | None = None
) -> pa.Table:
    """value/confidence of one shard from the model trained for ``params`` (kept in the staging folder)."""
    with torch_threads(1):  # one process per core already
        ds = Dataset(dataset_path)
        writer = ds.column_set_writer("labels", params["name"], params)
        size = tuple(params["config"]["size"])
        model, _ = load_state((writer.staging / MODEL_FILE).read_bytes(), size)
        jpegs = read_shard_rows(ds, shard, ["image"], rows).column("image").to_pylist()
        prob = predict(model, decode_frames_bgr(jpegs, size, ds.image_size))
    return _label_table(prob)


def run_classifier(
    dataset: Dataset,
    name: str,
    train_on: str,
    config: ClassifierConfig = ClassifierConfig(),
    *,
    workers: int | None = None,
    force: bool = False,
    progress: bool | None = None,
    engine: EngineConfig = LOCAL,
) -> RunResult:
    """Train on ``labels/<train_on>/``'s labelled frames and write ``labels/<name>/`` for every frame."""
    import sys

    if progress is None:
        progress = sys.stderr.isatty()
    if name == train_on:
        raise LabelSetError(
            "the classifier's output would replace its training labels",
            field="name",
            hint="give the classifier's label set another --name",
        )
    train_meta = dataset.column_set("labels", train_on).meta
    target = dataset.read_column_set("labels", train_on, ["value"]).column("value").to_numpy()
    params = {
        "labeler": "classifier",
        "version": VERSION,
        "name": name,
        "train_on": train_on,
        "train_on_key": train_meta.get("key"),
        "config": config.to_params(),
    }
    writer = dataset.column_set_writer("labels", name, params)
    if writer.is_current() and not force:
        return run_column_set(dataset, "labels", name, classifier_shard, params, progress=False)
    model_path = writer.staging / MODEL_FILE
    if force and writer.staging.exists():
        shutil.rmtree(writer.staging)
    if model_path.is_file() and (writer.staging / TRAINING_FRAMES_FILE).is_file():
        _, training = load_state(model_path.read_bytes(), config.size)
    else:
        training = _train_and_stage(dataset, train_on, target, config, model_path, progress)
    weights = model_path.read_bytes()
    meta = {
        "labeler": "classifier",
        "train_on": train_on,
        "train_on_labeler": train_meta.get("labeler"),
        "model": MODEL_DESCRIPTION,
        "weights_file": MODEL_FILE,
        "weights_sha256": hashlib.sha256(weights).hexdigest(),
        "training_frames_file": TRAINING_FRAMES_FILE,
        **training,
    }
    extra_files = {MODEL_FILE: weights, TRAINING_FRAMES_FILE: (writer.staging / TRAINING_FRAMES_FILE).read_bytes()}
    return label_with_weights(
        dataset,
        name,
        params,
        meta,
        extra_files,
        workers=workers,
        force=force,
        progress=progress,
        batch_job=BATCH_JOB,
        engine=engine,
    )


def label_with_weights(
    dataset: Dataset,
    name: str,
    params: dict[str, Any],
    meta: dict[str, Any],
    extra_files: dict[str, bytes],
    *,
    workers: int | None,
    force: bool,
    progress: bool,
    batch_job: BatchJob | None = None,
    engine: EngineConfig = LOCAL,
) -> RunResult:
    """Score every frame with the weights staged as ``classifier.pt`` and commit the set with ``extra_files``
    (spawned workers: torch's thread pools do not survive a fork)."""
    return run_column_set(
        dataset,
        "labels",
        name,
        classifier_shard,
        params,
        meta=meta,
        workers=workers,
        force=force,
        progress=progress,
        desc=f"label {name}",
        start_method="spawn",
        restart=False,  # the staging folder holds the weights to score with
        batch_job=batch_job,
        engine=engine,
        extra_files=extra_files,
    )


@keeps_torch_threads
def _train_and_stage(
    dataset: Dataset,
    train_on: str,
    target: NDArray[np.float32],
    config: ClassifierConfig,
    model_path: Any,
    progress: bool,
) -> dict[str, Any]:
    import torch

    if config.threads:
        torch.set_num_threads(int(config.threads))  # restored on return (keeps_torch_threads)
    labelled = np.nonzero(np.isfinite(target))[0]
    if len(labelled) < config.min_labelled:
        raise ClassifierError(
            f"{len(labelled)} labelled frames, fewer than {config.min_labelled}",
            path=dataset.column_set_dir("labels", train_on),
            field="value",
            hint="label more frames (revind label export-tasks / manual)",
        )
    y = target[labelled].astype(np.float32)
    if np.all(y >= 0.5) or np.all(y < 0.5):
        raise ClassifierError(
            "all labelled frames are of one class",
            path=dataset.column_set_dir("labels", train_on),
            field="value",
            hint="label some frames of the other class",
        )
    index = FrameIndex.of(dataset)
    trajs, _ = index.traj_and_step(labelled)
    train_ids, held_ids = split_trajectories(trajs, config.holdout, config.seed)
    held_set = set(held_ids)
    is_held = np.array([t in held_set for t in trajs], bool)
    t0 = time.perf_counter()
    frames = decode_frames_bgr(dataset.read_images(labelled), config.size, dataset.image_size)
    decode_s = time.perf_counter() - t0
    tr = ~is_held
    if len(np.unique(y[tr] >= 0.5)) < 2:
        raise ClassifierError(
            "the training trajectories' labelled frames are all of one class",
            path=dataset.column_set_dir("labels", train_on),
            field="value",
            hint="label both classes in more trajectories, or lower --holdout",
        )
    t0 = time.perf_counter()
    model, losses = train_classifier(frames[tr], y[tr], config, progress=progress)
    train_s = time.perf_counter() - t0
    heldout = binary_metrics(y[is_held], predict(model, frames[is_held])) if is_held.any() else None
    training = {
        "labelled_frames": int(len(labelled)),
        "train_frames": int(tr.sum()),
        "train_trajectories": len(train_ids),
        "heldout_trajectories": held_ids if len(held_ids) <= 50 else len(held_ids),
        "heldout": heldout,
        "train_accuracy": binary_metrics(y[tr], predict(model, frames[tr]))["accuracy"],
        "losses": [round(v, 5) for v in losses],
        "decode_s": round(decode_s, 2),
        "train_s": round(train_s, 2),
        "threads": int(torch.get_num_threads()),
    }
    if heldout is None:
        training["heldout_note"] = "one labelled trajectory: nothing held out, no held-out metrics"
    model_path.parent.mkdir(parents=True, exist_ok=True)
    _, steps = index.traj_and_step(labelled)
    # the frame list first: a staged model is the sign that training finished
    atomic_write_bytes(model_path.parent / TRAINING_FRAMES_FILE, training_frames_csv(trajs, steps, y, is_held))
    # timings stay out of the weights file, so that the same training gives the same bytes (and sha256)
    atomic_write_bytes(model_path, state_bytes(model, {k: v for k, v in training.items() if k not in TIMINGS}))
    return training


def training_frames_csv(
    trajs: list[str], steps: Any, targets: NDArray[np.float32], is_held: NDArray[np.bool_]
) -> bytes:
    """``traj_id,step,target,split`` (split: train | heldout), one row per labelled frame, in frame order."""
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    out.writerow(["traj_id", "step", "target", "split"])
    for t, s, y, h in zip(trajs, steps, targets, is_held, strict=True):
        out.writerow([t, int(s), f"{float(y):.6g}", "heldout" if h else "train"])
    return buf.getvalue().encode()
