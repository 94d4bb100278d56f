"""Manual labels from a person: interval CSV, per-frame CSV, or a Label Studio JSON export.

Formats (told apart by the file's extension and header):

- interval CSV, header ``traj_id,start_step,end_step,value``: steps START..END inclusive get VALUE;
- per-frame CSV, header ``traj_id,step,value``;
- Label Studio export (``.json``) of image-classification tasks made by ``revind label export-tasks``
  (each task's ``data`` carries ``traj_id`` and ``step``). Both the full JSON export (``annotations``
  with ``choices`` or ``number`` results) and JSON-MIN (the ``choice`` control as a top-level key) are
  read. Choices
  ``yes``/``true``/``1``/``positive``/NAME mean 1, ``no``/``false``/``0``/``negative``/``not NAME`` mean
  0, ``unsure``/``skip`` leave the frame unlabelled; several annotations of one task are averaged;
  cancelled (skipped) annotations are ignored.

VALUE is a number in [0, 1]. Frames without a label stay NaN, never 0. Every error names the file, the
line and the field. A frame labelled twice with different values is an error naming both lines.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from datatools.dataset import Dataset
from labelers.engine import RunResult, run_column_set, slice_rows
from labelers.errors import LabelInputError
from labelers.frames import FrameIndex

VERSION = 1
"""Part of every manual set's parameters: bump it when a change alters labels."""
INTERVAL_HEADER = ("traj_id", "start_step", "end_step", "value")
FRAME_HEADER = ("traj_id", "step", "value")
POSITIVE = {"yes", "true", "1", "positive", "y"}
NEGATIVE = {"no", "false", "0", "negative", "n"}
UNSURE = {"unsure", "skip", "unknown", "?"}
CONTROL_NAME = "choice"
"""The ``<Choices name=...>`` of the labelling config that ``revind label export-tasks`` writes."""


@dataclass(frozen=True)
class LabelEntry:
    """Steps ``start..end`` (inclusive) of ``traj_id`` have ``value``; ``line`` is where the file says so."""

    traj_id: str
    start: int
    end: int
    value: float
    line: int


@dataclass(frozen=True)
class LabelFile:
    path: Path
    format: str
    """``interval-csv``, ``frame-csv`` or ``label-studio``."""
    entries: list[LabelEntry]
    sha256: str


def read_label_file(path: str | Path, name: str) -> LabelFile:
    """Parse ``path`` (format detected); ``name`` is the label's name (a Label Studio choice may be it)."""
    path = Path(path)
    if not path.is_file():
        raise LabelInputError("no such file", path=path, field="from", hint="give a .csv or a Label Studio .json")
    data = path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise LabelInputError("not UTF-8 text", path=path) from err
    if path.suffix.lower() == ".json" or text.lstrip().startswith("["):
        return LabelFile(path, "label-studio", _read_label_studio(text, path, name), digest)
    fmt, entries = _read_csv(text, path)
    return LabelFile(path, fmt, entries, digest)


# ------------------------------------------------------------------------------------------------ CSV


def _read_csv(text: str, path: Path) -> tuple[str, list[LabelEntry]]:
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None:
        raise LabelInputError("empty file", path=path, field="line 1", hint="header traj_id,start_step,end_step,value")
    cols = tuple(h.strip() for h in header)
    need: tuple[str, ...]
    if set(INTERVAL_HEADER) <= set(cols):
        fmt, need = "interval-csv", INTERVAL_HEADER
    elif set(FRAME_HEADER) <= set(cols):
        fmt, need = "frame-csv", FRAME_HEADER
    else:
        raise LabelInputError(
            f"header {','.join(cols)!r} is neither interval nor per-frame",
            path=path,
            field="line 1",
            hint="use traj_id,start_step,end_step,value or traj_id,step,value",
        )
    at = {c: cols.index(c) for c in need}
    entries = []
    for rec in reader:
        line = reader.line_num
        if not rec or all(not c.strip() for c in rec):
            continue
        if len(rec) != len(cols):
            raise LabelInputError(f"{len(rec)} fields, the header has {len(cols)}", path=path, field=f"line {line}")

        def get(col: str, rec: list[str] = rec, line: int = line) -> str:
            value = rec[at[col]].strip()
            if not value:
                raise LabelInputError("empty", path=path, field=f"line {line}: {col}")
            return value

        traj = get("traj_id")
        value = _parse_value(get("value"), path, f"line {line}: value")
        if fmt == "interval-csv":
            start = _parse_step(get("start_step"), path, f"line {line}: start_step")
            end = _parse_step(get("end_step"), path, f"line {line}: end_step")
            if end < start:
                raise LabelInputError(f"end_step {end} < start_step {start}", path=path, field=f"line {line}: end_step")
        else:
            start = end = _parse_step(get("step"), path, f"line {line}: step")
        entries.append(LabelEntry(traj, start, end, value, line))
    return fmt, entries


