"""Benchmark: HSV labelling throughput against the decode floor and the naive loop, and their agreement.

    python tests/benchmarks/bench_labelers.py [--frames 5000] [--workers 2] [--source recon|DATASET]

Frames: 640x480 JPEGs. ``recon`` (default) makes them from the 42 real RECON frames of the bundled
sample, each re-encoded (quality 90) after a random shift, zoom, flip and brightness change, so the
JPEGs have real-image statistics and are all different; or pass an existing dataset (e.g. a synthetic
world converted with ``revind convert recon``). The generated dataset is cached under ``--work``.

Figures, in one run:
  (a) floor: ``cv2.imdecode`` at full size only, one process, bytes already in memory;
  (b) naive: imdecode full, resize to 64x48 (INTER_AREA), cvtColor BGR2HSV, inRange, count, one process;
  ours: ``revind label hsv --preset grass`` end to end (Parquet read, process pool, staging, commit).
Targets with two cores: ours >= 2x (a), >= 4x (b), agreement with (b) >= 99%.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import resource
import shutil
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from datatools.dataset import Dataset  # noqa: E402
from datatools.engines import default_workers  # noqa: E402
from datatools.images import encode_jpeg  # noqa: E402
from labelers import hsv  # noqa: E402
from tests.datatools.recon_files import sample_jpegs  # noqa: E402
from tests.labelers.helpers import make_dataset  # noqa: E402


def augmented_recon_dataset(work: Path, frames: int, seed: int = 0) -> Dataset:
    key = hashlib.sha256(f"recon-aug-v1-{frames}-{seed}".encode()).hexdigest()[:10]
    path = work / f"recon_aug_{frames}_{key}"
    if (path / "dataset.json").is_file():
        return Dataset(path)
    if path.exists():
        shutil.rmtree(path)
    base = [cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_COLOR) for j in sample_jpegs()]
    rng = np.random.default_rng(seed)
    per_traj = 250
    trajs: dict[str, list[bytes]] = {}
    t0 = time.perf_counter()
    for k in range(frames):
        img = base[k % len(base)]
        h, w = img.shape[:2]
        zoom = rng.uniform(1.0, 1.12)
        dx, dy = rng.uniform(-25, 25, 2)
        m = np.array([[zoom, 0, (1 - zoom) * w / 2 + dx], [0, zoom, (1 - zoom) * h / 2 + dy]])
        out = cv2.warpAffine(img, m, (w, h), borderMode=cv2.BORDER_REFLECT)
        if rng.random() < 0.5:
            out = out[:, ::-1]
        out = np.clip(out.astype(np.float32) * rng.uniform(0.85, 1.15) + rng.uniform(-15, 15), 0, 255)
        trajs.setdefault(f"aug{k // per_traj:04d}", []).append(encode_jpeg(out.astype(np.uint8), quality=90))
    print(f"made {frames} frames in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return make_dataset(path, trajs)


def _cpu_seconds() -> float:
    """CPU time of this process and of its finished children (the pool's workers)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def naive_label(jpeg: bytes, lower: np.ndarray, upper: np.ndarray) -> float:
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    img = cv2.resize(img, (64, 48), interpolation=cv2.INTER_AREA)
    mask = cv2.inRange(cv2.cvtColor(img, cv2.COLOR_BGR2HSV), lower, upper)
    region = mask[32:48, 21:42]
    return float(np.count_nonzero(region) * 3 > region.size)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=5000)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--source", default="recon", help="'recon' (augmented real frames) or a dataset path")
    parser.add_argument("--work", default="/tmp/revind-bench-labelers")
    parser.add_argument("--preset", default="grass", choices=["grass", "sunny"])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    workers = args.workers or default_workers()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    ds = augmented_recon_dataset(work, args.frames) if args.source == "recon" else Dataset(args.source)
    jpegs = ds.read_columns(["image"]).column("image").to_pylist()
    n = len(jpegs)
    config = hsv.preset(args.preset)
    lower, upper = np.array(config.lower, np.uint8), np.array(config.upper, np.uint8)

    def floor() -> None:
        for j in jpegs:
            cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_COLOR)

    naive = np.zeros(0, np.float32)

    def naive_loop() -> None:
        nonlocal naive
        naive = np.array([naive_label(j, lower, upper) for j in jpegs], np.float32)

    def ours_run() -> None:
        hsv.run_hsv(ds, f"bench_{args.preset}", config, workers=workers, force=True, progress=False)

    # Interleaved repeats, best of each: the machine is shared, so the minimum is the least disturbed run.
    wall: dict[str, list[float]] = {"floor": [], "naive": [], "ours": []}
    cpu: dict[str, list[float]] = {"floor": [], "naive": [], "ours": []}
    for _ in range(args.repeat):
        for name, fn in (("floor", floor), ("naive", naive_loop), ("ours", ours_run)):
            w0, c0 = time.perf_counter(), _cpu_seconds()
            fn()
            wall[name].append(time.perf_counter() - w0)
            cpu[name].append(_cpu_seconds() - c0)
    floor_s, naive_s, ours_s = (min(wall[k]) for k in ("floor", "naive", "ours"))
    ours = ds.read_column_set("labels", f"bench_{args.preset}").column("value").to_numpy()
    agreement = float(np.mean(ours == naive))

    sample = jpegs[:: max(1, n // 1000)]
    dec = hsv.decode_agreement(sample, config, ds.image_size)
    print(
        f"frames {n} ({ds.image_size[0]}x{ds.image_size[1]}), preset {args.preset}, workers {workers}, "
        f"positives {int(naive.sum())}"
    )
    ms = {k: 1000 * min(v) / n for k, v in cpu.items()}
    print(f"load average before: {load_before:.1f} (2 cores shared), best of {args.repeat} interleaved runs")
    print(f"(a) floor  cv2.imdecode full, 1 process      {n / floor_s:8.0f} frames/s  {ms['floor']:.2f} CPU-ms/frame")
    print(f"(b) naive  decode+resize+HSV+inRange, 1 proc {n / naive_s:8.0f} frames/s  {ms['naive']:.2f} CPU-ms/frame")
    print(f"    ours   revind label hsv, end to end       {n / ours_s:8.0f} frames/s  {ms['ours']:.2f} CPU-ms/frame")
    print(f"ours / (a) = {floor_s / ours_s:.2f}x (target >= 2x)   ours / (b) = {naive_s / ours_s:.2f}x (target >= 4x)")
    print(f"agreement with (b): {100 * agreement:.2f}% ({int(np.sum(ours != naive))} of {n} differ; target >= 99%)")
    print(
        f"reduced vs full decode on {dec['frames']} frames: max count difference {dec['max_count_diff']}"
        f"/{dec['region_pixels']} px, plain-reduced label agreement {100 * dec['reduced_label_agreement']:.2f}%, "
        f"auto {100 * dec['auto_label_agreement']:.2f}% with {dec['auto_full_decodes']} full re-decodes"
    )


if __name__ == "__main__":
    main()
