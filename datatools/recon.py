"""RECON HDF5 -> dataset format v1.

One HDF5 file is one trajectory (``traj_id`` = the file's stem). Files are read one at a time per worker
process, so memory stays flat in the size of the dataset; the parent writes the trajectories in sorted
order through :class:`~datatools.dataset.DatasetWriter`, which makes the whole conversion atomic.

Timestamps: the root attribute ``aligning_times`` has T+2 entries for T steps. Entry 0 is the rollout's
start marker (in the real sample it lies 0.6 ms before the first step), entries 1..T are the steps'
times (0.25-0.30 s apart, ~3.6 Hz) and entry T+1 the end marker. Checked on the real sample: with
entries 1..T the displacement between consecutive poses matches ``jackal/linear_velocity`` x dt better
than with entries 0..T-1 or 2..T+1 (tests/datatools/test_recon.py).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pyarrow as pa

from datatools import conversion, images
from datatools.conversion import Sink, SourceLayout, check_output, find_sources, fixed_list_array
from datatools.dataset import image_digests
from datatools.engines import LOCAL, EngineConfig
from datatools.errors import InputError, RevindError
from datatools.world_frame import FusionConfig, trajectory_world_frame, world_columns

REQUIRED_KEYS = (
    "gps/latlong",
    "gps/is_fixed",
    "jackal/position",
    "jackal/yaw",
    "commands/linear_velocity",
    "commands/angular_velocity",
    "collision/any",
)
COLLISION_KINDS = ("physical", "close", "flipped", "stuck", "outside_geofence")
CAMERAS = {"left": "images/rgb_left", "right": "images/rgb_right"}
BAG_SUFFIXES = (".bag", ".db3", ".mcap")


@dataclass(frozen=True)
class ReconOptions:
    camera: str = "left"
    world_frame: FusionConfig = FusionConfig()


def _refuse_bag(path: Path) -> InputError | None:
    if path.suffix.lower() in BAG_SUFFIXES or (path.is_dir() and (path / "metadata.yaml").is_file()):
        return InputError(
            "is a ROS bag, not a RECON HDF5 file", path=path, hint=f"convert it with `revind convert bag {path}`"
        )
    return None


LAYOUT = SourceLayout(
    error=InputError,
    is_file=lambda p: p.suffix.lower() in (".hdf5", ".h5"),
    refuse=_refuse_bag,
    missing_hint="pass .hdf5 files or folders of them",
    none_found="no .hdf5 files found",
)
"""RECON sources: .hdf5/.h5 files, named or found under folders; one file is one trajectory (its stem)."""


def step_times(aligning_times: np.ndarray, num_steps: int, path: Path) -> np.ndarray:
    """The steps' timestamps from ``aligning_times`` (see the module docstring)."""
    a = np.asarray(aligning_times, dtype=np.float64).ravel()
    if len(a) == num_steps + 2:
        return a[1 : num_steps + 1]
    if len(a) == num_steps:
        return a
    raise InputError(
        f"has {len(a)} entries for {num_steps} steps (expected {num_steps + 2})",
        path=path,
        field="aligning_times",
        hint="the file is not in the RECON layout",
    )


def _index(h5: h5py.File) -> dict[str, h5py.Dataset]:
    """Every dataset of the file by path, found in one traversal (a lookup per key costs ~0.1 ms)."""
    found: dict[str, h5py.Dataset] = {}

    def visit(name: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset):
            found[name] = obj

    h5.visititems(visit)
    return found


def _read(index: dict[str, h5py.Dataset], key: str, path: Path, length: int, length_of: str) -> np.ndarray:
    ds = index.get(key)
    if ds is None:
        raise InputError("missing required key", path=path, field=key, hint="the file is not in the RECON layout")
    rows = ds.shape[0] if ds.shape else 0
    if rows != length:
        raise InputError(
            f"has {rows} rows, {length_of} has {length}",
            path=path,
            field=key,
            hint="datasets of one file must have one row per step",
        )
    return ds[()]


def _optional(
    index: dict[str, h5py.Dataset], key: str, length: int, fill: float = np.nan, width: int | None = None
) -> np.ndarray:
    ds = index.get(key)
    if ds is not None and ds.shape and ds.shape[0] == length:
        return np.asarray(ds[()])
    shape = (length,) if width is None else (length, width)
    return np.full(shape, fill)


@dataclass
class _ReconRecord:
    """The arrays of one RECON file that its frames are made of, as stored (one entry per step)."""

    jpegs: list[bytes]
    stamps: np.ndarray
    latlong: np.ndarray
    fixed: np.ndarray
    position: np.ndarray
    yaw: np.ndarray
    cmd_lin: np.ndarray
    cmd_ang: np.ndarray
    coll_any: np.ndarray
    collisions: dict[str, np.ndarray]
    altitude: np.ndarray
    compass: np.ndarray
    """RECON's compass bearing: radians clockwise from north."""
    illuminance: np.ndarray
    odo_lin: np.ndarray
    odo_ang: np.ndarray
    imu_gyro: np.ndarray
    imu_acc: np.ndarray
    lidar: np.ndarray
    rollout: int


