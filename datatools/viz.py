"""Rerun recordings of a dataset: camera, labels, rewards, ground truth, GPS map, odometry, collisions.

One ``log_*`` function per stream; each sends its data in bulk with ``send_columns`` (one call per entity,
the images in batches), never one ``rr.log`` per frame. Two timelines: ``frame`` (the global row index,
continuous over trajectories) and ``time`` (the frame timestamp).

Entity layout (``<traj>`` is the trajectory id)::

    camera                          EncodedImage, every N-th step of each trajectory
    labels/<name>                   Scalars: label value per frame (NaN rows left out)
    ground_truth/<column>           Scalars: synthetic-world truth of a concept a label is about
    rewards/<name>                  Scalars: per-step reward
    collision                       Scalars: 1 at a collision step, 0 elsewhere
    velocity/linear|angular         Scalars: commanded velocities
    map/track                       GeoLineStrings (static): the GPS track, runs coloured by a label
    map/true_track                  GeoLineStrings (static): the noise-free track (synthetic worlds)
    map/collisions                  GeoPoints (static): where collisions happened
    map/robot                       GeoPoints per frame: the robot's GPS position
    odometry/<traj>/path            LineStrips3D (static): the odometry track of one trajectory
    odometry/<traj>/robot           Points3D per frame

What the default blueprint shows, and why:

- Every time series has an empty row (no scalar) before each trajectory's first point, where the viewer
  ends the line, so a plot never draws a line across the gap between two drives (rather than one entity
  per trajectory: thousands of entities make the web viewer slow to load). The viewer opens on the
  ``frame`` timeline, paused at the first frame, and each plot's x axis shows a window of a few
  trajectories (:data:`PLOT_WINDOW_TRAJECTORIES`), a fifth of it before the time cursor and the rest
  after; it follows the cursor, and zooming out shows everything.
- One plot per label concept (the name up to the first ``_``, ``-`` or ``.``): its label sets and the
  truth about that concept (camera footprint, under the robot). A source has one colour in every plot
  (:data:`SOURCE_COLORS`: HSV, manual, classifier label; footprint truth; under-robot truth). Each
  plot's y range leaves headroom above the data for its legend, which sits in the top-left corner.
- The GPS map opens framed on the track: its zoom is computed from the data for the panel the layout
  gives it (the viewer's own framing opened far out), and it reads without map tiles. Its title names
  the colouring (:data:`LABEL_RAMP`, blue 0 to yellow 1: both read on an empty dark map and on tiles).
  Collisions are small red dots; the robot is a white disc with a black rim, a colour no track run has.
- The blueprint and selection panels start collapsed and the time panel compact, so the views get the
  window.

Recordings are written to a temporary sibling and renamed into place once complete. :func:`read_recording`
reads one back (entity -> components -> values) for tests and notebooks.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import subprocess
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import rerun as rr
import rerun.blueprint as rrb
from tqdm import tqdm

from datatools.atomic import sweep_stale_siblings, temp_sibling
from datatools.dataset import Dataset
from datatools.errors import DatasetError, InputError, OutputExistsError

APPLICATION_ID = "revind"
FRAME_TIMELINE = "frame"
TIME_TIMELINE = "time"
NAN_RGBA = (150, 150, 150, 255)
COLLISION_RGBA = (230, 40, 40, 255)
ROBOT_RGBA = ((0, 0, 0, 255), (255, 255, 255, 255))
"""The robot on the map: a black rim under a white disc (radii :data:`ROBOT_RADII_PX`)."""
ROBOT_RADII_PX = (9.0, 6.0)
COLLISION_RADIUS_PX = 3.0
TRACK_COLOR_LEVELS = 10
"""A label's [0, 1] range is cut into this many colours; the track is split where the colour changes."""
LABEL_RAMP = ((70, 110, 255), (255, 215, 0))
"""Track colours of label 0 and label 1 (blue, yellow); values between are blended."""
SOURCE_COLORS: dict[str, tuple[int, int, int, int]] = {
    "hsv": (86, 180, 233, 255),
    "manual": (230, 159, 0, 255),
    "classifier": (204, 121, 167, 255),
    "label": (220, 220, 220, 255),
    "footprint": (0, 200, 120, 255),
    "under": (240, 228, 66, 255),
    "truth": (160, 160, 160, 255),
}
"""Colour of each source of a concept plot, the same in every plot: the labeler kinds (``label``: any
other kind), the camera-footprint truth (``fp_<concept>``), the under-robot truth (``under_<concept>``) and
any other truth column of the concept."""
SOURCE_TITLES = {
    "hsv": "HSV label",
    "manual": "manual label",
    "classifier": "classifier label",
    "label": "label",
    "footprint": "footprint truth",
    "under": "under-robot truth",
    "truth": "truth",
}
LABEL_WIDTH_PX = 1.5
TRUTH_WIDTH_PX = 3.0
SERIES_COLORS = (
    (86, 180, 233, 255),
    (230, 159, 0, 255),
    (0, 200, 120, 255),
    (204, 121, 167, 255),
    (240, 228, 66, 255),
    (213, 94, 0, 255),
)
"""Colours of the series of other plots (rewards; collision, velocities), in order."""
PLOT_WINDOW_TRAJECTORIES = 5
"""The time series open on this many median-length trajectories around the time cursor."""
MAP_PANEL_PX = (620, 700)
"""The GPS map's size in a 1920x1080 window with the default layout (width, height), for its zoom."""
MAX_MAP_ZOOM = 19.0
"""The deepest zoom of the map view's default tile provider."""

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


