"""The Ray Data engine of column sets: read the frame shards in row-group pieces, ``map_batches`` the labeler, stage.

Only the shards not staged yet are read, in the local engine's pieces (:data:`~labelers.engine.PIECE_ROWS`
rows, whole row groups), one Ray read task each, and only the columns the job needs plus ``traj_id`` and
``step``, which place every output row: (traj_id, step) gives the frame's row, hence its shard and its
row within the shard. Batches may mix shards and arrive in any order; the driver gathers each shard's
rows and stages the shard through the same :class:`~datatools.dataset.ColumnSetWriter` as the local
engine as soon as it is complete. A driver killed half-way therefore leaves its finished shards staged,
and the re-run (on either engine) computes only the rest. A row computed twice (a task re-run after its
worker died) lands on the same place with the same value.

A read task holds one piece, not one file: ``ray.data.read_parquet`` makes one read task per file, so
a shard of up to 256 MB of JPEGs would sit in one worker's memory (which then grows with the shard)
and run on one CPU. Each piece is one block (:data:`BLOCK_BYTES` at most), far below Arrow's 2 GiB
offset limit of ``binary`` columns, so memory does not grow with the dataset. Stateless jobs (HSV) run
as Ray tasks; stateful ones (the classifier) in an actor pool, so model weights load once per actor. Ray Data
re-runs a task whose worker died, and restarts a dead actor.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from datatools.dataset import ROW_GROUP_ROWS, ColumnSetWriter, Dataset
from datatools.engines import EngineConfig, cluster_cpus, import_ray, quiet_ray_data, ray_failure, ray_session
from datatools.errors import EngineError, RevindError
from labelers.engine import PIECE_ROWS, BatchFn, BatchJob
from labelers.frames import FrameIndex

BATCH_ROWS: int | None = None
"""Frames per ``map_batches`` call; None: one call per block read, which lets Ray fuse the read and
the labelling into one task (no copy of the frames between tasks). ``python
tests/benchmarks/bench_ray.py`` measures fixed sizes against it."""
BLOCK_BYTES = 32 * 2**20
"""Ray Data's target block size for this job."""
KEY_COLUMNS = ("traj_id", "step")


Piece = tuple[int, int, int]
"""A shard's index and a half-open row range ``[start, stop)`` of it that starts on a row group."""


def shard_pieces(dataset: Dataset, shards: list[int], piece_rows: int = PIECE_ROWS) -> list[Piece]:
    """The shards cut into pieces of ``piece_rows`` rows (a multiple of the row group), in row order."""
    if piece_rows % ROW_GROUP_ROWS:
        raise ValueError(f"piece_rows {piece_rows} is not a multiple of the row group ({ROW_GROUP_ROWS})")
    rows = dataset.meta.shard_rows
    return [(i, lo, min(lo + piece_rows, rows[i])) for i in shards for lo in range(0, rows[i], piece_rows)]


def piece_datasource(dataset: Dataset, pieces: list[Piece], columns: list[str], row_bytes: int) -> Any:
    """A Ray Data datasource of one read task per piece, each reading only its row groups and ``columns``.

    ``row_bytes``: the estimated in-memory bytes of a row, for Ray Data's memory planning.
    """
    path = str(dataset.path)
    ray = import_ray()
    from ray.data.block import BlockMetadata

    class PieceDatasource(ray.data.Datasource):  # type: ignore[name-defined]
        def estimate_inmemory_data_size(self) -> int:
            return sum(hi - lo for _, lo, hi in pieces) * row_bytes

        def get_read_tasks(self, parallelism: int, per_task_row_limit: int | None = None, **_: Any) -> list[Any]:
            tasks = []
            for shard, lo, hi in pieces:
                files = (str(dataset.shard_path(shard)),)
                meta = BlockMetadata(
                    num_rows=hi - lo, size_bytes=(hi - lo) * row_bytes, exec_stats=None, input_files=files
                )

                def read(shard: int = shard, lo: int = lo, hi: int = hi) -> list[pa.Table]:
                    return [Dataset(path).read_shard(shard, columns, (lo, hi))]

                tasks.append(ray.data.ReadTask(read, meta))
            return tasks

    return PieceDatasource()


def _with_keys(out: pa.Table, batch: pa.Table) -> pa.Table:
    if out.num_rows != batch.num_rows:
        raise ValueError(f"a batch function returned {out.num_rows} rows for {batch.num_rows} frames")
    for key in KEY_COLUMNS:
        out = out.append_column(f"__{key}", batch.column(key))
    return out


def apply_batch(batch: pa.Table, *, dataset_path: str, make: Any, params: dict[str, Any]) -> pa.Table:
    """One ``map_batches`` call of a stateless job (runs in a Ray task)."""
    return _with_keys(make(dataset_path, params)(batch), batch)


class BatchActor:
    """One actor of a stateful job's pool: ``make`` runs once, in the constructor."""

    def __init__(self, dataset_path: str, make: Any, params: dict[str, Any]) -> None:
        self.fn: BatchFn = make(dataset_path, params)

    def __call__(self, batch: pa.Table) -> pa.Table:
        return _with_keys(self.fn(batch), batch)


