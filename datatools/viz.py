"""Rerun recordings of a dataset: camera, labels, rewards, ground truth, GPS map, odometry, collisions.

One ``log_*`` function per stream; each sends its data in bulk with ``send_columns`` (one call per entity,
the images in batches), never one ``rr.log`` per frame. Two timelines: ``frame`` (the global row index,
continuous over trajectories) and ``time`` (the frame timestamp).

Entity layout (what the default blueprint shows)::

    camera                       EncodedImage, every N-th step of each trajectory
    labels/<name>                Scalars: label value per frame (NaN rows left out)
    ground_truth/<column>        Scalars: synthetic-world truth (e.g. under-robot grass fraction)
    rewards/<name>               Scalars: per-step reward
    collision                    Scalars: 1 at a collision step, 0 elsewhere
    velocity/linear|angular      Scalars: commanded velocities
    map/track                    GeoLineStrings (static): the GPS track, runs coloured by a label
    map/true_track               GeoLineStrings (static): the noise-free track (synthetic worlds)
    map/collisions               GeoPoints (static): where collisions happened
    map/robot                    GeoPoints per frame: the robot's GPS position
    odometry/<traj_id>/path      LineStrips3D (static): the odometry track of one trajectory
    odometry/<traj_id>/robot     Points3D per frame

Recordings are written to a temporary sibling and renamed into place once complete. :func:`read_recording`
reads one back (entity -> components -> values) for tests and notebooks.
"""

from __future__ import annotations

import contextlib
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
TRACK_COLOR_LEVELS = 10
"""A label's [0, 1] range is cut into this many colours; the track is split where the colour changes."""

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


def web_viewer_url(port: int = 9876, web_port: int = 9090, host: str = "127.0.0.1") -> str:
    """The address of a recording served by :func:`view_recording` (``serve=True``)."""
    return f"http://{host}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{host}%3A{port}%2Fproxy"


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
    radius_px: float = 6.0,
) -> int:
    """The moving robot on the map: one GeoPoint per frame with a fix, in one ``send_columns`` call."""
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        return 0
    n = int(ok.sum())
    ts = None if timestamps is None else np.asarray(timestamps)[ok]
    cols = rr.GeoPoints.columns(
        positions=np.column_stack([lat[ok], lon[ok]]),
        radii=np.full(n, -radius_px, np.float32),  # negative radius: UI points, not metres
        colors=None if colors is None else np.asarray(colors)[ok],
    )
    rec.send_columns(entity, indexes=time_columns(np.asarray(frames)[ok], ts), columns=cols)
    return n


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
    return strips, colormap(np.where(lv < 0, np.nan, (lv + 0.5) / TRACK_COLOR_LEVELS))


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


def log_labels(rec: rr.RecordingStream, view: DatasetView, names: Sequence[str]) -> dict[str, np.ndarray]:
    """Each label set as a time series ``labels/<name>``; returns the values (aligned with the view)."""
    out: dict[str, np.ndarray] = {}
    for name in names:
        values = _column_set_values(view, "labels", name, "value")
        send_scalars(rec, f"labels/{entity_part(name)}", view.rows, values, view.timestamps, name=name)
        out[name] = values
    return out


def log_rewards(rec: rr.RecordingStream, view: DatasetView, names: Sequence[str]) -> dict[str, np.ndarray]:
    """Each reward set as a time series ``rewards/<name>``."""
    out: dict[str, np.ndarray] = {}
    for name in names:
        values = _column_set_values(view, "rewards", name, "reward")
        send_scalars(rec, f"rewards/{entity_part(name)}", view.rows, values, view.timestamps, name=name)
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


def log_ground_truth(rec: rr.RecordingStream, view: DatasetView, truth: dict[str, np.ndarray]) -> list[str]:
    """Each ground-truth column as a series ``ground_truth/<column>``; the true (noise-free) track on the
    map as ``map/true_track`` when the truth has lat/lon. Returns the series logged."""
    series = [name for name in truth if name not in GROUND_TRUTH_POSE]
    for name in series:
        send_scalars(
            rec, f"ground_truth/{entity_part(name)}", view.rows, truth[name], view.timestamps, name=f"true {name}"
        )
    if "lat" in truth and "lon" in truth:
        strips, _ = colored_runs(truth["lat"], truth["lon"], view["traj_id"], None)
        if strips:
            rec.log(
                "map/true_track",
                rr.GeoLineStrings(lat_lon=strips, colors=[(255, 255, 255, 160)], radii=-1.0),
                static=True,
            )
    return series


