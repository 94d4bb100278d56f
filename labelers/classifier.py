"""Learned labeler: a small CNN trained on the frames some label set has labelled, applied to every frame.

Training uses only frames whose training label is finite (a person's, or any labeler's), with the
label as a (soft) binary target and a positive-class weight that balances the classes. The labelled
trajectories are split into training and held-out ones (``holdout`` of them, at least one when there
are two or more): neighbouring frames of a trajectory are near-identical, so a random frame split would
leak and overstate accuracy. Held-out accuracy, balanced accuracy, precision, recall and F1 (at
p >= 0.5) go to meta.json. The model that writes the labels is the one those figures describe (it
never saw the held-out trajectories).

Output: ``value`` = the predicted probability, ``confidence`` = max(p, 1 - p), for every frame.

Network (:class:`SmallCnn`): three 3x3 conv + batch-norm + ReLU + 2x2 max-pool stages (16, 32, 64
channels) on the 64x48 BGR view, flattened (the label is about one region of the image, so the
spatial layout is kept), dropout, one linear output. About 44 k parameters; CPU training on a few
thousand frames takes well under a minute.

Reproducible: the set keeps its weights (``classifier.pt``) and the list of frames it was trained and
held out on (``training_frames.csv``: traj_id, step, target, split), with the metrics in meta.json. Those
weights label another dataset unchanged with :func:`run_classifier_from` (``revind label classifier
DATASET --name NAME --from OTHER/labels/SET``), and load with :func:`load_classifier`.

Resumable like every labeler: the trained weights are kept in the set's staging folder, so a killed
run re-run with the same parameters neither retrains nor redoes finished shards.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from datatools import images
from datatools.atomic import atomic_write_bytes
from datatools.dataset import Dataset
from datatools.engines import LOCAL, EngineConfig
from datatools.threads import keeps_torch_threads, torch_threads
from labelers.engine import BatchJob, RunResult, read_shard_rows, run_column_set
from labelers.errors import ClassifierError, LabelSetError
from labelers.frames import FrameIndex

MODEL_FILE = "classifier.pt"
TRAINING_FRAMES_FILE = "training_frames.csv"
TIMINGS = ("decode_s", "train_s")
"""Training facts that vary run to run: kept in meta.json, not in the weights file."""
MODEL_DESCRIPTION = "SmallCnn (3x conv3x3-BN-ReLU-maxpool 16/32/64, flatten, dropout 0.3, linear)"
VERSION = 2
"""Part of every classifier set's parameters: bump it when a change alters the model or its output."""
PREDICT_BATCH = 16
"""Frames per forward pass. Every pass has this shape (the last one padded), because torch's CPU
kernels give results that differ in the last bit with the batch's shape; so a frame's probability is
the same whichever engine, piece or batch it is computed in."""


@dataclass(frozen=True)
class ClassifierConfig:
    """Hyperparameters of :func:`run_classifier`.

    size: working image (width, height) the frames are decoded to (reduced JPEG decode + area resize).
    epochs, batch_size, lr, weight_decay: Adam training on the training trajectories' labelled frames.
    holdout: fraction of the labelled trajectories held out for the stored accuracy / F1.
    augment: random horizontal flips and brightness/contrast jitter during training.
    seed: seeds the split, the initialisation and the batches.
    threads: torch CPU threads for training (None: torch's default).
    min_labelled: fewest labelled frames accepted.
    """

    size: tuple[int, int] = (64, 48)
    epochs: int = 12
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    holdout: float = 0.2
    augment: bool = True
    seed: int = 0
    threads: int | None = None
    min_labelled: int = 20

    def to_params(self) -> dict[str, Any]:
        d = asdict(self)
        d["size"] = list(self.size)
        d.pop("threads")  # the thread count changes speed, not the model (kept out of the set's key)
        return d


def _torch() -> Any:
    import torch

    return torch


