"""The shared driver of ``revind convert``: every input format is a :class:`Source`, converted the same way.

A source names its *items* (a RECON file, a bag, a GNM trajectory folder: the units of progress and of
``--on-error skip``) and cuts them into *tasks*, contiguous runs of items that each become one segment of
shards (:meth:`~datatools.dataset.DatasetWriter.segment_writer`). The driver then, for every source alike:

- refuses an existing output unless ``overwrite``;
- fixes the east/north origin before anything is written (:func:`first_fix`), so serial, parallel and
  Ray conversions give the same columns;
- runs the tasks inline, in worker processes (:func:`datatools.engines.run_calls`) or on Ray
  (:func:`datatools.engines.ray_map`); the segments join the dataset in task order, so the dataset is
  the same either way;
- applies the error policy per item: ``fail`` stops at the first bad item, ``skip`` leaves it out and
  reports it as one line (an item that fails after writing trajectories takes its segment with it, so
  such sources give one item per task);
- shows one progress bar over the items and returns a :class:`Conversion`.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
import pyarrow as pa
from tqdm import tqdm

from datatools.dataset import DatasetWriter, SegmentResult, ShardSequenceWriter
from datatools.engines import LOCAL, EngineConfig, ray_map, report_progress, run_calls
from datatools.errors import OutputExistsError, RevindError
from datatools.memory import arrow_pool, without_pandas

ON_ERROR = ("fail", "skip")
Trajectory = tuple[pa.Table, dict[str, Any], list[bytes]]
"""One trajectory's frames table, its world-frame summary and its images' SHA-256 digests."""
Sink = Callable[[pa.Table, dict[str, Any], list[bytes]], None]
Item = TypeVar("Item")


class TrajectorySink:
    """Where a source hands its trajectories, in order: whole (call it as a :data:`Sink`) or streamed
    (:meth:`begin` with the columns but images, :meth:`append` the images piece by piece, :meth:`end`)."""

    def __init__(self, segment: ShardSequenceWriter) -> None:
        self.segment = segment
        self.started = 0
        """Trajectories begun or added (a failure after one was begun leaves rows in the segment)."""

    def __call__(self, table: pa.Table, summary: dict[str, Any], digests: list[bytes]) -> None:
        self.started += 1
        self.segment.add_trajectory(table, summary, digests)

    def begin(
        self, columns: pa.Table, summary: dict[str, Any], image_bytes: Sequence[int] | np.ndarray | None = None
    ) -> None:
        self.started += 1
        self.segment.begin(columns, summary, image_bytes)

    def append(self, images: pa.Array | pa.ChunkedArray, digests: Sequence[bytes]) -> None:
        self.segment.append(images, digests)

    def end(self) -> None:
        self.segment.end()


class Source(Protocol[Item]):
    """One input format of ``revind convert``, as the shared driver sees it (see the module docstring)."""

    @property
    def kind(self) -> str:
        """The converter's name: the progress bar reads ``convert <kind>``."""
        ...

    @property
    def unit(self) -> str:
        """What one item is called on the progress bar."""
        ...

    def items(self) -> Sequence[Item]:
        """The items, in dataset order."""
        ...

    def tasks(self, workers: int) -> list[list[Item]]:
        """The items cut into contiguous runs, one segment of shards each."""
        ...

    def fixes(self, item: Item) -> Iterable[tuple[float, float]]:
        """GPS fixes (lat, lon) of the item in recording order (for the origin; may be lazy)."""
        ...

    def convert(self, item: Item, add: TrajectorySink) -> Any:
        """Read the item, hand each trajectory to ``add`` in order (whole, or streamed); returns what the
        report keeps of it."""
        ...

    def name(self, item: Item) -> str:
        """The item as the skipped list names it."""
        ...

    def unreadable(self, item: Item, err: Exception) -> RevindError | None:
        """The one-line error for an unexpected exception while converting ``item`` (None: re-raise it)."""
        ...

    def nothing_converted(self, output: Path) -> RevindError:
        """The error when no item could be converted."""
        ...


