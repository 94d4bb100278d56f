"""Bulk engine: run a per-shard function over every frame shard in a local process pool.

A job is ``(kind, name, shard_fn, params)``. ``shard_fn(dataset_path, shard_index, params, rows) ->
pa.Table`` must be a module-level function (picklable) whose result depends only on that shard's frames
and ``params``; that is what lets a distributed engine run the same function later, and what makes the
three guarantees below hold. ``rows`` is None (the whole shard) or a half-open ``(start, stop)`` range
of the shard's rows aligned to its row groups: with several workers a shard is cut into row-group
pieces, so that a dataset of one big shard still keeps every core busy; the pieces of a shard are
concatenated in order and the shard is staged when all are done.

- **Resumable**: finished shards are staged by :class:`datatools.dataset.ColumnSetWriter` under a key of
  (params, frames fingerprint); a killed run re-run with the same parameters computes only the rest.
- **Atomic**: the set appears under ``labels/<name>/`` or ``rewards/<name>/`` in one rename on commit.
- **No-op when current**: a set made with the same parameters from the same frames is left alone unless
  ``force``.

A job that also gives a :class:`BatchJob` (the same work as a function of a batch of frames) can run on
Ray instead (``engine=EngineConfig("ray")``, :mod:`labelers.ray_engine`): it stages into the same
folder under the same key, so the commit, the fingerprint check and resuming are the local engine's,
and a run killed under one engine can be finished by the other.
"""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
from tqdm import tqdm

from datatools.dataset import ROW_GROUP_ROWS, Dataset
from datatools.engines import LOCAL, EngineConfig, completed_calls, default_workers

ShardFn = Callable[[str, int, dict[str, Any], "tuple[int, int] | None"], pa.Table]
BatchFn = Callable[[pa.Table], pa.Table]
PIECE_ROWS = ROW_GROUP_ROWS


@dataclass
class RunResult:
    """What a run did: the set's directory, and how many shards it computed or found staged."""

    path: Path
    kind: str
    name: str
    skipped: bool = False
    """True when the set was current and nothing was done."""
    computed: list[int] = field(default_factory=list)
    resumed: list[int] = field(default_factory=list)
    """Shards found staged by an earlier, interrupted run with the same parameters."""
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class BatchJob:
    """A column set's work as a function of batches of frames, for engines that stream batches (Ray).

    ``make(dataset_path, params)`` is called once per worker (once per actor when ``stateful``: model
    weights load there) and returns the function that maps a table of the frame ``columns`` to a table
    of the set's columns with one row per frame, in the same order. Both must be module-level (the
    workers import them); the values must equal what the job's shard function gives for those frames.
    """

    columns: tuple[str, ...]
    make: Callable[[str, dict[str, Any]], BatchFn]
    stateful: bool = False


