"""``dataset.json``: the dataset's metadata, validated field by field on load."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from datatools.dataset.layout import FORMAT_NAME, FORMAT_VERSION
from datatools.errors import DatasetError


@dataclass
class DatasetMeta:
    """Contents of ``dataset.json``, validated on load."""

    name: str
    num_frames: int
    num_trajectories: int
    shards: list[str]
    shard_rows: list[int]
    shard_fingerprints: list[str]
    fingerprint: str
    image: dict[str, Any]
    """``{"width", "height", "encoding": "jpeg"}``."""
    columns: dict[str, str]
    """Column name -> Arrow type string."""
    sources: list[str] = field(default_factory=list)
    origin: list[float] | None = None
    """GPS origin [lat, lon] of ``east``/``north``; None when the dataset has no fix at all."""
    world_frame: dict[str, Any] = field(default_factory=dict)
    duration_s: float = 0.0
    created_at: str = ""
    converter: dict[str, Any] = field(default_factory=dict)
    format: str = FORMAT_NAME
    version: int = FORMAT_VERSION

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        return {"format": out.pop("format"), "version": out.pop("version"), **out}

    @classmethod
    def from_json(cls, data: Any, path: Path) -> DatasetMeta:
        if not isinstance(data, dict):
            raise DatasetError("not a JSON object", path=path, hint="re-create the dataset")
        if data.get("format") != FORMAT_NAME:
            raise DatasetError(f"format is {data.get('format')!r}, expected {FORMAT_NAME!r}", path=path, field="format")
        if data.get("version") == 1:
            raise DatasetError(
                "format version 1: its fingerprint covers neither GPS, poses, heading nor collisions, and its world "
                "frame is a single rigid fit",
                path=path,
                field="version",
                hint="convert the source again with `revind convert` (labels and rewards are then made anew)",
            )
        if data.get("version") != FORMAT_VERSION:
            raise DatasetError(
                f"version {data.get('version')!r} is not supported (this toolkit reads {FORMAT_VERSION})",
                path=path,
                field="version",
                hint="convert the source again with this version of revind",
            )
        required = ("name", "num_frames", "num_trajectories", "shards", "shard_rows", "fingerprint", "image")
        for key in required:
            if key not in data:
                raise DatasetError("missing", path=path, field=key, hint="re-create the dataset")
        known = {f for f in cls.__dataclass_fields__}
        kwargs = {k: v for k, v in data.items() if k in known}
        kwargs.setdefault("shard_fingerprints", [""] * len(data["shards"]) if isinstance(data["shards"], list) else [])
        kwargs.setdefault("columns", {})
        _check_meta_types(kwargs, path)
        meta = cls(**kwargs)
        if len(meta.shards) != len(meta.shard_rows) or sum(meta.shard_rows) != meta.num_frames:
            raise DatasetError("shard list and row counts disagree with num_frames", path=path, field="shards")
        if len(meta.shard_fingerprints) != len(meta.shards):
            raise DatasetError("one fingerprint per shard expected", path=path, field="shard_fingerprints")
        return meta


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check_meta_types(d: dict[str, Any], path: Path) -> None:
    """The types dataset.json's fields must have (a damaged file fails here with its field named)."""

    def bad(key: str, what: str) -> DatasetError:
        return DatasetError(f"must be {what}", path=path, field=key, hint="re-create the dataset")

    for key in ("num_frames", "num_trajectories"):
        if not _is_int(d[key]) or d[key] < 0:
            raise bad(key, "a non-negative integer")
    for key in ("name", "fingerprint"):
        if not isinstance(d[key], str):
            raise bad(key, "a string")
    shards = d["shards"]
    if not isinstance(shards, list) or not all(
        isinstance(s, str) and s and "/" not in s and "\\" not in s and not s.startswith(".") for s in shards
    ):
        raise bad("shards", "a list of shard file names in frames/")
    if len(set(shards)) != len(shards):
        raise bad("shards", "a list of distinct shard names")
    if not isinstance(d["shard_rows"], list) or not all(_is_int(r) and r >= 0 for r in d["shard_rows"]):
        raise bad("shard_rows", "a list of non-negative integers")
    if not isinstance(d["shard_fingerprints"], list) or not all(isinstance(f, str) for f in d["shard_fingerprints"]):
        raise bad("shard_fingerprints", "a list of strings")
    image = d["image"]
    if not isinstance(image, dict) or not all(_is_int(image.get(k)) and image[k] > 0 for k in ("width", "height")):
        raise bad("image", "an object with positive integer width and height")
    for key, kind, what in (
        ("columns", dict, "an object"),
        ("world_frame", dict, "an object"),
        ("converter", dict, "an object"),
        ("sources", list, "a list"),
    ):
        if key in d and not isinstance(d[key], kind):
            raise bad(key, what)
    origin = d.get("origin")
    if origin is not None and not (
        isinstance(origin, list) and len(origin) == 2 and all(isinstance(v, int | float) for v in origin)
    ):
        raise bad("origin", "[lat, lon] or null")
    if "duration_s" in d and not isinstance(d["duration_s"], int | float):
        raise bad("duration_s", "a number")


# ------------------------------------------------------------------------------------------- the writer


def summarise_world_frame(stats: list[dict[str, Any]]) -> dict[str, Any]:
    """Dataset-level summary of the per-trajectory world-frame summaries (:mod:`datatools.world_frame`)."""
    if not stats:
        return {}
    frames = sum(int(s.get("frames", 0)) for s in stats)
    with_heading = sum(float(s.get("heading_coverage", 0.0)) * int(s.get("frames", 0)) for s in stats)
    reasons: dict[str, int] = {}
    for s in stats:
        if s.get("reason"):
            key = str(s["reason"]).split(" (")[0]
            reasons[key] = reasons.get(key, 0) + 1
    residuals = [s["fused_residual_m"] for s in stats if s.get("fused_residual_m") is not None]
    sources: dict[str, int] = {}
    for s in stats:
        sources[s.get("source", "none")] = sources.get(s.get("source", "none"), 0) + 1
    return {
        "heading_coverage": round(with_heading / frames, 4) if frames else 0.0,
        "heading_sources": sources,
        "trajectories_with_heading": sum(1 for s in stats if s.get("heading_coverage", 0) > 0),
        "trajectories_without_heading": sum(1 for s in stats if not s.get("heading_coverage", 0)),
        "missing_reasons": reasons,
        "fused_residual_m": {
            "median": float(np.median(residuals)) if residuals else None,
            "max": float(np.max(residuals)) if residuals else None,
        },
        "trajectories": stats,
    }


# ----------------------------------------------------------------------------------- the dataset class
