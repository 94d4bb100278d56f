"""Benchmark: the Ray engine against the local engine on the same frames, in one run, as ratios.

    python tests/benchmarks/bench_ray.py [--frames 3000] [--scales 1,2,4] [--work DIR] [--skip-cluster]

Frames: 640x480 JPEGs made from the real RECON sample (as in bench_labelers.py), N, 2N and 4N of them
(one shard file up to 8192 frames or 256 MB, so 2N is one bigger file and 4N two files).
Figures (frames/s with each):
  (a) ``revind label hsv --preset grass`` on the local engine (2 processes) and on a local Ray with
      2 CPUs, first job of the session (cold: worker processes start) and second (warm);
      target: Ray warm >= 0.7x local;
  (b) Ray's per-task overhead: a no-op ``ray.remote`` task's round trip, and the same Ray Data job
      with a UDF that only returns the keys (read + scheduling + transfer, no labelling);
  (c) ``map_batches`` batch size: one call per block (the engine's choice) against 256 and 1024 frames;
  (d) peak memory (PSS of the driver and every Ray or pool process) at each size, both engines, with
      its parts at the peak: driver, local pool workers, raylet, gcs, Ray workers, other Ray processes,
      and the shared memory among them (the object store's resident pages);
  (e) the IQL frames cache: decoding to 64x48 RGB with 2 threads (its local path) against Ray tasks
      that send the decoded frames back;
  (f) a real cluster on this machine: 1 node with 2 CPUs against 2 nodes with 1 CPU each.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pyarrow as pa

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from datatools.dataset import Dataset  # noqa: E402
from datatools.engines import EngineConfig  # noqa: E402
from labelers import hsv  # noqa: E402
from labelers.engine import BatchFn, BatchJob, run_column_set  # noqa: E402
from tests.benchmarks.bench_labelers import augmented_recon_dataset  # noqa: E402
from tests.labelers.ray_cluster import LocalRayCluster  # noqa: E402

RAY = EngineConfig("ray")


def pss_parts(pid: int) -> tuple[int, int]:
    """(PSS, its shared-memory part) of one process, in bytes, from /proc/PID/smaps_rollup."""
    pss = shmem = 0
    with open(f"/proc/{pid}/smaps_rollup") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key == "Pss":
                pss = int(value.split()[0]) * 1024
            elif key == "Pss_Shmem":
                shmem = int(value.split()[0]) * 1024
    return pss, shmem


def process_kind(proc: psutil.Process, driver: int) -> str:
    if proc.pid == driver:
        return "driver"
    name = proc.name()
    if "raylet" in name:
        return "raylet"
    if "gcs_server" in name:
        return "gcs"
    cmd = " ".join(proc.cmdline())
    if cmd.startswith("ray::") or "default_worker.py" in cmd:
        return "workers"
    if cmd == " ".join(psutil.Process(driver).cmdline()):
        return "pool"  # the local engine's forked workers
    return "other"


class PeakMemory:
    """Peak summed PSS of a set of processes, sampled every ``period_s`` in a thread, with its parts then."""

    def __init__(self, processes: Any, period_s: float = 0.2) -> None:
        self.processes = processes
        self.period_s = period_s
        self.peak = 0
        self.parts: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        me = os.getpid()
        while not self._stop.is_set():
            parts: dict[str, int] = {}
            for p in self.processes():
                try:
                    pss, shmem = pss_parts(p.pid)
                    kind = process_kind(p, me)
                except (psutil.Error, OSError):
                    continue
                parts[kind] = parts.get(kind, 0) + pss
                parts["shared"] = parts.get("shared", 0) + shmem
            total = sum(v for k, v in parts.items() if k != "shared")
            if total > self.peak:
                self.peak, self.parts = total, parts
            self._stop.wait(self.period_s)

    def __enter__(self) -> PeakMemory:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def size_key(engine: str, scale: int) -> str:
    return f"{engine}_{scale if scale > 1 else ''}N"


def own_tree() -> list[psutil.Process]:
    me = psutil.Process()
    return [me, *me.children(recursive=True)]


def timed_hsv(ds: Dataset, engine: EngineConfig, *, batch_rows: Any = "default", memory: Any = None) -> dict[str, Any]:
    import labelers.ray_engine as re_mod

    saved = re_mod.BATCH_ROWS
    if batch_rows != "default":
        re_mod.BATCH_ROWS = batch_rows
    try:
        with PeakMemory(memory or own_tree) as mem:
            t0, cpu0 = time.perf_counter(), time.process_time()
            hsv.run_hsv(ds, "bench", hsv.preset("grass"), workers=2, force=True, progress=False, engine=engine)
            dt, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    finally:
        re_mod.BATCH_ROWS = saved
    return {
        "s": round(dt, 2),
        "fps": round(ds.num_frames / dt, 1),
        "driver_cpu_s": round(cpu, 2),
        "peak_pss_mb": round(mem.peak / 2**20),
        "at_peak_mb": {k: round(v / 2**20) for k, v in sorted(mem.parts.items())},
    }


def keys_only(dataset_path: str, params: dict[str, Any]) -> BatchFn:
    """A UDF that labels nothing: what is left is Ray Data's own cost."""

    def run(batch: pa.Table) -> pa.Table:
        return pa.table({"value": pa.array(np.zeros(batch.num_rows, np.float32))})

    return run