# ------------------------------------------------------------------------------------ recording files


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


def view_recording(
    path: str | Path, *, serve: bool = False, port: int = 9876, web_port: int = 9090, bind: str = "127.0.0.1"
) -> subprocess.Popen:
    """Open a finished recording: a native viewer (``spawn``) or a web viewer + gRPC server (``serve``).

    Runs the ``rerun`` command of the installed SDK as a child process and returns it; with ``serve`` the
    recording is at :func:`web_viewer_url` until the process ends (bound to ``bind``: this machine only by
    default).
    """
    cmd = [sys.executable, "-m", "rerun", str(path)]
    if serve:
        cmd += ["--serve-web", "--bind", bind, "--port", str(port), "--web-viewer-port", str(web_port)]
    # Its own process group: `python -m rerun` runs the viewer binary as a child, and stop_viewer must
    # reach both (terminating only the wrapper leaves the server running).
    return subprocess.Popen(cmd, start_new_session=True)


def stop_viewer(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """Stop a viewer started by :func:`view_recording` and every process it started."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)  # children that outlived the wrapper


def web_viewer_url(
    port: int = 9876, web_port: int = 9090, host: str = "127.0.0.1", *, renderer: str | None = "webgl"
) -> str:
    """The address of a recording served by :func:`view_recording` (``serve=True``).

    ``renderer`` picks the viewer's graphics backend: ``webgl`` (default) runs everywhere, in software
    where there is no GPU; the viewer's own default, WebGPU (``None`` or ``"webgpu"``), can crash on a
    software adapter.
    """
    url = f"http://{host}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{host}%3A{port}%2Fproxy"
    return url if renderer is None else f"{url}&renderer={renderer}"


# ------------------------------------------------------------------------------------------ helpers


_VIRIDIS: np.ndarray | None = None


def _viridis() -> np.ndarray:
    """(256, 3) RGB lookup table of OpenCV's viridis (built once: applyColorMap costs ~ms per call)."""
    global _VIRIDIS
    if _VIRIDIS is None:
        bgr = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), cv2.COLORMAP_VIRIDIS)
        _VIRIDIS = np.ascontiguousarray(bgr.reshape(256, 3)[:, ::-1])
    return _VIRIDIS


def colormap(values: np.ndarray, vmin: float = 0.0, vmax: float = 1.0) -> np.ndarray:
    """RGBA uint8 (N, 4) viridis colours of ``values`` scaled to [vmin, vmax]; NaN is grey."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    span = vmax - vmin if vmax > vmin else 1.0
    scaled = np.clip((np.nan_to_num(values, nan=vmin) - vmin) / span, 0.0, 1.0)
    rgba = np.empty((len(values), 4), np.uint8)
    rgba[:, :3] = _viridis()[np.round(scaled * 255).astype(np.intp)]
    rgba[:, 3] = 255
    rgba[~np.isfinite(values)] = NAN_RGBA
    return rgba


def ramp(values: np.ndarray, low: Sequence[int], high: Sequence[int]) -> np.ndarray:
    """RGBA uint8 (N, 4): ``values`` in [0, 1] blended from colour ``low`` to ``high``; NaN is grey."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    t = np.clip(np.nan_to_num(values, nan=0.0), 0.0, 1.0)[:, None]
    rgba = np.empty((len(values), 4), np.uint8)
    rgba[:, :3] = np.round((1 - t) * np.asarray(low[:3], float) + t * np.asarray(high[:3], float))
    rgba[:, 3] = 255
    rgba[~np.isfinite(values)] = NAN_RGBA
    return rgba


def label_colors(values: np.ndarray) -> np.ndarray:
    """Track colours of label values (:data:`LABEL_RAMP`)."""
    return ramp(values, *LABEL_RAMP)