def _parse_value(text: str, path: Path, where: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and 0 <= v <= 1):
        raise LabelInputError(f"{text!r} is not a number in [0, 1]", path=path, field=where)
    return v


def _parse_step(text: str, path: Path, where: str) -> int:
    try:
        step = int(text)
    except ValueError:
        step = -1
    if step < 0:
        raise LabelInputError(f"{text!r} is not a step (a non-negative integer)", path=path, field=where)
    return step


# --------------------------------------------------------------------------------------- Label Studio


def _json_array_items(text: str, path: Path) -> list[tuple[Any, int]]:
    """Elements of a top-level JSON array, each with the line it starts on (for error messages)."""
    dec = json.JSONDecoder()
    n = len(text)

    def skip(i: int) -> int:
        while i < n and text[i] in " \t\r\n":
            i += 1
        return i

    def line_of(i: int) -> int:
        return text.count("\n", 0, i) + 1

    i = skip(0)
    if i >= n or text[i] != "[":
        raise LabelInputError(
            "not a JSON array of tasks", path=path, field="line 1", hint="export from Label Studio as JSON"
        )
    items: list[tuple[Any, int]] = []
    i = skip(i + 1)
    if i < n and text[i] == "]":
        return items
    while True:
        try:
            obj, end = dec.raw_decode(text, i)
        except json.JSONDecodeError as err:
            raise LabelInputError(f"invalid JSON: {err.msg}", path=path, field=f"line {err.lineno}") from err
        items.append((obj, line_of(i)))
        i = skip(end)
        if i < n and text[i] == ",":
            i = skip(i + 1)
            continue
        if i < n and text[i] == "]":
            return items
        raise LabelInputError("invalid JSON: expected ',' or ']'", path=path, field=f"line {line_of(i)}")


def choice_value(choice: str, name: str) -> float | None:
    """1, 0, or None (unsure) for a Label Studio choice; raises ValueError for anything else."""
    c = choice.strip().lower()
    n = name.lower()
    if c in POSITIVE or c == n:
        return 1.0
    if c in NEGATIVE or c in (f"not {n}", f"not_{n}", f"no {n}", f"no_{n}", f"non-{n}"):
        return 0.0
    if c in UNSURE:
        return None
    raise ValueError(choice)


def _read_label_studio(text: str, path: Path, name: str) -> list[LabelEntry]:
    entries = []
    for k, (task, line) in enumerate(_json_array_items(text, path)):
        where = f"line {line} (task {k})"
        if not isinstance(task, dict):
            raise LabelInputError("a task is not a JSON object", path=path, field=where)
        data = task.get("data", task)
        if not isinstance(data, dict):
            raise LabelInputError("not an object", path=path, field=f"{where}: data")
        for key in ("traj_id", "step"):
            if key not in data:
                raise LabelInputError(
                    "missing",
                    path=path,
                    field=f"{where}: data.{key}",
                    hint="label tasks made by `revind label export-tasks`",
                )
        traj = str(data["traj_id"])
        step = data["step"]
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise LabelInputError(f"{step!r} is not a step", path=path, field=f"{where}: data.step")
        values = _task_values(task, path, where, name)
        if values:
            entries.append(LabelEntry(traj, step, step, float(np.mean(values)), line))
    return entries


def _task_values(task: dict[str, Any], path: Path, where: str, name: str) -> list[float]:
    if "annotations" in task or "completions" in task:
        annotations = task.get("annotations", task.get("completions"))
        if not isinstance(annotations, list):
            raise LabelInputError("not a list", path=path, field=f"{where}: annotations")
        values = []
        for a, ann in enumerate(annotations):
            if not isinstance(ann, dict):
                raise LabelInputError("not an object", path=path, field=f"{where}: annotations[{a}]")
            if ann.get("was_cancelled"):
                continue
            result = ann.get("result", [])
            if not isinstance(result, list):
                raise LabelInputError("not a list", path=path, field=f"{where}: annotations[{a}].result")
            for r, res in enumerate(result):
                field = f"{where}: annotations[{a}].result[{r}]"
                v = _result_value(res, path, field, name)
                if v is not None:
                    values.append(v)
        return values
    # JSON-MIN: each control is a top-level key next to the data fields.
    if CONTROL_NAME not in task:
        return []
    val = task[CONTROL_NAME]
    if isinstance(val, dict) and "choices" in val:
        val = val["choices"]
    values = []
    for choice in val if isinstance(val, list) else [val]:
        if not isinstance(choice, str):
            raise LabelInputError(f"{choice!r} is not a choice", path=path, field=f"{where}: {CONTROL_NAME}")
        try:
            v = choice_value(choice, name)
        except ValueError:
            raise LabelInputError(
                f"choice {choice!r} is neither yes nor no", path=path, field=f"{where}: {CONTROL_NAME}"
            ) from None
        if v is not None:
            values.append(v)
    return values


