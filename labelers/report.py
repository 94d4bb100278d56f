"""``revind label report``: what each label set says, and how right it is where the truth is known.

Per label set: labeler, coverage (labelled frames), positive rate, the classifier's held-out figures
from meta.json, freshness. With ``truth`` (a Parquet table keyed by ``traj_id`` or ``source_file``,
plus ``step``; e.g. the synthetic world's ground_truth.parquet), every label set is compared with every
truth column that names it as one of its ``_``-separated words (``footprint_grass`` and
``under_grass`` for ``grass``), and with the columns ``compare`` pairs it with: accuracy and balanced
accuracy of ``value >= 0.5`` against ``truth > threshold``. The threshold is 0.5 for boolean and
integer truth (labels already), and 1/3 for fractional truth (``fp_grass``: the fraction of the
camera-footprint ground that is grass; ``under_grass``: of the ground under the robot), the
detector's own "more than a third" rule, so a detector that saw the footprint perfectly scores 1.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from datatools.dataset import Dataset
from labelers.classifier.evaluation import binary_metrics
from labelers.errors import LabelInputError


def truth_threshold(values: np.ndarray) -> float:
    """0.5 for 0/1 truth, 1/3 for fractions (see the module docstring)."""
    finite = values[np.isfinite(values)]
    return 0.5 if np.all((finite == 0) | (finite == 1)) else 1 / 3


def load_truth(dataset: Dataset, path: str | Path) -> dict[str, np.ndarray]:
    """Truth columns aligned with the dataset's rows (NaN where the truth has no row for a frame)."""
    path = Path(path)
    if not path.is_file():
        raise LabelInputError("no such file", path=path, field="truth")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise LabelInputError(f"not a Parquet table ({err})", path=path, field="truth") from err
    frames_cols = ["traj_id", "step"]
    key = None
    if "traj_id" in table.column_names:
        key = "traj_id"
    elif "source_file" in table.column_names and "source_file" in dataset.columns():
        key = "source_file"
    if key is None or "step" not in table.column_names:
        raise LabelInputError(
            "needs a traj_id (or source_file) and a step column",
            path=path,
            field="truth",
            hint="the synthetic world's ground_truth.parquet has them",
        )
    if key == "source_file":
        frames_cols = ["source_file", "step"]
    frames = dataset.read_columns(frames_cols)
    f_keys = [
        f"{a}\x00{b}" for a, b in zip(frames.column(key).to_pylist(), frames.column("step").to_pylist(), strict=True)
    ]
    if key == "source_file":
        f_keys = [f"{Path(a).name}\x00{b}" for a, b in (k.split("\x00") for k in f_keys)]
    t_key_src = table.column(key).to_pylist()
    if key == "source_file":
        t_key_src = [Path(a).name for a in t_key_src]
    pos = {f"{a}\x00{b}": i for i, (a, b) in enumerate(zip(t_key_src, table.column("step").to_pylist(), strict=True))}
    idx = np.array([pos.get(k, -1) for k in f_keys], np.int64)
    out = {}
    for name in table.column_names:
        if name in (key, "step", "traj_id", "source_file"):
            continue
        col = table.column(name)
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type) or pa.types.is_boolean(col.type)):
            continue
        values = col.to_numpy(zero_copy_only=False).astype(np.float64)
        aligned = np.where(idx >= 0, values[np.maximum(idx, 0)], np.nan)
        out[name] = aligned
    return out


def _pairs(label: str, columns: list[str], compare: dict[str, list[str]]) -> list[str]:
    named = [c for c in columns if label.lower() in c.lower().split("_")]
    return named + [c for c in compare.get(label, []) if c not in named]


def label_report(
    dataset: Dataset, truth: str | Path | None = None, compare: dict[str, list[str]] | None = None
) -> dict[str, Any]:
    """Summary of every label set (see the module docstring); ``compare``: label -> truth columns."""
    truth_cols = load_truth(dataset, truth) if truth else {}
    truth_kind = {c: truth_threshold(v) for c, v in truth_cols.items()}
    compare = compare or {}
    for label, cols in compare.items():
        for col in cols:
            if col not in truth_cols:
                raise LabelInputError(
                    f"no numeric truth column {col!r} (have: {', '.join(truth_cols) or 'none'})",
                    path=truth,
                    field="compare",
                )
        if label not in dataset.labels():
            raise LabelInputError(f"no label set {label!r}", path=dataset.path, field="compare")
    sets = []
    for name in dataset.labels():
        label_set = dataset.column_set("labels", name)
        meta = label_set.meta
        fresh = label_set.is_fresh(dataset)
        entry: dict[str, Any] = {"name": name, "labeler": meta.get("labeler"), "fresh": fresh}
        if not fresh:
            sets.append(entry)
            continue
        v = dataset.read_column_set("labels", name, ["value"]).column("value").to_numpy()
        labelled = np.isfinite(v)
        entry["labelled"] = float(labelled.mean()) if len(v) else 0.0
        entry["positive_rate"] = float((v[labelled] >= 0.5).mean()) if labelled.any() else None
        if meta.get("labeler") == "classifier":
            entry["train_on"] = meta.get("train_on")
            entry["heldout"] = meta.get("heldout")
        if meta.get("labeler") == "hsv":
            entry["decode"] = meta.get("decode_used")
        comparisons = {}
        for col in _pairs(name, list(truth_cols), compare):
            t = truth_cols[col]
            ok = labelled & np.isfinite(t)
            if not ok.any():
                continue
            threshold = truth_kind[col]
            m = binary_metrics((t[ok] > threshold).astype(float), v[ok])
            comparisons[col] = {"threshold": threshold, **m}
        if comparisons:
            entry["truth"] = comparisons
        sets.append(entry)
    return {"dataset": str(dataset.path), "frames": dataset.num_frames, "labels": sets}


def _f(v: Any) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def format_report(report: dict[str, Any]) -> str:
    lines = [f"labels of {report['dataset']} ({report['frames']} frames)"]
    if not report["labels"]:
        lines.append("  none")
    width = max([16] + [len(e["name"]) for e in report["labels"]])
    for e in report["labels"]:
        if not e["fresh"]:
            lines.append(f"  {e['name']:<{width}} {e['labeler']}: STALE (made from other frames)")
            continue
        lines.append(
            f"  {e['name']:<{width}} {e['labeler']}: labelled {100 * e['labelled']:.1f}%, "
            f"positive {_f(e['positive_rate'])}" + (f", decode {e['decode']}" if e.get("decode") else "")
        )
        if e.get("heldout"):
            h = e["heldout"]
            lines.append(
                f"  {'':<{width}} held-out (trained on {e['train_on']}): accuracy {_f(h['accuracy'])}, "
                f"balanced {_f(h['balanced_accuracy'])}, F1 {_f(h['f1'])} on {h['frames']} frames"
            )
        for col, m in e.get("truth", {}).items():
            lines.append(
                f"  {'':<{width}} vs {col} > {m['threshold']:.3g}: accuracy {_f(m['accuracy'])}, "
                f"balanced {_f(m['balanced_accuracy'])}, F1 {_f(m['f1'])} on {m['frames']} frames"
            )
    return "\n".join(lines)
