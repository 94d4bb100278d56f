"""Writers of frame shards: :class:`ShardSequenceWriter` (one run of trajectories, in a worker) and
:class:`DatasetWriter` (the whole dataset directory, atomic: it appears only when every shard is written)."""

from __future__ import annotations

import contextlib
import hashlib
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from datatools import images
from datatools.atomic import atomic_dir, atomic_write_json
from datatools.dataset.fingerprint import FramesHasher, image_digests
from datatools.dataset.layout import (
    DEFAULT_SHARD_BYTES,
    DEFAULT_SHARD_ROWS,
    FRAMES_DIR,
    META_FILE,
    REQUIRED_COLUMNS,
    ROW_GROUP_ROWS,
    shard_name,
)
from datatools.dataset.metadata import DatasetMeta, summarise_world_frame
from datatools.errors import DatasetError, OutputExistsError
from datatools.geo import latlon_to_en


def _frames_schema(extra: pa.Schema | None = None) -> pa.Schema:
    fields = [pa.field(name, dtype) for name, dtype in REQUIRED_COLUMNS.items()]
    if extra is not None:
        fields += [f for f in extra if f.name not in REQUIRED_COLUMNS]
    return pa.schema(fields)


def _parquet_writer(path: Path, schema: pa.Schema) -> pq.ParquetWriter:
    compression = {f.name: ("NONE" if f.name == "image" else "ZSTD") for f in schema}
    return pq.ParquetWriter(
        path,
        schema,
        compression=compression,
        write_page_checksum=True,
        use_dictionary=[f.name for f in schema if f.name in ("traj_id", "source_file", "heading_source")],
        write_statistics=[f.name for f in schema if f.name != "image"],
    )


@dataclass
class SegmentResult:
    """What a :class:`ShardSequenceWriter` wrote: its shards in order and the facts the dataset needs."""

    shards: list[str]
    rows: list[int]
    fingerprints: list[str]
    first_traj: str | None
    last_traj: str | None
    num_trajectories: int
    duration_s: float
    image_size: tuple[int, int] | None
    schema: pa.Schema | None
    world_frame: list[dict[str, Any]]


@dataclass
class _OpenTrajectory:
    """A trajectory begun on a :class:`ShardSequenceWriter`: its columns but images, and how far it came."""

    traj: str
    columns: pa.Table
    world_frame: dict[str, Any] | None
    plan: list[list[int]] | None
    rows: int = 0


