"""A process's resident memory kept to what its data needs.

- :func:`without_pandas`: pyarrow imports pandas (if installed) on its first array conversion or
  ``to_numpy``, only to ask whether an input is a pandas object. Nothing in the toolkit uses pandas, and the
  import is larger than what a streaming conversion holds of its data; while the context is active pandas
  cannot be imported, so pyarrow treats it as absent. An explicit pandas call afterwards (``to_pandas``,
  ``from_pandas``) imports it as usual.
- :func:`release_unused`: memory freed by pyarrow's pool and by ``malloc`` goes back to the system, so a
  stage that allocated much and freed it (a first pass, a least-squares fit) does not raise the peak of the
  stages after it.
- :func:`arrow_pool`: pyarrow's jemalloc pool for a scope. pyarrow's default pool on Linux (mimalloc) keeps
  pages it was given back and hands out huge pages, so what a first pass allocated and freed stays resident
  through the stages after it, more the longer the input; jemalloc returns it.
- :func:`limit_malloc_arenas`: glibc gives threads their own heaps (up to eight per core); memory freed in
  one is not reused by another. A long-running server whose thread pool and reload threads allocate and
  free large objects grows through that; with few arenas the memory freed is reused.

Measured by ``python tests/benchmarks/bench_bags.py --one-trajectory``.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import importlib.abc
import importlib.machinery
import os
import sys
import threading
from collections.abc import Iterator, Sequence
from functools import cache
from types import ModuleType

BLOCKED = "pandas"


class _RefusePandas(importlib.abc.MetaPathFinder):
    """An import finder that refuses pandas and its submodules."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname == BLOCKED or fullname.startswith(BLOCKED + "."):
            raise ModuleNotFoundError(f"No module named {fullname!r} (not imported while converting)", name=fullname)
        return None


_FINDER = _RefusePandas()
_LOCK = threading.Lock()
_depth = 0


@contextlib.contextmanager
def without_pandas() -> Iterator[None]:
    """While active (re-entrant), ``import pandas`` fails, unless pandas was imported already (then nothing
    changes)."""
    global _depth
    with _LOCK:
        active = BLOCKED not in sys.modules
        if active:
            if _depth == 0:
                sys.meta_path.insert(0, _FINDER)
            _depth += 1
    try:
        yield
    finally:
        if active:
            with _LOCK:
                _depth -= 1
                if _depth == 0:
                    with contextlib.suppress(ValueError):
                        sys.meta_path.remove(_FINDER)


POOL_VARIABLE = "ARROW_DEFAULT_MEMORY_POOL"


@contextlib.contextmanager
def arrow_pool(name: str = "jemalloc") -> Iterator[None]:
    """pyarrow allocates from its ``name`` pool (jemalloc, mimalloc, system) while active, then from the
    pool it used before (each buffer returns to the pool it came from). Nothing changes where that pool
    is not built into pyarrow, or where ``ARROW_DEFAULT_MEMORY_POOL`` chose one."""
    import pyarrow as pa

    make = {"jemalloc": pa.jemalloc_memory_pool, "mimalloc": pa.mimalloc_memory_pool, "system": pa.system_memory_pool}
    before = pa.default_memory_pool()
    try:
        pool = None if POOL_VARIABLE in os.environ else make[name]()
    except NotImplementedError:
        pool = None
    if pool is None or pool.backend_name == before.backend_name:
        yield
        return
    pa.set_memory_pool(pool)
    try:
        yield
    finally:
        pa.set_memory_pool(before)


@cache
def _glibc() -> ctypes.CDLL | None:
    """The C library when it is glibc (it has ``malloc_trim`` and ``mallopt``), else None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim.argtypes = [ctypes.c_size_t]
        libc.malloc_trim.restype = ctypes.c_int
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.mallopt.restype = ctypes.c_int
    except (OSError, AttributeError):
        return None
    return libc


M_ARENA_MAX = -8
"""glibc's ``mallopt`` parameter for the most arenas (``MALLOC_ARENA_MAX``)."""


def limit_malloc_arenas(arenas: int) -> bool:
    """At most ``arenas`` glibc heaps for the threads created from now on (call it before starting them);
    an explicit ``MALLOC_ARENA_MAX`` in the environment wins. True when the limit was set."""
    libc = _glibc()
    if libc is None or "MALLOC_ARENA_MAX" in os.environ:
        return False
    return bool(libc.mallopt(M_ARENA_MAX, max(1, int(arenas))))


def release_unused() -> None:
    """Return freed memory to the system: pyarrow's default pool, then the C heap (glibc only)."""
    import pyarrow as pa

    pa.default_memory_pool().release_unused()
    libc = _glibc()
    if libc is not None:
        libc.malloc_trim(0)