def fit_map_zoom(lat: np.ndarray, lon: np.ndarray, panel_px: tuple[float, float], margin: float = 0.8) -> float:
    """The web-map zoom level (256-pixel tiles) at which the points fill ``margin`` of a panel of
    ``panel_px`` (width, height) pixels; :data:`MAX_MAP_ZOOM` for a single point or no points."""
    lat = np.asarray(lat, dtype=np.float64)
    lon = np.asarray(lon, dtype=np.float64)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        return MAX_MAP_ZOOM
    x = lon[ok] / 360.0
    y = np.log(np.tan(np.pi / 4 + np.radians(np.clip(lat[ok], -85.0, 85.0)) / 2)) / (2 * np.pi)
    dx, dy = float(np.ptp(x)), float(np.ptp(y))
    fits = [margin * px / (256.0 * d) for px, d in zip(panel_px, (dx, dy), strict=True) if d > 0]
    if not fits:
        return MAX_MAP_ZOOM
    return float(np.clip(np.log2(min(fits)), 1.0, MAX_MAP_ZOOM))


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


def colored_runs(
    lat: np.ndarray, lon: np.ndarray, traj: np.ndarray, values: np.ndarray | None
) -> tuple[list[np.ndarray], np.ndarray]:
    """Split a track into line strings of one colour each: breaks at a new trajectory, a missing fix, or
    where ``values`` (a label in [0, 1]) moves to another of :data:`TRACK_COLOR_LEVELS` colour bins.

    Consecutive runs share their joining point, so the track has no holes. Returns ``(strips, rgba)``.
    """
    n = len(lat)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if values is None:
        level = np.zeros(n, np.int64)
    else:
        v = np.asarray(values, dtype=np.float64)
        level = np.where(np.isfinite(v), np.floor(np.clip(v, 0, 1) * (TRACK_COLOR_LEVELS - 1e-9)), -1).astype(np.int64)
    if n == 0:
        return [], np.zeros((0, 4), np.uint8)
    same_traj = np.r_[False, traj[1:] == traj[:-1]]
    cut = np.r_[True, ~(ok[1:] & ok[:-1] & same_traj[1:] & (level[1:] == level[:-1]))]
    starts = np.flatnonzero(cut)
    ends = np.r_[starts[1:], n]
    # join the next run of the same trajectory so the colours meet without a gap
    joined = np.zeros(len(ends), bool)
    inside = ends < n
    joined[inside] = ok[ends[inside]] & same_traj[ends[inside]]
    stops = ends + joined
    keep = ok[starts] & (stops - starts >= 2)
    strips = [np.column_stack([lat[a:b], lon[a:b]]) for a, b in zip(starts[keep], stops[keep], strict=True)]
    run_levels = level[starts[keep]]
    if values is None:
        return strips, np.tile(np.array([60, 120, 230, 255], np.uint8), (len(strips), 1))
    lv = np.asarray(run_levels, dtype=np.float64)
    return strips, label_colors(np.where(lv < 0, np.nan, (lv + 0.5) / TRACK_COLOR_LEVELS))


# ------------------------------------------------------------------------------ synthetic provenance

SYNTH_MANIFEST = "synth.json"
GROUND_TRUTH_FILE = "ground_truth.parquet"
GROUND_TRUTH_POSE = ("timestamp", "x", "y", "yaw", "lat", "lon")
"""Ground-truth columns that are the true pose, not a per-frame quantity to plot (lat/lon: the true track)."""


@dataclass
class SynthSource:
    """The ``revind synth`` output a dataset was converted from (found through its source files)."""

    root: Path
    manifest: dict[str, Any]

    @property
    def ground_truth(self) -> Path:
        return self.root / GROUND_TRUTH_FILE

    def world_files(self) -> dict[str, Path]:
        """traj_id -> the world.npz its drive was recorded in."""
        out: dict[str, Path] = {}
        for w in self.manifest.get("worlds", []):
            for f in w.get("files", []):
                out[str(f["traj_id"])] = self.root / w["world_file"]
        return out


def find_synth_source(dataset: Dataset) -> SynthSource | None:
    """The synth output folder holding the dataset's source HDF5 files (``OUT/hdf5/*.hdf5`` next to
    ``OUT/synth.json``), or None when the dataset did not come from the synthetic world."""
    import json

    for src in dataset.meta.sources[:1] + dataset.meta.sources[-1:]:
        path = Path(src)
        for folder in (path.parent, path.parent.parent):
            manifest = folder / SYNTH_MANIFEST
            if not manifest.is_file():
                continue
            try:
                data = json.loads(manifest.read_text())
            except (OSError, json.JSONDecodeError):
                continue
            if isinstance(data, dict) and data.get("format") == "revind-synth":
                return SynthSource(folder, data)
    return None


