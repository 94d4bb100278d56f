"""Bulk engine: run a per-shard function over every frame shard in a local process pool.

A job is ``(kind, name, shard_fn, params)``. ``shard_fn(dataset_path, shard_index, params) -> pa.Table``
must be a module-level function (picklable) whose result depends only on that shard's frames and
``params``; that is what lets a distributed engine run the same function later, and what makes the
three guarantees below hold:

- **Resumable**: finished shards are staged by :class:`datatools.dataset.ColumnSetWriter` under a key of
  (params, frames fingerprint); a killed run re-run with the same parameters computes only the rest.
- **Atomic**: the set appears under ``labels/<name>/`` or ``rewards/<name>/`` in one rename on commit.
- **No-op when current**: a set made with the same parameters from the same frames is left alone unless
  ``force``.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
from tqdm import tqdm

from datatools.dataset import Dataset

ShardFn = Callable[[str, int, dict[str, Any]], pa.Table]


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


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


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
) -> RunResult:
    """Compute and commit the column set ``kind/name`` shard by shard (see the module docstring).

    ``meta`` (a dict, or a function called after all shards are done) is stored in meta.json beside the
    parameters, the frames fingerprint and the creation time.
    """
    writer = dataset.column_set_writer(kind, name, params)
    if writer.is_current() and not force:
        return RunResult(writer.target, kind, name, skipped=True, meta=dataset.column_set_meta(kind, name))
    done = writer.done_shards()
    todo = [i for i in range(dataset.num_shards) if i not in done]
    workers = default_workers() if workers is None else max(1, int(workers))
    workers = min(workers, max(1, len(todo)))
    if progress is None:
        progress = sys.stderr.isatty()
    bar = tqdm(
        total=dataset.num_frames,
        initial=sum(dataset.meta.shard_rows[i] for i in done),
        unit="frame",
        desc=desc or f"{kind[:-1]} {name}",
        disable=not progress,
    )
    path = str(dataset.path)
    try:
        if workers == 1 or len(todo) <= 1:
            for i in todo:
                writer.write_shard(i, shard_fn(path, i, params))
                bar.update(dataset.meta.shard_rows[i])
        else:
            # spawn, not fork: a forked child of a process that has used torch or OpenMP threads can hang.
            ctx = multiprocessing.get_context("spawn")
            with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                futures = {pool.submit(shard_fn, path, i, params): i for i in todo}
                try:
                    for fut in cf.as_completed(futures):
                        i = futures[fut]
                        writer.write_shard(i, fut.result())
                        bar.update(dataset.meta.shard_rows[i])
                except BaseException:
                    for f in futures:
                        f.cancel()
                    raise
    finally:
        bar.close()
    extra = meta() if callable(meta) else dict(meta or {})
    target = writer.commit(extra)
    return RunResult(target, kind, name, computed=todo, resumed=sorted(done), meta=dataset.column_set_meta(kind, name))
