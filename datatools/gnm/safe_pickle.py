"""``traj_data.pkl``: written portably, read with an unpickler that cannot run code.

Writing: numpy 2 pickles arrays as ``numpy._core.multiarray._reconstruct``, a module numpy 1.x lacks,
and ``visualnav-transformer`` runs on Python 3.8 with numpy 1.x. Arrays are therefore pickled as a call
of ``numpy.array(values, dtype)``, which every numpy version reads back to the same values and dtype.

Reading: a pickle can name any importable callable, so a pickle from the internet can run code.
:class:`RestrictedUnpickler` resolves only the few globals that plain numpy arrays need (both numpy 1.x
and 2.x spellings) and refuses every other one; the loaded object must then be a dict of plain containers,
numbers and non-object numpy arrays.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from numpy._core import multiarray, numeric

from datatools.gnm.errors import GnmInputError, UnsafePickleError

PICKLE_PROTOCOL = 4  # Python 3.8, the loader's interpreter, reads protocols up to 5; 4 is its default

_ALLOWED_GLOBALS: dict[tuple[str, str], Any] = {
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("numpy", "array"): np.array,
    ("numpy.core.multiarray", "_reconstruct"): multiarray._reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): multiarray._reconstruct,
    ("numpy.core.multiarray", "scalar"): multiarray.scalar,
    ("numpy._core.multiarray", "scalar"): multiarray.scalar,
    ("numpy.core.numeric", "_frombuffer"): numeric._frombuffer,  # type: ignore[attr-defined]  # private, not in numpy's stubs
    ("numpy._core.numeric", "_frombuffer"): numeric._frombuffer,  # type: ignore[attr-defined]  # private, not in numpy's stubs
    ("builtins", "bytearray"): bytearray,
    ("_codecs", "encode"): None,  # filled below: protocol-2 pickles of bytes go through it
}


def _codecs_encode(text: str, encoding: str = "utf-8") -> bytes:
    if encoding not in ("latin1", "latin-1"):
        raise UnsafePickleError(f"codecs.encode with encoding {encoding!r} is not allowed", field="traj_data.pkl")
    return text.encode("latin-1")


_ALLOWED_GLOBALS[("_codecs", "encode")] = _codecs_encode


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that builds dicts, lists, tuples, numbers, strings, bytes and numpy arrays only."""

    def find_class(self, module: str, name: str) -> Any:
        found = _ALLOWED_GLOBALS.get((module, name))
        if found is None:
            raise UnsafePickleError(
                f"refers to {module}.{name}, which is not a plain numpy array or container",
                field="traj_data.pkl",
                hint="a pickle that names other code could run it; only numpy arrays and dicts are read",
            )
        return found

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError("uses persistent ids", field="traj_data.pkl", hint="not a plain pickle")


def _check_plain(obj: Any, depth: int = 0) -> None:
    if depth > 8:
        raise UnsafePickleError("is nested too deeply", field="traj_data.pkl")
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise UnsafePickleError("holds an object array", field="traj_data.pkl", hint="expected float arrays")
    elif isinstance(obj, dict):
        for key, value in obj.items():
            _check_plain(key, depth + 1)
            _check_plain(value, depth + 1)
    elif isinstance(obj, list | tuple):
        for value in obj:
            _check_plain(value, depth + 1)
    elif not isinstance(obj, str | bytes | bytearray | int | float | bool | np.generic | type(None)):
        raise UnsafePickleError(f"holds a {type(obj).__name__}", field="traj_data.pkl")


def loads_restricted(data: bytes) -> Any:
    """Unpickle ``data`` with :class:`RestrictedUnpickler`; refuse anything but plain values."""
    try:
        obj = RestrictedUnpickler(io.BytesIO(data)).load()
    except UnsafePickleError:
        raise
    except Exception as err:  # noqa: BLE001 - a corrupt pickle is a user error, never a traceback
        raise GnmInputError(f"is not a readable pickle ({type(err).__name__}: {err})", field="traj_data.pkl") from err
    _check_plain(obj)
    return obj


def load_traj_data(path: Path) -> dict[str, Any]:
    """The dict of one ``traj_data.pkl``, read safely; errors name the file."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise GnmInputError(f"cannot be read ({err.strerror})", path=path) from err
    try:
        obj = loads_restricted(data)
    except GnmInputError as err:
        raise type(err)(err.problem, path=path, hint=err.hint) from err
    if not isinstance(obj, dict):
        raise GnmInputError(
            f"holds a {type(obj).__name__}, expected a dict with 'position' and 'yaw'",
            path=path,
            hint="process the data with visualnav-transformer's scripts or `revind export gnm`",
        )
    return obj


class _PortablePickler(pickle.Pickler):
    def reducer_override(self, obj: Any) -> Any:
        if isinstance(obj, np.ndarray):
            if obj.dtype.hasobject:
                raise TypeError("object arrays are not written")
            return np.array, (obj.tolist(), obj.dtype.str)
        return NotImplemented


def dumps_portable(obj: Any) -> bytes:
    """Pickle ``obj`` (dicts of arrays) so that numpy 1.x and 2.x load the same arrays."""
    buf = io.BytesIO()
    _PortablePickler(buf, protocol=PICKLE_PROTOCOL).dump(obj)
    return buf.getvalue()
