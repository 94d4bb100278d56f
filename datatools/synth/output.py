"""The ``revind synth`` output directory: its paths and its manifest, ``synth.json``, read once and typed.

Layout (written by :func:`datatools.synth.build.run_synth`, atomically)::

    OUT_DIR/
      synth.json                 the manifest: :class:`SynthManifest`
      hdf5/jackal_<date-time>_<k>_r01.hdf5 ...   one RECON-layout file per drive (flat folder)
      worlds/<world_id>/world.npz                 the world rasters; World.load re-creates it exactly
      ground_truth.parquet       one row per frame, sorted by (traj_id, step)
      preview/                   with --preview: overhead maps and a contact sheet (PNG)

The fields of ``synth.json`` and the columns of ``ground_truth.parquet`` are listed in docs/formats.md.
A manifest whose ``format`` is not ``revind-synth`` or whose ``version`` this code does not know is
refused with :class:`SynthFormatError`, naming the file and the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from datatools.synth.errors import SynthFormatError, SynthWorldError

if TYPE_CHECKING:
    from datatools.dataset import Dataset

SYNTH_FORMAT = "revind-synth"
SYNTH_VERSION = 1
READ_VERSIONS = (1,)
MANIFEST_FILE = "synth.json"
GROUND_TRUTH_FILE = "ground_truth.parquet"
HDF5_DIR = "hdf5"
WORLDS_DIR = "worlds"
PREVIEW_DIR = "preview"


@dataclass(frozen=True)
class DriveEntry:
    """One drive of a world: its HDF5 file (in ``hdf5/``), trajectory id, kind and length."""

    traj_id: str
    file: str = ""
    kind: str = ""
    """``exploration`` or ``traversal``."""
    frames: int = 0
    collided: bool = False

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> DriveEntry:
        return cls(
            traj_id=str(data["traj_id"]),
            file=str(data.get("file", "")),
            kind=str(data.get("kind", "")),
            frames=int(data.get("frames", 0)),
            collided=bool(data.get("collided", False)),
        )


@dataclass(frozen=True)
class WorldEntry:
    """One world of the output: where its rasters are (relative to the output) and its drives."""

    world_id: str
    world_file: str
    split: str = ""
    """``train`` or ``heldout``."""
    seed: int | None = None
    sun_azimuth_rad: float | None = None
    """ENU, counter-clockwise from east, the direction towards the sun."""
    sun_elevation_rad: float | None = None
    gps_origin: tuple[float, float] | None = None
    """[lat, lon] of the world's south-west corner."""
    files: tuple[DriveEntry, ...] = ()

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> WorldEntry:
        origin = data.get("gps_origin")
        return cls(
            world_id=str(data["world_id"]),
            world_file=str(data["world_file"]),
            split=str(data.get("split", "")),
            seed=data.get("seed"),
            sun_azimuth_rad=data.get("sun_azimuth_rad"),
            sun_elevation_rad=data.get("sun_elevation_rad"),
            gps_origin=None if origin is None else (float(origin[0]), float(origin[1])),
            files=tuple(DriveEntry.from_json(f) for f in data.get("files", [])),
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "world_id": self.world_id,
            "split": self.split,
            "seed": self.seed,
            "sun_azimuth_rad": self.sun_azimuth_rad,
            "sun_elevation_rad": self.sun_elevation_rad,
            "gps_origin": None if self.gps_origin is None else list(self.gps_origin),
            "world_file": self.world_file,
            "files": [
                {"file": f.file, "traj_id": f.traj_id, "kind": f.kind, "frames": f.frames, "collided": f.collided}
                for f in self.files
            ],
        }