# ------------------------------------------------------------------------------------- the dataset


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


def select_frames(dataset: Dataset, traj: Sequence[str] | None = None) -> DatasetView:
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


def _column_set_values(view: DatasetView, kind: str, name: str, column: str) -> np.ndarray:
    table = view.dataset.read_column_set(kind, name, [column])
    values = table.column(column).to_numpy(zero_copy_only=False).astype(np.float64)
    return values[view.rows]


def log_images(rec: rr.RecordingStream, view: DatasetView, every: int = 1, *, batch: int = 256) -> int:
    """The camera JPEGs as ``EncodedImage`` (passed through, not re-encoded), every ``every``-th step."""
    if every <= 0:
        return 0
    pick = np.flatnonzero(view["step"] % every == 0)
    sent = 0
    bar = tqdm(total=len(pick), desc="images", unit="img", disable=not sys.stderr.isatty(), leave=False)
    for lo in range(0, len(pick), batch):
        idx = pick[lo : lo + batch]
        jpegs = view.dataset.read_images(view.rows[idx])
        rec.send_columns(
            "camera",
            indexes=time_columns(view.rows[idx], view.timestamps[idx]),
            columns=rr.EncodedImage.columns(blob=jpegs, media_type=["image/jpeg"] * len(jpegs)),
        )
        sent += len(idx)
        bar.update(len(idx))
    bar.close()
    return sent


def log_labels(
    rec: rr.RecordingStream,
    view: DatasetView,
    names: Sequence[str],
    styles: dict[str, SeriesStyle] | None = None,
) -> dict[str, np.ndarray]:
    """Each label set as a time series ``labels/<name>``; returns the values (aligned with the view)."""
    out: dict[str, np.ndarray] = {}
    for name in names:
        values = _column_set_values(view, "labels", name, "value")
        style = (styles or {}).get(name) or SeriesStyle(name, SOURCE_COLORS["label"])
        send_series(rec, f"labels/{entity_part(name)}", view, values, style)
        out[name] = values
    return out


def log_rewards(rec: rr.RecordingStream, view: DatasetView, names: Sequence[str]) -> dict[str, np.ndarray]:
    """Each reward set as a time series ``rewards/<name>``, a colour each."""
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(names):
        values = _column_set_values(view, "rewards", name, "reward")
        style = SeriesStyle(f"reward {name}", SERIES_COLORS[i % len(SERIES_COLORS)], 2.0)
        send_series(rec, f"rewards/{entity_part(name)}", view, values, style)
        out[name] = values
    return out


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


def log_ground_truth(
    rec: rr.RecordingStream,
    view: DatasetView,
    truth: dict[str, np.ndarray],
    styles: dict[str, SeriesStyle] | None = None,
) -> list[str]:
    """The ground-truth columns of ``styles`` (default: every column but the pose) as series
    ``ground_truth/<column>``; the true (noise-free) track on the map as ``map/true_track`` when the
    truth has lat/lon. Returns the series logged."""
    if styles is None:
        styles = {c: SeriesStyle(f"truth {c}", SOURCE_COLORS["truth"], TRUTH_WIDTH_PX) for c in truth}
    series = [name for name in truth if name not in GROUND_TRUTH_POSE and name in styles]
    for name in series:
        send_series(rec, f"ground_truth/{entity_part(name)}", view, truth[name], styles[name])
    if "lat" in truth and "lon" in truth:
        strips, _ = colored_runs(truth["lat"], truth["lon"], view["traj_id"], None)
        if strips:
            rec.log(
                "map/true_track",
                rr.GeoLineStrings(lat_lon=strips, colors=[(255, 255, 255, 160)], radii=-1.0),
                static=True,
            )
    return series


MOTION_STYLES = {
    "collision": SeriesStyle("collision", COLLISION_RGBA, 2.0),
    "velocity/linear": SeriesStyle("linear m/s", SERIES_COLORS[0]),
    "velocity/angular": SeriesStyle("angular rad/s", SERIES_COLORS[3]),
}


def log_collisions_and_velocity(rec: rr.RecordingStream, view: DatasetView) -> int:
    """``collision`` (0/1) and the commanded velocities as time series; collision spots
    on the map as small red dots. Returns the number of collision frames."""
    hit = view["collision"].astype(bool)
    send_series(rec, "collision", view, hit.astype(np.float64), MOTION_STYLES["collision"])
    send_series(rec, "velocity/linear", view, view["linear_velocity"], MOTION_STYLES["velocity/linear"])
    send_series(rec, "velocity/angular", view, view["angular_velocity"], MOTION_STYLES["velocity/angular"])
    lat, lon = view["lat"], view["lon"]
    spots = hit & np.isfinite(lat) & np.isfinite(lon)
    if spots.any():
        rec.log(
            "map/collisions",
            rr.GeoPoints(
                lat_lon=np.column_stack([lat[spots], lon[spots]]), radii=-COLLISION_RADIUS_PX, colors=[COLLISION_RGBA]
            ),
            static=True,
        )
    return int(hit.sum())