def _result_value(res: Any, path: Path, field: str, name: str) -> float | None:
    if not isinstance(res, dict):
        raise LabelInputError("not an object", path=path, field=field)
    value = res.get("value")
    if not isinstance(value, dict):
        raise LabelInputError("missing or not an object", path=path, field=f"{field}.value")
    if "choices" in value:
        choices = value["choices"]
        if not isinstance(choices, list) or len(choices) != 1 or not isinstance(choices[0], str):
            raise LabelInputError(
                f"{choices!r}: expected one choice", path=path, field=f"{field}.value.choices", hint="single choice"
            )
        try:
            return choice_value(choices[0], name)
        except ValueError:
            raise LabelInputError(
                f"choice {choices[0]!r} is neither yes nor no",
                path=path,
                field=f"{field}.value.choices",
                hint=f"choices: yes/no, {name}/not {name}, unsure",
            ) from None
    if "number" in value:
        v = value["number"]
        if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= 1:
            raise LabelInputError(f"{v!r} is not a number in [0, 1]", path=path, field=f"{field}.value.number")
        return float(v)
    raise LabelInputError(
        "neither choices nor number", path=path, field=f"{field}.value", hint="an image-classification project"
    )


# ------------------------------------------------------------------------------------------- resolving


def resolve(label_file: LabelFile, index: FrameIndex) -> np.ndarray:
    """Values of every frame (NaN where the file says nothing); every entry is checked against ``index``."""
    values = np.full(index.num_frames, np.nan, np.float32)
    line_of = np.zeros(index.num_frames, np.int64)
    path = label_file.path
    for e in label_file.entries:
        pos = index.position(e.traj_id)
        step_field = "step" if e.start == e.end else "end_step"
        if pos is None:
            raise LabelInputError(
                f"unknown trajectory {e.traj_id!r}",
                path=path,
                field=f"line {e.line}: traj_id",
                hint=index.describe_traj(e.traj_id),
            )
        length = int(index.lengths[pos])
        if e.end >= length:
            raise LabelInputError(
                f"step {e.end} is past the end of {e.traj_id!r} (steps 0..{length - 1})",
                path=path,
                field=f"line {e.line}: {step_field}",
            )
        lo = int(index.starts[pos]) + e.start
        hi = int(index.starts[pos]) + e.end + 1
        seg = values[lo:hi]
        clash = np.isfinite(seg) & (seg != np.float32(e.value))
        if clash.any():
            k = int(np.argmax(clash))
            raise LabelInputError(
                f"step {e.start + k} of {e.traj_id!r} is {seg[k]:g} on line {line_of[lo + k]} and {e.value:g} here",
                path=path,
                field=f"line {e.line}: value",
                hint="give each frame one value",
            )
        values[lo:hi] = e.value
        line_of[lo:hi] = e.line
    return values


def manual_shard(
    dataset_path: str, shard: int, params: dict[str, Any], rows: tuple[int, int] | None = None
) -> pa.Table:
    """Labels of one shard from the label file in ``params`` (checked against its recorded sha256)."""
    ds = Dataset(dataset_path)
    label_file = read_label_file(params["source"], params["name"])
    if label_file.sha256 != params["sha256"]:
        raise LabelInputError("changed while labels were written", path=params["source"], hint="run again")
    values = resolve(label_file, FrameIndex.of(ds))
    offsets = ds.shard_offsets()
    table = pa.table({"value": pa.array(values[offsets[shard] : offsets[shard + 1]], pa.float32())})
    return slice_rows(table, rows)


def run_manual(
    dataset: Dataset,
    name: str,
    source: str | Path,
    *,
    workers: int | None = 1,
    force: bool = False,
    progress: bool | None = None,
) -> RunResult:
    """Write ``labels/<name>/`` from a label file (see the module docstring). Checked fully before writing.

    ``workers`` defaults to 1: the work is a join of a small file with the frame index.
    """
    label_file = read_label_file(source, name)
    values = resolve(label_file, FrameIndex.of(dataset))
    labelled = np.isfinite(values)
    params = {
        "labeler": "manual",
        "version": VERSION,
        "name": name,
        "source": str(Path(source).resolve()),
        "sha256": label_file.sha256,
        "format": label_file.format,
    }
    meta = {
        "labeler": "manual",
        "source": str(source),
        "format": label_file.format,
        "entries": len(label_file.entries),
        "labelled_frames": int(labelled.sum()),
        "positive_frames": int((values[labelled] >= 0.5).sum()),
    }
    return run_column_set(
        dataset, "labels", name, manual_shard, params, meta=meta, workers=workers, force=force, progress=progress
    )