class ShardSequenceWriter:
    """Writes trajectories into a sequence of bounded frame shards in one folder.

    A trajectory comes whole (:meth:`add_trajectory`) or streams: :meth:`begin` with its columns but
    images, :meth:`append` its images piece by piece, :meth:`end`; both give the same shards.

    Shard files are named ``<prefix>NNNNN.parquet``; :class:`DatasetWriter` renames them into the
    dataset's ``part-NNNNN.parquet`` order. Worker processes each run one of these over a contiguous,
    sorted run of sources, so a conversion writes in parallel without sending frames between processes.
    ``east``/``north`` are computed here from lat/lon about ``origin``.
    """

    def __init__(
        self,
        folder: Path,
        prefix: str,
        origin: tuple[float, float] | None,
        *,
        max_shard_rows: int = DEFAULT_SHARD_ROWS,
        max_shard_bytes: int = DEFAULT_SHARD_BYTES,
        context: str | Path = "",
    ) -> None:
        self.folder = Path(folder)
        self.prefix = prefix
        self.origin = origin
        self.max_shard_rows = max(ROW_GROUP_ROWS, int(max_shard_rows))
        self.max_shard_bytes = int(max_shard_bytes)
        self.context = str(context)
        self._schema: pa.Schema | None = None
        self._writer: pq.ParquetWriter | None = None
        self._shard_rows = 0
        self._shard_bytes = 0
        self._hasher: FramesHasher | None = None  # created per shard, so an unused writer pickles
        self._pending: list[pa.Table] = []
        self._pending_rows = 0
        self._open: _OpenTrajectory | None = None
        self.result = SegmentResult([], [], [], None, None, 0, 0.0, None, None, [])

    def add_trajectory(
        self, table: pa.Table, world_frame: dict[str, Any] | None = None, digests: Sequence[bytes] | None = None
    ) -> None:
        """Append one whole trajectory (its rows in step order, steps 0..T-1).

        ``digests`` are the images' SHA-256 (:func:`image_digests`), when the caller computed them already.
        """
        n = table.num_rows
        if n == 0:
            raise DatasetError("empty trajectory", path=self.context or None, field="traj_id")
        traj = self._check_trajectory(table)
        steps = table.column("step").to_numpy()
        if not np.array_equal(steps, np.arange(n)):
            raise DatasetError(f"steps of {traj!r} are not 0..{n - 1}", field="step")
        table = self._complete(table)
        self._check_images(table)
        table = self._conform(table)
        self._account(traj, table.column("timestamp").to_numpy(), world_frame)
        if digests is None:
            digests = image_digests(table.column("image").to_pylist())
        elif len(digests) != n:
            raise ValueError("one digest per frame is needed")
        self._append_rows(table, list(digests))

    def begin(
        self,
        columns: pa.Table,
        world_frame: dict[str, Any] | None = None,
        image_bytes: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """Start a trajectory whose images then stream in pieces (:meth:`append`, :meth:`end`).

        ``columns`` are all of the trajectory's rows (steps 0..T-1) with every column but ``image``: small,
        so a source knows them from a first pass. ``image_bytes`` are the lengths of its images, when
        known: shards are then cut at the same rows as :meth:`add_trajectory` of the whole trajectory would
        cut them (same shards, same fingerprints); without them a shard's byte limit is applied to each
        appended piece. Memory is one piece of images, whatever the length of the trajectory.
        """
        if self._open is not None:
            raise RuntimeError("end() the trajectory before beginning another")
        n = columns.num_rows
        if n == 0:
            raise DatasetError("empty trajectory", path=self.context or None, field="traj_id")
        if "image" in columns.column_names:
            raise ValueError("begin() takes the columns without images; append() takes the images")
        traj = self._check_trajectory(columns)
        steps = columns.column("step").to_numpy()
        if not np.array_equal(steps, np.arange(n)):
            raise DatasetError(f"steps of {traj!r} are not 0..{n - 1}", field="step")
        columns = self._complete(columns, with_image=False)
        if self._schema is None:
            self._schema = _frames_schema(columns.schema)
            self.result.schema = self._schema
        names = [name for name in self._schema.names if name != "image"]
        columns = columns.select(names).cast(pa.schema([self._schema.field(name) for name in names]))
        plan: list[list[int]] | None = None
        if image_bytes is not None:
            if len(image_bytes) != n:
                raise ValueError("one image length per frame is needed")
            ends = np.zeros(n + 1, np.int64)
            np.cumsum(np.asarray(image_bytes, np.int64), out=ends[1:])

            def nbytes(start: int, stop: int) -> int:
                # what the whole table's slice counts: its other columns, then 4 offset bytes and the data
                # of each image (the same for any chunking of the image column)
                rows = stop - start
                return columns.slice(start, rows).nbytes + 4 * rows + int(ends[stop] - ends[start])

            plan = self._plan_shards(n, nbytes)
        self._open = _OpenTrajectory(traj, columns, world_frame, plan)

    def append(self, images: pa.Array | pa.ChunkedArray, digests: Sequence[bytes]) -> None:
        """The next images of the trajectory begun (one digest, :func:`image_digests`, per image)."""
        current = self._open
        if current is None:
            raise RuntimeError("begin() a trajectory before appending to it")
        k = len(images)
        if len(digests) != k:
            raise ValueError("one digest per frame is needed")
        if k == 0:
            return
        if current.rows + k > current.columns.num_rows:
            raise DatasetError(
                f"trajectory {current.traj!r} was begun with {current.columns.num_rows} frames, more came",
                path=self.context or None,
                field="image",
            )
        assert self._schema is not None  # set by begin
        image_type = self._schema.field("image").type
        arrays = [
            images.cast(image_type) if name == "image" else current.columns.column(name).slice(current.rows, k)
            for name in self._schema.names
        ]
        piece = pa.Table.from_arrays(arrays, schema=self._schema)
        if current.rows == 0:
            self._check_images(piece)
        current.rows += k
        if current.plan is None:
            self._append_rows(piece, list(digests))
        else:
            self._append_planned(piece, list(digests), current.plan)

    def end(self) -> None:
        """Finish the trajectory begun: every frame given to :meth:`begin` must have been appended."""
        current = self._open
        if current is None:
            raise RuntimeError("no trajectory was begun")
        n = current.columns.num_rows
        if current.rows != n:
            raise DatasetError(
                f"trajectory {current.traj!r} was begun with {n} frames, {current.rows} came",
                path=self.context or None,
                field="image",
            )
        self._open = None
        self._account(current.traj, current.columns.column("timestamp").to_numpy(), current.world_frame)

    def close(self) -> SegmentResult:
        if self._open is not None:
            raise RuntimeError(f"trajectory {self._open.traj!r} was begun and not ended")
        self._close_shard()
        return self.result

    def abort(self) -> None:
        if self._writer is not None:
            with contextlib.suppress(Exception):  # the folder is discarded anyway
                self._writer.close()
            self._writer = None

    def discard(self) -> None:
        """Abort and delete every shard this writer wrote (e.g. a source skipped half-way)."""
        self.abort()
        self._open = None
        self._schema = None
        for name in self.result.shards:
            with contextlib.suppress(FileNotFoundError):
                (self.folder / name).unlink()
        self.result = SegmentResult([], [], [], None, None, 0, 0.0, None, None, [])

    # -- internals
    def _check_trajectory(self, table: pa.Table) -> str:
        """The one traj_id of ``table``, which must come after the trajectories written so far."""
        traj_ids = pc.unique(table.column("traj_id")).to_pylist()
        if len(traj_ids) != 1:
            raise DatasetError(f"a trajectory must have one traj_id, got {traj_ids[:3]}", field="traj_id")
        traj = traj_ids[0]
        last = self.result.last_traj
        if last is not None and traj <= last:
            raise DatasetError(
                f"trajectory {traj!r} comes after {last!r}: frames must be sorted by traj_id", field="traj_id"
            )
        return traj

    def _conform(self, table: pa.Table) -> pa.Table:
        if self._schema is None:
            self._schema = _frames_schema(table.schema)
            self.result.schema = self._schema
        return table.select(self._schema.names).cast(self._schema)

    def _account(self, traj: str, stamps: np.ndarray, world_frame: dict[str, Any] | None) -> None:
        res = self.result
        res.duration_s += float(stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
        res.first_traj = res.first_traj or traj
        res.last_traj = traj
        res.num_trajectories += 1
        if world_frame is not None:
            res.world_frame.append({"traj_id": traj, **world_frame})

    def _complete(self, table: pa.Table, with_image: bool = True) -> pa.Table:
        lat = table.column("lat").to_numpy(zero_copy_only=False).astype(np.float64)
        lon = table.column("lon").to_numpy(zero_copy_only=False).astype(np.float64)
        if self.origin is None:
            ok = np.isfinite(lat) & np.isfinite(lon)
            if ok.any():
                i = int(np.argmax(ok))
                self.origin = (float(lat[i]), float(lon[i]))
        if "fused_lat" in table.column_names and "fused_lon" in table.column_names:
            # the converter's fused position (odometry with GPS); lat/lon stay the raw fixes
            lat = table.column("fused_lat").to_numpy(zero_copy_only=False).astype(np.float64)
            lon = table.column("fused_lon").to_numpy(zero_copy_only=False).astype(np.float64)
        if self.origin is not None:
            east, north = latlon_to_en(lat, lon, self.origin)
        else:
            east = north = np.full(len(lat), np.nan)
        for col, values in (("east", east), ("north", north)):
            arr = pa.array(values, pa.float64())
            if col in table.column_names:
                table = table.set_column(table.column_names.index(col), col, arr)
            else:
                table = table.append_column(col, arr)
        if "heading" not in table.column_names:
            table = table.append_column("heading", pa.array(np.full(len(lat), np.nan), pa.float64()))
        missing = [c for c in REQUIRED_COLUMNS if c not in table.column_names and (with_image or c != "image")]
        if missing:
            raise DatasetError(f"frames lack required columns {missing}", field=missing[0])
        return table

    def _check_images(self, table: pa.Table) -> None:
        first = table.column("image")[0].as_py()
        size = images.jpeg_size(first) if first else None
        if size is None:
            raise DatasetError(
                "image is not a JPEG", path=self.context or None, field="image", hint="images must be JPEG-encoded"
            )
        if self.result.image_size is None:
            self.result.image_size = size
        elif size != self.result.image_size:
            raise DatasetError(
                f"image size {size} differs from the dataset's {self.result.image_size}",
                path=self.context or None,
                field="image",
                hint="convert sources of one camera resolution into one dataset",
            )

    def _take(self, start: int, n: int, rows: int, size: int, nbytes: Callable[[int, int], int]) -> tuple[int, int]:
        """How many of rows ``start..n`` go into a shard holding ``rows`` rows of ``size`` bytes, and their bytes.

        A shard takes rows up to its row limit; one that holds rows already takes only as many more as fit
        its byte limit at their average size (at least one).
        """
        take = min(self.max_shard_rows - rows, n - start)
        piece_bytes = nbytes(start, start + take)
        if rows > 0 and size + piece_bytes > self.max_shard_bytes and take > 1:
            avg = max(1, piece_bytes // take)
            fit = max(1, (self.max_shard_bytes - size) // avg)
            if fit < take:
                take = int(fit)
                piece_bytes = nbytes(start, start + take)
        return take, piece_bytes

    def _full(self, rows: int, size: int) -> bool:
        return rows >= self.max_shard_rows or size >= self.max_shard_bytes

    def _append_rows(self, table: pa.Table, digests: list[bytes]) -> None:
        start = 0
        n = table.num_rows

        def nbytes(a: int, b: int) -> int:
            return table.slice(a, b - a).nbytes

        while start < n:
            if self._writer is None:
                self._open_shard()
            take, piece_bytes = self._take(start, n, self._shard_rows, self._shard_bytes, nbytes)
            self._write_rows(table.slice(start, take), digests[start : start + take])
            self._shard_rows += take
            self._shard_bytes += piece_bytes
            start += take
            if self._full(self._shard_rows, self._shard_bytes):
                self._close_shard()

    def _plan_shards(self, n: int, nbytes: Callable[[int, int], int]) -> list[list[int]]:
        """The cuts :meth:`_append_rows` would make in a whole trajectory of ``n`` rows, as
        ``[rows, bytes, close]`` runs (``close``: the shard is full after the run), from the current shard on."""
        rows, size, is_open = self._shard_rows, self._shard_bytes, self._writer is not None
        plan: list[list[int]] = []
        start = 0
        while start < n:
            if not is_open:
                rows, size, is_open = 0, 0, True
            take, piece_bytes = self._take(start, n, rows, size, nbytes)
            rows += take
            size += piece_bytes
            start += take
            full = self._full(rows, size)
            is_open = not full
            plan.append([take, piece_bytes, int(full)])
        return plan

    def _append_planned(self, table: pa.Table, digests: list[bytes], plan: list[list[int]]) -> None:
        """Write ``table`` (the next rows of a begun trajectory) along its planned cuts, consuming them."""
        start = 0
        while start < table.num_rows:
            if self._writer is None:
                self._open_shard()
            run = plan[0]
            take = min(run[0], table.num_rows - start)
            self._write_rows(table.slice(start, take), digests[start : start + take])
            self._shard_rows += take
            start += take
            run[0] -= take
            if run[0] == 0:
                plan.pop(0)
                self._shard_bytes += run[1]
                if run[2]:
                    self._close_shard()

    def _write_rows(self, piece: pa.Table, digests: list[bytes]) -> None:
        assert self._hasher is not None  # opened with the shard
        self._hasher.update(piece, digests)
        self._pending.append(piece)
        self._pending_rows += piece.num_rows
        if self._pending_rows >= ROW_GROUP_ROWS:
            self._flush_pending(final=False)

    def _flush_pending(self, final: bool) -> None:
        if not self._pending:
            return
        table = pa.concat_tables(self._pending)
        cut = table.num_rows if final else (table.num_rows // ROW_GROUP_ROWS) * ROW_GROUP_ROWS
        if cut:
            assert self._writer is not None  # rows are pending only while a shard is open
            self._writer.write_table(table.slice(0, cut), row_group_size=ROW_GROUP_ROWS)
        rest = table.slice(cut)
        # A copy, not a slice: a slice would keep the whole trajectory's buffers alive until the next flush.
        rest = rest.take(pa.array(np.arange(rest.num_rows))) if rest.num_rows else rest
        self._pending = [rest] if rest.num_rows else []
        self._pending_rows = rest.num_rows

    def _open_shard(self) -> None:
        name = f"{self.prefix}{len(self.result.shards):05d}.parquet"
        self._writer = _parquet_writer(self.folder / name, self._schema)
        self.result.shards.append(name)
        self._shard_rows = 0
        self._shard_bytes = 0
        self._hasher = FramesHasher()

    def _close_shard(self) -> None:
        if self._writer is None:
            return
        self._flush_pending(final=True)
        self._writer.close()
        self._writer = None
        self.result.rows.append(self._shard_rows)
        assert self._hasher is not None  # opened with the shard
        self.result.fingerprints.append(self._hasher.hexdigest())


class DatasetWriter:
    """Writer of a new dataset directory; the directory appears only when the ``with`` block succeeds.

    Feed whole trajectories in ``(traj_id, step)`` order with :meth:`add_trajectory`, or let worker
    processes write segments with :class:`ShardSequenceWriter` into :attr:`frames_dir` and hand their
    results to :meth:`add_segment` in order. ``east``/``north`` are filled from lat/lon about the dataset
    origin (given, or the first GPS fix written). An exception discards everything.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        name: str | None = None,
        sources: Sequence[str] = (),
        converter: dict[str, Any] | None = None,
        overwrite: bool = False,
        max_shard_rows: int = DEFAULT_SHARD_ROWS,
        max_shard_bytes: int = DEFAULT_SHARD_BYTES,
        origin: tuple[float, float] | None = None,
    ) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise OutputExistsError("output exists", path=self.path, hint="choose another -o or pass --overwrite")
        self.name = name or self.path.name
        self.sources = list(sources)
        self.converter = dict(converter or {})
        self.max_shard_rows = max_shard_rows
        self.max_shard_bytes = max_shard_bytes
        self.origin = origin
        self._ctx = atomic_dir(self.path, replace=overwrite)
        self._tmp: Path | None = None
        self._segments: list[SegmentResult] = []
        self._serial: ShardSequenceWriter | None = None

    def __enter__(self) -> DatasetWriter:
        self._tmp = self._ctx.__enter__()
        (self._tmp / FRAMES_DIR).mkdir()
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            try:
                self._finish()
            except BaseException as err:
                self._abort()
                self._ctx.__exit__(type(err), err, err.__traceback__)
                raise
            self._ctx.__exit__(None, None, None)
        else:
            self._abort()
            self._ctx.__exit__(exc_type, exc, tb)

    @property
    def frames_dir(self) -> Path:
        """The temporary frames folder that segment writers write into."""
        if self._tmp is None:
            raise RuntimeError("DatasetWriter must be used as a context manager")
        return self._tmp / FRAMES_DIR

    def segment_writer(self, index: int) -> ShardSequenceWriter:
        """A writer for segment ``index`` (segments are ordered by index; use one per worker task)."""
        return ShardSequenceWriter(
            self.frames_dir,
            f".seg{index:06d}-",
            self.origin,
            max_shard_rows=self.max_shard_rows,
            max_shard_bytes=self.max_shard_bytes,
            context=self.path,
        )

    def add_trajectory(
        self, table: pa.Table, world_frame: dict[str, Any] | None = None, digests: Sequence[bytes] | None = None
    ) -> None:
        """Append one whole trajectory (its rows in step order, steps 0..T-1)."""
        if self._serial is None:
            self._serial = self.segment_writer(len(self._segments))
        self._serial.add_trajectory(table, world_frame, digests)
        self.origin = self.origin or self._serial.origin

    def add_segment(self, result: SegmentResult) -> None:
        """Append a segment written by a :meth:`segment_writer` (in another process, typically)."""
        self._close_serial()
        self._segments.append(result)

    def _close_serial(self) -> None:
        if self._serial is not None:
            self._segments.append(self._serial.close())
            self._serial = None

    def _abort(self) -> None:
        if self._serial is not None:
            self._serial.abort()

    def _finish(self) -> None:
        self._close_serial()
        segments = [s for s in self._segments if s.num_trajectories]
        if not segments:
            raise DatasetError("no frames to write", path=self.path, hint="check the sources")
        schema, image_size = self._check_segments(segments)
        shards, rows, fps = self._rename_shards(segments)
        meta = DatasetMeta(
            name=self.name,
            num_frames=int(sum(rows)),
            num_trajectories=sum(s.num_trajectories for s in segments),
            shards=shards,
            shard_rows=rows,
            shard_fingerprints=fps,
            fingerprint=hashlib.sha256("".join(fps).encode()).hexdigest(),
            image={"width": image_size[0], "height": image_size[1], "encoding": "jpeg"},
            columns={f.name: str(f.type) for f in schema},
            sources=self.sources,
            origin=list(self.origin) if self.origin is not None else None,
            world_frame=summarise_world_frame([w for s in segments for w in s.world_frame]),
            duration_s=sum(s.duration_s for s in segments),
            created_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            converter=self.converter,
        )
        assert self._tmp is not None  # inside the with block, as frames_dir checked
        atomic_write_json(self._tmp / META_FILE, meta.to_json())

    def _check_segments(self, segments: list[SegmentResult]) -> tuple[pa.Schema, tuple[int, int]]:
        """The dataset's schema and image size: segments must follow in traj_id order and agree on both."""
        first = segments[0]
        # a segment that wrote a trajectory has its ids, schema and image size
        assert first.schema is not None and first.image_size is not None
        for a, b in zip(segments, segments[1:], strict=False):
            assert a.last_traj is not None and b.first_traj is not None
            if b.first_traj <= a.last_traj:
                raise DatasetError(
                    f"trajectory {b.first_traj!r} comes after {a.last_traj!r}: frames must be sorted by traj_id",
                    path=self.path,
                    field="traj_id",
                )
            if b.image_size != first.image_size:
                raise DatasetError(
                    f"image size {b.image_size} differs from the dataset's {first.image_size}",
                    path=self.path,
                    field="image",
                    hint="convert sources of one camera resolution into one dataset",
                )
        for seg in segments[1:]:
            if seg.schema is None or not seg.schema.equals(first.schema):
                raise DatasetError("segments have different columns", path=self.path, field="columns")
        return first.schema, first.image_size

    def _rename_shards(self, segments: list[SegmentResult]) -> tuple[list[str], list[int], list[str]]:
        """Rename every segment's shards, in order, to the dataset's ``part-NNNNN.parquet``."""
        shards: list[str] = []
        rows: list[int] = []
        fps: list[str] = []
        for seg in segments:
            for tmp_name, n, fp in zip(seg.shards, seg.rows, seg.fingerprints, strict=True):
                final = shard_name(len(shards))
                os.rename(self.frames_dir / tmp_name, self.frames_dir / final)
                shards.append(final)
                rows.append(n)
                fps.append(fp)
        return shards, rows, fps
