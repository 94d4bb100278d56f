"""The frames a dataset recording covers (:class:`DatasetView`) and the column-set values aligned with them."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from datatools.dataset import Dataset
from datatools.errors import InputError

FRAME_COLUMNS = (
    "traj_id",
    "step",
    "timestamp",
    "lat",
    "lon",
    "x",
    "y",
    "yaw",
    "linear_velocity",
    "angular_velocity",
    "collision",
)


@dataclass
class DatasetView:
    """The frames a dataset recording covers: global row indices and their scalar columns."""

    dataset: Dataset
    rows: np.ndarray
    """Global row index of each selected frame (the ``frame`` timeline)."""
    columns: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return len(self.rows)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def timestamps(self) -> np.ndarray:
        return self.columns["timestamp"]


def dataset_view(dataset: Dataset, traj: Sequence[str] | None = None) -> DatasetView:
    """Scalar columns of every frame, or only of trajectories ``traj`` (no images read)."""
    table = dataset.read_columns(list(FRAME_COLUMNS))
    cols = {name: table.column(name).to_numpy(zero_copy_only=False) for name in FRAME_COLUMNS}
    cols["traj_id"] = np.asarray(table.column("traj_id").to_pylist(), dtype=object)
    rows = np.arange(dataset.num_frames, dtype=np.int64)
    if traj:
        wanted = {str(t) for t in traj}
        present = set(np.unique(cols["traj_id"]).tolist())
        missing = sorted(wanted - present)
        if missing:
            have = ", ".join(sorted(present)[:5]) + (" ..." if len(present) > 5 else "")
            raise InputError(
                f"no trajectory {missing[0]!r} in the dataset (have: {have})",
                path=dataset.path,
                field="--traj",
                hint="see `revind info` for the trajectory ids",
            )
        keep = np.isin(cols["traj_id"], list(wanted))
        rows = rows[keep]
        cols = {k: v[keep] for k, v in cols.items()}
    return DatasetView(dataset, rows, cols)


def column_set_values(view: DatasetView, kind: str, name: str, column: str) -> np.ndarray:
    table = view.dataset.read_column_set(kind, name, [column])
    values = table.column(column).to_numpy(zero_copy_only=False).astype(np.float64)
    return values[view.rows]
