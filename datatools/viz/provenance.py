"""The ground truth of a dataset that came from ``revind synth``: found through the dataset's source files
(:meth:`datatools.synth.output.SynthOutput.of_dataset`), read and aligned with a view's frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from datatools.dataset import Dataset
from datatools.errors import InputError
from datatools.viz.view import DatasetView

GROUND_TRUTH_POSE = ("timestamp", "x", "y", "yaw", "lat", "lon")
"""Ground-truth columns that are the true pose, not a per-frame quantity to plot (lat/lon: the true track)."""


def read_ground_truth(path: str | Path, view: DatasetView, *, keep_pose: bool = False) -> dict[str, np.ndarray]:
    """Numeric columns of a synthetic world's ground-truth table, aligned with the view's frames.

    The table is keyed by ``traj_id`` + ``step`` (or ``source_file`` + ``step``, matched against the
    dataset's ``source_file`` column); frames it does not cover get NaN. The true pose columns
    (:data:`GROUND_TRUTH_POSE`) are left out unless ``keep_pose``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("ground-truth file not found", path=path, field="--ground-truth")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        raise InputError(f"not a Parquet file ({err})", path=path, field="--ground-truth") from err
    names = table.column_names
    if "step" not in names or not ({"traj_id", "source_file"} & set(names)):
        raise InputError("needs a step column and a traj_id or source_file column", path=path, field="columns")
    if "traj_id" in names:
        key_name, frame_keys = "traj_id", view["traj_id"]
    else:
        key_name = "source_file"
        if "source_file" not in view.dataset.columns():
            raise InputError(
                "keyed by source_file, but the dataset has no source_file column", path=path, field="source_file"
            )
        src = view.dataset.read_columns(["source_file"]).column("source_file").to_pylist()
        frame_keys = np.asarray(src, dtype=object)[view.rows]
    gt_keys = [
        f"{k}\0{s}" for k, s in zip(table.column(key_name).to_pylist(), table.column("step").to_pylist(), strict=True)
    ]
    index = {k: i for i, k in enumerate(gt_keys)}
    lookup = np.array(
        [index.get(f"{k}\0{s}", -1) for k, s in zip(frame_keys, view["step"].tolist(), strict=True)], dtype=np.int64
    )
    if not (lookup >= 0).any():
        raise InputError(
            f"no row matches a frame of the dataset (by {key_name} and step)",
            path=path,
            field=key_name,
            hint="pass the ground truth of the world this dataset was converted from",
        )
    out: dict[str, np.ndarray] = {}
    for f in table.schema:
        if f.name in ("traj_id", "source_file", "step"):
            continue
        if f.name in GROUND_TRUTH_POSE and not keep_pose:
            continue
        if not (pa.types.is_floating(f.type) or pa.types.is_integer(f.type) or pa.types.is_boolean(f.type)):
            continue
        col = table.column(f.name).to_numpy(zero_copy_only=False).astype(np.float64)
        out[f.name] = np.where(lookup >= 0, col[np.maximum(lookup, 0)], np.nan)
    return out


def ground_truth_path(dataset: Dataset, ground_truth: str | Path | None) -> Path | None:
    if ground_truth is None:
        return None
    if isinstance(ground_truth, str) and ground_truth == "auto":
        from datatools.synth.output import SynthOutput

        synth = SynthOutput.of_dataset(dataset)
        return synth.ground_truth if synth is not None and synth.ground_truth.is_file() else None
    return Path(ground_truth)
