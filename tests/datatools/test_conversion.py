"""The shared conversion driver: source discovery, the origin, and the skip/fail policy, on a small real source."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from datatools import conversion, images
from datatools.conversion import Sink, SourceLayout, find_sources, first_fix
from datatools.dataset import Dataset
from datatools.errors import InputError, RevindError

LAYOUT = SourceLayout(error=InputError, is_file=lambda p: p.suffix == ".src", none_found="no .src files found")


def _touch(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("x")
    return path


def test_find_sources_searches_folders_and_sorts_by_trajectory_id(tmp_path: Path) -> None:
    b = _touch(tmp_path / "a" / "b.src")
    a = _touch(tmp_path / "z" / "deep" / "a.src")
    _touch(tmp_path / "a" / "notes.txt")
    named = _touch(tmp_path / "c.other")  # a named file is taken as it is
    assert find_sources([tmp_path / "a", tmp_path / "z", named], LAYOUT) == [a, b, named]


def test_find_sources_errors_name_the_path(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file or folder"):
        find_sources([tmp_path / "missing"], LAYOUT)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no .src files found"):
        find_sources([tmp_path / "empty"], LAYOUT)
    _touch(tmp_path / "x" / "t.src")
    _touch(tmp_path / "y" / "t.src")
    with pytest.raises(InputError, match="share the trajectory id 't'"):
        find_sources([tmp_path / "x", tmp_path / "y"], LAYOUT)


@dataclass(frozen=True)
class _Source:
    """Items are (trajectory id, frames); an id starting with "bad" fails after writing its first trajectory."""

    entries: tuple[tuple[str, int], ...]
    per_task: int = 1
    kind: str = "test"
    unit: str = "item"

    def items(self) -> Sequence[tuple[str, int]]:
        return self.entries

    def tasks(self, workers: int) -> list[list[tuple[str, int]]]:
        return [list(self.entries[i : i + self.per_task]) for i in range(0, len(self.entries), self.per_task)]

    def fixes(self, item: tuple[str, int]) -> Iterator[tuple[float, float]]:
        if item[0] == "unreadable":
            raise OSError("cannot open")
        yield from [(np.nan, 8.0), (47.0 + len(item[0]), 8.0)]

    def convert(self, item: tuple[str, int], add: Sink) -> str:
        name, n = item
        add(*_trajectory(f"{name}_0", n))
        if name.startswith("bad"):
            raise InputError("breaks after one trajectory", path=name)
        return name

    def name(self, item: tuple[str, int]) -> str:
        return item[0]

    def unreadable(self, item: tuple[str, int], err: Exception) -> RevindError | None:
        return None

    def nothing_converted(self, output: Path) -> RevindError:
        return InputError("nothing converted", path=output)


def _trajectory(traj_id: str, n: int) -> tuple[pa.Table, dict, list[bytes]]:
    jpegs = [images.encode_jpeg(np.zeros((8, 8, 3), np.uint8), 90)] * n
    table = pa.table(
        {
            "traj_id": [traj_id] * n,
            "step": pa.array(np.arange(n, dtype=np.int32)),
            "timestamp": np.arange(n, dtype=np.float64),
            "image": pa.array(jpegs, pa.binary()),
            **{c: np.zeros(n) for c in ("lat", "lon", "x", "y", "yaw")},
            "linear_velocity": np.zeros(n, np.float32),
            "angular_velocity": np.zeros(n, np.float32),
            "collision": np.zeros(n, bool),
        }
    )
    return table, {}, [bytes(32)] * n


def test_first_fix_passes_over_unreadable_items_and_missing_fixes() -> None:
    source = _Source((("unreadable", 1), ("ab", 1)))
    assert first_fix(source, source.items()) == (49.0, 8.0)


def _convert(tmp_path: Path, source: _Source, on_error: str, workers: int = 1) -> conversion.Conversion:
    return conversion.convert(
        source,
        tmp_path / "ds",
        name=None,
        sources=[],
        converter={"kind": "test"},
        on_error=on_error,
        workers=workers,
        progress=False,
    )


@pytest.mark.parametrize("workers", [1, 2])
def test_skip_leaves_out_an_item_that_failed_after_writing(tmp_path: Path, workers: int) -> None:
    done = _convert(tmp_path, _Source((("a", 3), ("bad", 2), ("c", 4))), "skip", workers)
    assert done.infos == ["a", "c"] and done.trajectories == 2 and done.frames == 7
    assert [name for name, _ in done.skipped] == ["bad"] and "breaks after one trajectory" in done.skipped[0][1]
    assert Dataset(tmp_path / "ds").read_columns(["traj_id"]).column("traj_id").unique().to_pylist() == ["a_0", "c_0"]


def test_fail_stops_and_writes_nothing(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="breaks after one trajectory"):
        _convert(tmp_path, _Source((("a", 3), ("bad", 2))), "fail")
    assert not (tmp_path / "ds").exists()


def test_an_item_that_wrote_into_a_shared_segment_cannot_be_skipped(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="breaks after one trajectory"):
        _convert(tmp_path, _Source((("a", 3), ("bad", 2)), per_task=2), "skip")


def test_nothing_converted_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="nothing converted"):
        _convert(tmp_path, _Source((("bad", 2),)), "skip")
