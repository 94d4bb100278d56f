"""Names, column types and paths of the dataset format (docs/formats.md describes every field)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow as pa

from datatools.errors import DatasetError

FORMAT_NAME = "revind-dataset"
FORMAT_VERSION = 2
META_FILE = "dataset.json"
FRAMES_DIR = "frames"
COLUMN_SET_KINDS = ("labels", "rewards")
STAGING_DIR = ".staging"
ROW_GROUP_ROWS = 512
DEFAULT_SHARD_ROWS = 8192
DEFAULT_SHARD_BYTES = 256 * 1024 * 1024

REQUIRED_COLUMNS: dict[str, pa.DataType] = {
    "traj_id": pa.string(),
    "step": pa.int32(),
    "timestamp": pa.float64(),
    "image": pa.binary(),
    "lat": pa.float64(),
    "lon": pa.float64(),
    "x": pa.float64(),
    "y": pa.float64(),
    "yaw": pa.float64(),
    "linear_velocity": pa.float32(),
    "angular_velocity": pa.float32(),
    "collision": pa.bool_(),
    "heading": pa.float64(),
    "east": pa.float64(),
    "north": pa.float64(),
}
LABEL_COLUMNS: dict[str, pa.DataType] = {"value": pa.float32(), "confidence": pa.float32()}
REWARD_COLUMNS: dict[str, pa.DataType] = {"reward": pa.float32()}


def shard_name(index: int) -> str:
    return f"part-{index:05d}.parquet"


def read_json(path: Path) -> Any:
    """A JSON file's contents; a damaged file is a DatasetError naming it."""
    try:
        return json.loads(path.read_bytes())
    except json.JSONDecodeError as err:
        raise DatasetError(f"invalid JSON ({err.msg}, line {err.lineno})", path=path) from err
    except UnicodeDecodeError as err:
        raise DatasetError(f"invalid JSON (not UTF-8 at byte {err.start})", path=path) from err
