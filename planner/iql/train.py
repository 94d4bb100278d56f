"""Training an IQL run: the reward columns, the frozen-encoder features, and the orchestration of a run.

A run has two phases over one step count: steps ``1..steps`` train end to end (the encoder learns from the
critics), then ``phase2_steps`` more train the heads and actors on the phase-1 encoder's cached features
of ``feature_crops`` random crops per frame (no encoder passes, so many more updates per second). With
``--encoder-from`` both phases train on the source run's frozen encoder.

The update is :mod:`planner.iql.learner`, the batches :mod:`planner.iql.batches`, the loop with its
checkpoints and metrics :mod:`planner.iql.loop`; the run directory is :mod:`planner.iql.run`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from datatools.atomic import atomic_npy
from datatools.dataset import Dataset
from datatools.paper_rewards import DISTANCE
from datatools.threads import keeps_torch_threads
from labelers.rewards import load_reward
from planner.iql.batches import FeatureBatches, ImageBatches
from planner.iql.config import IQLConfig
from planner.iql.errors import TrainingInputError
from planner.iql.frames_cache import cache_dir, frames_for
from planner.iql.learner import IQLLearner, TorchBatch
from planner.iql.loop import Phase, train_phases
from planner.iql.networks import IQLModel, build_model
from planner.iql.run import IQL_METHOD, EncoderLink, RunDir, RunMeta, load_run
from planner.iql.sampler import GoalSampler, TrajectoryData, random_crop
from planner.iql.trained import TrainedRun


def read_rewards(dataset: Dataset, names: Sequence[str]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Reward columns (row-aligned, strictly negative) and their set metadata, checked."""
    if not names:
        raise TrainingInputError("no reward given", field="reward", hint="pass --reward NAME (see `revind info`)")
    if len(set(names)) != len(names):
        raise TrainingInputError(f"reward names repeat: {list(names)}", field="reward")
    rewards, specs = {}, {}
    for name in names:
        if name == DISTANCE:
            raise TrainingInputError(
                f"{DISTANCE!r} is the built-in head (reward -1 per step) of every run",
                field="reward",
                hint="name the reward set otherwise",
            )
        reward = load_reward(dataset, name)
        values, meta = reward.values, reward.meta
        if not np.all(np.isfinite(values)) or not np.all(values < 0):
            raise TrainingInputError(
                "rewards must be finite and strictly negative",
                path=dataset.column_set_dir("rewards", name),
                field="reward",
                hint="recompute it with `revind reward` (r = -k with k > 0)",
            )
        rewards[name] = values
        specs[name] = {k: meta.get(k) for k in ("spec", "params", "key", "created_at", "labels") if k in meta}
    return rewards, specs


def largest_step_cost(rewards: dict[str, np.ndarray]) -> float:
    """k_max over the reward sets and the distance head (k = 1): what the collision cost must outweigh."""
    return max([1.0, *(float(-np.min(values)) for values in rewards.values() if len(values))])


def crop_features(
    run: TrainedRun, frames: np.ndarray, crops: int, seed: int, cache: Path, progress: bool = False
) -> np.ndarray:
    """Encoder features ``(crops, N, F)`` of ``crops`` random crops per frame, cached as one .npy file."""
    key = f"{run.fingerprint}:{len(frames)}:{crops}:{seed}:{run.config.crop_pad}"
    return cached_crop_features(run.encode, key, frames, run.config, crops, seed, cache, progress)


def encoder_digest(model: IQLModel) -> str:
    """Hash of the encoder's weights: the cache key of its crop features."""
    h = hashlib.sha256()
    for name, tensor in model.encoder.state_dict().items():
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def model_crop_features(
    model: IQLModel, frames: np.ndarray, config: IQLConfig, cache: Path, progress: bool = False
) -> np.ndarray:
    """:func:`crop_features` of the encoder of a model being trained (phase 2), keyed by its weights."""
    key = f"{encoder_digest(model)}:{len(frames)}:{config.feature_crops}:{config.seed}:{config.crop_pad}"

    @torch.no_grad()
    def encode(batch: np.ndarray) -> np.ndarray:
        return model.encoder(torch.from_numpy(np.ascontiguousarray(batch))).numpy()

    return cached_crop_features(encode, key, frames, config, config.feature_crops, config.seed, cache, progress)


