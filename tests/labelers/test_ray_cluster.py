"""A real two-node Ray cluster on this machine (``ray start --head`` + ``ray start --address``), 1 CPU each.

The job runs on both nodes; a worker process killed mid-job, or the driver killed mid-job, still ends
with the local engine's labels (the worker's task is re-run; the driver's re-run resumes from the
shards it staged). Every Ray process the module starts is killed at its end, by id. The two kill tests
are marked ``ray_slow`` (the default run skips them): ``python -m pytest -m ray_slow tests/labelers``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pyarrow as pa
import pytest

from datatools.dataset import Dataset
from labelers import hsv
from tests.labelers.helpers import grass_pattern_dataset
from tests.labelers.slow_labeling import run_slow, slow_params

ray = pytest.importorskip("ray", reason="the Ray engine needs the ray extra: pip install -e '.[ray]'")
from tests.labelers.ray_cluster import LocalRayCluster, alive  # noqa: E402 - needs psutil, a test extra like ray

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def cluster() -> Any:
    if ray.is_initialized():
        ray.shutdown()
    c = LocalRayCluster(head_cpus=1, worker_cpus=(1,)).start()
    try:
        ray.init(address=c.address, log_to_driver=False)
        c.wait_for_nodes(ray)
        yield c
    finally:
        ray.shutdown()
        c.stop()
    assert not [p for p in c.processes() if alive(p)], "Ray processes outlived the cluster"


@pytest.fixture(scope="module")
def frames(tmp_path_factory: pytest.TempPathFactory) -> tuple[Dataset, pa.Table]:
    ds, _ = grass_pattern_dataset(tmp_path_factory.mktemp("cl") / "ds", num_traj=4, steps=512, max_shard_rows=512)
    hsv.run_hsv(ds, "local", hsv.preset("grass"), workers=2, progress=False)
    return ds, ds.read_column_set("labels", "local")


@pytest.fixture(scope="module")
def one_shard(tmp_path_factory: pytest.TempPathFactory) -> tuple[Dataset, pa.Table]:
    ds, _ = grass_pattern_dataset(tmp_path_factory.mktemp("cl1") / "ds", num_traj=4, steps=512)
    assert ds.num_shards == 1
    hsv.run_hsv(ds, "local", hsv.preset("grass"), workers=2, progress=False)
    return ds, ds.read_column_set("labels", "local")


def nodes_seen(trace: Path) -> set[str]:
    return {p.name.split("-")[0] for p in trace.iterdir()}


def test_two_nodes_run_the_job_of_one_shard(
    cluster: LocalRayCluster, one_shard: tuple[Dataset, pa.Table], tmp_path: Path
) -> None:
    ds, want = one_shard  # one file: its row-group pieces are the tasks
    params = slow_params(pause_s=0.3, trace_dir=str(tmp_path))
    run_slow(ds, "both", params, address=cluster.address)
    assert ds.read_column_set("labels", "both").equals(want)
    assert len(nodes_seen(tmp_path)) == 2, "every batch ran on one node"


@pytest.mark.ray_slow
def test_a_worker_killed_mid_job_is_rerun_and_the_labels_are_the_same(
    cluster: LocalRayCluster, frames: tuple[Dataset, pa.Table], tmp_path: Path
) -> None:
    ds, want = frames
    killed: list[int] = []

    def kill_one_worker() -> None:
        deadline = time.monotonic() + 60
        while not killed and time.monotonic() < deadline:
            if any(tmp_path.iterdir()):  # the job is under way: a batch has finished
                for proc in cluster.processes():
                    cmd = " ".join(proc.cmdline())
                    if cmd.startswith("ray::") and "MapBatches" in cmd:
                        proc.kill()
                        killed.append(proc.pid)
                        return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one_worker)
    killer.start()
    run_slow(ds, "killed_worker", slow_params(pause_s=0.3, trace_dir=str(tmp_path)), address=cluster.address)
    killer.join()
    assert killed, "no worker was running the job's batches"
    assert ds.read_column_set("labels", "killed_worker").equals(want)


@pytest.mark.ray_slow
def test_the_driver_killed_mid_job_leaves_the_old_state_and_the_rerun_resumes(
    cluster: LocalRayCluster, frames: tuple[Dataset, pa.Table]
) -> None:
    ds, want = frames
    params = slow_params(pause_s=0.4)
    staging = ds.column_set_writer("labels", "grass", params).staging
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "tests.labelers.slow_labeling", str(ds.path), "grass", "1", cluster.address]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, start_new_session=True, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not (staging.is_dir() and any(p.suffix == ".parquet" for p in staging.iterdir())):
            assert proc.poll() is None, f"the driver ended before it could be killed: {proc.stderr.read()[-800:]!r}"
            assert time.monotonic() < deadline, "no shard was staged in time"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert not ds.column_set_dir("labels", "grass").exists()  # nothing committed: the old state
    staged = sorted(p.name for p in staging.iterdir() if p.suffix == ".parquet")
    assert 0 < len(staged) < ds.num_shards
    res = run_slow(ds, "grass", params, address=cluster.address)
    assert len(res.resumed) == len(staged) and sorted(res.computed + res.resumed) == list(range(ds.num_shards))
    assert ds.read_column_set("labels", "grass").equals(want)