def log_gps(rec: rr.RecordingStream, view: DatasetView, color_values: np.ndarray | None) -> int:
    """The GPS track (static line strings, coloured by a label) and the robot's position per frame (a white
    disc on a black rim)."""
    lat, lon = view["lat"].astype(np.float64), view["lon"].astype(np.float64)
    strips, rgba = colored_runs(lat, lon, view["traj_id"], color_values)
    if strips:
        rec.log("map/track", rr.GeoLineStrings(lat_lon=strips, colors=rgba, radii=-2.0), static=True)
    return send_geo_positions(
        rec, "map/robot", view.rows, lat, lon, view.timestamps, colors=np.array(ROBOT_RGBA), radius_px=ROBOT_RADII_PX
    )


def log_odometry(rec: rr.RecordingStream, view: DatasetView) -> int:
    """Per trajectory: its odometry path (static) and the robot on it per frame (its own frame each)."""
    traj = view["traj_id"]
    x, y = view["x"].astype(np.float64), view["y"].astype(np.float64)
    hit = view["collision"].astype(bool)
    count = 0
    bounds = np.flatnonzero(np.r_[True, traj[1:] != traj[:-1], True])
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        base = f"odometry/{entity_part(traj[lo])}"
        pts = np.column_stack([x[lo:hi], y[lo:hi], np.zeros(hi - lo)])
        rec.log(f"{base}/path", rr.LineStrips3D([pts], colors=[(60, 120, 230)], radii=0.05), static=True)
        colors = np.where(hit[lo:hi, None], np.array(COLLISION_RGBA[:3]), np.array([240, 200, 40])).astype(np.uint8)
        rec.send_columns(
            f"{base}/robot",
            indexes=time_columns(view.rows[lo:hi], view.timestamps[lo:hi]),
            columns=rr.Points3D.columns(positions=pts, colors=colors, radii=np.full(hi - lo, 0.2, np.float32)),
        )
        count += 1
    return count


def label_concept(name: str) -> str:
    """The concept a label set is about: its name up to the first ``_``, ``-`` or ``.`` (``grass_hsv``,
    ``grass-manual`` and ``grass`` are all ``grass``), so the sets of one concept share a plot."""
    return re.split(r"[_.\-]", name, maxsplit=1)[0] or name


def truth_of_concept(concept: str, truth: Sequence[str]) -> list[str]:
    """Ground-truth columns about a concept: the camera-footprint and under-robot fractions (synth:
    ``fp_grass``, ``under_grass``; ``paved`` is ``fp_pavement``, ``under_pavement``); a column named as the
    concept only where neither exists (the synth's binary ``grass`` is ``fp_grass`` thresholded)."""
    stems = {"paved", "pavement"} if concept in ("paved", "pavement") else {concept}
    fractions = [c for c in truth if any(c in (f"fp_{t}", f"under_{t}") for t in stems)]
    return fractions or [c for c in truth if c in stems]


def truth_source(column: str) -> str:
    """The :data:`SOURCE_COLORS` key of a ground-truth column."""
    if column.startswith("fp_"):
        return "footprint"
    if column.startswith("under_"):
        return "under"
    return "truth"


def label_source(meta: dict[str, Any]) -> str:
    """The :data:`SOURCE_COLORS` key of a label set, from its meta.json (``labeler``)."""
    kind = str(meta.get("labeler", ""))
    return kind if kind in ("hsv", "manual", "classifier") else "label"


def _lighter(color: tuple[int, int, int, int], times: int) -> tuple[int, int, int, int]:
    """The ``times``-th variant of a colour (blended towards white), for a second set of one source."""
    t = min(0.6, 0.3 * times)
    r, g, b = (round(c + (255 - c) * t) for c in color[:3])
    return (r, g, b, color[3])


@dataclass
class ConceptPlot:
    """One plot of the default blueprint: a concept's label sets and its truth columns."""

    concept: str
    labels: list[str] = field(default_factory=list)
    truth: list[str] = field(default_factory=list)

    def entities(self) -> list[str]:
        return [f"labels/{entity_part(n)}" for n in self.labels] + [
            f"ground_truth/{entity_part(c)}" for c in self.truth
        ]

    @property
    def num_series(self) -> int:
        return len(self.labels) + len(self.truth)


