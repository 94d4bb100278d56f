"""The dataset class: an existing dataset directory, read shard by shard; nothing else builds its paths."""

from __future__ import annotations

import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from datatools import images
from datatools.dataset.checker import check_dataset
from datatools.dataset.column_sets import SET_META_FILE, ColumnSet, ColumnSetWriter, check_kind, check_set_name
from datatools.dataset.layout import COLUMN_SET_KINDS, FRAMES_DIR, META_FILE, ROW_GROUP_ROWS, read_json
from datatools.dataset.metadata import DatasetMeta
from datatools.errors import DatasetError


class Dataset:
    """An existing dataset directory: metadata, frame shards, label and reward sets."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        meta_path = self.path / META_FILE
        if not self.path.exists():
            raise DatasetError(
                "no such dataset (not a dataset directory)",
                path=self.path,
                hint="check the path, or `revind convert` one",
            )
        if not self.path.is_dir():
            raise DatasetError("is a file, not a dataset directory", path=self.path, hint="pass the dataset's folder")
        if not meta_path.is_file():
            raise DatasetError(f"missing {META_FILE}", path=self.path, hint="not a revind dataset")
        self.meta = DatasetMeta.from_json(read_json(meta_path), meta_path)

    # -- basic facts
    @property
    def num_frames(self) -> int:
        return self.meta.num_frames

    @property
    def num_shards(self) -> int:
        return len(self.meta.shards)

    @property
    def fingerprint(self) -> str:
        return self.meta.fingerprint

    @property
    def image_size(self) -> tuple[int, int]:
        return int(self.meta.image["width"]), int(self.meta.image["height"])

    @property
    def origin(self) -> tuple[float, float] | None:
        return None if self.meta.origin is None else (float(self.meta.origin[0]), float(self.meta.origin[1]))

    def shard_path(self, index: int) -> Path:
        return self.path / FRAMES_DIR / self.meta.shards[index]

    def shard_offsets(self) -> np.ndarray:
        """Global row index of the first row of each shard (length num_shards + 1)."""
        return np.concatenate([[0], np.cumsum(self.meta.shard_rows)]).astype(np.int64)

    def columns(self) -> list[str]:
        return pq.read_schema(self.shard_path(0)).names

    # -- frames
    def read_shard(
        self, index: int, columns: Sequence[str] | None = None, rows: tuple[int, int] | None = None
    ) -> pa.Table:
        """One frame shard (or its rows ``[start, stop)``, reading only the row groups they lie in).

        Arrow's thread pool is off: on the image column it costs several times the CPU for no gain, and
        callers parallelise over shards with processes anyway.
        """
        path = self.shard_path(index)
        cols = list(columns) if columns else None
        try:
            if rows is None:
                return pq.read_table(path, columns=cols, use_threads=False)
            start, stop = rows
            with pq.ParquetFile(path) as f:
                first, last = start // ROW_GROUP_ROWS, max(start, stop - 1) // ROW_GROUP_ROWS
                table = f.read_row_groups(list(range(first, last + 1)), columns=cols, use_threads=False)
            return table.slice(start - first * ROW_GROUP_ROWS, stop - start)
        except (pa.ArrowException, OSError) as err:
            raise DatasetError(
                f"unreadable shard ({err})", path=path, hint="run `revind info --check`; re-convert the dataset"
            ) from err

    def iter_shards(self, columns: Sequence[str] | None = None) -> Iterator[tuple[int, pa.Table]]:
        for i in range(self.num_shards):
            yield i, self.read_shard(i, columns)

    def iter_batches(
        self, columns: Sequence[str] | None = None, batch_size: int = ROW_GROUP_ROWS
    ) -> Iterator[pa.RecordBatch]:
        """Record batches over all shards in frame order; memory bounded by ``batch_size``."""
        for i in range(self.num_shards):
            with pq.ParquetFile(self.shard_path(i)) as f:
                cols = list(columns) if columns else None
                yield from f.iter_batches(batch_size=batch_size, columns=cols, use_threads=False)

    def read_columns(self, columns: Sequence[str]) -> pa.Table:
        """The named columns of every frame (keep ``image`` out of this for large datasets)."""
        return pa.concat_tables([self.read_shard(i, columns) for i in range(self.num_shards)])

    def read_images(self, rows: Sequence[int] | NDArray[np.integer]) -> list[bytes]:
        """JPEG bytes of the frames at global row indices ``rows`` (reads only their row groups)."""
        wanted = np.asarray(rows, dtype=np.int64)
        offsets = self.shard_offsets()
        out: list[bytes | None] = [None] * len(wanted)
        shard_of = np.searchsorted(offsets, wanted, side="right") - 1
        for shard in np.unique(shard_of):
            sel = np.nonzero(shard_of == shard)[0]
            local = wanted[sel] - offsets[shard]
            with pq.ParquetFile(self.shard_path(int(shard))) as f:
                groups = sorted({int(r) // ROW_GROUP_ROWS for r in local})
                cache = {g: f.read_row_group(g, columns=["image"]).column("image") for g in groups}
            for k, r in zip(sel, local, strict=True):
                out[k] = cache[int(r) // ROW_GROUP_ROWS][int(r) % ROW_GROUP_ROWS].as_py()
        return out  # type: ignore[return-value]

    def decode(
        self, jpeg: bytes, size: tuple[int, int] | None = None, *, reduced: bool = False, interpolation: str = "area"
    ) -> np.ndarray:
        """Decode one frame's JPEG: full size (BGR), or resized to ``size`` (w, h)."""
        if size is None:
            return images.decode(jpeg)
        return images.decode_resized(jpeg, size, interpolation, reduced=reduced, src_size=self.image_size)

    # -- label and reward sets
    def column_set_dir(self, kind: str, name: str) -> Path:
        check_kind(kind)
        check_set_name(name)
        return self.path / kind / name

    def column_set_names(self, kind: str) -> list[str]:
        check_kind(kind)
        root = self.path / kind
        if not root.is_dir():
            return []
        return sorted(
            p.name
            for p in root.iterdir()
            if p.is_dir() and (p / SET_META_FILE).is_file() and not p.name.startswith(".")
        )

    def labels(self) -> list[str]:
        return self.column_set_names("labels")

    def rewards(self) -> list[str]:
        return self.column_set_names("rewards")

    def column_set(self, kind: str, name: str) -> ColumnSet:
        """The committed set ``<kind>/<name>`` (fresh or not: see :meth:`ColumnSet.is_fresh`)."""
        root = self.column_set_dir(kind, name)
        if not (root / SET_META_FILE).is_file():
            have = ", ".join(self.column_set_names(kind)) or "none"
            singular = kind[:-1]
            raise DatasetError(
                f"no {singular} set named {name!r} (have: {have})",
                path=self.path,
                field=f"{kind}/{name}",
                hint=f"create it with `revind {'label' if kind == 'labels' else 'reward'} ...`",
            )
        return ColumnSet.load(root, kind)

    def read_column_set(
        self, kind: str, name: str, columns: Sequence[str] | None = None, shard: int | None = None
    ) -> pa.Table:
        """A label or reward set, row-aligned with the frames. Refuses a set made from other frames."""
        root = self.column_set(kind, name).require_fresh(self, hint="re-run the labeler or reward with --force").path
        idx = range(self.num_shards) if shard is None else [shard]
        tables = [pq.read_table(root / self.meta.shards[i], columns=list(columns) if columns else None) for i in idx]
        return pa.concat_tables(tables)

    def column_set_writer(self, kind: str, name: str, params: dict[str, Any]) -> ColumnSetWriter:
        return ColumnSetWriter(self, kind, name, params)

    def remove_column_set(self, kind: str, name: str) -> None:
        target = self.column_set_dir(kind, name)
        if target.exists():
            trash = target.with_name(f".{target.name}.tmp-removing")
            target.rename(trash)
            shutil.rmtree(trash, ignore_errors=True)

    # -- validation
    def check(self, *, deep: bool = True) -> list[str]:
        """Problems found (empty list = valid): shards, schema, order, fingerprints, column sets."""
        return check_dataset(self, deep=deep)

    def label_counts(self, name: str) -> dict[str, int]:
        """Frames a label set marks positive (value >= 0.5), negative, and NaN (not labelled)."""
        root = self.column_set_dir("labels", name)
        pos = neg = nan = 0
        for shard in self.meta.shards:
            path = root / shard
            if not path.is_file():
                continue
            v = pq.read_table(path, columns=["value"]).column("value").to_numpy(zero_copy_only=False)
            v = v.astype(np.float64)
            finite = np.isfinite(v)
            pos += int((v[finite] >= 0.5).sum())
            neg += int((v[finite] < 0.5).sum())
            nan += int((~finite).sum())
        return {"positive": pos, "negative": neg, "nan": nan}

    def all_nan_columns(self) -> list[str]:
        """Scalar floating-point frame columns with no finite value at all (e.g. no command topic recorded)."""
        names = [
            n
            for n, t in self.meta.columns.items()
            if t in ("double", "float") and n not in ("heading",)  # heading coverage is reported on its own
        ]
        if not names or self.num_frames == 0:
            return []
        found = set(names)
        for _, table in self.iter_shards(names):
            for n in list(found):
                v = table.column(n).to_numpy(zero_copy_only=False).astype(np.float64)
                if np.isfinite(v).any():
                    found.discard(n)
            if not found:
                break
        return [n for n in names if n in found]

    # -- summary for `revind info`
    def info(self) -> dict[str, Any]:
        t = self.read_columns(["traj_id", "lat", "lon", "heading"])
        lat = t.column("lat").to_numpy(zero_copy_only=False)
        heading = t.column("heading").to_numpy(zero_copy_only=False)
        wf = dict(self.meta.world_frame)
        per_traj = wf.pop("trajectories", None) or []
        wf["missing"] = [
            {"traj_id": w.get("traj_id"), "heading_coverage": w.get("heading_coverage"), "reason": w.get("reason")}
            for w in per_traj
            if w.get("reason")
        ]
        sets: dict[str, Any] = {}
        for kind in COLUMN_SET_KINDS:
            sets[kind] = {}
            for name in self.column_set_names(kind):
                column_set = self.column_set(kind, name)
                m = column_set.meta
                sets[kind][name] = {
                    "kind": m.get("labeler") or m.get("spec", {}).get("expression") or m.get("kind"),
                    "fresh": column_set.is_fresh(self),
                }
                if kind == "labels":
                    sets[kind][name]["counts"] = self.label_counts(name)
        return {
            "path": str(self.path),
            "name": self.meta.name,
            "format": self.meta.format,
            "version": self.meta.version,
            "trajectories": self.meta.num_trajectories,
            "frames": self.meta.num_frames,
            "duration_s": round(self.meta.duration_s, 3),
            "shards": self.num_shards,
            "image": self.meta.image,
            "gps_coverage": float(np.isfinite(lat).mean()) if len(lat) else 0.0,
            "heading_coverage": float(np.isfinite(heading).mean()) if len(heading) else 0.0,
            "origin": self.meta.origin,
            "world_frame": wf,
            "columns": self.meta.columns,
            "all_nan_columns": self.all_nan_columns(),
            "labels": sets["labels"],
            "rewards": sets["rewards"],
            "fingerprint": self.fingerprint,
            "sources": len(self.meta.sources),
        }
