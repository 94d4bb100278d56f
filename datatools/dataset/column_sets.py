"""Label and reward sets: ``labels/<name>/`` and ``rewards/<name>/``, row-aligned with the frame shards.

:class:`ColumnSet` is a committed set, read from its ``meta.json``; :class:`ColumnSetWriter` writes one shard
by shard (per-shard staging that survives a killed run, then one atomic rename).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa
import pyarrow.parquet as pq

from datatools.atomic import atomic_dir, atomic_write_bytes, atomic_write_json, sweep_stale_siblings
from datatools.dataset.layout import (
    COLUMN_SET_KINDS,
    LABEL_COLUMNS,
    REWARD_COLUMNS,
    ROW_GROUP_ROWS,
    STAGING_DIR,
    read_json,
)
from datatools.errors import DatasetError, RevindError

if TYPE_CHECKING:
    from datatools.dataset.reader import Dataset

SET_META_FILE = "meta.json"
SET_FORMAT = "revind-column-set"
SET_VERSION = 1
"""Sets written before ``meta.json`` named its format carry neither field and are read as version 1."""
READ_VERSIONS = (SET_VERSION,)


class ColumnSetVersionError(DatasetError):
    """A set's ``meta.json`` names a format or a version that this toolkit does not read."""


@dataclass(frozen=True)
class ColumnSet:
    """A committed label or reward set: its directory and its ``meta.json``.

    The fields every set has are typed here; :attr:`meta` keeps the whole file, the labeler's or the
    reward's own fields included. A set is fresh for a dataset when it was made from that dataset's frames.
    """

    path: Path
    kind: str
    name: str
    key: str | None
    params: Any
    frames_fingerprint: str | None
    created_at: str | None
    meta: dict[str, Any]

    @classmethod
    def load(cls, path: Path, kind: str) -> ColumnSet:
        """Read ``path/meta.json``; refuses a file that is not an object or names an unknown format or version."""
        check_kind(kind)
        meta_path = path / SET_META_FILE
        meta = read_json(meta_path)
        if not isinstance(meta, dict):
            raise DatasetError("not a JSON object", path=meta_path, hint=f"re-run the {kind[:-1]} with --force")
        set_format = meta.get("set_format", SET_FORMAT)
        if set_format != SET_FORMAT:
            raise ColumnSetVersionError(
                f"format is {set_format!r}, expected {SET_FORMAT!r}", path=meta_path, field="set_format"
            )
        version = meta.get("set_version", SET_VERSION)
        if version not in READ_VERSIONS:
            raise ColumnSetVersionError(
                f"version {version!r} is not supported (this toolkit reads {SET_VERSION})",
                path=meta_path,
                field="set_version",
                hint=f"re-run the {kind[:-1]} with --force, or use the revind that wrote it",
            )
        return cls(
            path=path,
            kind=kind,
            name=str(meta.get("name") or path.name),
            key=meta.get("key"),
            params=meta.get("params"),
            frames_fingerprint=meta.get("frames_fingerprint"),
            created_at=meta.get("created_at"),
            meta=meta,
        )

    @property
    def labeler(self) -> str | None:
        return self.meta.get("labeler")

    def is_fresh(self, dataset: Dataset) -> bool:
        """True when the set was made from ``dataset``'s frames (its frames fingerprint is the dataset's)."""
        return self.frames_fingerprint == dataset.fingerprint

    def require_fresh(self, dataset: Dataset, hint: str, error: type[RevindError] = DatasetError) -> ColumnSet:
        """This set, or ``error`` naming its directory when it was made from other frames."""
        if not self.is_fresh(dataset):
            raise error(
                "was made from other frames (fingerprint differs)",
                path=self.path,
                field="frames_fingerprint",
                hint=hint,
            )
        return self


def check_kind(kind: str) -> None:
    if kind not in COLUMN_SET_KINDS:
        raise ValueError(f"kind must be one of {COLUMN_SET_KINDS}, not {kind!r}")


def check_set_name(name: str) -> None:
    ok = name and all(c.isalnum() or c in "_-." for c in name) and not name.startswith(".")
    if not ok:
        raise DatasetError(f"invalid set name {name!r}", field="name", hint="use letters, digits, _ - .")


