"""Goal-conditioned behaviour cloning (BC) and filtered BC (fBC), the paper's flat baselines.

Both train an encoder and one actor, with the IQL run's encoder architecture, actor, preset sizes and
goal relabelling (:class:`planner.iql.sampler.GoalSampler`): the actor regresses the dataset's next 5
waypoints for the relabelled goal by maximum likelihood, ``L = −E[log π(a | s, g)]``, which is IQL's AWR
actor loss with every weight 1. Unlike IQL's actor, the BC actor trains the encoder (there is no critic).

fBC is BC on the trajectories whose aggregate reward is in the top half, per reward. The aggregate of a
trajectory is its *mean per-step reward* (the sum would rank every long drive last under a strictly
negative reward, whatever its terrain); trajectories are ranked by it and the first ``ceil(n / 2)`` kept
(ties broken by trajectory id, so the split is deterministic).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from planner.iql.config import IQLConfig
from planner.iql.networks import GOAL_DIM, GaussianActor, build_encoder

Info = dict[str, float]

BC_HEAD = "bc"
"""The one actor of a BC run (it has no reward)."""
KEEP_FRACTION = 0.5
"""fBC keeps this fraction of the trajectories (the paper's top 50%)."""


def bc_loss(log_prob: torch.Tensor, mean: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, Info]:
    """L_BC = −E[ log π(a | s, g) ] over the batch; ``info`` adds the waypoints' mean squared error."""
    loss = -log_prob.mean()
    return loss, {"bc_loss": loss.item(), "waypoint_mse": (mean - action).pow(2).mean().item()}


class PolicyHead(nn.Module):
    """An actor alone (a baseline has no value or Q head)."""

    def __init__(self, feature_dim: int, action_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.actor = GaussianActor(feature_dim + GOAL_DIM, hidden, action_dim)


class PolicyModel(nn.Module):
    """Encoder + one :class:`PolicyHead` per name; the attribute layout of :class:`IQLModel`."""

    def __init__(
        self, encoder: nn.Module, head_names: Sequence[str], feature_dim: int, action_dim: int, hidden: Sequence[int]
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.head_names = list(head_names)
        self.heads = nn.ModuleDict({name: PolicyHead(feature_dim, action_dim, hidden) for name in head_names})
        self.feature_dim = feature_dim
        self.action_dim = action_dim

    def head(self, name: str) -> PolicyHead:
        """The named head, typed (``heads[name]`` is a plain ``nn.Module`` to a type checker)."""
        return cast(PolicyHead, self.heads[name])


def build_policy_model(config: IQLConfig, head_names: Sequence[str], obs_dim: int | None = None) -> PolicyModel:
    """The baseline model of ``config``: the IQL encoder and actor, sized by the same preset."""
    encoder = build_encoder(config, obs_dim)
    return PolicyModel(encoder, head_names, config.feature_dim, 2 * config.num_waypoints, config.hidden_dims)


class BCLearner:
    """One Adam over the encoder and the actor; :meth:`update` is one gradient step on ``L_BC``."""

    def __init__(self, model: PolicyModel, config: IQLConfig) -> None:
        if len(model.head_names) != 1:
            raise ValueError("a baseline run trains exactly one actor")
        self.model = model
        self.config = config
        self.head = model.head(model.head_names[0])
        self.optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate, fused=True)

    def update(self, batch: Any, *, features_given: bool = False) -> dict[str, float]:
        feat = batch.obs if features_given else self.model.encoder(batch.obs)
        state_goal = torch.cat([feat, batch.goal], 1)
        actor = self.head.actor
        loss, info = bc_loss(actor.log_prob(state_goal, batch.action), actor(state_goal).detach(), batch.action)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        info["log_std_mean"] = actor.log_std.mean().item()
        info["terminal_fraction"] = batch.terminal_fraction
        info["collision_fraction"] = batch.collision_fraction
        return info

    def state_dict(self) -> dict[str, Any]:
        return {"model": self.model.state_dict(), "optimizers": {"actor": self.optimizer.state_dict()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizers"]["actor"])


@dataclass
class TrajectoryFilter:
    """fBC's choice of trajectories under one reward."""

    keep: NDArray[np.bool_]
    """Per frame: whether its trajectory is kept."""
    scores: dict[str, float]
    """Per trajectory id: its mean per-step reward."""
    kept: list[str]
    threshold: float
    """The lowest kept trajectory's score."""

    def summary(self, reward: str) -> dict[str, Any]:
        return {
            "reward": reward,
            "aggregate": "mean per-step reward over the trajectory's frames",
            "keep_fraction": KEEP_FRACTION,
            "kept_trajectories": len(self.kept),
            "total_trajectories": len(self.scores),
            "kept_frames": int(self.keep.sum()),
            "total_frames": len(self.keep),
            "threshold": self.threshold,
            "mean_score_kept": float(np.mean([self.scores[t] for t in self.kept])),
            "mean_score_all": float(np.mean(list(self.scores.values()))),
        }


def top_trajectories(
    traj_id: Sequence[str] | NDArray, reward: NDArray[np.floating], fraction: float = KEEP_FRACTION
) -> TrajectoryFilter:
    """The trajectories in the top ``fraction`` by mean per-step reward (ceil of the count; ties by id)."""
    ids = np.asarray(traj_id, dtype=object)
    values = np.asarray(reward, dtype=np.float64)
    if len(ids) != len(values) or len(ids) == 0:
        raise ValueError("traj_id and reward must be non-empty and row-aligned")
    names, inverse = np.unique(ids.astype(str), return_inverse=True)
    sums = np.bincount(inverse, weights=values, minlength=len(names))
    counts = np.bincount(inverse, minlength=len(names))
    means = sums / counts
    order = sorted(range(len(names)), key=lambda i: (-means[i], names[i]))
    n_keep = max(1, math.ceil(fraction * len(names)))
    kept_idx = np.array(order[:n_keep])
    kept_mask = np.zeros(len(names), dtype=bool)
    kept_mask[kept_idx] = True
    return TrajectoryFilter(
        keep=kept_mask[inverse],
        scores={str(n): float(m) for n, m in zip(names, means, strict=True)},
        kept=[str(names[i]) for i in kept_idx],
        threshold=float(means[kept_idx].min()),
    )
