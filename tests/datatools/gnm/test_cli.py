"""The GNM commands through ``revind``: bad input is one line naming the file and the problem, exit 1."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

from revind.cli import main


@pytest.fixture(scope="module")
def good_folder(recon_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("gnm-cli") / "gnm"
    code = main(["export", "gnm", str(recon_dataset), "-o", str(out), "--name", "recon", "--min-length", "1"])
    assert code == 0
    return out / "recon"


def _copy_one(good: Path, tmp_path: Path) -> Path:
    """A data folder holding one trajectory of ``good``, without our extras (as released datasets are)."""
    src = sorted(p for p in good.iterdir() if p.is_dir())[1]
    dst = tmp_path / "data" / src.name
    shutil.copytree(src, dst)
    for extra in dst.glob("revind*"):
        extra.unlink()
    return dst


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _break_missing_image(traj: Path) -> Path:
    (traj / "5.jpg").unlink()
    return traj / "5.jpg"


def _break_lengths(traj: Path) -> Path:
    data = pickle.loads((traj / "traj_data.pkl").read_bytes())
    data["yaw"] = data["yaw"][:-2]
    (traj / "traj_data.pkl").write_bytes(pickle.dumps(data))
    return traj / "traj_data.pkl"


def _break_not_a_dict(traj: Path) -> Path:
    (traj / "traj_data.pkl").write_bytes(pickle.dumps([np.zeros((3, 2)), np.zeros(3)]))
    return traj / "traj_data.pkl"


def _break_no_yaw(traj: Path) -> Path:
    (traj / "traj_data.pkl").write_bytes(pickle.dumps({"position": np.zeros((25, 2))}))
    return traj / "traj_data.pkl"


def _break_not_jpeg(traj: Path) -> Path:
    (traj / "3.jpg").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    return traj / "3.jpg"


def _break_runs_code(traj: Path) -> Path:
    (traj / "traj_data.pkl").write_bytes(b"cos\nsystem\n(S'touch pwned'\ntR.")
    return traj / "traj_data.pkl"


def _break_truncated_pickle(traj: Path) -> Path:
    blob = (traj / "traj_data.pkl").read_bytes()
    (traj / "traj_data.pkl").write_bytes(blob[: len(blob) // 2])
    return traj / "traj_data.pkl"


@pytest.mark.parametrize(
    ("breaker", "problem"),
    [
        (_break_missing_image, "missing"),
        (_break_lengths, "position has 25 rows but yaw has 23"),
        (_break_not_a_dict, "holds a list, expected a dict"),
        (_break_no_yaw, "has no 'yaw'"),
        (_break_not_jpeg, "is not a JPEG"),
        (_break_runs_code, "refers to os.system"),
        (_break_truncated_pickle, "not a readable pickle"),
    ],
)
def test_bad_input_is_one_line(
    good_folder: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    breaker: object,
    problem: str,
) -> None:
    monkeypatch.chdir(tmp_path)
    traj = _copy_one(good_folder, tmp_path)
    bad_file = breaker(traj)  # type: ignore[operator]
    code, _, err = _run(capsys, "convert", "gnm", str(tmp_path / "data"), "-o", str(tmp_path / "ds"))
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"revind: error: {bad_file}") and problem in lines[0], lines[0]
    assert "Traceback" not in err and not (tmp_path / "ds").exists() and not (tmp_path / "pwned").exists()


def test_skip_bad_trajectories(good_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    shutil.copytree(good_folder, data)
    bad = sorted(p for p in data.iterdir() if p.is_dir())[0]
    (bad / "0.jpg").unlink()
    code, out, err = _run(capsys, "convert", "gnm", str(data), "-o", str(tmp_path / "ds"), "--on-error", "skip")
    assert code == 0 and "2 trajectories" in out and f"skipped {bad}" in err


def test_not_a_data_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "empty").mkdir()
    code, _, err = _run(capsys, "convert", "gnm", str(tmp_path / "empty"), "-o", str(tmp_path / "ds"))
    assert code == 1 and "holds no trajectory folder" in err
    code, _, err = _run(capsys, "convert", "gnm", str(tmp_path / "nope"), "-o", str(tmp_path / "ds"))
    assert code == 1 and "no such folder" in err


def test_export_errors_and_json(recon_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "gnm")
    code, _, err = _run(capsys, "export", "gnm", str(recon_dataset), "-o", out, "--where", "grass >")
    assert code == 1 and "--where: does not parse" in err
    code, _, err = _run(capsys, "export", "gnm", str(recon_dataset), "-o", out, "--where", "__import__('os')")
    assert code == 1 and "--where" in err and len(err.strip().splitlines()) == 1
    code, _, err = _run(capsys, "export", "gnm", str(recon_dataset), "-o", out, "--image-size", "big")
    assert code == 1 and "--image-size" in err
    code, _, err = _run(capsys, "export", "gnm", str(recon_dataset), "-o", out, "--min-length", "100")
    assert code == 1 and "no stretch to export" in err
    code, stdout, _ = _run(capsys, "export", "gnm", str(recon_dataset), "-o", out, "--json", "--seed", "1")
    report = json.loads(stdout)
    assert code == 0 and report["trajectories"] == 2 and report["image_size"] == [160, 120]
    code, _, err = _run(capsys, "export", "gnm", str(recon_dataset), "-o", out)
    assert code == 1 and "output exists" in err
    code, stdout, _ = _run(capsys, "info", str(tmp_path / "nope"))
    assert code == 1


def test_info_says_there_is_no_gps(good_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _copy_one(good_folder, tmp_path)
    assert _run(capsys, "convert", "gnm", str(tmp_path / "data"), "-o", str(tmp_path / "ds"))[0] == 0
    code, out, _ = _run(capsys, "info", str(tmp_path / "ds"))
    assert code == 0
    assert "gps coverage none: lat/lon (and east/north) are NaN" in out
    assert "odometry yaw" in out


def test_images_of_another_size_name_the_trajectory(
    good_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "data"
    shutil.copytree(good_folder, data)
    other = sorted(p for p in data.iterdir() if p.is_dir())[2]
    from datatools.images import decode, encode_jpeg

    for jpg in other.glob("*.jpg"):
        jpg.write_bytes(encode_jpeg(decode(jpg.read_bytes())[:60, :80]))
    code, _, err = _run(capsys, "convert", "gnm", str(data), "-o", str(tmp_path / "ds"), "--workers", "1")
    assert code == 1 and err.startswith(f"revind: error: {other}: image: image size (80, 60) differs"), err
