"""The ReViND dataset format, version 2: one package owns its paths (docs/formats.md describes every field).

A dataset is a directory::

    DATASET/
      dataset.json                      DatasetMeta                      (metadata)
      frames/part-00000.parquet ...     one row per frame, sorted by (traj_id, step), bounded shards
      labels/<name>/part-*.parquet      row-aligned with the frame shards, + meta.json (column_sets)
      rewards/<name>/part-*.parquet     likewise

Nothing outside this package builds these paths. Frame shards are written by :class:`DatasetWriter`
(streaming, atomic; writers); the directory is read through :class:`Dataset` (reader) and checked by
:func:`check_dataset` (checker); label and reward sets are :class:`ColumnSet` and written by
:class:`ColumnSetWriter` (column_sets). The frames fingerprint is :class:`FramesHasher` (fingerprint).
"""

from datatools.dataset.checker import check_column_set, check_dataset
from datatools.dataset.column_sets import (
    SET_FORMAT,
    SET_META_FILE,
    SET_VERSION,
    ColumnSet,
    ColumnSetVersionError,
    ColumnSetWriter,
)
from datatools.dataset.fingerprint import UNHASHED_COLUMNS, FramesHasher, image_digests
from datatools.dataset.layout import (
    COLUMN_SET_KINDS,
    DEFAULT_SHARD_BYTES,
    DEFAULT_SHARD_ROWS,
    FORMAT_NAME,
    FORMAT_VERSION,
    FRAMES_DIR,
    LABEL_COLUMNS,
    META_FILE,
    REQUIRED_COLUMNS,
    REWARD_COLUMNS,
    ROW_GROUP_ROWS,
    STAGING_DIR,
    shard_name,
)
from datatools.dataset.metadata import DatasetMeta
from datatools.dataset.reader import Dataset
from datatools.dataset.writers import DatasetWriter, SegmentResult, ShardSequenceWriter

__all__ = [
    "COLUMN_SET_KINDS",
    "DEFAULT_SHARD_BYTES",
    "DEFAULT_SHARD_ROWS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "FRAMES_DIR",
    "LABEL_COLUMNS",
    "META_FILE",
    "REQUIRED_COLUMNS",
    "REWARD_COLUMNS",
    "ROW_GROUP_ROWS",
    "SET_FORMAT",
    "SET_META_FILE",
    "SET_VERSION",
    "STAGING_DIR",
    "UNHASHED_COLUMNS",
    "ColumnSet",
    "ColumnSetVersionError",
    "ColumnSetWriter",
    "Dataset",
    "DatasetMeta",
    "DatasetWriter",
    "FramesHasher",
    "SegmentResult",
    "ShardSequenceWriter",
    "check_column_set",
    "check_dataset",
    "image_digests",
    "shard_name",
]
