"""Held-out waypoint error of a BC run beside the mean-action predictors and the IQL actor.

    python tests/benchmarks/bench_bc_waypoints.py --train TRAIN --heldout TARGET --bc BC_RUN [--iql RUN]

Relabelled samples (the runs' own goal sampler, seed 1) of the training dataset and of a held-out one;
per sample the mean squared error of the 5 waypoints (metres², over the 10 numbers) of: the BC actor, the
IQL actor (distance head), the training set's mean action (what a predictor that ignores the image and
the goal can know) and the held-out set's own mean action (an oracle: it knows the held-out drives'
speed). Also the BC error split into its mean bias per waypoint coordinate and the rest.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from datatools.dataset import Dataset  # noqa: E402
from planner.iql.frames_cache import frames_for  # noqa: E402
from planner.iql.run import load_run  # noqa: E402
from planner.iql.sampler import GoalSampler, RelabelledBatch, TrajectoryData  # noqa: E402


def relabelled(path: Path, config: object, n: int) -> tuple[RelabelledBatch, np.ndarray]:
    ds = Dataset(path)
    sampler = GoalSampler(TrajectoryData.from_dataset(ds, config.goal_source), {}, config, with_distance_head=False)
    return sampler.sample(np.random.default_rng(1), n), frames_for(ds, config.image_size)


def mse(pred: np.ndarray, action: np.ndarray) -> float:
    return float(((pred - action) ** 2).mean())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--train", type=Path, required=True)
    p.add_argument("--heldout", type=Path, required=True)
    p.add_argument("--bc", type=Path, required=True)
    p.add_argument("--iql", type=Path, default=None)
    p.add_argument("--samples", type=int, default=4096)
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    bc = load_run(args.bc)
    splits = {
        name: relabelled(path, bc.config, args.samples)
        for name, path in (("train", args.train), ("held-out", args.heldout))
    }
    train_mean = splits["train"][0].action.mean(0)
    own_mean = splits["held-out"][0].action.mean(0)
    runs = {"BC": bc, **({"IQL": load_run(args.iql)} if args.iql else {})}
    print(f"BC run: {bc.step} updates; waypoint MSE (m^2) on relabelled samples, {args.samples} per split")
    header = " ".join(f"{k:>8s}" for k in runs) + f" {'train-mean':>10s} {'own-mean':>9s} {'BC/train-mean':>13s}"
    print(f"{'split':9s} {header}")
    for split, (batch, frames) in splits.items():
        preds = {k: r.policy(r.encode(np.asarray(frames[batch.frame])), batch.goal) for k, r in runs.items()}
        row = " ".join(f"{mse(v, batch.action):8.4f}" for v in preds.values())
        baseline = mse(train_mean[None], batch.action)
        ratio = mse(preds["BC"], batch.action) / baseline
        print(f"{split:9s} {row} {baseline:10.4f} {mse(own_mean[None], batch.action):9.4f} {ratio:12.2f}x")
        far = ~batch.reached
        bias = (preds["BC"][far] - batch.action[far]).mean(0)
        share = float((bias**2).mean()) / mse(preds["BC"][far], batch.action[far])
        coords = ", ".join(f"{b:+.3f}" for b in bias)
        print(f"  BC bias (pred - truth, goals 10+ steps ahead) [{coords}]: {share:.0%} of its error")
    print(f"mean forward step (m): train {train_mean[0]:.3f}, held-out {own_mean[0]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
