"""``revind convert gnm``: round trips (real RECON sample, synthetic world), released-layout folders, safety."""

from __future__ import annotations

import pickle
import pickletools
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pytest

from datatools.cli import bundled_recon_sample
from datatools.dataset import Dataset
from datatools.gnm.errors import GnmInputError, UnsafePickleError
from datatools.gnm.export import ExportConfig, export_gnm
from datatools.gnm.importer import convert_gnm, read_trajectory
from datatools.gnm.safe_pickle import dumps_portable, loads_restricted

POSE_COLUMNS = ["traj_id", "step", "x", "y", "yaw", "image", "timestamp", "lat", "lon", "heading", "collision"]


def assert_same_frames(a: Dataset, b: Dataset, columns: list[str]) -> None:
    ta, tb = a.read_columns(columns), b.read_columns(columns)
    for column in columns:
        left, right = ta.column(column), tb.column(column)
        if pa.types.is_floating(left.type):  # NaN == NaN here
            np.testing.assert_array_equal(left.to_numpy(), right.to_numpy(), err_msg=column)
        else:
            assert left.equals(right), column


@pytest.mark.parametrize("workers", [1, 2])
def test_round_trip_real_recon_sample(recon_dataset: Path, tmp_path: Path, workers: int) -> None:
    """Export at the source size then import: the same poses and the same JPEG bytes (RECON's own)."""
    out = tmp_path / "gnm"
    export_gnm(recon_dataset, out, ExportConfig(name="recon", image_size=None, min_length=1), progress=False)
    report = convert_gnm(out, tmp_path / "back", workers=workers, progress=False)
    assert report.restored_extras == report.trajectories == 3
    src, back = Dataset(recon_dataset), Dataset(tmp_path / "back")
    assert_same_frames(src, back, POSE_COLUMNS + ["east", "north"])
    assert back.check() == []
    for f in sorted(bundled_recon_sample().glob("*.hdf5")):
        with h5py.File(f, "r") as h:
            raw = [bytes(b) for b in h["images/rgb_left"][()]]
        rows = np.flatnonzero(np.array(back.read_columns(["traj_id"])["traj_id"].to_pylist()) == f.stem)
        assert back.read_images(rows) == raw


def test_round_trip_synthetic(synth_dataset: tuple[Path, np.ndarray], tmp_path: Path) -> None:
    path, _ = synth_dataset
    out = tmp_path / "gnm"
    export_gnm(path, out, ExportConfig(name="synth", image_size=(160, 120), min_length=1), progress=False)
    report = convert_gnm(out / "synth", tmp_path / "back", progress=False)  # the data folder itself works too
    src, back = Dataset(path), Dataset(tmp_path / "back")
    assert_same_frames(src, back, POSE_COLUMNS)
    assert report.restored_sets == ["label.grass", "reward.grass"]
    assert back.labels() == ["grass"] and back.rewards() == ["grass"] and back.check() == []
    for kind, column in (("labels", "value"), ("rewards", "reward")):
        a = src.read_column_set(kind, "grass", [column]).column(column)
        assert a.equals(back.read_column_set(kind, "grass", [column]).column(column))
    meta = back.column_set("rewards", "grass").meta
    assert meta["spec"] == src.column_set("rewards", "grass").meta["spec"] and "observed" in meta


def test_released_layout_without_extras(tmp_path: Path) -> None:
    """A folder as visualnav-transformer's process_recon.py writes it: poses and images, nothing else."""
    src = sorted(bundled_recon_sample().glob("*.hdf5"))[1]
    folder = tmp_path / "recon" / src.stem
    folder.mkdir(parents=True)
    with h5py.File(src, "r") as h:
        position, yaw = h["jackal/position"][:, :2], h["jackal/yaw"][()]
        for i, b in enumerate(h["images/rgb_left"][()]):
            (folder / f"{i}.jpg").write_bytes(bytes(b))
    (folder / "traj_data.pkl").write_bytes(pickle.dumps({"position": position, "yaw": yaw[:, None]}))
    report = convert_gnm(tmp_path / "recon", tmp_path / "ds", rate_hz=4.0, progress=False)
    assert report.restored_extras == 0
    ds = Dataset(tmp_path / "ds")
    t = ds.read_columns(["x", "y", "yaw", "heading", "lat", "east", "timestamp", "heading_source"])
    np.testing.assert_array_equal(np.stack([t["x"].to_numpy(), t["y"].to_numpy()], axis=1), position)
    np.testing.assert_array_equal(t["heading"].to_numpy(), yaw)
    assert np.isnan(t["lat"].to_numpy()).all() and np.isnan(t["east"].to_numpy()).all()
    np.testing.assert_allclose(np.diff(t["timestamp"].to_numpy()), 0.25)
    assert set(t["heading_source"].to_pylist()) == {"odometry_yaw"}
    info = ds.info()
    assert info["gps_coverage"] == 0.0 and info["world_frame"]["heading_sources"] == {"odometry_yaw": 1}


def test_portable_pickle_loads_in_numpy_1_and_2() -> None:
    """numpy 2 pickles name numpy._core, which numpy 1.x (their loader's) lacks; ours name numpy.array only."""
    data = {"position": np.random.default_rng(0).normal(size=(7, 2)), "yaw": np.linspace(-3, 3, 7)}
    blob = dumps_portable(data)
    names = [arg for op, arg, _ in pickletools.genops(blob) if op.name in ("SHORT_BINUNICODE", "GLOBAL")]
    assert "numpy" in names and "array" in names and not [n for n in names if "core" in str(n)]
    back = pickle.loads(blob)
    for key in data:
        np.testing.assert_array_equal(back[key], data[key])
        assert back[key].dtype == data[key].dtype
    back = loads_restricted(blob)
    np.testing.assert_array_equal(back["position"], data["position"])
    # a pickle written by numpy 1.x (numpy.core.multiarray._reconstruct) is read too
    old = pickle.dumps(data, protocol=2).replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
    assert b"numpy.core.multiarray" in old
    np.testing.assert_array_equal(loads_restricted(old)["yaw"], data["yaw"])


class _RunsCode:
    def __reduce__(self):  # noqa: ANN204
        import os

        return os.system, ("touch pwned",)


def test_a_pickle_that_would_run_code_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    blob = pickle.dumps({"position": np.zeros((3, 2)), "yaw": _RunsCode()})
    with pytest.raises(UnsafePickleError, match="system"):
        loads_restricted(blob)
    folder = tmp_path / "data" / "t"
    folder.mkdir(parents=True)
    (folder / "traj_data.pkl").write_bytes(blob)
    with pytest.raises(UnsafePickleError, match="traj_data.pkl"):
        read_trajectory(folder)
    assert not (tmp_path / "pwned").exists()
    for payload in (
        pickle.dumps({"yaw": np.array([1, 2], dtype=object)}),
        b"cbuiltins\neval\n(S'1+1'\ntR.",
        pickle.dumps({"position": np.zeros((2, 2)), "yaw": np.zeros(2), "x": Path("/")}),
    ):
        with pytest.raises(UnsafePickleError):
            loads_restricted(payload)


def test_bad_pickles_are_input_errors() -> None:
    with pytest.raises(GnmInputError, match="not a readable pickle"):
        loads_restricted(b"not a pickle")
