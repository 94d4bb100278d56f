"""``revind convert gnm``: a GNM/ViNT/NoMaD data folder back into a dataset.

Input: a data folder whose sub-folders are trajectories (``0.jpg … (T-1).jpg`` and ``traj_data.pkl``
with ``"position"`` [T, 2] and ``"yaw"`` [T] or [T, 1]), as the released GNM-processed datasets are laid
out; or the root of a ``revind export gnm`` output (its data folder is used). One trajectory folder is
one trajectory (``traj_id`` = the folder name).

What the format does not carry is filled honestly: no GPS (``lat``/``lon``/``east``/``north`` NaN), the
``heading`` column is the odometry yaw (``heading_source`` ``odometry_yaw``: not a world heading), the
timestamps are ``step / rate`` (``--rate``, 4 Hz by default: the sampling rate of visualnav-transformer's
``process_bags.py``), velocities NaN and no collisions. A trajectory exported by ``revind export gnm``
carries ``revind_frames.parquet`` beside it, and from it the timestamps, lat/lon, heading, collision
flags, velocities and the fused world frame (``heading_source``, ``fused_lat``/``fused_lon``) are restored,
and the label and reward sets that every trajectory carries are
committed as label and reward sets of the new dataset.

``traj_data.pkl`` is read with :mod:`datatools.gnm.safe_pickle`; bad input is one error line naming the
file: a missing image index, position and yaw of different lengths, a pickle that is not the expected
dict, a file that is not a JPEG, images of another size.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from datatools import conversion, images
from datatools.conversion import Sink, check_output
from datatools.dataset import Dataset, image_digests
from datatools.errors import DatasetError, RevindError
from datatools.gnm.errors import GnmInputError
from datatools.gnm.export import EXTRAS_FRAMES, MANIFEST, OPTIONAL_COLUMNS, TRAJ_DATA, column_numpy
from datatools.gnm.safe_pickle import load_traj_data

DEFAULT_RATE_HZ = 4.0
SET_PREFIXES = ("label.", "reward.")
RESTORED_COLUMNS = ("timestamp", "lat", "lon", "heading", "collision", "linear_velocity", "angular_velocity")


@dataclass
class ImportReport:
    output: Path
    frames: int
    trajectories: int
    skipped: list[tuple[str, str]]
    restored_extras: int
    """Trajectories whose ``revind_frames.parquet`` restored timestamps, GPS and heading."""
    restored_sets: list[str] = field(default_factory=list)
    """Label and reward sets (``label.<name>``, ``reward.<name>``) restored from the extras."""


def export_manifest(source: str | Path) -> dict[str, Any]:
    """The ``revind_export.json`` of an export, given its root or its data folder; {} when there is none."""
    source = Path(source)
    for path in (source / MANIFEST, source.parent / MANIFEST):
        if path.is_file():
            try:
                manifest = json.loads(path.read_text())
            except json.JSONDecodeError as err:
                raise GnmInputError(f"is not JSON ({err.msg})", path=path) from err
            if not isinstance(manifest, dict) or not isinstance(manifest.get("name"), str):
                raise GnmInputError("is not a revind export manifest", path=path, field="name")
            if path.parent == source or manifest["name"] == source.name:
                return manifest
    return {}


def find_trajectories(root: str | Path) -> list[Path]:
    """Trajectory folders (those holding ``traj_data.pkl``) under ``root``, sorted by name."""
    folder = Path(root)
    if not folder.is_dir():
        raise GnmInputError("no such folder", path=folder, hint="pass a GNM data folder (trajectory folders)")
    if (folder / MANIFEST).is_file():
        folder = folder / export_manifest(folder)["name"]
    folders = sorted((p for p in folder.iterdir() if p.is_dir() and (p / TRAJ_DATA).is_file()), key=lambda p: p.name)
    if not folders:
        raise GnmInputError(
            f"holds no trajectory folder (none has {TRAJ_DATA})",
            path=folder,
            hint="pass the data folder whose sub-folders hold 0.jpg ... and traj_data.pkl",
        )
    return folders


def _poses(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    path = folder / TRAJ_DATA
    data = load_traj_data(path)
    for key in ("position", "yaw"):
        if key not in data:
            raise GnmInputError(
                f"has no {key!r} (keys: {sorted(map(str, data))[:6]})",
                path=path,
                field=key,
                hint="expected a dict with 'position' [T, 2] and 'yaw' [T]",
            )
    try:
        position = np.asarray(data["position"], dtype=np.float64)
        yaw = np.asarray(data["yaw"], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise GnmInputError(f"is not numeric ({err})", path=path, field="position/yaw") from err
    if position.ndim != 2 or position.shape[1] < 2:
        raise GnmInputError(f"has shape {position.shape}, expected [T, 2]", path=path, field="position")
    if yaw.ndim == 2 and yaw.shape[1] == 1:
        yaw = yaw[:, 0]
    if yaw.ndim != 1:
        raise GnmInputError(f"has shape {yaw.shape}, expected [T]", path=path, field="yaw")
    if len(position) != len(yaw):
        raise GnmInputError(
            f"position has {len(position)} rows but yaw has {len(yaw)}",
            path=path,
            field="yaw",
            hint="position and yaw need one entry per image",
        )
    if len(yaw) == 0:
        raise GnmInputError("has no frames (position is empty)", path=path, field="position")
    return position[:, :2], yaw


def _images(folder: Path, count: int) -> list[bytes]:
    out: list[bytes] = []
    size: tuple[int, int] | None = None
    for i in range(count):
        path = folder / f"{i}.jpg"
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise GnmInputError(
                f"missing: traj_data.pkl has {count} frames, so {0}.jpg ... {count - 1}.jpg must all exist",
                path=path,
                hint="re-process the trajectory, or cut traj_data.pkl to the images that exist",
            ) from None
        here = images.jpeg_size(data)
        if here is None:
            raise GnmInputError(
                f"is not a JPEG (starts {data[:4].hex() or 'empty'})",
                path=path,
                hint="images of a GNM data folder must be JPEG files",
            )
        if size is not None and here != size:
            raise GnmInputError(f"is {here[0]}x{here[1]}, 0.jpg is {size[0]}x{size[1]}", path=path, field="image")
        size = size or here
        out.append(data)
    return out


def _extras(folder: Path, count: int) -> pa.Table | None:
    path = folder / EXTRAS_FRAMES
    if not path.is_file():
        return None
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        raise GnmInputError(f"unreadable ({err})", path=path, hint="delete it to import without extras") from err
    if table.num_rows != count:
        raise GnmInputError(f"has {table.num_rows} rows for {count} frames", path=path, hint="delete it")
    missing = [c for c in RESTORED_COLUMNS if c not in table.column_names]
    if missing:
        raise GnmInputError("lacks a column", path=path, field=missing[0], hint="delete it")
    return table


def read_trajectory(
    folder: str | Path, rate_hz: float = DEFAULT_RATE_HZ
) -> tuple[pa.Table, dict[str, Any], list[bytes]]:
    """One trajectory folder as a frames table, its world-frame summary, and its images' digests."""
    folder = Path(folder)
    position, yaw = _poses(folder)
    n = len(yaw)
    jpegs = _images(folder, n)
    extras = _extras(folder, n)
    nan = np.full(n, np.nan)
    if extras is None:
        cols: dict[str, Any] = {
            "timestamp": np.arange(n, dtype=np.float64) / rate_hz,
            "lat": nan,
            "lon": nan,
            "heading": yaw,
            "collision": np.zeros(n, bool),
            "linear_velocity": nan.astype(np.float32),
            "angular_velocity": nan.astype(np.float32),
        }
        source = "odometry_yaw"
    else:
        cols = {c: column_numpy(extras, c) for c in RESTORED_COLUMNS}
        source = "revind_extras"
    columns: dict[str, pa.Array] = {
        "traj_id": pa.array([folder.name] * n, pa.string()),
        "step": pa.array(np.arange(n, dtype=np.int32)),
        "timestamp": pa.array(cols["timestamp"], pa.float64()),
        "image": pa.array(jpegs, pa.binary()),
        "lat": pa.array(cols["lat"], pa.float64()),
        "lon": pa.array(cols["lon"], pa.float64()),
        "x": pa.array(position[:, 0]),
        "y": pa.array(position[:, 1]),
        "yaw": pa.array(yaw),
        "linear_velocity": pa.array(cols["linear_velocity"], pa.float32()),
        "angular_velocity": pa.array(cols["angular_velocity"], pa.float32()),
        "collision": pa.array(cols["collision"], pa.bool_()),
        "heading": pa.array(cols["heading"], pa.float64()),
        "heading_source": pa.array([source] * n, pa.string()),
    }
    if extras is not None:
        for name in OPTIONAL_COLUMNS:  # the source's fused world frame, as exported
            if name in extras.column_names:
                columns[name] = extras.column(name).combine_chunks()
    columns["source_file"] = pa.array([folder.name] * n, pa.string())
    table = pa.table(columns)
    coverage = float(np.isfinite(cols["heading"]).mean())
    summary = {
        "source": source,
        "frames": n,
        "heading_coverage": round(coverage, 4),
        "reason": None if coverage == 1.0 else "the exported heading is NaN in some frames",
    }
    return table, summary, image_digests(jpegs)