class ShardAssembler:
    """Gathers output rows arriving in any order into whole shards, and stages each when complete."""

    def __init__(self, dataset: Dataset, writer: ColumnSetWriter, todo: list[int]) -> None:
        index = FrameIndex.of(dataset)
        self.positions = {t: i for i, t in enumerate(index.traj_ids)}
        self.starts = index.starts
        self.offsets = dataset.shard_offsets()
        self.rows = dataset.meta.shard_rows
        self.writer = writer
        self.todo = set(todo)
        self.columns: dict[int, dict[str, np.ndarray]] = {}
        self.filled: dict[int, np.ndarray] = {}
        self.left: dict[int, int] = {}
        self.types: dict[str, pa.DataType] = {}

    @property
    def unfinished(self) -> list[int]:
        return sorted(self.todo)

    def add(self, table: pa.Table) -> int:
        """Place one output batch; returns how many frames it added that were not placed before."""
        traj = pc.dictionary_encode(table.column("__traj_id")).combine_chunks()
        pos_of_code = np.array([self.positions[t] for t in traj.dictionary.to_pylist()], np.int64)
        pos = pos_of_code[traj.indices.to_numpy(zero_copy_only=False)]
        rows = self.starts[pos] + table.column("__step").to_numpy().astype(np.int64)
        shard_of = np.searchsorted(self.offsets, rows, side="right") - 1
        values = {
            c: table.column(c).to_numpy() for c in table.column_names if not c.startswith("__")
        }  # float columns: a zero-copy view where Arrow allows
        for c in values:
            self.types.setdefault(c, table.schema.field(c).type)
        added = 0
        for shard in np.unique(shard_of):
            shard = int(shard)
            if shard not in self.todo:
                continue  # staged already (a re-run task's duplicate of a finished shard)
            sel = shard_of == shard
            local = rows[sel] - self.offsets[shard]
            if shard not in self.filled:
                n = self.rows[shard]
                self.filled[shard] = np.zeros(n, bool)
                self.columns[shard] = {c: np.empty(n, v.dtype) for c, v in values.items()}
                self.left[shard] = n
            fresh = ~self.filled[shard][local]
            for c, v in values.items():
                self.columns[shard][c][local] = v[sel]
            self.filled[shard][local] = True
            new = int(np.count_nonzero(fresh))
            added += new
            self.left[shard] -= new
            if self.left[shard] == 0:
                cols = self.columns.pop(shard)
                self.writer.write_shard(shard, pa.table({c: pa.array(a, self.types[c]) for c, a in cols.items()}))
                del self.filled[shard], self.left[shard]
                self.todo.discard(shard)
        return added


def run_on_ray(
    dataset: Dataset,
    writer: ColumnSetWriter,
    job: BatchJob,
    params: dict[str, Any],
    todo: list[int],
    bar: Any,
    engine: EngineConfig,
    *,
    batch_rows: int | None = BATCH_ROWS,
) -> None:
    """Compute and stage shards ``todo`` of ``writer``'s set on Ray (see the module docstring)."""
    with ray_session(engine) as ray:
        ctx = ray.data.DataContext.get_current()
        ctx.target_max_block_size = BLOCK_BYTES
        quiet_ray_data(ctx)
        columns = list(dict.fromkeys([*job.columns, *KEY_COLUMNS]))
        path = str(dataset.path)
        assembler = ShardAssembler(dataset, writer, todo)
        try:
            pieces = shard_pieces(dataset, todo)
            source = piece_datasource(dataset, pieces, columns, _row_bytes(dataset, columns))
            # One block per piece: by default Ray Data splits the blocks of a read with fewer than 200
            # tasks until there are 200, which made a map_batches call of ~20 frames.
            frames = ray.data.read_datasource(source, override_num_blocks=len(pieces))
            common = {"batch_size": batch_rows, "batch_format": "pyarrow", "num_cpus": 1}
            if job.stateful:
                pool = ray.data.ActorPoolStrategy(min_size=1, max_size=cluster_cpus(ray))
                out = frames.map_batches(
                    BatchActor, fn_constructor_args=(path, job.make, params), compute=pool, **common
                )
            else:
                out = frames.map_batches(
                    apply_batch, fn_kwargs={"dataset_path": path, "make": job.make, "params": params}, **common
                )
            for batch in out.iter_batches(batch_format="pyarrow", batch_size=None):
                bar.update(assembler.add(batch))
        except RevindError:
            raise
        except Exception as err:  # noqa: BLE001 - shown as one line; staged shards stay for a re-run
            raise ray_failure(err) from err
    if assembler.unfinished:
        raise EngineError(
            f"the Ray job returned no rows for shards {assembler.unfinished[:5]}",
            path=writer.target,
            hint="run the same command again to compute the missing shards",
        )


def _row_bytes(dataset: Dataset, columns: list[str]) -> int:
    """Uncompressed bytes per row of ``columns`` in the first shard's footer (Ray Data's memory planning)."""
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(dataset.shard_path(0)).metadata
    if meta.num_rows == 0:
        return 1
    rg = meta.row_group(0)
    want = set(columns)
    size = sum(
        rg.column(c).total_uncompressed_size for c in range(rg.num_columns) if rg.column(c).path_in_schema in want
    )
    return max(1, size // max(1, rg.num_rows))