def decode_frames_batch(dataset_path: str, params: dict[str, Any]) -> BatchFn:
    from planner.iql.frames_cache import decode_frames_rgb

    def run(batch: pa.Table) -> pa.Table:
        frames = decode_frames_rgb(batch.column("image").to_pylist())
        flat = pa.FixedSizeListArray.from_arrays(pa.array(frames.reshape(-1)), frames[0].size)
        return pa.table({"frame": flat})

    return run


def ray_overhead(ray: Any, ds: Dataset) -> dict[str, Any]:
    @ray.remote(num_cpus=1)
    def noop() -> int:
        return 0

    ray.get([noop.remote() for _ in range(20)])
    t0 = time.perf_counter()
    ray.get([noop.remote() for _ in range(300)])
    per_task_ms = (time.perf_counter() - t0) / 300 * 1000
    job = BatchJob(columns=("image",), make=keys_only)
    params = {"labeler": "noop", "t": time.time()}
    t0 = time.perf_counter()
    run_column_set(ds, "labels", "noop", hsv.label_shard, params, progress=False, batch_job=job, engine=RAY)
    dt = time.perf_counter() - t0
    return {
        "noop_task_ms": round(per_task_ms, 2),
        "noop_job_s": round(dt, 2),
        "noop_job_fps": round(ds.num_frames / dt),
    }


def frames_cache_compare(ray: Any, ds: Dataset) -> dict[str, Any]:
    from labelers.ray_engine import ShardAssembler  # noqa: F401 - same import path as the engine
    from planner.iql.frames_cache import decode_frames_rgb

    jpegs = ds.read_columns(["image"]).column("image").to_pylist()
    t0 = time.perf_counter()
    decode_frames_rgb(jpegs, workers=2)
    local_s = time.perf_counter() - t0
    ctx = ray.data.DataContext.get_current()
    ctx.use_datasource_v2 = False
    from labelers.ray_engine import apply_batch

    t0 = time.perf_counter()
    out = ray.data.read_parquet([str(ds.shard_path(i)) for i in range(ds.num_shards)]).select_columns(
        ["image", "traj_id", "step"]
    )
    out = out.map_batches(
        apply_batch,
        fn_kwargs={"dataset_path": str(ds.path), "make": decode_frames_batch, "params": {}},
        batch_format="pyarrow",
        num_cpus=1,
    )
    n = sum(b.num_rows for b in out.iter_batches(batch_format="pyarrow", batch_size=None))
    ray_s = time.perf_counter() - t0
    assert n == ds.num_frames
    return {
        "local_threads_fps": round(len(jpegs) / local_s),
        "ray_fps": round(len(jpegs) / ray_s),
        "ray_over_local": round(local_s / ray_s, 2),
    }