def plan_concept_plots(labels: Sequence[str], truth: Sequence[str]) -> list[ConceptPlot]:
    """One :class:`ConceptPlot` per label concept, in the labels' order, with the truth about it."""
    plots: dict[str, ConceptPlot] = {}
    for name in labels:
        concept = label_concept(name)
        plots.setdefault(concept, ConceptPlot(concept, truth=truth_of_concept(concept, truth))).labels.append(name)
    return list(plots.values())


def series_styles(
    plots: Sequence[ConceptPlot], label_sources: dict[str, str]
) -> tuple[dict[str, SeriesStyle], dict[str, SeriesStyle]]:
    """(label styles, truth styles): a colour per source (:data:`SOURCE_COLORS`), lighter for a second set
    of the same source in one plot; legend names say the source."""
    labels: dict[str, SeriesStyle] = {}
    truth: dict[str, SeriesStyle] = {}
    for plot in plots:
        seen: dict[str, int] = {}
        for name in plot.labels:
            source = label_sources.get(name, "label")
            color = _lighter(SOURCE_COLORS[source], seen.get(source, 0))
            seen[source] = seen.get(source, 0) + 1
            labels[name] = SeriesStyle(f"{SOURCE_TITLES[source]} {name}", color, LABEL_WIDTH_PX)
        for column in plot.truth:
            source = truth_source(column)
            truth[column] = SeriesStyle(f"{SOURCE_TITLES[source]} {column}", SOURCE_COLORS[source], TRUTH_WIDTH_PX)
    return labels, truth