def cached_crop_features(
    encode: Callable[[np.ndarray], np.ndarray],
    key: str,
    frames: np.ndarray,
    config: IQLConfig,
    crops: int,
    seed: int,
    cache: Path,
    progress: bool,
) -> np.ndarray:
    path = cache / f"features-{hashlib.sha256(key.encode()).hexdigest()[:20]}.npy"
    if path.is_file():
        return np.load(path, mmap_mode="r")
    rng = np.random.default_rng(seed)
    chunk = 1024
    with atomic_npy(path, np.float32, (crops, len(frames), config.feature_dim)) as out:
        bar = tqdm(total=crops * len(frames), desc="encoding crops", unit="frame", disable=not progress)
        for c in range(crops):
            for i in range(0, len(frames), chunk):
                batch = random_crop(np.asarray(frames[i : i + chunk]), config.crop_pad, rng)
                out[c, i : i + len(batch)] = encode(batch)
                bar.update(len(batch))
        bar.close()
    return np.load(path, mmap_mode="r")


def _check_encoder_compatible(config: IQLConfig, source: IQLConfig) -> IQLConfig:
    """The new run keeps the source run's encoder shape (and image size, crop padding)."""
    fields = ("encoder_channels", "encoder_blocks", "feature_dim", "image_width", "image_height", "crop_pad")
    return config.replace(**{f: getattr(source, f) for f in fields})


def _iql_meta(
    config: IQLConfig,
    dataset: Dataset,
    rewards: Sequence[str],
    specs: dict[str, Any],
    sampler: GoalSampler,
    source: TrainedRun | None,
) -> RunMeta:
    return RunMeta.new(
        IQL_METHOD,
        config,
        dataset,
        reward_names=list(rewards),
        head_names=sampler.head_names,
        rewards=specs,
        max_training_rho=sampler.goal_distance_percentile(99.0, seed=config.seed),
        encoder_from=None if source is None else EncoderLink(str(source.run_dir.resolve()), source.fingerprint),
        notes={
            "target_network": "Polyak copy of each head's twin Q on the current encoder's features",
            "awr_convention": "weight = min(exp(beta * (Q - V)), awr_weight_cap)",
        },
    )


@keeps_torch_threads
def train(
    dataset_path: str | Path,
    rewards: Sequence[str],
    output: str | Path,
    config: IQLConfig,
    *,
    resume: bool = False,
    overwrite: bool = False,
    encoder_from: str | Path | None = None,
    progress: bool = False,
    stop_after: int | None = None,
) -> Path:
    """Train (or resume) a run: heads for ``rewards`` plus the distance head. Returns the run directory.

    ``stop_after`` ends the process's work after that many steps of this call (checkpointed), as a kill
    would; ``--resume`` continues from the last checkpoint.
    """
    dataset = Dataset(dataset_path)
    directory = RunDir(output)
    resumed, rewards = directory.prepare(dataset, rewards, resume=resume, overwrite=overwrite)
    if resumed is not None:
        encoder_from = resumed.encoder_from.run if resumed.encoder_from else None
    config.validate()
    if config.threads:
        torch.set_num_threads(int(config.threads))
    reward_values, specs = read_rewards(dataset, rewards)
    config.check_collision_cost(largest_step_cost(reward_values))

    source = None
    if encoder_from is not None:
        source = load_run(encoder_from)
        config = _check_encoder_compatible(config, source.config)

    torch.manual_seed(config.seed)
    data = TrajectoryData.from_dataset(dataset, config.goal_source)
    sampler = GoalSampler(data, reward_values, config)
    model = build_model(config, sampler.head_names)
    frames = frames_for(dataset, config.image_size, progress=progress)
    cache = cache_dir(dataset)
    if source is not None:
        model.encoder.load_state_dict(source.model.encoder.state_dict())
        feats = crop_features(source, frames, config.feature_crops, config.seed, cache, progress)
        source_batches = FeatureBatches(sampler, feats, config)
        phases = [Phase(config.total_steps, lambda: source_batches.at, features_given=True)]
    else:

        def phase2_batches() -> Callable[[int], TorchBatch]:
            feats = model_crop_features(model, frames, config, cache, progress)
            return FeatureBatches(sampler, feats, config).at

        phases = [
            Phase(config.steps, lambda: ImageBatches(sampler, frames, config).at, desc="phase 1 (end to end)"),
            Phase(config.total_steps, phase2_batches, features_given=True, desc="phase 2 (cached features)"),
        ]
    learner = IQLLearner(model, config, train_encoder=source is None)
    train_phases(
        directory,
        learner,
        phases,
        resumed=resumed,
        new_meta=lambda: _iql_meta(config, dataset, rewards, specs, sampler, source),
        resume=resume,
        stop_after=stop_after,
        progress=progress,
    )
    return directory.path