@dataclass
class TaskResult:
    """What one task wrote: its segment (None when a failed item took it), skipped items, item infos."""

    segment: SegmentResult | None
    skipped: list[tuple[str, str]] = field(default_factory=list)
    infos: list[Any] = field(default_factory=list)
    """What :meth:`Source.convert` returned for each converted item, in order."""


@dataclass
class Conversion:
    """A finished conversion: totals, the skipped items as (name, error line), and the converted items' infos."""

    output: Path
    frames: int
    trajectories: int
    skipped: list[tuple[str, str]]
    infos: list[Any]


def check_output(output: str | Path, overwrite: bool) -> Path:
    """``output`` as a path; an existing one is refused unless ``overwrite``."""
    output = Path(output)
    if output.exists() and not overwrite:
        raise OutputExistsError("output exists", path=output, hint="choose another -o or pass --overwrite")
    return output


def resolve_workers(workers: int | None, items: int) -> int:
    """``workers`` (None: one per core), at most one per item and at least one."""
    return max(1, min(workers or os.cpu_count() or 1, items))


def first_fix(source: Source[Item], items: Iterable[Item]) -> tuple[float, float] | None:
    """The first finite GPS fix of the first item that has one: the dataset's origin for east/north.

    An item that cannot be read is passed over here; the conversion reports it.
    """
    for item in items:
        try:
            for lat, lon in source.fixes(item):
                if np.isfinite(lat) and np.isfinite(lon):
                    return float(lat), float(lon)
        except (RevindError, OSError, KeyError, pa.ArrowException):
            continue
    return None


def fixed_list_array(values: np.ndarray, width: int) -> pa.FixedSizeListArray:
    """Rows of ``width`` float32 values as one fixed-size-list column."""
    flat = np.ascontiguousarray(values, dtype=np.float32).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), width)


@dataclass(frozen=True)
class SourceLayout:
    """How a converter finds its sources on disk (:func:`find_sources`)."""

    error: type[RevindError]
    is_file: Callable[[Path], bool]
    """A file found in a folder that is a source."""
    is_folder: Callable[[Path], bool] = lambda p: False
    """A folder that is one source (not searched further)."""
    trajectory_id: Callable[[Path], str] = lambda p: p.stem
    sort_key: Callable[[str], str] = lambda s: s
    """Order of the sources by trajectory id."""
    refuse: Callable[[Path], RevindError | None] = lambda p: None
    """An error for a named path of another format (None: accepted)."""
    missing_hint: str = ""
    none_found: str = "no sources found"
    none_hint: str | None = None
    id_name: str = "trajectory id"
    duplicate_hint: str = "convert them into separate datasets"


def find_sources(sources: Iterable[str | Path], layout: SourceLayout) -> list[Path]:
    """The sources named, or found in the named folders (depth first, by name), sorted by trajectory id.

    A named file is taken as it is; two sources with one trajectory id are refused.
    """
    sources = list(sources)
    found: list[Path] = []
    for src in sources:
        path = Path(src)
        refused = layout.refuse(path)
        if refused is not None:
            raise refused
        if path.is_dir() and not layout.is_folder(path):
            found += _walk(path, layout)
        elif path.exists():
            found.append(path)
        else:
            raise layout.error("no such file or folder", path=path, hint=layout.missing_hint)
    if not found:
        raise layout.error(layout.none_found, path=", ".join(map(str, sources)), hint=layout.none_hint)
    by_id: dict[str, Path] = {}
    for path in found:
        key = layout.trajectory_id(path)
        if key in by_id and by_id[key].resolve() != path.resolve():
            raise layout.error(
                f"two sources share the {layout.id_name} {key!r} (also {by_id[key]})",
                path=path,
                hint=layout.duplicate_hint,
            )
        by_id[key] = path
    return [by_id[k] for k in sorted(by_id, key=layout.sort_key)]


def _walk(folder: Path, layout: SourceLayout) -> Iterator[Path]:
    for entry in sorted(folder.iterdir()):
        if entry.is_dir():
            if layout.is_folder(entry):
                yield entry
            else:
                yield from _walk(entry, layout)
        elif layout.is_file(entry) and entry.is_file():
            yield entry