def headroom_range(lo: float, hi: float, legend_entries: int) -> tuple[float, float]:
    """A y range that shows ``[lo, hi]`` in its lower part and leaves the top for a legend of
    ``legend_entries`` rows (each about a tenth of a plot's height)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        lo, hi = 0.0, 1.0
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    legend = min(0.6, 0.04 + 0.1 * legend_entries)
    bottom = lo - 0.05 * span
    return bottom, bottom + 1.1 * span / (1.0 - legend)


@dataclass
class DatasetLayout:
    """What :func:`dataset_blueprint` lays out: the concept plots, the other plots' series and ranges, the
    time window and the map framing."""

    plots: list[ConceptPlot]
    rewards: list[str]
    reward_range: tuple[float, float] = (-1.0, 0.0)
    motion_range: tuple[float, float] = (-1.0, 1.0)
    window_frames: int = 300
    map_zoom: float | None = None
    color_by: str | None = None


def plot_window_frames(traj: np.ndarray) -> int:
    """The x span of the plots: :data:`PLOT_WINDOW_TRAJECTORIES` median trajectories, at most everything."""
    lengths = [hi - lo for lo, hi in trajectory_slices(traj)]
    if not lengths:
        return 1
    return int(min(sum(lengths), max(10, PLOT_WINDOW_TRAJECTORIES * float(np.median(lengths)))))


def _finite_range(*arrays: np.ndarray, default: tuple[float, float]) -> tuple[float, float]:
    parts = [np.asarray(a, dtype=np.float64) for a in arrays]
    values = np.concatenate([a[np.isfinite(a)] for a in parts]) if parts else np.zeros(0)
    return (float(values.min()), float(values.max())) if len(values) else default


def _time_series_view(name: str, contents: list[str], y: tuple[float, float], window: int) -> rrb.TimeSeriesView:
    window = max(window, 5)
    return rrb.TimeSeriesView(
        origin="/",
        contents=contents,
        name=name,
        axis_y=rrb.ScalarAxis(range=y),
        axis_x=rrb.TimeAxis(
            view_range=rrb.TimeRange(
                start=rrb.TimeRangeBoundary.cursor_relative(seq=-(window // 5)),
                end=rrb.TimeRangeBoundary.cursor_relative(seq=window - window // 5),
            )
        ),
        plot_legend=rrb.PlotLegend(corner="LeftTop", visible=True),
    )


def dataset_blueprint(layout: DatasetLayout) -> rrb.Blueprint:
    """Camera and odometry on the left, the GPS map in the middle, the time series on the right: one plot
    per label concept (its label sets and its truth), rewards, collisions and velocities. The rules are
    in the module docstring."""
    series: list[Any] = [
        _time_series_view(
            f"labels: {plot.concept}",
            plot.entities(),
            headroom_range(0.0, 1.0, plot.num_series),
            layout.window_frames,
        )
        for plot in layout.plots
    ]
    if len(series) > 3:
        series = [rrb.Tabs(*series)]
    if layout.rewards:
        lo, hi = layout.reward_range
        series.append(
            _time_series_view(
                "rewards",
                [f"rewards/{entity_part(r)}" for r in layout.rewards],
                headroom_range(min(lo, -1.0), max(hi, 0.0), len(layout.rewards)),
                layout.window_frames,
            )
        )
    lo, hi = layout.motion_range
    series.append(
        _time_series_view(
            "collisions, velocity",
            ["collision", "velocity/**"],
            headroom_range(min(lo, 0.0), max(hi, 1.0), 3),
            layout.window_frames,
        )
    )
    map_name = "GPS"
    if layout.color_by:
        map_name = f"GPS: track by {layout.color_by} (blue 0, yellow 1), red: collision, white: robot"
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera", name="camera"), rrb.Spatial3DView(origin="odometry", name="odometry")
            ),
            rrb.MapView(origin="map", name=map_name, zoom=layout.map_zoom),
            rrb.Vertical(*series),
            column_shares=[1, 1.2, 1.2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=FRAME_TIMELINE, play_state="paused"),
    )


@dataclass
class DatasetRecordingSummary:
    """What :func:`log_dataset` wrote."""

    path: Path
    frames: int
    images: int
    trajectories: int
    labels: list[str]
    rewards: list[str]
    ground_truth: list[str]
    ground_truth_path: Path | None
    collisions: int
    color_by: str | None


def _pick_sets(available: list[str], wanted: Sequence[str] | None) -> list[str]:
    return list(available) if wanted is None else [w for w in wanted if w]


def log_dataset(
    dataset: Dataset | str | Path,
    path_rrd: str | Path,
    *,
    labels: Sequence[str] | None = None,
    rewards: Sequence[str] | None = None,
    traj: Sequence[str] | None = None,
    every: int = 1,
    ground_truth: str | Path | None = "auto",
    color_by: str | None = None,
    overwrite: bool = False,
) -> DatasetRecordingSummary:
    """Write a recording of ``dataset`` to ``path_rrd`` (see the module docstring for what is in it).

    ``labels``/``rewards``: the sets to show (None: all of them; unknown or stale names raise
    DatasetError). ``traj``: only these trajectories. ``every``: one camera image per ``every`` steps (0: no
    images). ``ground_truth``: a synthetic world's ground_truth.parquet; ``"auto"`` (default) finds it when
    the dataset was converted from a ``revind synth`` output; None: none. ``color_by``: the label that
    colours the GPS track (default: the first label shown).
    """
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    if every < 0:
        raise InputError(f"--every must be >= 0, got {every}", field="--every")
    label_names = _pick_sets(ds.labels(), labels)
    reward_names = _pick_sets(ds.rewards(), rewards)
    for kind, names in (("labels", label_names), ("rewards", reward_names)):
        for name in names:
            ds.column_set(kind, name)  # fail before anything is written
    if color_by is not None and color_by not in label_names:
        raise DatasetError(
            f"--color-by {color_by!r} is not one of the labels shown ({', '.join(label_names) or 'none'})",
            path=ds.path,
            field="--color-by",
        )
    view = select_frames(ds, traj)
    truth_path = _ground_truth_path(ds, ground_truth)
    truth = read_ground_truth(truth_path, view, keep_pose=True) if truth_path is not None else {}
    plots = plan_concept_plots(label_names, [c for c in truth if c not in GROUND_TRUTH_POSE])
    label_styles, truth_styles = series_styles(
        plots, {n: label_source(ds.column_set("labels", n).meta) for n in label_names}
    )
    color_by = color_by or (label_names[0] if label_names else None)
    layout = DatasetLayout(
        plots=plots,
        rewards=reward_names,
        reward_range=_finite_range(
            *(_column_set_values(view, "rewards", r, "reward") for r in reward_names), default=(-1.0, 0.0)
        ),
        motion_range=_finite_range(view["linear_velocity"], view["angular_velocity"], default=(-1.0, 1.0)),
        window_frames=plot_window_frames(view["traj_id"]),
        map_zoom=fit_map_zoom(view["lat"], view["lon"], MAP_PANEL_PX),
        color_by=color_by,
    )
    with recording_file(path_rrd, overwrite=overwrite) as rec:
        rec.send_blueprint(dataset_blueprint(layout))
        label_values = log_labels(rec, view, label_names, label_styles)
        log_rewards(rec, view, reward_names)
        truth_series = log_ground_truth(rec, view, truth, truth_styles)
        log_gps(rec, view, label_values.get(color_by) if color_by else None)
        trajectories = log_odometry(rec, view)
        collisions = log_collisions_and_velocity(rec, view)
        images = log_images(rec, view, every)
    return DatasetRecordingSummary(
        path=Path(path_rrd),
        frames=view.num_frames,
        images=images,
        trajectories=trajectories,
        labels=label_names,
        rewards=reward_names,
        ground_truth=truth_series,
        ground_truth_path=truth_path,
        collisions=collisions,
        color_by=color_by,
    )


def _ground_truth_path(dataset: Dataset, ground_truth: str | Path | None) -> Path | None:
    if ground_truth is None:
        return None
    if isinstance(ground_truth, str) and ground_truth == "auto":
        synth = find_synth_source(dataset)
        return synth.ground_truth if synth is not None and synth.ground_truth.is_file() else None
    return Path(ground_truth)


# ------------------------------------------------------------------------------------- reading back


@dataclass
class EntityData:
    """One entity of a recording read back: its temporal rows (per-timeline indices, per-component values)
    and its static components."""

    path: str
    rows: int = 0
    timelines: dict[str, list[Any]] = field(default_factory=dict)
    components: dict[str, list[Any]] = field(default_factory=dict)
    static: dict[str, list[Any]] = field(default_factory=dict)
    """Static component -> its rows (the viewer shows the last)."""

    def values(self, component: str) -> list[Any]:
        """Row values of a temporal ``component`` (e.g. ``"Scalars:scalars"``), each row's batch as a list."""
        return self.components[component]

    def flat(self, component: str) -> list[Any]:
        """All instances of a temporal ``component`` over all rows, in row order."""
        return [v for row in self.components[component] if row is not None for v in row]

    def static_value(self, component: str) -> list[Any]:
        """The instances of a static ``component`` (its last row)."""
        return self.static[component][-1]


