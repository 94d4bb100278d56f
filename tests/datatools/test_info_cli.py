"""`revind info` and `revind demo` through the real entry point."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.datatools.recon_files import SAMPLE


def _revind(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "revind", *args], capture_output=True, text=True, timeout=300)


def test_info_json_and_check(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    assert _revind("convert", "recon", str(SAMPLE), "-o", str(out)).returncode == 0
    proc = _revind("info", str(out), "--json", "--check")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["trajectories"] == 3 and info["frames"] == 42
    assert info["image"] == {"width": 640, "height": 480, "encoding": "jpeg"}
    assert info["gps_coverage"] == 1.0
    assert info["problems"] == []
    world = info["world_frame"]
    assert world["heading_coverage"] == info["heading_coverage"] == 1.0
    assert world["missing"] == [] and sum(world["heading_sources"].values()) == 3
    text = _revind("info", str(out)).stdout
    assert "frames       42" in text and "labels       none" in text
    assert "{" not in text and "None" not in text  # no Python reprs
    assert "heading      100.0% of frames" in text
    assert "all NaN" not in text and info["all_nan_columns"] == []
    # a label set: its counts in the label command's output and in info, text and --json
    proc = _revind("label", "hsv", str(out), "--preset", "grass", "--name", "grass")
    assert proc.returncode == 0, proc.stderr
    assert "grass: 19 positive, 23 negative, 0 not labelled" in proc.stdout
    counts = json.loads(_revind("info", str(out), "--json").stdout)["labels"]["grass"]["counts"]
    assert counts == {"positive": 19, "negative": 23, "nan": 0}
    assert "grass (hsv); 19 positive, 23 negative, 0 not labelled" in _revind("info", str(out)).stdout
    # break a shard: --check exits non-zero with one error line at the end
    (out / "frames" / "part-00000.parquet").write_bytes(b"garbage")
    proc = _revind("info", str(out), "--check")
    assert proc.returncode != 0 and "Traceback" not in proc.stderr


def test_info_on_missing_dataset_is_one_line(tmp_path: Path) -> None:
    proc = _revind("info", str(tmp_path / "none"))
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 1 and "not a dataset directory" in proc.stderr


def test_info_on_a_missing_path_and_convert_recon_given_a_bag(tmp_path: Path) -> None:
    proc = _revind("info", str(tmp_path / "none"))
    assert proc.returncode == 1 and "no such dataset" in proc.stderr
    bag = tmp_path / "drive.bag"
    bag.write_bytes(b"#ROSBAG V2.0\n")
    proc = _revind("convert", "recon", str(bag), "-o", str(tmp_path / "ds"))
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1
    assert "is a ROS bag, not a RECON HDF5 file" in proc.stderr and "revind convert bag" in proc.stderr


def test_skipped_sources_are_named_once(tmp_path: Path) -> None:
    bad = tmp_path / "src" / "broken.hdf5"
    bad.parent.mkdir()
    bad.write_bytes(b"not hdf5")
    import shutil

    for f in sorted(SAMPLE.glob("*.hdf5"))[:1]:
        shutil.copy(f, tmp_path / "src" / f.name)
    proc = _revind("convert", "recon", str(tmp_path / "src"), "-o", str(tmp_path / "ds"), "--on-error", "skip")
    assert proc.returncode == 0, proc.stderr
    line = next(x for x in proc.stderr.splitlines() if x.startswith("skipped"))
    assert line.count(str(bad)) == 1 and "not a readable HDF5 file" in line
