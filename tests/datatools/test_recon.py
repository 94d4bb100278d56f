"""RECON converter: the real sample converts exactly; the timestamps are the right ones; bad input."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from datatools.dataset import Dataset
from datatools.errors import InputError, OutputExistsError
from datatools.recon import convert_recon, step_times
from tests.datatools.recon_files import SAMPLE, SAMPLE_FILES, write_recon_file


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "revind", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.fixture(scope="module")
def sample_dataset(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    out = tmp_path_factory.mktemp("recon") / "ds"
    convert_recon([SAMPLE], out, workers=2, progress=False)
    return Dataset(out)


def test_real_sample_converts_exactly(sample_dataset: Dataset) -> None:
    ds = sample_dataset
    assert ds.meta.num_trajectories == 3
    assert ds.num_frames == 42
    assert ds.check() == []
    table = ds.read_columns(["traj_id", "step", "lat", "lon", "x", "y", "yaw", "image", "collision", "timestamp"])
    for f in SAMPLE_FILES:
        rows = table.filter(table.column("traj_id").to_numpy(zero_copy_only=False) == f.stem)
        with h5py.File(f, "r") as h:
            n = len(h["jackal/yaw"])
            assert rows.num_rows == n
            np.testing.assert_array_equal(rows.column("step").to_numpy(), np.arange(n))
            ll = h["gps/latlong"][()]
            np.testing.assert_array_equal(rows.column("lat").to_numpy(), ll[:, 0])
            np.testing.assert_array_equal(rows.column("lon").to_numpy(), ll[:, 1])
            pos = h["jackal/position"][()]
            np.testing.assert_array_equal(rows.column("x").to_numpy(), pos[:, 0])
            np.testing.assert_array_equal(rows.column("y").to_numpy(), pos[:, 1])
            np.testing.assert_array_equal(rows.column("yaw").to_numpy(), h["jackal/yaw"][()])
            np.testing.assert_array_equal(
                rows.column("collision").to_numpy(zero_copy_only=False), h["collision/any"][()]
            )
            src = [bytes(b) for b in h["images/rgb_left"][()]]
            assert rows.column("image").to_pylist() == src
            np.testing.assert_array_equal(rows.column("timestamp").to_numpy(), h.attrs["aligning_times"][1 : n + 1])


def test_right_camera(tmp_path: Path) -> None:
    convert_recon([SAMPLE_FILES[0]], tmp_path / "ds", camera="right", progress=False, workers=1)
    with h5py.File(SAMPLE_FILES[0], "r") as h:
        expected = [bytes(b) for b in h["images/rgb_right"][()]]
    assert Dataset(tmp_path / "ds").read_columns(["image"]).column("image").to_pylist() == expected


def test_aligning_times_entries_one_to_t_are_the_steps() -> None:
    """Kinematics decide: displacement ~ speed x dt fits best with entries 1..T (see datatools/recon.py)."""
    errors = {0: 0.0, 1: 0.0, 2: 0.0}
    for f in SAMPLE_FILES[1:]:  # the 3-step file is too short to tell
        with h5py.File(f, "r") as h:
            a = h.attrs["aligning_times"]
            n = len(h["jackal/yaw"])
            assert len(a) == n + 2
            pos = h["jackal/position"][:, :2]
            speed = h["jackal/linear_velocity"][()]
        dist = np.linalg.norm(np.diff(pos, axis=0), axis=1)
        for off in errors:
            dt = np.diff(a[off : off + n])
            errors[off] += float(np.abs(dist - speed[:-1] * dt).mean())
    assert errors[1] < errors[0] and errors[1] < errors[2]
    a = np.arange(7.0)
    np.testing.assert_array_equal(step_times(a, 5, Path("f")), a[1:6])
    with pytest.raises(InputError, match="aligning_times"):
        step_times(a, 3, Path("f"))


def test_gps_not_fixed_gives_nan(tmp_path: Path) -> None:
    f = write_recon_file(tmp_path / "a.hdf5", 20)
    with h5py.File(f, "a") as h:
        fixed = h["gps/is_fixed"][()]
        fixed[5:8] = False
        h["gps/is_fixed"][...] = fixed
    convert_recon([f], tmp_path / "ds", progress=False, workers=1)
    t = Dataset(tmp_path / "ds").read_columns(["lat", "lon", "east", "north", "heading", "gps_is_fixed"])
    lat = t.column("lat").to_numpy()
    assert np.isnan(lat[5:8]).all() and np.isfinite(np.delete(lat, [5, 6, 7])).all()
    # the fused position bridges the dropout with the odometry, where the trajectory has a world heading
    heading = t.column("heading").to_numpy()
    assert np.isfinite(heading).all()
    assert np.isfinite(t.column("east").to_numpy()[5:8]).all()


def test_folders_are_searched_recursively_and_sorted(tmp_path: Path) -> None:
    (tmp_path / "src" / "deep").mkdir(parents=True)
    write_recon_file(tmp_path / "src" / "deep" / "b_r01.hdf5", 12, seed=1)
    write_recon_file(tmp_path / "src" / "a_r01.hdf5", 15, seed=2)
    report = convert_recon([tmp_path / "src"], tmp_path / "ds", progress=False, workers=2)
    assert (report.trajectories, report.frames) == (2, 27)
    t = Dataset(tmp_path / "ds").read_columns(["traj_id"])
    assert t.column("traj_id").to_pylist() == ["a_r01"] * 15 + ["b_r01"] * 12


# ------------------------------------------------------------------------------------------ bad input


def _bad_files(tmp: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, text the one-line error must contain)."""
    files: dict[str, tuple[Path, str]] = {}
    good = write_recon_file(tmp / "good.hdf5", 10)
    trunc = tmp / "truncated.hdf5"
    trunc.write_bytes(good.read_bytes()[:3000])
    files["truncated"] = (trunc, "truncated.hdf5")
    text = tmp / "notes.hdf5"
    text.write_text("not an hdf5 file\n")
    files["not_hdf5"] = (text, "not a readable HDF5")
    files["missing_key"] = (write_recon_file(tmp / "missing.hdf5", 10, drop=("jackal/yaw",)), "jackal/yaw")
    files["lengths"] = (write_recon_file(tmp / "lengths.hdf5", 10, lengths={"gps/latlong": 7}), "gps/latlong")
    files["empty"] = (write_recon_file(tmp / "empty.hdf5", 0), "empty trajectory")
    files["not_jpeg"] = (
        write_recon_file(tmp / "png.hdf5", 10, image_override={3: b"\x89PNG\r\n\x1a\n" + b"x" * 100}),
        "step 3 is not a JPEG",
    )
    good.unlink()
    return files


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, str]]:
    return _bad_files(tmp_path_factory.mktemp("bad"))