def read_recording(path: str | Path) -> dict[str, EntityData]:
    """Entity path -> :class:`EntityData` of the first recording in an .rrd; temporal rows are sorted by the
    ``frame`` timeline where an entity has it."""
    from rerun.chunk import RrdReader

    out: dict[str, EntityData] = {}
    for chunk in RrdReader(str(path)).store().stream():
        batch = chunk.to_record_batch()
        ent = out.setdefault(chunk.entity_path, EntityData(chunk.entity_path))
        if not chunk.is_static:
            ent.rows += batch.num_rows
        for f, col in zip(batch.schema, batch.columns, strict=True):
            md = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
            kind = md.get("rerun:kind")
            if kind == "index":
                if pa.types.is_timestamp(f.type) or pa.types.is_duration(f.type):
                    col = pa.array(col.cast(pa.int64()).to_numpy(zero_copy_only=False) / 1e9)  # seconds
                ent.timelines.setdefault(f.name, []).extend(col.to_pylist())
            elif kind == "data":
                target = ent.static if chunk.is_static else ent.components
                target.setdefault(md.get("rerun:component", f.name), []).extend(col.to_pylist())
    for ent in out.values():
        frames = ent.timelines.get(FRAME_TIMELINE)
        if frames and len(frames) == ent.rows and frames != sorted(frames):
            order = np.argsort(frames, kind="stable")
            ent.timelines = {k: [v[i] for i in order] for k, v in ent.timelines.items()}
            ent.components = {k: [v[i] for i in order] for k, v in ent.components.items()}
    return out


@dataclass
class BlueprintView:
    kind: str
    """The view class: ``"Map"``, ``"2D"``, ``"3D"``, ``"TimeSeries"``, ``"Graph"``, ``"TextDocument"``."""
    name: str
    origin: str
    properties: dict[str, Any] = field(default_factory=dict)
    """View properties by ``"<Archetype>:<component>"`` (e.g. ``"MapZoom:zoom"``, ``"ScalarAxis:range"``,
    ``"ViewContents:query"``): the instances of its last row."""


def read_blueprint_views(path: str | Path) -> list[BlueprintView]:
    """The views of the default blueprint stored in an .rrd (sorted by name), with their properties."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    views: dict[str, BlueprintView] = {}
    properties: dict[str, dict[str, Any]] = {}
    for store in reader.blueprints():
        for chunk in reader.store(store=store).stream():
            parts = chunk.entity_path.strip("/").split("/")
            if len(parts) < 2 or parts[0] != "view":
                continue
            batch = chunk.to_record_batch()
            row: dict[str, Any] = {}
            for name in batch.schema.names:
                if ":" not in name:
                    continue
                values = [v for v in batch.column(name).to_pylist() if v is not None]
                if values:
                    row[name] = values[-1] if isinstance(values[-1], list) else [values[-1]]
            if len(parts) == 2:
                views[parts[1]] = BlueprintView(
                    *(
                        str((row.get(f"ViewBlueprint:{k}") or [""])[0])
                        for k in ("class_identifier", "display_name", "space_origin")
                    )
                )
            else:
                properties.setdefault(parts[1], {}).update(row)
    for view_id, view in views.items():
        view.properties = properties.get(view_id, {})
    return sorted(views.values(), key=lambda v: v.name)
