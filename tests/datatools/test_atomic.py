"""datatools.atomic: a memmapped .npy appears whole or not at all."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from datatools.atomic import atomic_npy


def test_atomic_npy_appears_only_when_the_block_succeeds(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "x.npy"
    with pytest.raises(RuntimeError), atomic_npy(target, np.float32, (3, 2)) as out:
        out[:] = 1.0
        raise RuntimeError("killed half way")
    assert not target.exists() and list(target.parent.iterdir()) == []
    with atomic_npy(target, np.float32, (3, 2)) as out:
        out[:] = np.arange(6).reshape(3, 2)
    np.testing.assert_array_equal(np.load(target), np.arange(6).reshape(3, 2))
    assert [p.name for p in target.parent.iterdir()] == ["x.npy"]