def read_trajectory(
    path: str | Path, options: ReconOptions = ReconOptions()
) -> tuple[pa.Table, dict[str, Any], list[bytes]]:
    """Read one RECON file into a frames table (one trajectory) and its world-frame fit summary.

    Also returns the images' digests for the dataset fingerprint (computed here, in the worker).
    """
    path = Path(path)
    try:
        h5 = h5py.File(path, "r")
    except OSError as err:
        raise InputError(
            f"not a readable HDF5 file ({str(err).split('(')[0].strip()})",
            path=path,
            hint="the file is truncated or not HDF5; re-download it or pass --on-error skip",
        ) from err
    with h5:
        record = _read_record(h5, path, CAMERAS[options.camera])
    lat = np.where(record.fixed, record.latlong[:, 0], np.nan).astype(np.float64)
    lon = np.where(record.fixed, record.latlong[:, 1], np.nan).astype(np.float64)
    x = record.position[:, 0].astype(np.float64)
    y = record.position[:, 1].astype(np.float64)
    # RECON's compass bearing is clockwise from north (radians); ENU heading is counter-clockwise from east.
    compass_enu = np.pi / 2 - record.compass
    world = trajectory_world_frame(record.stamps, lat, lon, x, y, record.yaw, compass_enu, options.world_frame)
    columns = {
        **_frames_columns(path, record, lat, lon, x, y),
        **world_columns(world),
        **_extra_columns(path, record),
    }
    return pa.table(columns), world.summary, image_digests(record.jpegs)


def _read_record(h5: h5py.File, path: Path, image_key: str) -> _ReconRecord:
    """Every array a frame needs, checked: the required ones present with one entry per image."""
    index = _index(h5)
    if image_key not in index:
        raise InputError("missing required key", path=path, field=image_key, hint="try the other --camera")
    raw_images = index[image_key][()]
    n = len(raw_images)
    if n == 0:
        raise InputError("empty trajectory (0 steps)", path=path, field=image_key, hint="skip this file")

    def required(key: str) -> np.ndarray:
        return _read(index, key, path, n, image_key)

    latlong = required("gps/latlong")
    fixed = required("gps/is_fixed").astype(bool)
    position = required("jackal/position")
    yaw = required("jackal/yaw").astype(np.float64)
    cmd_lin = required("commands/linear_velocity")
    cmd_ang = required("commands/angular_velocity")
    coll_any = required("collision/any").astype(bool)
    if "aligning_times" not in h5.attrs:
        raise InputError("missing root attribute", path=path, field="aligning_times")
    return _ReconRecord(
        stamps=step_times(h5.attrs["aligning_times"], n, path),
        jpegs=_jpegs(raw_images, path, image_key),
        latlong=latlong,
        fixed=fixed,
        position=position,
        yaw=yaw,
        cmd_lin=cmd_lin,
        cmd_ang=cmd_ang,
        coll_any=coll_any,
        collisions={k: _optional(index, f"collision/{k}", n, False).astype(bool) for k in COLLISION_KINDS},
        altitude=_optional(index, "gps/altitude", n),
        compass=_optional(index, "imu/compass_bearing", n).astype(np.float64),
        illuminance=_optional(index, "android/illuminance", n),
        odo_lin=_optional(index, "jackal/linear_velocity", n),
        odo_ang=_optional(index, "jackal/angular_velocity", n),
        imu_gyro=_optional(index, "imu/angular_velocity", n, width=3),
        imu_acc=_optional(index, "imu/linear_acceleration", n, width=3),
        lidar=_optional(index, "lidar", n, width=360),
        rollout=int(np.asarray(h5.attrs.get("rollout_number", -1)).ravel()[0]),
    )


def _jpegs(raw_images: np.ndarray, path: Path, image_key: str) -> list[bytes]:
    """The stored images as JPEG bytes; anything that is not a JPEG is an error naming its step."""
    jpegs: list[bytes] = []
    for i in range(len(raw_images)):
        # numpy strips the trailing NULs of fixed-length bytes; a JPEG ends in FFD9, so nothing is lost.
        b = bytes(raw_images[i])
        if not images.is_jpeg(b):
            raise InputError(
                f"step {i} is not a JPEG (starts {b[:4].hex() or 'empty'})",
                path=path,
                field=image_key,
                hint="images must be JPEG; pass --on-error skip to leave this file out",
            )
        jpegs.append(b)
    return jpegs


def _frames_columns(
    path: Path, record: _ReconRecord, lat: np.ndarray, lon: np.ndarray, x: np.ndarray, y: np.ndarray
) -> dict[str, pa.Array]:
    """The dataset's required columns but the world frame's, in the dataset's column order."""
    n = len(record.jpegs)
    return {
        "traj_id": pa.array([path.stem] * n, pa.string()),
        "step": pa.array(np.arange(n, dtype=np.int32)),
        "timestamp": pa.array(record.stamps, pa.float64()),
        "image": pa.array(record.jpegs, pa.binary()),
        "lat": pa.array(lat),
        "lon": pa.array(lon),
        "x": pa.array(x),
        "y": pa.array(y),
        "yaw": pa.array(record.yaw),
        "linear_velocity": pa.array(record.cmd_lin.astype(np.float32)),
        "angular_velocity": pa.array(record.cmd_ang.astype(np.float32)),
        "collision": pa.array(record.coll_any),
    }