def read_sets(folder: Path) -> dict[str, np.ndarray]:
    """The label and reward columns a ``revind export gnm`` left in ``revind_frames.parquet`` (if any)."""
    path = folder / EXTRAS_FRAMES
    if not path.is_file():
        return {}
    names = [n for n in pq.read_schema(path).names if n.startswith(SET_PREFIXES)]
    if not names:
        return {}
    table = pq.read_table(path, columns=names)
    return {n: column_numpy(table, n).astype(np.float32) for n in names}


def extras_fixes(folder: Path) -> Iterator[tuple[float, float]]:
    """The (lat, lon) rows of a trajectory's ``revind_frames.parquet`` (none without one)."""
    path = folder / EXTRAS_FRAMES
    if not path.is_file():
        return
    table = pq.read_table(path, columns=["lat", "lon"])
    yield from zip(column_numpy(table, "lat").tolist(), column_numpy(table, "lon").tolist(), strict=True)


@dataclass(frozen=True)
class _Converted:
    restored: bool
    """The trajectory's extras restored its timestamps, GPS and heading."""
    sets: dict[str, np.ndarray]
    """Its ``label.<name>``/``reward.<name>`` extras columns."""


@dataclass(frozen=True)
class GnmSource:
    """GNM trajectory folders as a conversion :class:`~datatools.conversion.Source`: one item per folder."""

    folders: tuple[Path, ...]
    root: str
    rate_hz: float = DEFAULT_RATE_HZ
    kind: str = "gnm"
    unit: str = "traj"

    def items(self) -> Sequence[Path]:
        return self.folders

    def tasks(self, workers: int) -> list[list[Path]]:
        return _runs(self.folders, workers) if workers > 1 else [list(self.folders)]

    def fixes(self, item: Path) -> Iterator[tuple[float, float]]:
        return extras_fixes(item)

    def convert(self, item: Path, add: Sink) -> _Converted:
        table, summary, digests = read_trajectory(item, self.rate_hz)
        try:
            add(table, summary, digests)
        except DatasetError as err:  # e.g. another image size than the trajectories before
            raise GnmInputError(err.problem, path=item, field=err.field, hint=err.hint) from err
        return _Converted(summary["source"] == "revind_extras", read_sets(item))

    def name(self, item: Path) -> str:
        return str(item)

    def unreadable(self, item: Path, err: Exception) -> None:
        return None

    def nothing_converted(self, output: Path) -> RevindError:
        return GnmInputError("no trajectory could be converted", path=self.root, hint="see the skipped folders")