def build_model(size: tuple[int, int]) -> Any:
    torch = _torch()
    nn = torch.nn
    w, h = size

    class SmallCnn(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            layers: list[Any] = []
            cin = 3
            for cout in (16, 32, 64):
                layers += [nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(), nn.MaxPool2d(2)]
                cin = cout
            self.features = nn.Sequential(*layers)
            self.head = nn.Sequential(nn.Flatten(), nn.Dropout(0.3), nn.Linear(64 * (h // 8) * (w // 8), 1))

        def forward(self, x: Any) -> Any:
            return self.head(self.features(x)).squeeze(1)

    return SmallCnn()


def decode_frames_bgr(jpegs: list[bytes], size: tuple[int, int], src_size: tuple[int, int]) -> NDArray[np.uint8]:
    """(N, H, W, 3) uint8 BGR working images."""
    w, h = size
    out = np.empty((len(jpegs), h, w, 3), np.uint8)
    for i, j in enumerate(jpegs):
        out[i] = images.decode_resized(j, (w, h), "area", reduced=True, src_size=src_size)
    return out


def _to_tensor(batch: NDArray[np.uint8]) -> Any:
    torch = _torch()
    x = torch.from_numpy(np.ascontiguousarray(batch)).permute(0, 3, 1, 2).float()
    return x / 255.0 - 0.5


def predict(model: Any, frames: NDArray[np.uint8]) -> NDArray[np.float32]:
    """Probability of each frame, in fixed-shape passes of :data:`PREDICT_BATCH` frames."""
    torch = _torch()
    model.eval()
    out = []
    with torch.no_grad():
        for lo in range(0, len(frames), PREDICT_BATCH):
            chunk = frames[lo : lo + PREDICT_BATCH]
            n = len(chunk)
            if n < PREDICT_BATCH:
                chunk = np.concatenate([chunk, np.zeros((PREDICT_BATCH - n, *chunk.shape[1:]), chunk.dtype)])
            out.append(torch.sigmoid(model(_to_tensor(chunk))).numpy()[:n])
    return np.concatenate(out).astype(np.float32) if out else np.zeros(0, np.float32)


def binary_metrics(truth: NDArray[np.floating], prob: NDArray[np.floating]) -> dict[str, Any]:
    """Accuracy, balanced accuracy, precision, recall, F1 of ``prob >= 0.5`` against ``truth >= 0.5``."""
    t = np.asarray(truth) >= 0.5
    p = np.asarray(prob) >= 0.5
    tp, tn = int(np.sum(t & p)), int(np.sum(~t & ~p))
    fp, fn = int(np.sum(~t & p)), int(np.sum(t & ~p))
    n = len(t)
    tpr = tp / (tp + fn) if tp + fn else None
    tnr = tn / (tn + fp) if tn + fp else None
    precision = tp / (tp + fp) if tp + fp else None
    f1 = 2 * tp / (2 * tp + fp + fn) if (2 * tp + fp + fn) else None
    return {
        "frames": n,
        "positives": int(t.sum()),
        "accuracy": (tp + tn) / n if n else None,
        "balanced_accuracy": (tpr + tnr) / 2 if tpr is not None and tnr is not None else None,
        "precision": precision,
        "recall": tpr,
        "f1": f1,
        "confusion": {"tp": tp, "fp": fp, "tn": tn, "fn": fn},
    }


def split_trajectories(traj_ids: list[str], holdout: float, seed: int) -> tuple[list[str], list[str]]:
    """(training, held-out) trajectory ids, seeded."""
    ids = sorted(set(traj_ids))
    if len(ids) < 2 or holdout <= 0:
        return ids, []
    rng = np.random.default_rng(seed)
    perm = [ids[i] for i in rng.permutation(len(ids))]
    k = min(len(ids) - 1, max(1, math.ceil(holdout * len(ids))))
    return sorted(perm[k:]), sorted(perm[:k])


def train(
    frames: NDArray[np.uint8], targets: NDArray[np.float32], config: ClassifierConfig, *, progress: bool = False
) -> tuple[Any, list[float]]:
    """Train a fresh :func:`build_model` on (frames, targets); returns the model and per-epoch losses."""
    torch = _torch()
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed + 1)
    model = build_model(config.size)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    pos = float(np.sum(targets >= 0.5))
    neg = float(len(targets) - pos)
    pos_weight = torch.tensor(neg / pos if pos and neg else 1.0)
    loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=pos_weight)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, config.epochs))
    y_all = torch.from_numpy(targets.astype(np.float32))
    losses = []
    from tqdm import tqdm

    for _epoch in tqdm(range(config.epochs), desc="train", unit="epoch", disable=not progress):
        model.train()
        order = rng.permutation(len(frames))
        total = 0.0
        for lo in range(0, len(order), config.batch_size):
            idx = order[lo : lo + config.batch_size]
            if len(idx) < 2:
                continue  # batch norm needs two samples
            batch = frames[idx]
            if config.augment:
                batch = _augment(batch, rng)
            x = _to_tensor(batch)
            loss = loss_fn(model(x), y_all[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        sched.step()
        losses.append(total / max(1, len(order)))
    model.eval()
    return model, losses


def _augment(batch: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    out = batch.astype(np.float32)
    flip = rng.random(len(out)) < 0.5
    out[flip] = out[flip, :, ::-1]
    gain = rng.uniform(0.8, 1.2, (len(out), 1, 1, 1))
    bias = rng.uniform(-15, 15, (len(out), 1, 1, 1))
    return np.clip(out * gain + bias, 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------------------ the labeler


def _state_bytes(model: Any, extra: dict[str, Any]) -> bytes:
    torch = _torch()
    buf = io.BytesIO()
    torch.save({"state": model.state_dict(), "extra": json.dumps(extra)}, buf)
    return buf.getvalue()


def _load_state(data: bytes, size: tuple[int, int]) -> tuple[Any, dict[str, Any]]:
    torch = _torch()
    blob = torch.load(io.BytesIO(data), weights_only=True)
    model = build_model(size)
    model.load_state_dict(blob["state"])
    model.eval()
    return model, json.loads(blob["extra"])


class _BatchClassifier:
    """:func:`classifier_shard`'s work on a batch of frames, for Ray's actor pool: weights load once."""

    def __init__(self, dataset_path: str, params: dict[str, Any]) -> None:
        torch = _torch()
        torch.set_num_threads(1)  # one actor per CPU
        ds = Dataset(dataset_path)
        writer = ds.column_set_writer("labels", params["name"], params)
        self.size = tuple(params["config"]["size"])
        self.src_size = ds.image_size
        self.model, _ = _load_state((writer.staging / MODEL_FILE).read_bytes(), self.size)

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
        model, _ = _load_state((writer.staging / MODEL_FILE).read_bytes(), size)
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
        _, training = _load_state(model_path.read_bytes(), config.size)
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
        restart=False,  # the staging folder holds the model just trained
        batch_job=BATCH_JOB,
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
    torch = _torch()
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
    model, losses = train(frames[tr], y[tr], config, progress=progress)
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
    atomic_write_bytes(model_path, _state_bytes(model, {k: v for k, v in training.items() if k not in TIMINGS}))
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


# ------------------------------------------------------------------------- weights of an existing set


@dataclass(frozen=True)
class StoredClassifier:
    """A classifier label set's committed weights and what they were trained on."""

    path: Path
    weights: bytes
    size: tuple[int, int]
    meta: dict[str, Any]

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.weights).hexdigest()


def read_stored_classifier(label_set: str | Path) -> StoredClassifier:
    """The weights and meta of a committed classifier label set (``DATASET/labels/NAME``)."""
    root = Path(label_set)
    hint = "give a labels/NAME folder written by `revind label classifier`"
    meta_path, model_path = root / "meta.json", root / MODEL_FILE
    if not meta_path.is_file():
        raise LabelSetError("not a label set (no meta.json)", path=root, hint=hint)
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise LabelSetError(f"invalid JSON ({err})", path=meta_path, hint=hint) from err
    if not isinstance(meta, dict) or meta.get("labeler") != "classifier":
        raise LabelSetError("not a classifier label set", path=meta_path, field="labeler", hint=hint)
    if not model_path.is_file():
        raise LabelSetError("no weights", path=model_path, hint="re-run the classifier that made it (--force)")
    size = meta.get("params", {}).get("config", {}).get("size")
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) and v > 0 for v in size)):
        raise LabelSetError("no working size", path=meta_path, field="params.config.size", hint=hint)
    stored = StoredClassifier(root, model_path.read_bytes(), (size[0], size[1]), meta)
    want = meta.get("weights_sha256")
    if want is not None and want != stored.sha256:
        raise LabelSetError("weights differ from meta.json's weights_sha256", path=model_path, hint=hint)
    return stored