@pytest.mark.parametrize("case", ["truncated", "not_hdf5", "missing_key", "lengths", "empty", "not_jpeg"])
def test_bad_input_is_one_clear_line(case: str, bad_files: dict, tmp_path: Path) -> None:
    path, needle = bad_files[case]
    out = tmp_path / "ds"
    proc = run_cli("convert", "recon", str(path), "-o", str(out), "--workers", "1")
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0] and str(path.name) in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ds")], "debris left beside the output"


def test_debug_shows_the_traceback(bad_files: dict, tmp_path: Path) -> None:
    path, _ = bad_files["missing_key"]
    proc = run_cli("--debug", "convert", "recon", str(path), "-o", str(tmp_path / "ds"))
    assert proc.returncode != 0 and "Traceback" in proc.stderr


def test_on_error_skip_converts_the_rest(bad_files: dict, tmp_path: Path) -> None:
    good = write_recon_file(tmp_path / "fine_r01.hdf5", 9)
    sources = [str(p) for p, _ in bad_files.values()] + [str(good)]
    proc = run_cli("convert", "recon", *sources, "-o", str(tmp_path / "ds"), "--on-error", "skip", "--json")
    assert proc.returncode == 0, proc.stderr
    import json

    report = json.loads(proc.stdout)
    assert report["trajectories"] == 1 and report["frames"] == 9
    assert len(report["skipped"]) == len(bad_files)
    assert all(s["reason"] for s in report["skipped"])


def test_existing_output_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(OutputExistsError):
        convert_recon([SAMPLE_FILES[0]], out, progress=False)
    proc = run_cli("convert", "recon", str(SAMPLE_FILES[0]), "-o", str(out))
    assert proc.returncode != 0 and "output exists" in proc.stderr and "Traceback" not in proc.stderr
    assert (out / "keep.txt").read_text() == "mine"


def test_sigkill_leaves_nothing_and_rerun_works(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    for i in range(40):
        write_recon_file(src / f"t{i:03d}_r01.hdf5", 60, seed=i)
    out = tmp_path / "ds"
    proc = subprocess.Popen(
        [sys.executable, "-m", "revind", "convert", "recon", str(src), "-o", str(out), "--workers", "1"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.time() + 60
    while time.time() < deadline and not [p for p in tmp_path.iterdir() if p.name.startswith(".ds.tmp-")]:
        time.sleep(0.02)
    time.sleep(0.3)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    report = convert_recon([src], out, progress=False, workers=2)
    assert report.frames == 40 * 60
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ds.tmp-")]
    assert Dataset(out).check() == []