def _runs(folders: Sequence[Path], workers: int) -> list[list[Path]]:
    """Contiguous runs of folders, one segment (and at least one shard) each: a few per worker, not more
    than one per 16 folders beyond one per worker."""
    count = max(1, min(workers * 4, max(min(workers, len(folders) // 2), len(folders) // 16)))
    bounds = np.linspace(0, len(folders), count + 1).round().astype(int)
    return [list(folders[a:b]) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def convert_gnm(
    source: str | Path,
    output: str | Path,
    *,
    rate_hz: float = DEFAULT_RATE_HZ,
    workers: int | None = None,
    on_error: str = "fail",
    overwrite: bool = False,
    progress: bool = True,
    name: str | None = None,
) -> ImportReport:
    """Convert a GNM data folder into a new dataset at ``output`` (see the module docstring)."""
    output = check_output(output, overwrite)
    if not rate_hz > 0:
        raise GnmInputError(f"{rate_hz} is not a positive rate", field="--rate", hint="frames per second, e.g. 4")
    folders = find_trajectories(source)
    done = conversion.convert(
        GnmSource(tuple(folders), str(source), rate_hz),
        output,
        name=name,
        sources=[str(f) for f in folders],
        converter={"kind": "gnm", "rate_hz": rate_hz},
        workers=workers,
        on_error=on_error,
        overwrite=overwrite,
        progress=progress,
    )
    sets = [info.sets for info in done.infos]
    restored_sets = restore_sets(Dataset(output), sets, export_manifest(source).get("set_meta") or {}, source)
    return ImportReport(
        output=output,
        frames=done.frames,
        trajectories=done.trajectories,
        skipped=done.skipped,
        restored_extras=sum(info.restored for info in done.infos),
        restored_sets=restored_sets,
    )


def restore_sets(
    ds: Dataset, per_trajectory: list[dict[str, np.ndarray]], set_meta: dict[str, dict[str, Any]], source: str | Path
) -> list[str]:
    """Commit the label and reward sets that every trajectory carried, as ``labels/<name>``/``rewards/<name>``.

    ``set_meta`` (from the export's manifest) holds each set's meta.json in the source dataset; a set is
    restored with it. A reward set without it is not restored (its spec is unknown), nor is a set that some
    trajectory lacks or whose values a set of its kind cannot hold (labels outside [0, 1], rewards not
    strictly negative). Each set is committed atomically on its own.
    """
    if not per_trajectory:
        return []
    common = set(per_trajectory[0]).intersection(*per_trajectory[1:])
    restored: list[str] = []
    offsets = ds.shard_offsets()
    reserved = ("name", "kind", "params", "key", "frames_fingerprint", "shard_fingerprints", "created_at")
    for key in sorted(common):
        values = np.concatenate([t[key] for t in per_trajectory])
        prefix, name = key.split(".", 1)
        kind, column = ("labels", "value") if prefix == "label" else ("rewards", "reward")
        meta = dict(set_meta.get(key) or {})
        if len(values) != ds.num_frames or (kind == "rewards" and "spec" not in meta):
            continue
        finite = values[np.isfinite(values)]
        if kind == "labels":
            valid = finite.size == 0 or (finite.min() >= 0 and finite.max() <= 1)
        else:
            valid = bool(np.all(values < 0))
            meta["observed"] = {"min": float(values.min()), "max": float(values.max())}
        if not valid:
            continue
        params = {"imported_from": str(source), "source_params": meta.get("params")}
        try:
            writer = ds.column_set_writer(kind, name, params)
        except DatasetError:
            continue  # a set name this dataset format does not take
        for i in range(ds.num_shards):
            writer.write_shard(i, pa.table({column: pa.array(values[offsets[i] : offsets[i + 1]], pa.float32())}))
        kept = {k: v for k, v in meta.items() if k not in reserved}
        writer.commit({**kept, "imported_from": str(source)})
        restored.append(key)
    return restored