def cluster_run(ds: Dataset, head_cpus: int, worker_cpus: tuple[int, ...]) -> dict[str, Any]:
    import ray

    with LocalRayCluster(head_cpus=head_cpus, worker_cpus=worker_cpus) as cluster:
        ray.init(address=cluster.address, log_to_driver=False)
        try:
            cluster.wait_for_nodes(ray)
            timed_hsv(ds, RAY)  # warm the workers
            return timed_hsv(ds, RAY)
        finally:
            ray.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--scales", default="1,2,4", help="dataset sizes for the memory figures, in units of N")
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "revind-bench")
    parser.add_argument("--skip-cluster", action="store_true")
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    import ray

    scales = sorted({1, 2, *(int(k) for k in args.scales.split(","))})
    sized = {k: augmented_recon_dataset(args.work, k * args.frames) for k in scales}
    small = sized[1]
    shards = ", ".join(f"{k}N={d.num_frames} in {d.num_shards} shards" for k, d in sized.items())
    print(f"load: {os.getloadavg()}; cpu: {os.cpu_count()} cores; frames {shards}")
    out: dict[str, Any] = {}
    for k, ds in sized.items():
        out[size_key("local", k)] = timed_hsv(ds, EngineConfig())
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=200 * 2**20)
    try:
        out["ray_cold_N"] = timed_hsv(small, RAY)
        out["ray_warm_N"] = timed_hsv(small, RAY)
        for k, ds in sized.items():
            if k > 1:
                out[size_key("ray_warm", k)] = timed_hsv(ds, RAY)
        out["local_N_again"] = timed_hsv(small, EngineConfig())  # its memory figure includes the idle Ray
        for rows in (256, 1024):
            out[f"ray_batch_{rows}_N"] = timed_hsv(small, RAY, batch_rows=rows)
        out["overhead"] = ray_overhead(ray, small)
        out["frames_cache"] = frames_cache_compare(ray, small)
    finally:
        ray.shutdown()
    if not args.skip_cluster:
        out["cluster_1node_2cpu"] = cluster_run(small, 2, ())
        out["cluster_2nodes_1cpu"] = cluster_run(small, 1, (1,))
    print(json.dumps(out, indent=1))
    local = min(out["local_N"]["s"], out["local_N_again"]["s"])
    print("\n== ratios (frames/s; > 1 is faster) ==")
    print(f"ray warm / local, N frames:  {local / out['ray_warm_N']['s']:.2f}x  (target >= 0.7x)")
    print(f"ray cold / local, N frames:  {local / out['ray_cold_N']['s']:.2f}x  (first job: workers start)")
    print(f"ray / local at 2N frames:    {out['local_2N']['s'] / out['ray_warm_2N']['s']:.2f}x")
    for rows in (256, 1024):
        r = out["ray_warm_N"]["s"] / out[f"ray_batch_{rows}_N"]["s"]
        print(f"batch {rows} / one per block:  {r:.2f}x")
    o = out["overhead"]
    print(
        f"per task: {o['noop_task_ms']} ms (no-op ray.remote); Ray Data job with a no-op UDF: {o['noop_job_s']} s "
        f"= {o['noop_job_s'] / out['ray_warm_N']['s']:.2f} of the labelling job's time"
    )
    for eng in ("local", "ray_warm"):
        a = out[size_key(eng, 1)]["peak_pss_mb"]
        grown = ", ".join(f"{out[size_key(eng, k)]['peak_pss_mb']} MB at {k}N" for k in scales if k > 1)
        worst = max(out[size_key(eng, k)]["peak_pss_mb"] for k in scales) / max(a, 1)
        print(f"peak PSS {eng}: {a} MB at N, {grown} (largest {worst:.2f}x of N; flat = 1.0)")
        for k in scales:
            print(f"    {k}N, parts at the peak (MB): {out[size_key(eng, k)]['at_peak_mb']}")
    fc = out["frames_cache"]
    print(
        f"frames cache decode, ray / local threads: {fc['ray_over_local']}x "
        f"({fc['ray_fps']} vs {fc['local_threads_fps']} frames/s)"
    )
    if not args.skip_cluster:
        one, two = out["cluster_1node_2cpu"], out["cluster_2nodes_1cpu"]
        print(f"2 nodes x 1 CPU / 1 node x 2 CPU: {one['s'] / two['s']:.2f}x ({two['fps']} vs {one['fps']} frames/s)")


if __name__ == "__main__":
    main()