def _extra_columns(path: Path, record: _ReconRecord) -> dict[str, pa.Array]:
    """The columns only RECON files have, after the world frame's."""
    n = len(record.jpegs)
    return {
        "gps_altitude": pa.array(record.altitude.astype(np.float64)),
        "gps_is_fixed": pa.array(record.fixed),
        "compass_bearing": pa.array(record.compass),
        "illuminance": pa.array(record.illuminance.astype(np.float32)),
        **{f"collision_{k}": pa.array(v) for k, v in record.collisions.items()},
        "odom_linear_velocity": pa.array(record.odo_lin.astype(np.float32)),
        "odom_angular_velocity": pa.array(record.odo_ang.astype(np.float32)),
        "imu_angular_velocity": fixed_list_array(record.imu_gyro, 3),
        "imu_linear_acceleration": fixed_list_array(record.imu_acc, 3),
        "lidar": fixed_list_array(record.lidar, 360),
        "source_file": pa.array([path.name] * n, pa.string()),
        "rollout_number": pa.array(np.full(n, record.rollout, np.int32)),
    }


RUN_BYTES = 64 * 2**20
"""Source bytes per conversion task (a run of files; one segment of shards each)."""


def split_runs(files: Sequence[Path], min_bytes: int | None = None) -> list[list[Path]]:
    """Contiguous runs of files of similar total size, each ~``min_bytes`` (default :data:`RUN_BYTES`) or more.

    The runs depend on the files alone, never on the number of workers or the engine, so the dataset
    (its shards and fingerprint) is the same however it was converted.
    """
    sizes = np.array([f.stat().st_size for f in files], dtype=np.float64)
    total = float(sizes.sum())
    count = int(max(1, min(len(files), total // (min_bytes or RUN_BYTES))))
    if count == 1:
        return [list(files)]
    bounds = np.searchsorted(np.cumsum(sizes), np.linspace(0, total, count + 1)[1:-1])
    runs, start = [], 0
    for b in list(bounds) + [len(files)]:
        b = max(int(b), start + 1) if start < len(files) else start
        if b > start:
            runs.append(list(files[start:b]))
        start = b
    return runs


@dataclass(frozen=True)
class ReconSource:
    """RECON HDF5 files as a conversion :class:`~datatools.conversion.Source`: one item per file."""

    files: tuple[Path, ...]
    options: ReconOptions = ReconOptions()
    kind: str = "recon"
    unit: str = "file"

    def items(self) -> Sequence[Path]:
        return self.files

    def tasks(self, workers: int) -> list[list[Path]]:
        return split_runs(self.files)

    def fixes(self, item: Path) -> Iterator[tuple[float, float]]:
        with h5py.File(item, "r") as h:
            latlong = h["gps/latlong"][()]
            fixed = h["gps/is_fixed"][()].astype(bool)
        if len(fixed) == len(latlong):
            ok = fixed & np.isfinite(latlong).all(axis=1)
            yield from ((float(row[0]), float(row[1])) for row in latlong[ok])

    def convert(self, item: Path, add: Sink) -> None:
        add(*read_trajectory(item, self.options))

    def name(self, item: Path) -> str:
        return str(item)

    def unreadable(self, item: Path, err: Exception) -> RevindError:
        return InputError(f"cannot be read ({type(err).__name__}: {err})", path=item)

    def nothing_converted(self, output: Path) -> RevindError:
        return InputError("no trajectory could be converted", path=str(output), hint="see the skipped files")


@dataclass
class ConversionReport:
    output: Path
    frames: int
    trajectories: int
    skipped: list[tuple[str, str]]


def convert_recon(
    sources: Iterable[str | Path],
    output: str | Path,
    *,
    camera: str = "left",
    workers: int | None = None,
    on_error: str = "fail",
    overwrite: bool = False,
    progress: bool = True,
    name: str | None = None,
    engine: EngineConfig = LOCAL,
) -> ConversionReport:
    """Convert RECON HDF5 files (or folders of them) into a new dataset at ``output``.

    The files are cut into runs (:func:`split_runs`), one task each: inline, in ``workers`` processes,
    or on Ray (``engine``); the dataset is the same either way.
    """
    if camera not in CAMERAS:
        raise InputError(f"unknown camera {camera!r}", field="--camera", hint="use left or right")
    output = check_output(output, overwrite)
    files = find_sources(sources, LAYOUT)
    done = conversion.convert(
        ReconSource(tuple(files), ReconOptions(camera=camera)),
        output,
        name=name,
        sources=[str(f) for f in files],
        converter={"kind": "recon", "camera": camera},
        workers=workers,
        on_error=on_error,
        overwrite=overwrite,
        progress=progress,
        engine=engine,
    )
    return ConversionReport(output=output, frames=done.frames, trajectories=done.trajectories, skipped=done.skipped)
