"""Writing a recording: the .rrd file (atomic), the two timelines, entity names, and the bulk senders
(one ``send_columns`` call per entity) every ``log_*`` function is built on."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from datatools.atomic import sweep_stale_siblings, temp_sibling
from datatools.errors import InputError, OutputExistsError
from datatools.viz.view import DatasetView

APPLICATION_ID = "revind"
FRAME_TIMELINE = "frame"
TIME_TIMELINE = "time"
LABEL_WIDTH_PX = 1.5
TRUTH_WIDTH_PX = 3.0


@contextlib.contextmanager
def recording_file(
    path: str | Path, *, overwrite: bool = False, recording_id: str | None = None
) -> Iterator[rr.RecordingStream]:
    """A recording stream that writes ``path`` (an .rrd); the file appears, complete, when the block ends.

    The stream writes into a temporary sibling, which is flushed, closed (footer written) and renamed into
    place; on an exception the partial file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    if path.suffix != ".rrd":
        raise InputError("the output must be an .rrd file", path=path, field="-o", hint="name it FILE.rrd")
    if path.exists() and not overwrite:
        raise OutputExistsError("output exists", path=path, hint="choose another -o or pass --overwrite")
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale_siblings(path)
    tmp = temp_sibling(path)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id or path.stem)
    try:
        rec.save(tmp)
        yield rec
        rec.flush()
        rec.disconnect()  # closes the file sink: the footer (chunk manifest) is written now
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(Exception):
            rec.disconnect()
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def entity_part(name: str) -> str:
    """One entity-path component for a free-form name (a traj_id, a set name)."""
    return rr.escape_entity_path_part(str(name))


def time_columns(frames: np.ndarray, timestamps: np.ndarray | None = None) -> list[rr.TimeColumn]:
    cols = [rr.TimeColumn(FRAME_TIMELINE, sequence=np.asarray(frames, dtype=np.int64))]
    if timestamps is not None:
        cols.append(rr.TimeColumn(TIME_TIMELINE, timestamp=np.asarray(timestamps, dtype=np.float64)))
    return cols


def send_scalars(
    rec: rr.RecordingStream,
    entity: str,
    frames: np.ndarray,
    values: np.ndarray,
    timestamps: np.ndarray | None = None,
    *,
    name: str | None = None,
) -> int:
    """One time series in one ``send_columns`` call; NaN values are left out. Returns rows sent."""
    values = np.asarray(values, dtype=np.float64)
    keep = np.isfinite(values)
    if name is not None:
        rec.log(entity, rr.SeriesLines(names=name), static=True)
    if not keep.any():
        return 0
    ts = None if timestamps is None else np.asarray(timestamps)[keep]
    rec.send_columns(
        entity, indexes=time_columns(np.asarray(frames)[keep], ts), columns=rr.Scalars.columns(scalars=values[keep])
    )
    return int(keep.sum())


def send_geo_positions(
    rec: rr.RecordingStream,
    entity: str,
    frames: np.ndarray,
    lat: np.ndarray,
    lon: np.ndarray,
    timestamps: np.ndarray | None = None,
    *,
    colors: np.ndarray | None = None,
    radius_px: float | Sequence[float] = 6.0,
) -> int:
    """The moving robot on the map: per frame with a fix, one GeoPoint per radius in ``radius_px``
    (concentric marks, drawn in order; ``colors`` one per mark, or one per frame for a single mark), in one
    ``send_columns`` call. Returns the frames sent."""
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        return 0
    n = int(ok.sum())
    radii = np.atleast_1d(np.asarray(radius_px, dtype=np.float32))
    marks = len(radii)
    ts = None if timestamps is None else np.asarray(timestamps)[ok]
    if colors is not None and marks == 1 and len(colors) == len(lat):
        rgba = np.asarray(colors)[ok]
    elif colors is not None:
        rgba = np.tile(np.asarray(colors, dtype=np.uint8).reshape(marks, -1), (n, 1))
    else:
        rgba = None
    cols = rr.GeoPoints.columns(
        positions=np.repeat(np.column_stack([lat[ok], lon[ok]]), marks, axis=0),
        radii=np.tile(-np.abs(radii), n),  # negative radius: UI points, not metres
        colors=rgba,
    )
    if marks > 1:
        cols = cols.partition(np.full(n, marks))
    rec.send_columns(entity, indexes=time_columns(np.asarray(frames)[ok], ts), columns=cols)
    return n


def trajectory_slices(traj: np.ndarray) -> list[tuple[int, int]]:
    """``(lo, hi)`` row ranges of the runs of one trajectory id (rows are sorted by trajectory)."""
    traj = np.asarray(traj, dtype=object)
    if len(traj) == 0:
        return []
    bounds = np.flatnonzero(np.r_[True, traj[1:] != traj[:-1], True])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


@dataclass(frozen=True)
class SeriesStyle:
    """How one series looks in a plot: its legend name, colour and line width."""

    name: str
    color: tuple[int, int, int, int]
    width: float = LABEL_WIDTH_PX


def send_series(rec: rr.RecordingStream, entity: str, view: DatasetView, values: np.ndarray, style: SeriesStyle) -> int:
    """One time series in one ``send_columns`` call, with ``style``, broken between trajectories: before the
    first point of every trajectory but the first, an empty row (no scalar) ends the line, so a plot never
    joins two drives. On ``time`` the break lies in the gap between the drives; on ``frame`` it shares the
    next drive's first frame and comes before it. NaN values are left out. Returns the points sent."""
    values = np.asarray(values, dtype=np.float64)
    rec.log(
        entity,
        rr.SeriesLines(names=style.name, colors=[style.color], widths=style.width, aggregation_policy="off"),
        static=True,
    )
    keep = np.flatnonzero(np.isfinite(values))
    if not len(keep):
        return 0
    traj = view["traj_id"][keep]
    starts = np.flatnonzero(traj[1:] != traj[:-1]) + 1
    frames, times = view.rows[keep], np.asarray(view.timestamps, dtype=np.float64)[keep]
    break_times = 0.5 * (times[starts - 1] + times[starts])
    lengths = np.insert(np.ones(len(keep), np.int64), starts, 0)
    cols = rr.Scalars.columns(scalars=values[keep]).partition(lengths)
    rec.send_columns(
        entity,
        indexes=time_columns(np.insert(frames, starts, frames[starts]), np.insert(times, starts, break_times)),
        columns=cols,
    )
    return len(keep)
