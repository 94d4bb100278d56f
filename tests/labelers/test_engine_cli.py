"""Bulk engine under SIGKILL (resume = uninterrupted result), atomicity, and the command line."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from datatools.dataset import Dataset
from labelers import hsv
from revind.cli import main
from tests.labelers.helpers import grass_pattern_dataset

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def sharded(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    ds, _ = grass_pattern_dataset(
        tmp_path_factory.mktemp("k") / "ds", num_traj=6, steps=512, max_shard_rows=512, size=(64, 48)
    )
    assert ds.num_shards == 6
    return ds


def test_sigkill_mid_run_then_rerun_equals_uninterrupted_run(sharded: Dataset) -> None:
    ds = sharded
    params = hsv.job_params(hsv.preset("grass"))
    staging = ds.column_set_writer("labels", "grass", params).staging
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.labelers.slow_labeling", str(ds.path), "grass", "2"],
        cwd=REPO,
        start_new_session=True,  # its own process group: the kill takes the pool workers too
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if staging.is_dir() and len(list(staging.glob("part-*.parquet"))) >= 2:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    staged = {p.name for p in staging.glob("part-*.parquet")}
    assert 2 <= len(staged) < 6
    assert "grass" not in ds.labels()  # atomic: no half label set
    staged_mtimes = {p.name: p.stat().st_mtime_ns for p in staging.glob("part-*.parquet")}

    resumed = hsv.run_hsv(ds, "grass", hsv.preset("grass"), workers=1, progress=False)
    assert {ds.meta.shards[i] for i in resumed.resumed} == staged
    assert len(resumed.computed) == 6 - len(staged)
    reference = hsv.run_hsv(ds, "grass_uninterrupted", hsv.preset("grass"), workers=1, progress=False)
    assert reference.resumed == [] and len(reference.computed) == 6
    a = ds.read_column_set("labels", "grass")
    b = ds.read_column_set("labels", "grass_uninterrupted")
    assert a.equals(b)
    assert resumed.meta["key"] == reference.meta["key"]
    # The staged shards became the final ones untouched (not recomputed).
    for name, mtime in staged_mtimes.items():
        assert (ds.column_set_dir("labels", "grass") / name).stat().st_mtime_ns == mtime
    assert not staging.exists() and ds.check() == []


def test_cli_label_reward_report_and_errors(sharded: Dataset, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    ds = str(sharded.path)
    assert main(["label", "hsv", ds, "--preset", "sunny", "--name", "sunny", "--workers", "1"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert main(["label", "hsv", ds, "--preset", "sunny", "--name", "sunny", "--workers", "1"]) == 0
    assert "is current" in capsys.readouterr().out
    assert main(["label", "hsv", ds, "--preset", "sunny", "--name", "sunny", "--workers", "1", "--force"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert (
        main(
            [
                "label",
                "hsv",
                ds,
                "--lower",
                "28,50,0",
                "--upper",
                "86,255,255",
                "--name",
                "g2",
                "--workers",
                "1",
                "--size",
                "32x24",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["meta"]["params"]["config"]["size"] == [32, 24]
    csv_file = tmp_path / "side.csv"
    csv_file.write_text("traj_id,start_step,end_step,value\ntraj00,0,99,1\ntraj01,0,99,0\n")
    assert main(["label", "manual", ds, "--name", "side", "--from", str(csv_file)]) == 0
    capsys.readouterr()
    assert main(["reward", ds, "--name", "r", "--spec", "-1 + 0.75*g2 - 0.2*sunny"]) == 0
    assert "bounds [-1.2, -0.25]" in capsys.readouterr().out
    r = pq.read_table(sharded.column_set_dir("rewards", "r") / sharded.meta.shards[0]).column("reward").to_numpy()
    assert np.all(r < 0)
    assert main(["label", "report", ds]) == 0
    text = capsys.readouterr().out
    assert re.search(r"side +manual: labelled 6.5%", text) and "sunny" in text
    # Errors: one line, exit 1, no traceback.
    cases = [
        (["reward", ds, "--name", "x", "--spec", "-1 + 0.75*nope"], "unknown label 'nope'"),
        (["reward", ds, "--name", "x", "--spec", "-1 + 0.75*side"], "label 'side' is NaN on"),
        (["reward", ds, "--name", "x", "--spec", "-0.5 + side", "--fill", "side=0"], "reaches 0.5 >= 0 at side=1"),
        (["label", "hsv", ds, "--name", "x"], "give --preset, or both --lower and --upper"),
        (["label", "classifier", ds, "--name", "x", "--train-on", "nope"], "no label set named 'nope'"),
        (["label", "suggest", ds, "--name", "side"], "not a classifier"),
        (["label", "manual", ds, "--name", "x", "--from", str(tmp_path / "missing.csv")], "no such file"),
    ]
    for argv, message in cases:
        assert main(argv) == 1, argv
        err = capsys.readouterr().err
        assert message in err and err.startswith("revind: error: ") and err.count("\n") == 1, err
    assert "x" not in sharded.rewards() and "x" not in sharded.labels()


def test_cli_stale_label_set_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    ds, _ = grass_pattern_dataset(tmp_path / "ds", num_traj=2, steps=10, size=(64, 48))
    assert main(["label", "hsv", str(ds.path), "--preset", "grass", "--name", "grass"]) == 0
    # The frames change (re-converted with another trajectory): the old label set no longer matches.
    old = ds.column_set_dir("labels", "grass")
    ds2, _ = grass_pattern_dataset(tmp_path / "ds2", num_traj=3, steps=10, size=(64, 48))
    (ds2.path / "labels").mkdir(exist_ok=True)
    os.rename(old, ds2.path / "labels" / "grass")
    capsys.readouterr()
    assert main(["reward", str(ds2.path), "--name", "r", "--spec", "-1 + 0.75*grass"]) == 1
    assert "fingerprint differs" in capsys.readouterr().err
    assert main(["label", "report", str(ds2.path)]) == 0
    assert "STALE" in capsys.readouterr().out


def test_report_against_truth(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import pyarrow as pa

    ds, truth = grass_pattern_dataset(tmp_path / "ds", num_traj=2, steps=30, size=(64, 48))
    keys = sorted(truth)
    grass = np.array([truth[k] for k in keys], float)
    footprint = np.where(grass > 0, 0.9, 0.1)
    footprint[:3] = 0.2  # three frames where the truth disagrees with what the camera sees
    under = np.roll(footprint, 2)  # under the robot: the ground the camera saw two steps earlier
    table = pa.table(
        {
            "traj_id": [k[0] for k in keys][::-1],
            "step": [k[1] for k in keys][::-1],  # any row order
            "fp_grass": footprint[::-1],
            "under_grass": under[::-1],
            "grass": footprint[::-1] > 1 / 3,
            "note": ["x"] * len(keys),
        }
    )
    gt = tmp_path / "ground_truth.parquet"
    pq.write_table(table, gt)
    assert main(["label", "hsv", str(ds.path), "--preset", "grass", "--name", "grass"]) == 0
    assert main(["label", "hsv", str(ds.path), "--preset", "grass", "--name", "g", "--fraction", "0.5"]) == 0
    capsys.readouterr()
    assert main(["label", "report", str(ds.path), "--truth", str(gt), "--compare", "g=fp_grass", "--json"]) == 0
    rep = {e["name"]: e for e in json.loads(capsys.readouterr().out)["labels"]}
    fp = rep["grass"]["truth"]["fp_grass"]
    assert fp["frames"] == 60 and fp["threshold"] == pytest.approx(1 / 3)
    labels = Dataset(ds.path).read_column_set("labels", "grass").column("value").to_numpy()
    expect = np.mean((labels >= 0.5) == (footprint > 1 / 3))
    assert fp["accuracy"] == pytest.approx(expect) and expect < 1
    assert set(rep["grass"]["truth"]) == {"fp_grass", "under_grass", "grass"}
    assert rep["grass"]["truth"]["grass"]["threshold"] == 0.5  # boolean truth is a label already
    assert rep["grass"]["truth"]["grass"]["accuracy"] == pytest.approx(expect)
    assert set(rep["g"]["truth"]) == {"fp_grass"}  # 'g' is no word of those names: only via --compare
    assert main(["label", "report", str(ds.path), "--truth", str(gt), "--compare", "g=nope"]) == 1
    assert "no numeric truth column 'nope'" in capsys.readouterr().err
