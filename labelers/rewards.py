"""Reward sets: evaluate a :class:`~labelers.specs.RewardSpec` on label sets into ``rewards/<name>/``.

The ``reward`` column is float32 and strictly negative on every frame. meta.json keeps the spec, its
bounds (interval arithmetic over labels in [0, 1]), the observed range, and every label set it read
with that set's key and frames fingerprint; a reward set is current only while those label sets are
unchanged. Trainers and planners read a set, its values and its facts with :func:`load_reward`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from datatools.dataset import ColumnSet, Dataset
from labelers.engine import RunResult, run_column_set, slice_rows
from labelers.errors import LabelSetError, RewardSpecError
from labelers.specs import RewardSpec, evaluate

VERSION = 1
"""Part of every reward set's parameters: bump it when a change alters rewards."""


@dataclass(frozen=True)
class RewardSet:
    """A reward set read back: its per-frame values and what a trainer or planner needs to know."""

    column_set: ColumnSet
    """The set's directory and meta.json."""
    values: NDArray[np.float32]
    """The reward r(s) of every frame, row-aligned with the frames."""

    @property
    def name(self) -> str:
        return self.column_set.path.name

    @property
    def meta(self) -> dict[str, Any]:
        return self.column_set.meta

    @property
    def spec(self) -> RewardSpec | None:
        """The spec it was computed from; None for a set written without one."""
        return RewardSpec.from_json(self.meta["spec"]) if "spec" in self.meta else None

    @property
    def bounds(self) -> tuple[float, float] | None:
        """Interval-arithmetic bounds of r(s) over labels in [0, 1]; ``-bounds[1]`` is a guaranteed k_min."""
        bounds = self.meta.get("bounds")
        return None if bounds is None else (float(bounds[0]), float(bounds[1]))

    @property
    def labels(self) -> dict[str, dict[str, Any]]:
        """The label sets it was computed from, by name, with each one's key and frames fingerprint."""
        return dict(self.meta.get("labels") or {})

    @property
    def k_min(self) -> float:
        """Smallest per-step cost k(s) = -r(s) over the frames (> 0 for a valid set)."""
        return float(-np.max(self.values))

    @property
    def k_max(self) -> float:
        return float(-np.min(self.values))


def load_reward(dataset: Dataset, name: str) -> RewardSet:
    """``rewards/<name>/``: its values and facts (refuses a set made from other frames)."""
    column_set = dataset.column_set("rewards", name)
    column_set.require_fresh(dataset, hint="re-run `revind reward` with --force", error=LabelSetError)
    column = dataset.read_column_set("rewards", name, ["reward"]).column("reward")
    values = np.asarray(column.to_numpy(zero_copy_only=False), dtype=np.float32)
    return RewardSet(column_set=column_set, values=values)


def _label_sources(dataset: Dataset, spec: RewardSpec) -> dict[str, dict[str, Any]]:
    have = dataset.labels()
    out: dict[str, dict[str, Any]] = {}
    for name in spec.labels:
        if name not in have:
            raise RewardSpecError(
                f"unknown label {name!r} (have: {', '.join(have) or 'none'})",
                path=dataset.path,
                field="expression",
                hint="create it with `revind label ...`, or fix the name",
            )
        label_set = dataset.column_set("labels", name)
        label_set.require_fresh(dataset, hint=f"re-run the labeler of {name!r} with --force", error=LabelSetError)
        out[name] = {
            "key": label_set.key,
            "labeler": label_set.labeler,
            "created_at": label_set.created_at,
            "frames_fingerprint": label_set.frames_fingerprint,
        }
    return out


def _filled(values: dict[str, np.ndarray], spec: RewardSpec) -> dict[str, np.ndarray]:
    out = {}
    for name, v in values.items():
        v = v.astype(np.float64)
        if name in spec.fill:
            v = np.where(np.isnan(v), spec.fill[name], v)
        out[name] = v
    return out


def _rewards(values: dict[str, np.ndarray], spec: RewardSpec, n: int) -> np.ndarray:
    r = np.broadcast_to(evaluate(spec.tree, _filled(values, spec)), (n,))
    return r.astype(np.float32)


def reward_shard(
    dataset_path: str, shard: int, params: dict[str, Any], rows: tuple[int, int] | None = None
) -> pa.Table:
    """The reward table of one shard: a pure function of (the shard's label values, ``params``)."""
    ds = Dataset(dataset_path)
    spec = RewardSpec.from_json(params["spec"])
    values = {}
    for name, source in params["labels"].items():
        if ds.column_set("labels", name).key != source["key"]:
            raise LabelSetError("changed while the reward was computed", path=ds.column_set_dir("labels", name))
        column = ds.read_column_set("labels", name, ["value"], shard=shard).column("value")
        values[name] = slice_rows(pa.table({"value": column}), rows).column("value").to_numpy()
    n = ds.meta.shard_rows[shard] if rows is None else rows[1] - rows[0]
    r = _rewards(values, spec, n)
    if not np.all(r < 0):
        raise RewardSpecError("a step reward is not strictly negative after float32 rounding", field="expression")
    return pa.table({"reward": pa.array(r, pa.float32())})


def run_reward(
    dataset: Dataset,
    name: str,
    spec: RewardSpec,
    *,
    workers: int | None = 1,
    force: bool = False,
    progress: bool | None = None,
) -> RunResult:
    """Write ``rewards/<name>/`` from ``spec`` (checked first: labels exist, are fresh, NaN filled, r < 0).

    ``workers`` defaults to 1: a reward is arithmetic on label columns, so a process pool would only
    add its start-up time; pass more for very large datasets.
    """
    bounds = spec.check()
    sources = _label_sources(dataset, spec)
    values = {n: dataset.read_column_set("labels", n, ["value"]).column("value").to_numpy() for n in sources}
    for label, v in values.items():
        missing = np.isnan(v)
        if missing.any() and label not in spec.fill:
            first = int(np.argmax(missing))
            ids = dataset.read_columns(["traj_id", "step"]).slice(first, 1).to_pylist()[0]
            raise RewardSpecError(
                f"label {label!r} is NaN on {int(missing.sum())} of {len(v)} frames "
                f"(first: {ids['traj_id']} step {ids['step']})",
                path=dataset.path,
                field=f"fill.{label}",
                hint=f"say how to fill them: --fill {label}=0 or [fill] {label} = 0 in the TOML spec",
            )
    r = _rewards(values, spec, dataset.num_frames)
    if len(r) and not np.all(r < 0):
        raise RewardSpecError("a step reward is not strictly negative after float32 rounding", field="expression")
    observed = {
        "min": float(r.min()) if len(r) else None,
        "max": float(r.max()) if len(r) else None,
        "mean": float(r.mean()) if len(r) else None,
    }
    params = {
        "kind": "reward",
        "version": VERSION,
        "spec": spec.to_json(),
        "labels": {n: {"key": s["key"]} for n, s in sources.items()},
    }
    meta = {
        "spec": spec.to_json(),
        "bounds": list(bounds),
        "observed": observed,
        "labels": sources,
    }
    return run_column_set(
        dataset, "rewards", name, reward_shard, params, meta=meta, workers=workers, force=force, progress=progress
    )
