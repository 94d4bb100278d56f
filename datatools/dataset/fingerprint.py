"""The frames fingerprint: every frame column but :data:`UNHASHED_COLUMNS`, independent of chunking.

Version 1 datasets fingerprinted only traj_id, step, timestamp and image; they are refused on load.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc


def image_digests(jpegs: Sequence[bytes]) -> list[bytes]:
    """SHA-256 of each image; converters compute these in their worker processes."""
    return [hashlib.sha256(b).digest() for b in jpegs]


def _column_parts(values: pa.ChunkedArray | pa.Array, prefix: str = "") -> list[tuple[str, bytes]]:
    """Canonical bytes of one column's values as named parts (validity, list lengths, values), each of which
    concatenates over consecutive runs of rows, so a hash of the parts does not depend on the chunking."""
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks() if values.num_chunks != 1 else values.chunk(0)
    kind = values.type
    valid = pc.is_valid(values).to_numpy(zero_copy_only=False).astype(np.uint8)
    parts: list[tuple[str, bytes]] = [(prefix + "valid", valid.tobytes())]
    if pa.types.is_fixed_size_list(kind) or pa.types.is_list(kind) or pa.types.is_large_list(kind):
        if not pa.types.is_fixed_size_list(kind):
            lengths = pc.list_value_length(values).fill_null(0).to_numpy(zero_copy_only=False).astype("<i8")
            parts.append((prefix + "length", lengths.tobytes()))
        return parts + _column_parts(pc.list_flatten(values), prefix + "item.")
    if pa.types.is_binary(kind) or pa.types.is_large_binary(kind):
        data = b"".join(image_digests([b or b"" for b in values.to_pylist()]))
    elif pa.types.is_string(kind) or pa.types.is_large_string(kind):
        data = b"".join((v or "").encode() + b"\0" for v in values.to_pylist())
    elif pa.types.is_boolean(kind):
        data = values.fill_null(False).to_numpy(zero_copy_only=False).astype(np.uint8).tobytes()
    elif pa.types.is_floating(kind):
        a = values.fill_null(0).to_numpy(zero_copy_only=False).astype("<f8")
        data = np.where(np.isnan(a), np.nan, a).tobytes()
    elif pa.types.is_integer(kind):
        data = values.fill_null(0).to_numpy(zero_copy_only=False).astype("<i8").tobytes()
    else:
        data = b"".join(json.dumps(v, default=str).encode() + b"\0" for v in values.to_pylist())
    return [*parts, (prefix + "values", data)]


UNHASHED_COLUMNS = ("source_file",)
"""Provenance, not content: the same recording in another container or under another name hashes the same."""


class FramesHasher:
    """Fingerprint of a run of frames over every frame column but :data:`UNHASHED_COLUMNS` (format version 2).

    One hash stream per column (named, so adding, removing or renaming a column changes the result), each fed
    the column's canonical bytes; the result does not depend on how the rows were chunked. The image column is
    hashed through its images' SHA-256, which converters compute in their workers.
    """

    def __init__(self) -> None:
        self._streams: dict[str, Any] = {}

    def update(self, table: pa.Table, digests: Sequence[bytes] | None = None) -> None:
        for name in table.column_names:
            if name in UNHASHED_COLUMNS:
                continue
            if name == "image":
                if digests is None:
                    digests = image_digests(table.column(name).to_pylist())
                parts = [("values", b"".join(digests))]
            else:
                parts = _column_parts(table.column(name))
            for part, data in parts:
                key = f"{name}/{part}"
                self._streams.setdefault(key, hashlib.sha256(key.encode() + b"\0")).update(data)

    def hexdigest(self) -> str:
        return hashlib.sha256(b"".join(self._streams[k].digest() for k in sorted(self._streams))).hexdigest()