def run_column_set(
    dataset: Dataset,
    kind: str,
    name: str,
    shard_fn: ShardFn,
    params: dict[str, Any],
    *,
    meta: dict[str, Any] | Callable[[], dict[str, Any]] | None = None,
    workers: int | None = None,
    force: bool = False,
    progress: bool | None = None,
    desc: str | None = None,
    start_method: str = "fork",
    restart: bool | None = None,
    batch_job: BatchJob | None = None,
    engine: EngineConfig = LOCAL,
    extra_files: dict[str, bytes] | None = None,
) -> RunResult:
    """Compute and commit the column set ``kind/name`` shard by shard (see the module docstring).

    ``meta`` (a dict, or a function called after all shards are done) is stored in meta.json beside the
    parameters, the frames fingerprint and the creation time. ``start_method`` of the worker processes:
    ``fork`` starts in milliseconds (numpy, OpenCV and Arrow are fork-safe); use ``spawn`` for work that
    uses torch, whose thread pools do not survive a fork. ``restart`` (default: ``force``) discards shards
    staged by an interrupted run instead of resuming from them, so ``--force`` recomputes everything.
    ``engine``: the local pool (``workers`` processes), or Ray, which runs ``batch_job``. The engine's
    name goes into meta.json; it is not part of the key.
    ``extra_files`` (name -> bytes, e.g. model weights) are committed inside the set, beside meta.json.
    """
    if engine.is_ray and batch_job is None:
        raise ValueError(f"{kind}/{name} has no batch form and cannot run on Ray")
    writer = dataset.column_set_writer(kind, name, params)
    if writer.is_current() and not force:
        return RunResult(writer.target, kind, name, skipped=True, meta=dataset.column_set(kind, name).meta)
    if (force if restart is None else restart) and writer.staging.exists():
        shutil.rmtree(writer.staging)
    done = writer.done_shards()
    todo = [i for i in range(dataset.num_shards) if i not in done]
    workers = default_workers() if workers is None else max(1, int(workers))
    rows = dataset.meta.shard_rows
    if progress is None:
        progress = sys.stderr.isatty()
    bar = tqdm(
        total=dataset.num_frames,
        initial=sum(rows[i] for i in done),
        unit="frame",
        desc=desc or f"{kind[:-1]} {name}",
        disable=not progress,
    )
    path = str(dataset.path)
    try:
        if engine.is_ray and todo and batch_job is not None:
            from labelers.ray_engine import run_on_ray

            run_on_ray(dataset, writer, batch_job, params, todo, bar, engine)
        elif workers == 1 or sum(rows[i] for i in todo) <= PIECE_ROWS:
            for i in todo:
                writer.write_shard(i, shard_fn(path, i, params, None))
                bar.update(rows[i])
        else:
            _run_pool(writer, shard_fn, path, params, todo, rows, workers, start_method, bar)
    finally:
        bar.close()
    extra = meta() if callable(meta) else dict(meta or {})
    target = writer.commit({**extra, "engine": engine.name}, extra_files)
    return RunResult(target, kind, name, computed=todo, resumed=sorted(done), meta=dataset.column_set(kind, name).meta)


def _run_pool(
    writer: Any,
    shard_fn: ShardFn,
    path: str,
    params: dict[str, Any],
    todo: list[int],
    rows: list[int],
    workers: int,
    start_method: str,
    bar: Any,
) -> None:
    """The shards ``todo`` cut into row-group pieces in a process pool; each shard is staged when its pieces are."""
    pieces = [(i, lo, min(lo + PIECE_ROWS, rows[i])) for i in todo for lo in range(0, rows[i], PIECE_ROWS)]
    results: dict[int, dict[int, pa.Table]] = {i: {} for i in todo}
    need = {i: sum(1 for p in pieces if p[0] == i) for i in todo}
    calls = [(path, i, params, (lo, hi)) for i, lo, hi in pieces]
    for k, table in completed_calls(shard_fn, calls, workers, start_method=start_method):
        i, lo, hi = pieces[k]
        results[i][lo] = table
        bar.update(hi - lo)
        if len(results[i]) == need[i]:
            parts = [results[i][key] for key in sorted(results[i])]
            writer.write_shard(i, pa.concat_tables(parts))
            del results[i]


def read_shard_rows(dataset: Dataset, shard: int, columns: list[str], rows: tuple[int, int] | None) -> pa.Table:
    """The named frame columns of ``rows`` (a row-group-aligned range, or None for all) of one shard.

    Read without Arrow's thread pool: each worker is one core already, and with the pool the reads of
    the image column cost about 8x more CPU (measured: 0.40 s against 0.05 s for 2048 640x480 frames).
    """
    import pyarrow.parquet as pq

    with pq.ParquetFile(dataset.shard_path(shard)) as f:
        if rows is None:
            return f.read(columns=columns, use_threads=False)
        lo, hi = rows
        if lo % ROW_GROUP_ROWS:
            raise ValueError(f"piece start {lo} is not aligned to row groups of {ROW_GROUP_ROWS}")
        groups = list(range(lo // ROW_GROUP_ROWS, (hi + ROW_GROUP_ROWS - 1) // ROW_GROUP_ROWS))
        return f.read_row_groups(groups, columns=columns, use_threads=False).slice(0, hi - lo)


def slice_rows(table: pa.Table, rows: tuple[int, int] | None) -> pa.Table:
    return table if rows is None else table.slice(rows[0], rows[1] - rows[0])