def log_collisions_and_velocity(rec: rr.RecordingStream, view: DatasetView) -> int:
    """``collision`` (0/1) and the commanded velocities as time series; collision spots on the map."""
    hit = view["collision"].astype(bool)
    send_scalars(rec, "collision", view.rows, hit.astype(np.float64), view.timestamps, name="collision")
    send_scalars(rec, "velocity/linear", view.rows, view["linear_velocity"], view.timestamps, name="linear m/s")
    send_scalars(rec, "velocity/angular", view.rows, view["angular_velocity"], view.timestamps, name="angular rad/s")
    lat, lon = view["lat"], view["lon"]
    spots = hit & np.isfinite(lat) & np.isfinite(lon)
    if spots.any():
        rec.log(
            "map/collisions",
            rr.GeoPoints(lat_lon=np.column_stack([lat[spots], lon[spots]]), radii=-8.0, colors=[COLLISION_RGBA]),
            static=True,
        )
    return int(hit.sum())


def log_gps(rec: rr.RecordingStream, view: DatasetView, color_values: np.ndarray | None) -> int:
    """The GPS track (static line strings, coloured by a label) and the robot's position per frame."""
    lat, lon = view["lat"].astype(np.float64), view["lon"].astype(np.float64)
    strips, rgba = colored_runs(lat, lon, view["traj_id"], color_values)
    if strips:
        rec.log("map/track", rr.GeoLineStrings(lat_lon=strips, colors=rgba, radii=-3.0), static=True)
    colors = colormap(color_values) if color_values is not None else None
    return send_geo_positions(rec, "map/robot", view.rows, lat, lon, view.timestamps, colors=colors)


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
    """Ground-truth columns of a concept (synth: ``grass``, ``fp_grass``, ``under_grass``; ``paved``)."""
    names = {concept, f"fp_{concept}", f"under_{concept}"}
    if concept in ("paved", "pavement"):
        names |= {"paved", "fp_pavement", "under_pavement"}
    return [c for c in truth if c in names]


def dataset_blueprint(labels: Sequence[str], rewards: Sequence[str], truth: Sequence[str]) -> rrb.Blueprint:
    """Camera and odometry on the left, the GPS map in the middle, the time series on the right: one plot
    per label concept (its label sets and their ground truth, frame by frame), rewards, collisions."""
    concepts: dict[str, list[str]] = {}
    for name in labels:
        concepts.setdefault(label_concept(name), []).append(name)
    label_views = [
        rrb.TimeSeriesView(
            origin="/",
            contents=[f"labels/{entity_part(n)}" for n in names]
            + [f"ground_truth/{entity_part(c)}" for c in truth_of_concept(concept, truth)],
            name=f"labels: {concept}",
        )
        for concept, names in concepts.items()
    ]
    series: list[Any] = []
    if label_views:
        series.append(label_views[0] if len(label_views) == 1 else rrb.Tabs(*label_views))
    if truth:
        series.append(rrb.TimeSeriesView(origin="ground_truth", name="ground truth"))
    if rewards:
        series.append(rrb.TimeSeriesView(origin="rewards", name="rewards"))
    series.append(rrb.TimeSeriesView(origin="/", contents=["collision", "velocity/**"], name="collisions, velocity"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera", name="camera"), rrb.Spatial3DView(origin="odometry", name="odometry")
            ),
            rrb.MapView(origin="map", name="GPS"),
            rrb.Vertical(*series),
            column_shares=[1, 1.2, 1.2],
        ),
        collapse_panels=False,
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
            ds.column_set_meta(kind, name)  # fail before anything is written
    if color_by is not None and color_by not in label_names:
        raise DatasetError(
            f"--color-by {color_by!r} is not one of the labels shown ({', '.join(label_names) or 'none'})",
            path=ds.path,
            field="--color-by",
        )
    view = select_frames(ds, traj)
    truth_path = _ground_truth_path(ds, ground_truth)
    truth = read_ground_truth(truth_path, view, keep_pose=True) if truth_path is not None else {}
    truth_series = [c for c in truth if c not in GROUND_TRUTH_POSE]
    with recording_file(path_rrd, overwrite=overwrite) as rec:
        rec.send_blueprint(dataset_blueprint(label_names, reward_names, truth_series))
        label_values = log_labels(rec, view, label_names)
        log_rewards(rec, view, reward_names)
        log_ground_truth(rec, view, truth)
        color_by = color_by or (label_names[0] if label_names else None)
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


def read_blueprint_views(path: str | Path) -> list[BlueprintView]:
    """The views of the default blueprint stored in an .rrd (sorted by name)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    views: list[BlueprintView] = []
    for store in reader.blueprints():
        for chunk in reader.store(store=store).stream():
            path_parts = chunk.entity_path.strip("/").split("/")
            if len(path_parts) != 2 or path_parts[0] != "view":
                continue
            batch = chunk.to_record_batch()
            row = {n: batch.column(n).to_pylist()[0] for n in batch.schema.names if n.startswith("ViewBlueprint:")}

            def first(key: str, row: dict[str, Any] = row) -> str:
                value = row.get(f"ViewBlueprint:{key}")
                return str(value[0]) if value else ""

            views.append(BlueprintView(first("class_identifier"), first("display_name"), first("space_origin")))
    return sorted(views, key=lambda v: v.name)
