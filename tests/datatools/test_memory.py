"""A conversion imports no pandas (pyarrow would, to probe its inputs), pandas works as usual afterwards; the glibc
arena limit is set unless the environment sets one."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

PROBE = """
import sys
import numpy as np
import pyarrow as pa
from datatools.memory import release_unused, without_pandas
with without_pandas():
    with without_pandas():  # re-entrant
        pass
    a = pa.array(np.arange(3.0))
    assert a.to_numpy().tolist() == [0.0, 1.0, 2.0]
    assert "pandas" not in sys.modules, "pandas imported inside the block"
    try:
        import pandas  # noqa: F401
    except ImportError:
        pass
    else:
        raise AssertionError("pandas importable inside the block")
release_unused()
import pandas as pd
assert isinstance(pa.table({"x": [1.5]}).to_pandas(), pd.DataFrame)
s = pa.array(pd.Series([1.5, None]))
assert s.null_count == 1, "pyarrow lost its pandas semantics after the block"
print("ok")
"""

CONVERT = """
import sys
from pathlib import Path
from datatools.bags.convert import convert_bags
from tests.datatools.bags.bagfiles import bag_path, make_drive, write_bag
tmp = Path(sys.argv[1])
src = write_bag(make_drive(6.0), bag_path(tmp, "rosbag1"), "rosbag1")
before = "pandas" in sys.modules
report = convert_bags([src], tmp / "ds", progress=False)
assert report.frames > 0
print("pandas imported before:", before, "after:", "pandas" in sys.modules)
"""


def _run(code: str, *args: str) -> str:
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_pandas_is_refused_inside_the_block_and_works_after() -> None:
    pytest.importorskip("pandas")
    assert _run(PROBE).strip().endswith("ok")


def test_a_bag_conversion_imports_no_pandas(tmp_path: Path) -> None:
    pytest.importorskip("pandas")
    out = _run(CONVERT, str(tmp_path)).strip().splitlines()[-1]
    assert out == "pandas imported before: False after: False"


ARENAS = """
from datatools.memory import limit_malloc_arenas, release_unused
print(limit_malloc_arenas(2))
release_unused()
"""


def test_the_arena_limit_is_set_unless_the_environment_names_one() -> None:
    import platform

    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        pytest.skip("glibc's mallopt")
    assert _run(ARENAS).strip() == "True"
    env = {**os.environ, "MALLOC_ARENA_MAX": "4"}
    proc = subprocess.run([sys.executable, "-c", ARENAS], capture_output=True, text=True, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"


def test_arrow_pool_is_scoped_and_yields_to_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    import numpy as np
    import pyarrow as pa

    from datatools.memory import POOL_VARIABLE, arrow_pool

    monkeypatch.delenv(POOL_VARIABLE, raising=False)
    before = pa.default_memory_pool().backend_name
    other = "system" if before != "system" else "mimalloc"
    with arrow_pool(other):
        assert pa.default_memory_pool().backend_name == other
        kept = pa.array(np.arange(1000.0))
    assert pa.default_memory_pool().backend_name == before
    assert kept.sum().as_py() == 499500.0  # a buffer outlives the scope of its pool
    del kept
    monkeypatch.setenv(POOL_VARIABLE, before)
    with arrow_pool(other):
        assert pa.default_memory_pool().backend_name == before
