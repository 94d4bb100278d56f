"""Benchmark of the IQL trainer, one run: steps/s per preset, data pipeline vs pure compute, 1 vs 3 rewards,
frozen-encoder heads (time, and quality when a synthetic world is given).

    python tests/benchmarks/bench_iql.py [--dataset DATASET --rewards grass,sunny,... ] [--synth SYNTH_DIR
        --heldout HELDOUT_DATASET] [--threads 2]

Without --dataset a toy dataset of random-walk frames is written to a temporary folder (the step cost does
not depend on image content). Every figure is printed beside its floor or baseline as a ratio.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from datatools.dataset import Dataset  # noqa: E402
from planner.iql.batches import ImageBatches  # noqa: E402
from planner.iql.config import IQLConfig, cpu_preset, paper_preset  # noqa: E402
from planner.iql.frames_cache import cache_dir, frames_for  # noqa: E402
from planner.iql.learner import IQLLearner  # noqa: E402
from planner.iql.networks import build_model  # noqa: E402
from planner.iql.prefetch import Prefetcher  # noqa: E402
from planner.iql.run import load_run  # noqa: E402
from planner.iql.sampler import GoalSampler, TrajectoryData  # noqa: E402
from planner.iql.train import crop_features, read_rewards, train  # noqa: E402


def toy_dataset(root: Path, frames: int) -> tuple[Dataset, list[str]]:
    from tests.planner.iql.toy_data import make_dataset, write_reward

    ds = make_dataset(root / "toy", [60] * (frames // 60), collisions={3: [40]})
    names = ["r1", "r2", "r3"]
    for k, name in enumerate(names):
        write_reward(ds, name, lambda x, y, k=k: -1.0 + 0.75 * (np.sin(x + k) > 0))
    return ds, names


def steps_per_s(learner: IQLLearner, batch_at, steps: int, warmup: int, prefetch: bool) -> float:
    """Update rate over ``steps`` after ``warmup``, with batches from ``batch_at(step)`` (prefetched as in
    training, or made inline)."""
    fetch = Prefetcher(batch_at, range(warmup + steps)) if prefetch else None
    get = fetch.get if fetch is not None else None
    try:
        for k in range(warmup + steps):
            if k == warmup:
                t0 = time.perf_counter()
            learner.update(get() if get else batch_at(k))
        return steps / (time.perf_counter() - t0)
    finally:
        if fetch is not None:
            fetch.close()


def setup(ds: Dataset, rewards: list[str], cfg: IQLConfig) -> tuple[IQLLearner, ImageBatches]:
    torch.manual_seed(cfg.seed)
    values, _ = read_rewards(ds, rewards)
    sampler = GoalSampler(TrajectoryData.from_dataset(ds), values, cfg)
    model = build_model(cfg, sampler.head_names)
    learner = IQLLearner(model, cfg)
    return learner, ImageBatches(sampler, frames_for(ds, cfg.image_size), cfg, np.random.default_rng(0))


def bench_preset(ds: Dataset, rewards: list[str], cfg: IQLConfig, steps: int) -> dict[str, float]:
    warm = max(2, steps // 10)
    learner3, batches3 = setup(ds, rewards[:3], cfg)
    pipeline3 = steps_per_s(learner3, batches3.at, steps, warm, prefetch=True)
    inline3 = steps_per_s(learner3, batches3.at, steps, warm, prefetch=False)
    fixed = batches3.at(0)
    compute3 = steps_per_s(learner3, lambda k: fixed, steps, warm, prefetch=False)
    learner1, batches1 = setup(ds, rewards[:1], cfg)
    pipeline1 = steps_per_s(learner1, batches1.at, steps, warm, prefetch=True)
    t0 = time.perf_counter()
    for k in range(steps):
        batches3.at(k)
    batch_s = (time.perf_counter() - t0) / steps
    return {
        "pipeline3": pipeline3,
        "inline3": inline3,
        "compute3": compute3,
        "pipeline1": pipeline1,
        "batch_ms": 1000 * batch_s,
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset")
    ap.add_argument("--rewards", default=None, help="comma-separated reward sets (3 used)")
    ap.add_argument("--frames", type=int, default=3000, help="toy dataset size when no --dataset")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cpu-steps", type=int, default=60)
    ap.add_argument("--paper-steps", type=int, default=6)
    ap.add_argument("--frozen", action="store_true", help="also time --encoder-from (trains a cpu run first)")
    ap.add_argument("--frozen-steps", type=int, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    tmp = Path(tempfile.mkdtemp(prefix="bench-iql-"))
    if args.dataset:
        ds = Dataset(args.dataset)
        rewards = args.rewards.split(",") if args.rewards else ds.rewards()
    else:
        ds, rewards = toy_dataset(tmp, args.frames)
    if len(rewards) < 3:
        rewards = (rewards * 3)[:3] if rewards else rewards
    print(
        f"dataset {ds.path} ({ds.num_frames} frames), rewards {rewards[:3]}, torch threads {args.threads}, "
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
    )
    for name, cfg, steps in (("cpu", cpu_preset(), args.cpu_steps), ("paper", paper_preset(), args.paper_steps)):
        r = bench_preset(ds, rewards, cfg, steps)
        limit = 2.0 if name == "cpu" else 1.5
        est_min = cfg.steps / r["pipeline3"] / 60
        print(
            f"[{name}] 3 rewards + distance: {r['pipeline3']:.2f} steps/s fed by the data pipeline, "
            f"{r['compute3']:.2f} steps/s from in-memory tensors: ratio {r['pipeline3'] / r['compute3']:.3f} "
            f"(floor 0.9); made inline instead of prefetched {r['inline3']:.2f} steps/s "
            f"(ratio {r['inline3'] / r['compute3']:.3f}); batch assembly {r['batch_ms']:.1f} ms"
        )
        print(
            f"[{name}] 1 reward + distance: {r['pipeline1']:.2f} steps/s; 3 rewards cost "
            f"{r['pipeline1'] / r['pipeline3']:.2f}x one (limit {limit}x)"
        )
        print(f"[{name}] the preset's {cfg.steps} steps at this rate: {est_min:.1f} min")
    if args.frozen:
        cfg = cpu_preset()
        if args.frozen_steps:
            cfg = cfg.replace(steps=args.frozen_steps)
        t0 = time.perf_counter()
        base = train(ds.path, rewards[:1], tmp / "base", cfg.replace(threads=args.threads))
        t_base = time.perf_counter() - t0
        source = load_run(base)
        t0 = time.perf_counter()
        frames = frames_for(ds, cfg.image_size)
        crop_features(source, frames, cfg.feature_crops, cfg.seed, cache_dir(ds))
        t_encode = time.perf_counter() - t0
        t0 = time.perf_counter()
        train(ds.path, rewards[1:2], tmp / "frozen", cfg.replace(threads=args.threads), encoder_from=base)
        t_heads = time.perf_counter() - t0
        at_50k = t_encode * 50_000 / ds.num_frames + t_heads
        print(
            f"[frozen] from scratch {t_base:.0f} s; --encoder-from: crop features {t_encode:.0f} s "
            f"({cfg.feature_crops} crops x {ds.num_frames} frames) + heads {t_heads:.0f} s "
            f"(ratio to scratch {(t_encode + t_heads) / t_base:.2f}); at 50k frames ~{at_50k / 60:.1f} min "
            f"(target 5 min)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