class ColumnSetWriter:
    """Writes a label or reward set shard by shard; resumable; appears atomically on :meth:`commit`.

    Finished shards are staged under ``DATASET/.staging/<kind>/<name>-<key>/`` where ``key`` hashes the
    parameters and the frames fingerprint, so a killed run re-run with the same parameters skips the shards
    it finished, and a run with other parameters never mixes with them.
    """

    def __init__(self, dataset: Dataset, kind: str, name: str, params: dict[str, Any]) -> None:
        check_kind(kind)
        self.dataset = dataset
        self.kind = kind
        self.name = name
        self.params = params
        self.target = dataset.column_set_dir(kind, name)
        key_src = json.dumps({"params": params, "frames": dataset.fingerprint}, sort_keys=True, default=str)
        self.key = hashlib.sha256(key_src.encode()).hexdigest()[:16]
        self.staging = dataset.path / STAGING_DIR / kind / f"{name}-{self.key}"
        self.columns = LABEL_COLUMNS if kind == "labels" else REWARD_COLUMNS

    def is_current(self) -> bool:
        """True when ``target`` exists and was made with the same parameters from the same frames."""
        if not (self.target / SET_META_FILE).is_file():
            return False
        try:
            committed = ColumnSet.load(self.target, self.kind)
        except ColumnSetVersionError:
            raise
        except DatasetError:
            return False  # a damaged set is not current: the run replaces it
        return committed.is_fresh(self.dataset) and committed.key == self.key

    def done_shards(self) -> set[int]:
        if not self.staging.is_dir():
            return set()
        names = {n: i for i, n in enumerate(self.dataset.meta.shards)}
        return {names[p.name] for p in self.staging.iterdir() if p.name in names}

    def write_shard(self, index: int, table: pa.Table) -> None:
        expected = self.dataset.meta.shard_rows[index]
        if table.num_rows != expected:
            raise DatasetError(
                f"{table.num_rows} rows for shard {index}, frames have {expected}",
                path=self.target,
                field=self.dataset.meta.shards[index],
            )
        schema = pa.schema([pa.field(c, t) for c, t in self.columns.items() if c in table.column_names])
        if "value" not in schema.names and "reward" not in schema.names:
            raise ValueError(f"a {self.kind[:-1]} table needs a {list(self.columns)[0]!r} column")
        table = table.select(schema.names).cast(schema)
        self.staging.mkdir(parents=True, exist_ok=True)
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink, row_group_size=ROW_GROUP_ROWS, compression="zstd", write_page_checksum=True)
        atomic_write_bytes(self.staging / self.dataset.meta.shards[index], sink.getvalue().to_pybytes())

    def discard(self) -> None:
        """Throw away the staged shards (a ``--force`` re-run, or parameters that will not be used)."""
        shutil.rmtree(self.staging, ignore_errors=True)

    def commit(self, meta: dict[str, Any], extra_files: dict[str, bytes] | None = None) -> Path:
        """Make the set visible in one rename; ``extra_files`` (name -> bytes, e.g. model weights) go with it."""
        missing = set(range(self.dataset.num_shards)) - self.done_shards()
        if missing:
            raise DatasetError(f"shards {sorted(missing)[:5]} not written", path=self.target)
        full_meta = {
            "set_format": SET_FORMAT,
            "set_version": SET_VERSION,
            **{k: v for k, v in meta.items() if k not in ("set_format", "set_version")},
            "name": self.name,
            "kind": self.kind,
            "params": self.params,
            "key": self.key,
            "frames_fingerprint": self.dataset.fingerprint,
            "shard_fingerprints": self.dataset.meta.shard_fingerprints,
            "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        sweep_stale_siblings(self.target)
        with atomic_dir(self.target, replace=True) as tmp:
            for shard in self.dataset.meta.shards:
                # Same filesystem: hard links make the staging files the final ones without copying.
                src = self.staging / shard
                try:
                    (tmp / shard).hardlink_to(src)
                except OSError:
                    shutil.copy2(src, tmp / shard)
            for name, data in (extra_files or {}).items():
                if name == SET_META_FILE or name in self.dataset.meta.shards or "/" in name or name.startswith("."):
                    raise ValueError(f"extra file name {name!r} is reserved or not a plain name")
                atomic_write_bytes(tmp / name, data)
            atomic_write_json(tmp / SET_META_FILE, full_meta)
        self.discard()
        return self.target
