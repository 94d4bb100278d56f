"""The weights of a committed classifier set: read and checked, loaded, or applied to another dataset."""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from datatools.atomic import atomic_write_bytes
from datatools.dataset import Dataset
from labelers.classifier.labeler import (
    MODEL_FILE,
    TRAINING_FRAMES_FILE,
    VERSION,
    classifier_shard,
    label_with_weights,
)
from labelers.classifier.network import MODEL_DESCRIPTION, load_state
from labelers.engine import RunResult, run_column_set
from labelers.errors import LabelSetError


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
        model, _ = load_state(stored.weights, stored.size)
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
    return label_with_weights(dataset, name, params, meta, extra_files, workers=workers, force=force, progress=progress)