def run_task(source: Source[Item], items: Sequence[Item], segment: ShardSequenceWriter, on_error: str) -> TaskResult:
    """Convert a run of items into one segment of shards (in a worker process, a Ray task, or inline).

    pandas is not imported meanwhile (:func:`~datatools.memory.without_pandas`), and pyarrow allocates from
    its jemalloc pool (:func:`~datatools.memory.arrow_pool`)."""
    result = TaskResult(None)
    try:
        with without_pandas(), arrow_pool():
            for item in items:
                written = _convert_item(source, item, segment, on_error, result)
                report_progress(1)
                if written is None:  # skipped after writing: its trajectories go with the segment
                    segment.discard()
                    return result
            result.segment = segment.close()
        return result
    except BaseException:
        segment.discard()
        raise


def _convert_item(
    source: Source[Item], item: Item, segment: ShardSequenceWriter, on_error: str, result: TaskResult
) -> int | None:
    """Convert one item into ``segment`` under the error policy: the trajectories written, or None when it was
    skipped after writing some (only a task of one item may do that; in a longer one the error is raised)."""
    add = TrajectorySink(segment)
    before = segment.result.num_trajectories
    try:
        result.infos.append(source.convert(item, add))
        return add.started
    except RevindError as err:
        error = err
    except Exception as err:  # noqa: BLE001 - the source turns it into one line, or it is re-raised
        wrapped = source.unreadable(item, err)
        if wrapped is None:
            raise
        error = wrapped
    written = add.started
    if on_error != "skip" or (written and before > 0):
        raise error
    result.skipped.append((source.name(item), error.one_line()))
    return None if written else 0


def convert(
    source: Source[Any],
    output: str | Path,
    *,
    name: str | None,
    sources: list[str],
    converter: dict[str, Any],
    workers: int | None = None,
    on_error: str = "fail",
    overwrite: bool = False,
    progress: bool = True,
    engine: EngineConfig = LOCAL,
    finish: Callable[[DatasetWriter, list[Any]], None] | None = None,
) -> Conversion:
    """Convert every item of ``source`` into a new dataset at ``output``; atomic (see the module docstring).

    ``sources`` and ``converter`` go into the dataset's metadata; ``finish(writer, infos)`` runs before the
    commit (e.g. to add the items' reports to ``converter``). Run locally, it imports no pandas
    (:func:`~datatools.memory.without_pandas`; Ray may need pandas in this process).
    """
    with contextlib.nullcontext() if engine.is_ray else without_pandas():
        return _convert(
            source, output, name, sources, converter, workers, on_error, overwrite, progress, engine, finish
        )


def _convert(
    source: Source[Any],
    output: str | Path,
    name: str | None,
    sources: list[str],
    converter: dict[str, Any],
    workers: int | None,
    on_error: str,
    overwrite: bool,
    progress: bool,
    engine: EngineConfig,
    finish: Callable[[DatasetWriter, list[Any]], None] | None,
) -> Conversion:
    output = check_output(output, overwrite)
    items = source.items()
    workers = resolve_workers(workers, len(items))
    tasks = source.tasks(workers)
    with DatasetWriter(
        output,
        name=name or output.name,
        sources=sources,
        converter=converter,
        overwrite=overwrite,
        origin=first_fix(source, items),
    ) as writer:
        bar = tqdm(total=len(items), unit=source.unit, desc=f"convert {source.kind}", disable=not progress)
        calls = [(source, task, writer.segment_writer(i), on_error) for i, task in enumerate(tasks)]
        if engine.is_ray:
            results = ray_map(run_task, calls, engine, lambda i: bar.update(len(tasks[i])))
        else:
            results = run_calls(run_task, calls, workers, on_progress=bar.update)
        bar.close()
        for task in results:
            if task.segment is not None:
                writer.add_segment(task.segment)
        infos = [info for task in results for info in task.infos]
        trajectories = sum(t.segment.num_trajectories for t in results if t.segment is not None)
        if trajectories == 0:
            raise source.nothing_converted(output)
        if finish is not None:
            finish(writer, infos)
    return Conversion(
        output=output,
        frames=sum(sum(t.segment.rows) for t in results if t.segment is not None),
        trajectories=trajectories,
        skipped=[s for t in results for s in t.skipped],
        infos=infos,
    )