@dataclass(frozen=True)
class SynthManifest:
    """``synth.json``: how the output was made (seed, preset, camera, step rate) and its worlds."""

    worlds: tuple[WorldEntry, ...] = ()
    seed: int | None = None
    preset: str | None = None
    image_size: tuple[int, int] | None = None
    """Camera image (width, height) of every drive."""
    m_per_cell: float | None = None
    world_size_m: float | None = None
    step_hz: float | None = None
    robot_radius_m: float | None = None
    camera: dict[str, Any] = field(default_factory=dict)
    """The camera geometry (:class:`datatools.synth.camera.CameraConfig` as a dict)."""
    splits: dict[str, list[str]] = field(default_factory=dict)
    format: str = SYNTH_FORMAT
    version: int = SYNTH_VERSION

    @classmethod
    def from_json(cls, data: Any, path: Path) -> SynthManifest:
        """The manifest in ``data`` (read from ``path``); refuses another format or an unknown version."""
        if not isinstance(data, dict) or data.get("format") != SYNTH_FORMAT:
            got = data.get("format") if isinstance(data, dict) else type(data).__name__
            raise SynthFormatError(
                f"format is {got!r}, not {SYNTH_FORMAT!r}",
                path=path,
                field="format",
                hint="not a `revind synth` output",
            )
        if data.get("version") not in READ_VERSIONS:
            raise SynthFormatError(
                f"unknown version {data.get('version')!r} (this revind reads {list(READ_VERSIONS)})",
                path=path,
                field="version",
                hint="re-run `revind synth` or use the revind that wrote it",
            )
        try:
            size = data.get("image_size")
            return cls(
                worlds=tuple(WorldEntry.from_json(w) for w in data.get("worlds", [])),
                seed=data.get("seed"),
                preset=data.get("preset"),
                image_size=None if size is None else (int(size[0]), int(size[1])),
                m_per_cell=data.get("m_per_cell"),
                world_size_m=data.get("world_size_m"),
                step_hz=data.get("step_hz"),
                robot_radius_m=data.get("robot_radius_m"),
                camera=dict(data.get("camera", {})),
                splits={k: list(v) for k, v in data.get("splits", {}).items()},
                format=data["format"],
                version=int(data["version"]),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise SynthWorldError(f"malformed manifest ({exc!r})", path=path, hint="re-run `revind synth`") from exc

    def to_json(self) -> dict[str, Any]:
        """The manifest as written to ``synth.json`` (key order as the format lists them)."""
        return {
            "format": self.format,
            "version": self.version,
            "seed": self.seed,
            "preset": self.preset,
            "image_size": None if self.image_size is None else list(self.image_size),
            "m_per_cell": self.m_per_cell,
            "world_size_m": self.world_size_m,
            "step_hz": self.step_hz,
            "robot_radius_m": self.robot_radius_m,
            "camera": self.camera,
            "splits": self.splits,
            "worlds": [w.to_json() for w in self.worlds],
        }


@dataclass(frozen=True)
class SynthOutput:
    """A ``revind synth`` output directory: its paths, and its manifest read once (:meth:`load`)."""

    root: Path
    manifest: SynthManifest

    @staticmethod
    def manifest_path_of(root: str | Path) -> Path:
        return Path(root) / MANIFEST_FILE

    @classmethod
    def is_output(cls, root: str | Path) -> bool:
        """Whether ``root`` holds a finished synth output (its manifest is written last)."""
        return cls.manifest_path_of(root).is_file()

    @classmethod
    def load(cls, root: str | Path) -> SynthOutput:
        root = Path(root)
        path = cls.manifest_path_of(root)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise SynthWorldError("no synth.json", path=root, hint="point at a `revind synth` output") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise SynthWorldError(f"unreadable manifest ({exc})", path=path, hint="re-run `revind synth`") from exc
        return cls(root, SynthManifest.from_json(data, path))

    @classmethod
    def of_dataset(cls, dataset: Dataset) -> SynthOutput | None:
        """The synth output a dataset was converted from (its first or last source file lies in
        ``OUT/hdf5/`` or ``OUT/``), or None when the dataset did not come from the synthetic world."""
        for src in dataset.meta.sources[:1] + dataset.meta.sources[-1:]:
            path = Path(src)
            for folder in (path.parent, path.parent.parent):
                manifest = cls.manifest_path_of(folder)
                if not manifest.is_file():
                    continue
                try:
                    data = json.loads(manifest.read_text())
                except (OSError, json.JSONDecodeError):
                    continue
                if isinstance(data, dict) and data.get("format") == SYNTH_FORMAT:
                    return cls(folder, SynthManifest.from_json(data, manifest))
        return None

    @property
    def manifest_path(self) -> Path:
        return self.manifest_path_of(self.root)

    @property
    def ground_truth(self) -> Path:
        return self.root / GROUND_TRUTH_FILE

    @property
    def hdf5_dir(self) -> Path:
        return self.root / HDF5_DIR

    @property
    def preview_dir(self) -> Path:
        return self.root / PREVIEW_DIR

    @property
    def worlds(self) -> tuple[WorldEntry, ...]:
        return self.manifest.worlds

    @staticmethod
    def world_file_name(world_id: str) -> str:
        """Where a world's rasters go, relative to the output (as the manifest records it)."""
        return f"{WORLDS_DIR}/{world_id}/world.npz"

    def world_path(self, world: WorldEntry) -> Path:
        return self.root / world.world_file

    def world_paths(self) -> dict[str, Path]:
        """world_id -> its world.npz."""
        return {w.world_id: self.world_path(w) for w in self.worlds}

    def world_files(self) -> dict[str, Path]:
        """traj_id -> the world.npz its drive was recorded in."""
        return {f.traj_id: self.world_path(w) for w in self.worlds for f in w.files}

    def heldout_world(self) -> Path:
        """The world.npz of the first held-out world."""
        for w in self.worlds:
            if w.split == "heldout":
                return self.world_path(w)
        raise SynthWorldError(
            "no held-out world", path=self.manifest_path, field="worlds", hint="use a preset with a held-out world"
        )

    def drive_files(self, split: str, kind: str) -> list[Path]:
        """The HDF5 files of one split's drives of one kind (``exploration`` | ``traversal``), manifest order."""
        return [self.hdf5_dir / f.file for w in self.worlds if w.split == split for f in w.files if f.kind == kind]

    @property
    def image_size(self) -> tuple[int, int] | None:
        return self.manifest.image_size

    @property
    def hfov_deg(self) -> float | None:
        """The camera's horizontal field of view (None where the manifest does not record it)."""
        hfov = self.manifest.camera.get("hfov_deg")
        return None if hfov is None else float(hfov)
