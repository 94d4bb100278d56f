"""``revind export gnm``: a dataset as GNM/ViNT/NoMaD (``visualnav-transformer``) training data.

Output (written into a temporary sibling and renamed into place, so a killed run leaves the old state)::

    DIR/
      <name>/<traj>/0.jpg ... <T-1>.jpg      the data folder: images at --image-size (or the source's)
      <name>/<traj>/traj_data.pkl            {"position": float64 [T, 2], "yaw": float64 [T]}
      <name>/<traj>/revind_frames.parquet    our extras: per-frame source step, timestamp, lat/lon, heading,
                                             collision, velocities, the fused world position and heading
                                             source where the source has them, label.<set>, reward.<set>
      <name>/<traj>/revind.json              source dataset name and fingerprint, source trajectory and step
      data_splits/<name>/{train,test}/traj_names.txt
      data_config.yaml                       {<name>: {metric_waypoint_spacing: mean metres per frame}}
      revind_export.json                     what was exported, from what, and what was dropped and why

The loader reads only ``traj_data.pkl``'s two keys and the ``<i>.jpg`` files; our extras sit beside them.

Rules:

- ``position`` is the odometry ``(x, y)`` and ``yaw`` the odometry yaw, exactly as stored: for RECON that
  is ``jackal/position[:, :2]`` and ``jackal/yaw``, the rule of ``visualnav-transformer``'s
  ``process_recon.py``.
- Frames without an odometry pose (NaN ``x``, ``y`` or ``yaw``) are never exported: the loader would train
  on NaN waypoints. They cut a trajectory into stretches like ``--where`` does.
- ``--where`` keeps the frames where the condition holds (:mod:`datatools.gnm.where`); each maximal run
  of kept frames of one trajectory becomes its own trajectory ``<traj>_<first step>-<stop step>``. Runs
  shorter than ``min_length`` frames are dropped: the loader samples a frame only with ``context_size``
  frames before it and ``len_traj_pred + end_slack`` after it (5 + 1 + 5 + 3 = 14 by default, RECON's
  ``end_slack`` being 3). Without ``--where`` whole trajectories are exported under their own names.
- Splits are by source trajectory (every stretch of one drive lands on the same side), a permutation of
  the sorted source trajectory ids drawn with ``--seed``; ``round(split * n)`` of them train, with at
  least one on each side when there are two or more.
- ``metric_waypoint_spacing`` is the mean distance between consecutive exported frames, from odometry.
- Images: with the source's size (``--image-size native`` or the same WxH) the JPEG bytes are copied
  unchanged; otherwise each is decoded (libjpeg's reduced decoding where it covers the target), centre
  cropped to the target's aspect ratio, resized with area interpolation and encoded at ``jpeg_quality``.
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from numpy.typing import NDArray
from tqdm import tqdm

from datatools import images
from datatools.atomic import atomic_dir, atomic_write_json, sweep_stale_siblings
from datatools.dataset import ROW_GROUP_ROWS, Dataset
from datatools.engines import report_progress, run_calls
from datatools.errors import DatasetError, OutputExistsError
from datatools.gnm.errors import WhereError
from datatools.gnm.safe_pickle import dumps_portable
from datatools.gnm.where import Ref, Where, parse_where

CONTEXT_SIZE = 5
LEN_TRAJ_PRED = 5
END_SLACK = 3
DEFAULT_MIN_LENGTH = CONTEXT_SIZE + 1 + LEN_TRAJ_PRED + END_SLACK
DEFAULT_IMAGE_SIZE = (160, 120)
SPLITS_DIR = "data_splits"
DATA_CONFIG = "data_config.yaml"
MANIFEST = "revind_export.json"
TRAJ_DATA = "traj_data.pkl"
EXTRAS_FRAMES = "revind_frames.parquet"
EXTRAS_META = "revind.json"
EXPORT_FORMAT = "revind-gnm-export"
FRAME_COLUMNS = (
    "step",
    "timestamp",
    "image",
    "x",
    "y",
    "yaw",
    "lat",
    "lon",
    "heading",
    "collision",
    "linear_velocity",
    "angular_velocity",
)
OPTIONAL_COLUMNS = ("heading_source", "fused_lat", "fused_lon")
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class ExportConfig:
    """Options of ``revind export gnm`` (see the module docstring for the rules)."""

    name: str | None = None
    """Dataset name: the data folder, the splits folder and the ``data_config.yaml`` key (default: the dataset's)."""
    where: str | None = None
    """Keep only the frames where this condition over labels and rewards holds."""
    image_size: tuple[int, int] | None = DEFAULT_IMAGE_SIZE
    """Output (width, height); None keeps the source size and bytes."""
    split: float = 0.8
    """Fraction of source trajectories in ``train``."""
    seed: int = 0
    """Seed of the train/test split."""
    min_length: int = DEFAULT_MIN_LENGTH
    """Drop stretches shorter than this (context 5 + 1 + prediction 5 + end_slack 3)."""
    jpeg_quality: int = 95
    """JPEG quality of resized images."""
    workers: int | None = None
    """Processes writing trajectories (default: all cores)."""
    overwrite: bool = False
    """Replace an existing output folder."""


@dataclass(frozen=True)
class Stretch:
    """One exported trajectory: ``length`` frames of ``source_traj`` from global row ``row`` (its step ``step``)."""

    name: str
    source_traj: str
    row: int
    step: int
    length: int


@dataclass
class ExportReport:
    output: Path
    name: str
    trajectories: int
    frames: int
    source_frames: int
    dropped: dict[str, int]
    """Frames left out, by reason (reasons that dropped nothing are left out)."""
    train: int
    test: int
    metric_waypoint_spacing: float
    image_size: tuple[int, int]
    notes: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    """Wall time of the phases: ``plan`` (reading columns, --where), ``write`` (the workers), ``commit``
    (splits, manifest, the filesystem sync and the rename)."""

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["output"] = str(self.output)
        out["image_size"] = list(self.image_size)
        return out


# ------------------------------------------------------------------------------------ pure planning


def column_numpy(table: pa.Table, name: str) -> NDArray:
    """A column as a numpy array, through ``combine_chunks``: ``ChunkedArray.to_numpy`` has a large fixed cost
    per call even for one chunk, and the export converts every column of every trajectory."""
    return table.column(name).combine_chunks().to_numpy(zero_copy_only=False)


def parse_image_size(text: str) -> tuple[int, int] | None:
    """``"160x120"`` -> (160, 120); ``"native"`` -> None (keep the source's size and bytes)."""
    if text.strip().lower() in ("native", "source", "keep"):
        return None
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) < 8 or int(m.group(2)) < 8:
        raise DatasetError(f"{text!r} is not WIDTHxHEIGHT", field="--image-size", hint="e.g. 160x120, or native")
    return int(m.group(1)), int(m.group(2))


