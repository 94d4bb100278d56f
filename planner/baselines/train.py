"""``revind train --method bc|fbc``: a baseline run in the run-directory format of IQL runs.

The loop, the batches, checkpoints, metrics and resume are IQL's (:mod:`planner.iql.loop`); only the
learner (:class:`planner.baselines.bc.BCLearner`) and, for fBC, the frames it may sample differ.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from datatools.dataset import Dataset
from planner.baselines.bc import BC_HEAD, BCLearner, build_policy_model, top_trajectories
from planner.iql.batches import ImageBatches
from planner.iql.config import IQLConfig
from planner.iql.errors import RunError, TrainingInputError
from planner.iql.frames_cache import frames_for
from planner.iql.loop import train_in
from planner.iql.run import RunDir, RunMeta
from planner.iql.sampler import GoalSampler, TrajectoryData
from planner.iql.train import read_rewards

BASELINE_METHODS = ("bc", "fbc")


def _check_rewards(method: str, rewards: Sequence[str]) -> list[str]:
    if method not in BASELINE_METHODS:
        raise TrainingInputError(f"unknown baseline {method!r}", field="method", hint=f"one of {BASELINE_METHODS}")
    rewards = list(rewards)
    if method == "bc" and rewards:
        raise TrainingInputError(
            "BC uses no reward", field="reward", hint="drop --reward, or use --method fbc to filter by one"
        )
    if method == "fbc" and len(rewards) != 1:
        raise TrainingInputError(
            f"fBC filters by exactly one reward, got {len(rewards)}",
            field="reward",
            hint="pass one --reward NAME (train one fBC run per reward)",
        )
    return rewards


def _baseline_meta(
    method: str,
    config: IQLConfig,
    dataset: Dataset,
    rewards: list[str],
    head: str,
    specs: dict[str, Any],
    filter_info: dict[str, Any] | None,
    sampler: GoalSampler,
) -> RunMeta:
    return RunMeta.new(
        method,
        config,
        dataset,
        reward_names=rewards,
        head_names=[head],
        rewards=specs,
        max_training_rho=sampler.goal_distance_percentile(99.0, seed=config.seed),
        filter=filter_info,
        notes={"actor_loss": "-E[log pi(a | s, g)] on relabelled goals; the actor trains the encoder"},
    )


def train_baseline(
    dataset_path: str | Path,
    method: str,
    rewards: Sequence[str],
    output: str | Path,
    config: IQLConfig,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = False,
    stop_after: int | None = None,
) -> Path:
    """Train (or resume) a BC or fBC run; returns the run directory. ``stop_after`` as in IQL's ``train``."""
    dataset = Dataset(dataset_path)
    directory = RunDir(output)
    if resume and directory.meta.method != method:
        found = directory.meta.method
        raise RunError(
            f"is a {found} run, not {method}", path=directory.path, field="method", hint=f"resume with --method {found}"
        )
    resumed, rewards = directory.prepare(dataset, rewards, resume=resume, overwrite=overwrite)
    rewards = _check_rewards(method, rewards)
    config = config.replace(phase2_steps=0)  # the policy trains its own encoder: one phase, end to end
    config.validate()
    if config.threads:
        torch.set_num_threads(int(config.threads))
    torch.manual_seed(config.seed)

    data = TrajectoryData.from_dataset(dataset, config.goal_source)
    filter_info: dict[str, Any] | None = None
    specs: dict[str, Any] = {}
    if method == "fbc":
        values, specs = read_rewards(dataset, rewards)
        chosen = top_trajectories(data.traj_id, values[rewards[0]])
        filter_info = chosen.summary(rewards[0])
        # Frames of dropped trajectories lose their pose: the sampler then never draws them, as start or goal.
        data.px = np.where(chosen.keep, data.px, np.nan)
    sampler = GoalSampler(data, {}, config, with_distance_head=False)
    head = BC_HEAD if method == "bc" else rewards[0]
    model = build_policy_model(config, [head])
    frames = frames_for(dataset, config.image_size, progress=progress)
    batches = ImageBatches(sampler, frames, config)
    train_in(
        directory,
        BCLearner(model, config),
        batches.at,
        resumed=resumed,
        new_meta=lambda: _baseline_meta(method, config, dataset, rewards, head, specs, filter_info, sampler),
        resume=resume,
        stop_after=stop_after,
        progress=progress,
        desc=f"training {method}",
    )
    return directory.path
