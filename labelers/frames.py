"""Frame addressing for labels: (traj_id, step) <-> global row, and frame selections.

A selection (``--frames``) is a comma-separated union of:

- ``all``: every frame;
- ``TRAJ`` or ``TRAJ:START-END``: a whole trajectory, or its steps START..END inclusive;
- ``every:N``: every N-th step of each trajectory (steps 0, N, 2N, ...);
- ``random:N`` or ``random:N:SEED``: N frames drawn without replacement (seeded, default 0);
- ``@FILE``: the frames listed in a CSV with ``traj_id`` and ``step`` columns (e.g. ``revind label
  suggest`` output).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from datatools.dataset import Dataset
from labelers.errors import LabelInputError


@dataclass(frozen=True)
class FrameIndex:
    """Where each trajectory's rows are: ``starts[t]`` is the global row of (traj_ids[t], step 0)."""

    traj_ids: list[str]
    starts: NDArray[np.int64]
    lengths: NDArray[np.int64]

    @classmethod
    def of(cls, dataset: Dataset) -> FrameIndex:
        t = dataset.read_columns(["traj_id"]).column("traj_id").to_numpy(zero_copy_only=False)
        if len(t) == 0:
            return cls([], np.zeros(0, np.int64), np.zeros(0, np.int64))
        change = np.nonzero(t[1:] != t[:-1])[0] + 1
        starts = np.concatenate([[0], change]).astype(np.int64)
        lengths = np.diff(np.concatenate([starts, [len(t)]])).astype(np.int64)
        return cls([str(t[i]) for i in starts], starts, lengths)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_pos", {t: i for i, t in enumerate(self.traj_ids)})

    @property
    def num_frames(self) -> int:
        return int(self.lengths.sum())

    def position(self, traj_id: str) -> int | None:
        return self._pos.get(traj_id)  # type: ignore[attr-defined]

    def row(self, traj_id: str, step: int) -> int | None:
        i = self.position(traj_id)
        if i is None or not 0 <= step < self.lengths[i]:
            return None
        return int(self.starts[i] + step)

    def traj_and_step(self, rows: NDArray[np.int64]) -> tuple[list[str], NDArray[np.int64]]:
        pos = np.searchsorted(self.starts, rows, side="right") - 1
        return [self.traj_ids[p] for p in pos], rows - self.starts[pos]

    def traj_of_rows(self) -> NDArray[np.int64]:
        """Trajectory position of every row."""
        return np.repeat(np.arange(len(self.traj_ids)), self.lengths)

    def describe_traj(self, traj_id: str) -> str:
        """Hint text for an unknown trajectory id."""
        sample = ", ".join(self.traj_ids[:3]) + (", ..." if len(self.traj_ids) > 3 else "")
        return f"the dataset's trajectories are {sample}"


def selected_rows(index: FrameIndex, selection: str | None) -> NDArray[np.int64]:
    """Sorted global rows of the frames that ``selection`` names (see the module docstring)."""
    if selection is None or selection.strip() in ("", "all"):
        return np.arange(index.num_frames, dtype=np.int64)
    rows: set[int] = set()
    for raw in selection.split(","):
        item = raw.strip()
        if not item:
            continue
        rows |= set(_select_item(index, item).tolist())
    return np.array(sorted(rows), dtype=np.int64)


def _select_item(index: FrameIndex, item: str) -> NDArray[np.int64]:
    def fail(problem: str, hint: str | None = None) -> LabelInputError:
        return LabelInputError(
            f"{item!r}: {problem}", field="frames", hint=hint or "see `revind label export-tasks --help`"
        )

    if item == "all":
        return np.arange(index.num_frames, dtype=np.int64)
    if item.startswith("@"):
        return _rows_from_csv(index, Path(item[1:]))
    head, _, rest = item.partition(":")
    if head == "every":
        n = _positive_int(rest, fail)
        return np.concatenate(
            [s + np.arange(0, ln, n) for s, ln in zip(index.starts, index.lengths, strict=True)] or [np.zeros(0)]
        ).astype(np.int64)
    if head == "random":
        parts = rest.split(":")
        n = _positive_int(parts[0], fail)
        seed = _positive_int(parts[1], fail, allow_zero=True) if len(parts) > 1 else 0
        rng = np.random.default_rng(seed)
        return rng.choice(index.num_frames, size=min(n, index.num_frames), replace=False).astype(np.int64)
    pos = index.position(head)
    if pos is None:
        raise fail("no such trajectory or selector", hint=index.describe_traj(head) + "; or every:N, random:N, @FILE")
    start, length = int(index.starts[pos]), int(index.lengths[pos])
    if not rest:
        return np.arange(start, start + length, dtype=np.int64)
    a, sep, b = rest.partition("-")
    if not sep:
        raise fail("a step range is START-END")
    lo, hi = _positive_int(a, fail, allow_zero=True), _positive_int(b, fail, allow_zero=True)
    if lo > hi or hi >= length:
        raise fail(f"steps {lo}-{hi} are not within 0..{length - 1}")
    return np.arange(start + lo, start + hi + 1, dtype=np.int64)


def _positive_int(text: str, fail: object, *, allow_zero: bool = False) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < (0 if allow_zero else 1):
        raise fail(f"{text!r} is not a {'non-negative' if allow_zero else 'positive'} integer")  # type: ignore[operator]
    return n


def _rows_from_csv(index: FrameIndex, path: Path) -> NDArray[np.int64]:
    if not path.is_file():
        raise LabelInputError("no such file", path=path, field="frames")
    rows = []
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if not reader.fieldnames or not {"traj_id", "step"} <= set(reader.fieldnames):
            raise LabelInputError("needs traj_id and step columns", path=path, field="line 1")
        for rec in reader:
            line = reader.line_num
            try:
                step = int(rec["step"])
            except (TypeError, ValueError):
                raise LabelInputError(
                    f"{rec['step']!r} is not an integer", path=path, field=f"line {line}: step"
                ) from None
            row = index.row(rec["traj_id"], step)
            if row is None:
                raise LabelInputError(
                    f"no frame ({rec['traj_id']}, {step}) in the dataset", path=path, field=f"line {line}: traj_id"
                )
            rows.append(row)
    return np.array(rows, dtype=np.int64)