def safe_name(text: str) -> str:
    """A folder name their loader and a YAML key take as is: letters, digits, ``_ . -``."""
    out = re.sub(r"[^A-Za-z0-9_.-]", "_", text).lstrip(".")
    return out or "_"


def trajectory_bounds(traj_ids: pa.ChunkedArray | pa.Array) -> list[tuple[str, int, int]]:
    """``(traj_id, start row, stop row)`` of each trajectory of frames sorted by traj_id."""
    encoded = pc.dictionary_encode(traj_ids).combine_chunks() if isinstance(traj_ids, pa.ChunkedArray) else None
    if encoded is None:
        encoded = pc.dictionary_encode(traj_ids)
    codes = encoded.indices.to_numpy(zero_copy_only=False)
    names = encoded.dictionary.to_pylist()
    if len(codes) == 0:
        return []
    starts = np.concatenate([[0], np.flatnonzero(np.diff(codes)) + 1])
    stops = np.concatenate([starts[1:], [len(codes)]])
    return [(names[codes[a]], int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


def runs_of(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Half-open ``(start, stop)`` of each maximal run of True in ``mask``."""
    padded = np.concatenate([[False], mask.astype(bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def plan_stretches(
    bounds: Sequence[tuple[str, int, int]], keep: NDArray[np.bool_] | None, min_length: int
) -> tuple[list[Stretch], int]:
    """The exported stretches, and how many kept frames were dropped because their run was too short."""
    stretches: list[Stretch] = []
    too_short = 0
    names: set[str] = set()
    for traj, start, stop in bounds:
        runs = [(0, stop - start)] if keep is None else runs_of(keep[start:stop])
        whole = runs == [(0, stop - start)]
        for a, b in runs:
            if b - a < min_length:
                too_short += b - a
                continue
            name = safe_name(traj) if whole else f"{safe_name(traj)}_{a}-{b}"
            if name in names:
                raise DatasetError(
                    f"two trajectories map to the folder name {name!r}",
                    field="traj_id",
                    hint="trajectory ids that differ only in characters outside [A-Za-z0-9_.-] cannot be exported",
                )
            names.add(name)
            stretches.append(Stretch(name, traj, start + a, a, b - a))
    return stretches, too_short


def assign_splits(stretches: Sequence[Stretch], split: float, seed: int) -> tuple[list[str], list[str]]:
    """(train names, test names): by source trajectory, deterministic for ``seed`` (module docstring)."""
    if not 0.0 <= split <= 1.0:
        raise DatasetError(f"{split} is not in [0, 1]", field="--split", hint="e.g. 0.8")
    sources = sorted({s.source_traj for s in stretches})
    order = [sources[i] for i in np.random.default_rng(seed).permutation(len(sources))]
    n = len(order)
    n_train = round(split * n)
    if n >= 2:
        n_train = min(max(n_train, 1 if split > 0 else 0), n - 1 if split < 1 else n)
    train_sources = set(order[:n_train])
    train = sorted(s.name for s in stretches if s.source_traj in train_sources)
    test = sorted(s.name for s in stretches if s.source_traj not in train_sources)
    return train, test


def waypoint_spacing(x: NDArray[np.floating], y: NDArray[np.floating], stretches: Sequence[Stretch]) -> float:
    """Mean metres between consecutive frames of the stretches (odometry)."""
    total, count = 0.0, 0
    for s in stretches:
        sl = slice(s.row, s.row + s.length)
        d = np.hypot(np.diff(x[sl]), np.diff(y[sl]))
        total += float(np.nansum(d))
        count += int(np.isfinite(d).sum())
    return total / count if count else 0.0


def data_config_text(name: str, spacing: float) -> str:
    """``data_config.yaml``: the entry ``visualnav-transformer``'s loader looks up by dataset name."""
    return (
        "# Add this entry to visualnav-transformer's train/vint_train/data/data_config.yaml.\n"
        f"{name}:\n"
        f"  metric_waypoint_spacing: {spacing:.4f} # mean metres between consecutive frames (odometry)\n"
    )


# ------------------------------------------------------------------------------------------- images


def export_image(jpeg: bytes, size: tuple[int, int] | None, quality: int) -> bytes:
    """The image as written: the same bytes at the source size, else centre-cropped, resized, re-encoded."""
    if size is None:
        return jpeg
    src = images.jpeg_size(jpeg)
    if src == tuple(size):
        return jpeg
    factor = images.best_reduction(src, size) if src else 1
    img = images.decode_reduced(jpeg, factor)
    h, w = img.shape[:2]
    tw, th = size
    if w * th > h * tw:  # wider than the target: crop the sides
        cw = round(h * tw / th)
        x0 = (w - cw) // 2
        img = img[:, x0 : x0 + cw]
    elif w * th < h * tw:
        ch = round(w * th / tw)
        y0 = (h - ch) // 2
        img = img[y0 : y0 + ch]
    if (img.shape[1], img.shape[0]) != (tw, th):
        img = images.as_bgr8(cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA))
    return images.encode_jpeg(img, quality)


# ------------------------------------------------------------------------------------------ workers


@dataclass(frozen=True)
class _Job:
    dataset: str
    data_dir: str
    image_size: tuple[int, int] | None
    quality: int
    source_name: str
    fingerprint: str
    where: str | None
    optional: tuple[str, ...] = ()
    """World-frame columns of the source that go into the extras as they are (when it has them)."""


_job: _Job | None = None
_sets: dict[str, NDArray[np.float32]] = {}


def _init_worker(job: _Job | None, sets: dict[str, NDArray[np.float32]]) -> None:
    global _job, _sets
    _job, _sets = job, sets


class RowReader:
    """Frames at global row ranges, read one row group at a time and keeping the last one read, so that
    stretches visited in row order read every row group once (several stretches share a row group)."""

    def __init__(self, ds: Dataset, columns: Sequence[str]) -> None:
        self.ds = ds
        self.columns = list(columns)
        self.offsets = ds.shard_offsets()
        self._key: tuple[int, int] | None = None
        self._group: pa.Table | None = None

    def _row_group(self, shard: int, group: int) -> pa.Table:
        if self._key != (shard, group):
            rows = self.ds.meta.shard_rows[shard]
            span = (group * ROW_GROUP_ROWS, min((group + 1) * ROW_GROUP_ROWS, rows))
            self._group = self.ds.read_shard(shard, self.columns, rows=span)
            self._key = (shard, group)
        assert self._group is not None
        return self._group

    def read(self, start: int, stop: int) -> pa.Table:
        """Rows ``[start, stop)`` of the whole dataset (they may span row groups and shards)."""
        pieces = []
        row = start
        while row < stop:
            shard = int(np.searchsorted(self.offsets, row, side="right") - 1)
            local = row - int(self.offsets[shard])
            group = local // ROW_GROUP_ROWS
            table = self._row_group(shard, group)
            first = int(self.offsets[shard]) + group * ROW_GROUP_ROWS
            end = min(stop, first + table.num_rows)
            pieces.append(table.slice(row - first, end - row))
            row = end
        return pa.concat_tables(pieces)


def _write_stretch(reader: RowReader, s: Stretch, job: _Job) -> None:
    table = reader.read(s.row, s.row + s.length)
    folder = Path(job.data_dir) / s.name
    folder.mkdir()
    for i, jpeg in enumerate(table.column("image").to_pylist()):
        with open(folder / f"{i}.jpg", "wb") as f:
            f.write(export_image(jpeg, job.image_size, job.quality))
    col = {c: column_numpy(table, c) for c in FRAME_COLUMNS if c != "image"}
    traj_data = {
        "position": np.stack([col["x"], col["y"]], axis=1).astype(np.float64),
        "yaw": col["yaw"].astype(np.float64),
    }
    (folder / TRAJ_DATA).write_bytes(dumps_portable(traj_data))
    extras = {
        "source_step": pa.array(col["step"], pa.int32()),
        **{c: pa.array(col[c]) for c in ("timestamp", "lat", "lon", "heading", "collision")},
        "linear_velocity": pa.array(col["linear_velocity"], pa.float32()),
        "angular_velocity": pa.array(col["angular_velocity"], pa.float32()),
    }
    for name in job.optional:
        extras[name] = table.column(name).combine_chunks()
    for key, values in _sets.items():
        extras[key] = pa.array(values[s.row : s.row + s.length], pa.float32())
    pq.write_table(pa.table(extras), folder / EXTRAS_FRAMES, compression="zstd")
    meta = {
        "source_dataset": job.source_name,
        "source_fingerprint": job.fingerprint,
        "source_traj_id": s.source_traj,
        "source_first_step": s.step,
        "frames": s.length,
        "where": job.where,
    }
    (folder / EXTRAS_META).write_text(json.dumps(meta, indent=2) + "\n")


def _write_batch(stretches: Sequence[Stretch]) -> int:
    assert _job is not None
    reader = RowReader(Dataset(_job.dataset), FRAME_COLUMNS + _job.optional)
    for s in stretches:
        _write_stretch(reader, s, _job)
        report_progress(s.length)
    return len(stretches)


def batches(stretches: Sequence[Stretch], count: int) -> list[list[Stretch]]:
    """Contiguous groups of stretches with similar frame totals (``count`` groups at most)."""
    if not stretches:
        return []
    lengths = np.array([s.length for s in stretches], dtype=np.float64)
    cuts = np.searchsorted(np.cumsum(lengths), np.linspace(0, lengths.sum(), count + 1)[1:-1], side="right")
    out, start = [], 0
    for cut in [*cuts.tolist(), len(stretches)]:
        if cut > start:
            out.append(list(stretches[start:cut]))
            start = cut
    return out


# ------------------------------------------------------------------------------------------ export


def _column_sets(ds: Dataset) -> tuple[dict[str, NDArray[np.float32]], dict[str, DatasetError]]:
    """Every current label (``label.<name>``) and reward (``reward.<name>``) set as one per-frame array,
    and the sets that were made from other frames (left out of the extras; an error if --where names one)."""
    out: dict[str, NDArray[np.float32]] = {}
    stale: dict[str, DatasetError] = {}
    for kind, column, prefix in (("labels", "value", "label"), ("rewards", "reward", "reward")):
        for name in ds.column_set_names(kind):
            try:
                table = ds.read_column_set(kind, name, [column])
            except DatasetError as err:
                stale[f"{prefix}.{name}"] = err
                continue
            out[f"{prefix}.{name}"] = column_numpy(table, column).astype(np.float32)
    return out, stale


def _condition(
    ds: Dataset, where: Where, sets: dict[str, NDArray[np.float32]], stale: dict[str, DatasetError]
) -> dict[Ref, NDArray]:
    values: dict[Ref, NDArray] = {}
    for ref in where.refs:
        key = f"{'label' if ref.kind == 'labels' else 'reward'}.{ref.name}"
        if key in stale:
            raise stale[key]
        if key not in sets:
            have = ", ".join(sorted(sets)) or "none"
            raise WhereError(
                f"names {key!r}, which the dataset does not have (have: {have})",
                path=ds.path,
                field="--where",
                hint=f"create it with `revind {'label' if ref.kind == 'labels' else 'reward'} ...`",
            )
        values[ref] = sets[key]
    return values


def _set_meta(ds: Dataset, key: str) -> dict[str, Any]:
    prefix, name = key.split(".", 1)
    return ds.column_set("labels" if prefix == "label" else "rewards", name).meta


def _stale_cache_files(root: Path, name: str) -> list[Path]:
    splits = root / SPLITS_DIR / name
    if not splits.is_dir():
        return []
    return sorted(p for p in splits.rglob("*") if p.name.endswith(".lmdb") or p.name.startswith("dataset_dist_"))


@dataclass
class _Plan:
    """What an export writes, decided before anything is written."""

    name: str
    where: Where | None
    size: tuple[int, int] | None
    """Output (width, height); None copies the source's bytes."""
    out_size: tuple[int, int]
    source_frames: int
    sets: dict[str, NDArray[np.float32]]
    stale_sets: dict[str, DatasetError]
    stretches: list[Stretch]
    dropped: dict[str, int]
    train: list[str]
    test: list[str]
    spacing: float

    @property
    def frames(self) -> int:
        return sum(s.length for s in self.stretches)


def _output_size(ds: Dataset, config: ExportConfig) -> tuple[tuple[int, int] | None, tuple[int, int]]:
    """(the size to resize to, None to copy the bytes; the size written)."""
    size = config.image_size
    if size is not None and tuple(size) == ds.image_size:
        size = None
    out_size = ds.image_size if size is None else tuple(size)
    return size, (int(out_size[0]), int(out_size[1]))


def _kept_frames(
    ds: Dataset, where: Where | None, posed: NDArray[np.bool_], sets: dict[str, NDArray[np.float32]], stale: dict
) -> tuple[NDArray[np.bool_] | None, dict[str, int]]:
    """The frames to export (None: all) and the frames dropped by reason, before the length rule."""
    n = len(posed)
    dropped: dict[str, int] = {"no odometry pose (x, y or yaw is NaN)": int((~posed).sum())}
    keep = None if posed.all() else posed
    if where is not None:
        values = _condition(ds, where, sets, stale)
        holds = where.evaluate(values, n)
        undefined = where.undefined(values, n) & posed
        dropped["not labelled (NaN in the --where sets)"] = int(undefined.sum())
        dropped["--where is false"] = int((~holds & ~undefined & posed).sum())
        keep = holds & posed
    return keep, dropped


def _plan(ds: Dataset, config: ExportConfig) -> _Plan:
    """Check the config against the dataset and choose the stretches, the splits and the spacing."""
    if config.min_length < 1:
        raise DatasetError(f"{config.min_length} is below 1", field="--min-length", hint="default 14")
    name = config.name or safe_name(ds.meta.name)
    if not _NAME_RE.match(name):
        raise DatasetError(f"{name!r} is not a plain name", field="--name", hint="use letters, digits, _ . -")
    where = parse_where(config.where) if config.where else None
    size, out_size = _output_size(ds, config)
    meta_cols = ds.read_columns(["traj_id", "x", "y", "yaw"])
    sets, stale_sets = _column_sets(ds)
    posed = np.ones(meta_cols.num_rows, bool)
    for column in ("x", "y", "yaw"):
        posed &= np.isfinite(column_numpy(meta_cols, column))
    keep, dropped = _kept_frames(ds, where, posed, sets, stale_sets)
    stretches, too_short = plan_stretches(trajectory_bounds(meta_cols.column("traj_id")), keep, config.min_length)
    dropped[f"in a stretch shorter than --min-length {config.min_length}"] = too_short
    dropped = {reason: count for reason, count in dropped.items() if count}
    if not stretches:
        raise DatasetError(
            "no stretch to export: " + ", ".join(f"{v} frames {k}" for k, v in dropped.items()),
            path=ds.path,
            field="--where" if where is not None else "--min-length",
            hint="loosen --where or lower --min-length",
        )
    train, test = assign_splits(stretches, config.split, config.seed)
    spacing = waypoint_spacing(column_numpy(meta_cols, "x"), column_numpy(meta_cols, "y"), stretches)
    return _Plan(
        name, where, size, out_size, meta_cols.num_rows, sets, stale_sets, stretches, dropped, train, test, spacing
    )


def _write_splits(tmp: Path, plan: _Plan) -> None:
    """The split lists and ``data_config.yaml``."""
    for split_name, names in (("train", plan.train), ("test", plan.test)):
        folder = tmp / SPLITS_DIR / plan.name / split_name
        folder.mkdir(parents=True)
        (folder / "traj_names.txt").write_text("".join(f"{t}\n" for t in names))
    (tmp / DATA_CONFIG).write_text(data_config_text(plan.name, plan.spacing))


def _report(output: Path, plan: _Plan, stale_caches: int) -> ExportReport:
    notes = [
        f"visualnav-transformer caches images in {SPLITS_DIR}/{plan.name}/<split>/dataset_{plan.name}.lmdb and its "
        "sample index in dataset_dist_*.pkl there, keyed by full image paths: after a re-export, or after "
        "moving the data folder, delete those files in every copy of the split folders",
    ]
    if stale_caches:
        notes.append(f"removed {stale_caches} stale loader cache file(s) of the previous export")
    return ExportReport(
        output=output,
        name=plan.name,
        trajectories=len(plan.stretches),
        frames=plan.frames,
        source_frames=plan.source_frames,
        dropped=plan.dropped,
        train=len(plan.train),
        test=len(plan.test),
        metric_waypoint_spacing=round(plan.spacing, 4),
        image_size=plan.out_size,
        notes=notes,
    )


def _manifest(ds: Dataset, config: ExportConfig, plan: _Plan, report: ExportReport) -> dict[str, Any]:
    """``revind_export.json``: what was exported, from what, and what was dropped and why."""
    return {
        "format": EXPORT_FORMAT,
        "version": 1,
        "source": {"path": str(ds.path), "name": ds.meta.name, "fingerprint": ds.fingerprint},
        "config": {**asdict(config), "image_size": list(plan.out_size), "name": plan.name},
        "sets": sorted(plan.sets),
        "set_meta": {key: _set_meta(ds, key) for key in sorted(plan.sets)},
        "stale_sets_left_out": sorted(plan.stale_sets),
        **{k: v for k, v in report.to_json().items() if k not in ("output", "notes", "seconds")},
        "splits": {"train": plan.train, "test": plan.test},
    }


def export_gnm(
    dataset: str | Path, output: str | Path, config: ExportConfig = ExportConfig(), *, progress: bool = True
) -> ExportReport:
    """Export ``dataset`` into ``output`` (see the module docstring); returns what was written and dropped."""
    ds = Dataset(dataset)
    output = Path(output)
    if output.exists() and not config.overwrite:
        raise OutputExistsError("output exists", path=output, hint="choose another -o or pass --overwrite")
    t_start = time.perf_counter()
    plan = _plan(ds, config)
    stale = _stale_cache_files(output, plan.name) if output.exists() else []
    workers = max(1, min(config.workers or os.cpu_count() or 1, len(plan.stretches)))
    sweep_stale_siblings(output)
    try:
        with atomic_dir(output, replace=config.overwrite, sync="filesystem") as tmp:
            data_dir = tmp / plan.name
            data_dir.mkdir()
            job = _Job(
                str(ds.path),
                str(data_dir),
                plan.size,
                config.jpeg_quality,
                ds.meta.name,
                ds.fingerprint,
                plan.where.text if plan.where is not None else None,
                tuple(c for c in OPTIONAL_COLUMNS if c in ds.columns()),
            )
            bar = tqdm(total=plan.frames, unit="frame", desc="export gnm", disable=not progress)
            t_write = time.perf_counter()
            groups = [(g,) for g in batches(plan.stretches, workers * 4)]
            run_calls(
                _write_batch,
                groups,
                workers,
                initializer=_init_worker,
                initargs=(job, plan.sets),
                on_progress=bar.update,
            )
            t_commit = time.perf_counter()
            bar.close()
            _write_splits(tmp, plan)
            report = _report(output, plan, len(stale))
            atomic_write_json(tmp / MANIFEST, _manifest(ds, config, plan, report))
    finally:
        _init_worker(None, {})
    report.seconds = {
        "plan": round(t_write - t_start, 3),
        "write": round(t_commit - t_write, 3),
        "commit": round(time.perf_counter() - t_commit, 3),
    }
    return report