def load_classifier(label_set: str | Path) -> tuple[Any, tuple[int, int]]:
    """(model in eval mode, working size) of a committed classifier label set."""
    stored = read_stored_classifier(label_set)
    return _load_checked(stored), stored.size


def _load_checked(stored: StoredClassifier) -> Any:
    try:
        model, _ = _load_state(stored.weights, stored.size)
    except Exception as err:  # noqa: BLE001 - torch raises many kinds on a damaged file
        raise LabelSetError(
            f"unreadable weights ({type(err).__name__})",
            path=stored.path / MODEL_FILE,
            hint="re-run the classifier that made it (--force)",
        ) from err
    return model


def run_classifier_from(
    dataset: Dataset,
    name: str,
    label_set: str | Path,
    *,
    workers: int | None = None,
    force: bool = False,
    progress: bool | None = None,
) -> RunResult:
    """Label every frame of ``dataset`` with the weights of another classifier set, unchanged.

    The new set keeps those weights and their training frame list; its key is the weights' hash, so the
    same weights on the same frames give the same set.
    """
    import sys

    if progress is None:
        progress = sys.stderr.isatty()
    stored = read_stored_classifier(label_set)
    _load_checked(stored)
    params = {
        "labeler": "classifier",
        "version": VERSION,
        "name": name,
        "weights_sha256": stored.sha256,
        "config": {"size": list(stored.size)},
    }
    writer = dataset.column_set_writer("labels", name, params)
    if writer.is_current() and not force:
        return run_column_set(dataset, "labels", name, classifier_shard, params, progress=False)
    if force and writer.staging.exists():
        shutil.rmtree(writer.staging)
    model_path = writer.staging / MODEL_FILE
    if not model_path.is_file():
        atomic_write_bytes(model_path, stored.weights)
    src = stored.meta
    extra_files = {MODEL_FILE: stored.weights}
    frames_list = stored.path / TRAINING_FRAMES_FILE
    if frames_list.is_file():
        extra_files[TRAINING_FRAMES_FILE] = frames_list.read_bytes()
    meta = {
        "labeler": "classifier",
        "model": src.get("model", MODEL_DESCRIPTION),
        "weights_file": MODEL_FILE,
        "weights_sha256": stored.sha256,
        "training_frames_file": TRAINING_FRAMES_FILE if frames_list.is_file() else None,
        "weights_from": {
            "path": str(stored.path.resolve()),
            "name": src.get("name"),
            "frames_fingerprint": src.get("frames_fingerprint"),
            "train_on": src.get("train_on"),
            "params": src.get("params"),
            "heldout": src.get("heldout"),
        },
    }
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
        restart=False,
        extra_files=extra_files,
    )
