"""``revind info --check``: what is wrong with a dataset directory, as one line per problem.

A shard is checked in steps (its file and schema against ``dataset.json``, the order of its rows, its
fingerprint); the label and reward sets are checked against the frame shards they are aligned with.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from datatools.dataset.fingerprint import FramesHasher
from datatools.dataset.layout import COLUMN_SET_KINDS, FRAMES_DIR, REQUIRED_COLUMNS, ROW_GROUP_ROWS

if TYPE_CHECKING:
    from datatools.dataset.reader import Dataset


@dataclass
class _TrajectoryOrder:
    """Where the walk over the frames in order stands: rows must run (traj_id sorted, steps 0, 1, ...)."""

    traj: str | None = None
    step: int = -1
    count: int = 0


def check_dataset(ds: Dataset, *, deep: bool = True) -> list[str]:
    """Problems found (empty list = valid): shards, schema, order, fingerprints, column sets.

    ``deep`` reads every column, so that every page is decoded (and its checksum verified where written)
    and the shard fingerprints are recomputed; otherwise only the ids and steps are read.
    """
    problems: list[str] = []
    order = _TrajectoryOrder()
    for i, name in enumerate(ds.meta.shards):
        path = ds.path / FRAMES_DIR / name
        f = _open_shard(ds, i, path, problems)
        if f is None or problems:
            continue
        try:
            t = f.read(columns=None if deep else ["traj_id", "step"], use_threads=False)
        except Exception as err:  # noqa: BLE001 - Arrow raises many kinds on damaged pages
            problems.append(f"{path}: unreadable data ({err})")
            continue
        problem = _order_problem(t, order)
        if problem:
            problems.append(f"{path}: {problem}")
        if deep:
            h = FramesHasher()
            h.update(t)
            if ds.meta.shard_fingerprints[i] and h.hexdigest() != ds.meta.shard_fingerprints[i]:
                problems.append(f"{path}: frames fingerprint differs from dataset.json (modified?)")
    if not problems and order.count != ds.meta.num_trajectories:
        problems.append(f"{ds.path}: {order.count} trajectories, dataset.json says {ds.meta.num_trajectories}")
    for kind in COLUMN_SET_KINDS:
        for name in ds.column_set_names(kind):
            problems += check_column_set(ds, kind, name)
    return problems


def _open_shard(ds: Dataset, index: int, path: Path, problems: list[str]) -> pq.ParquetFile | None:
    """The shard's file, its problems against ``dataset.json`` (rows, row groups, schema) added to ``problems``."""
    if not path.is_file():
        problems.append(f"{path}: missing shard")
        return None
    try:
        f = pq.ParquetFile(path, page_checksum_verification=True)
    except Exception as err:  # noqa: BLE001
        problems.append(f"{path}: unreadable parquet ({err})")
        return None
    if f.metadata.num_rows != ds.meta.shard_rows[index]:
        problems.append(f"{path}: {f.metadata.num_rows} rows, dataset.json says {ds.meta.shard_rows[index]}")
    for rg in range(f.metadata.num_row_groups):
        if f.metadata.row_group(rg).num_rows > ROW_GROUP_ROWS:
            problems.append(f"{path}: row group {rg} has more than {ROW_GROUP_ROWS} rows")
            break
    schema = f.schema_arrow
    for col, dtype in REQUIRED_COLUMNS.items():
        if col not in schema.names:
            problems.append(f"{path}: column {col}: missing")
        elif schema.field(col).type != dtype:
            problems.append(f"{path}: column {col}: type {schema.field(col).type}, expected {dtype}")
    return f


def _order_problem(t: pa.Table, order: _TrajectoryOrder) -> str | None:
    """The first row of ``t`` out of (traj_id, step) order, continuing the walk in ``order``; None if none."""
    traj = t.column("traj_id").to_pylist()
    steps = t.column("step").to_numpy()
    for k in range(len(traj)):
        if traj[k] != order.traj:
            if order.traj is not None and traj[k] < order.traj:
                return f"row {k}: traj_id {traj[k]!r} after {order.traj!r} (unsorted)"
            if steps[k] != 0:
                return f"row {k}: trajectory {traj[k]!r} starts at step {steps[k]}"
            order.traj, order.step = traj[k], 0
            order.count += 1
            continue
        if steps[k] != order.step + 1:
            return f"row {k}: step {steps[k]} after {order.step} in {traj[k]!r}"
        order.step = int(steps[k])
    return None


def check_column_set(ds: Dataset, kind: str, name: str) -> list[str]:
    """Problems of one label or reward set: stale, missing or misaligned shards, values out of range."""
    column_set = ds.column_set(kind, name)
    root = column_set.path
    problems = []
    if not column_set.is_fresh(ds):
        problems.append(f"{root}: frames_fingerprint differs from the dataset's (stale {kind[:-1]} set)")
    for i, shard in enumerate(ds.meta.shards):
        p = root / shard
        if not p.is_file():
            problems.append(f"{p}: missing")
            continue
        try:
            with pq.ParquetFile(p, page_checksum_verification=True) as f:
                rows = f.metadata.num_rows
                if rows != ds.meta.shard_rows[i]:
                    problems.append(f"{p}: {rows} rows, frames shard has {ds.meta.shard_rows[i]}")
                    continue
                column = "reward" if kind == "rewards" else "value"
                values = f.read(columns=[column]).column(column).to_numpy(zero_copy_only=False)
        except Exception as err:  # noqa: BLE001 - Arrow raises many kinds on damaged files
            problems.append(f"{p}: unreadable parquet ({err})")
            continue
        if kind == "rewards":
            if not np.all(values < 0):
                problems.append(f"{p}: column reward: values must be strictly negative")
        else:
            finite = values[np.isfinite(values)]
            if finite.size and (finite.min() < 0 or finite.max() > 1):
                problems.append(f"{p}: column value: values outside [0, 1]")
    return problems
