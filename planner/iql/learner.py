"""The IQL update over all heads with one encoder pass (:class:`IQLLearner`), and its batch type.

One update (per batch, all heads at once):

* the encoder runs once on ``s`` (with gradient) and once on ``s'`` (without), for all heads together;
  value and actor heads see detached features;
* per head: ``L_V`` (expectile of the target twin-Q minimum), ``L_Q`` (regression to r + γ·m·V(s', g)),
  ``L_π`` (AWR); the losses are summed and stepped by three Adam optimisers (critic = encoder + every Q,
  values, actors), then every target Q moves by Polyak averaging.

The target network is a Polyak copy of each head's twin Q, applied to the current (detached) encoder
features: the encoder itself has no target copy, which saves a third encoder pass per step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from planner.iql.config import IQLConfig
from planner.iql.losses import awr_actor_loss, polyak_update, q_loss, value_loss
from planner.iql.networks import IQLModel
from planner.iql.sampler import RelabelledBatch


@dataclass
class TorchBatch:
    """Model inputs of one update: observations are uint8 images, vectors, or cached features."""

    obs: torch.Tensor
    next_obs: torch.Tensor
    goal: torch.Tensor
    next_goal: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    """(B, heads)."""
    mask: torch.Tensor
    terminal_fraction: float = 0.0
    collision_fraction: float = 0.0


def to_torch_batch(rb: RelabelledBatch, obs: np.ndarray, next_obs: np.ndarray) -> TorchBatch:
    return TorchBatch(
        obs=torch.from_numpy(np.ascontiguousarray(obs)),
        next_obs=torch.from_numpy(np.ascontiguousarray(next_obs)),
        goal=torch.from_numpy(rb.goal),
        next_goal=torch.from_numpy(rb.next_goal),
        action=torch.from_numpy(rb.action),
        reward=torch.from_numpy(rb.reward),
        mask=torch.from_numpy(rb.mask),
        terminal_fraction=rb.terminal_fraction,
        collision_fraction=rb.collision_fraction,
    )


class IQLLearner:
    """Owns the model, the target Qs and the optimisers; :meth:`update` is one gradient step."""

    def __init__(self, model: IQLModel, config: IQLConfig, *, train_encoder: bool = True) -> None:
        self.model = model
        self.config = config
        self.train_encoder = train_encoder
        self.target = model.target_q()
        heads = [model.head(name) for name in model.head_names]
        critic = [p for h in heads for p in h.q.parameters()]
        if train_encoder:
            critic += list(model.encoder.parameters())
        else:
            for p in model.encoder.parameters():
                p.requires_grad_(False)
        lr = config.learning_rate
        self.critic_opt = torch.optim.Adam(critic, lr=lr, fused=True)
        self.value_opt = torch.optim.Adam([p for h in heads for p in h.value.parameters()], lr=lr, fused=True)
        self.actor_opt = torch.optim.Adam([p for h in heads for p in h.actor.parameters()], lr=lr, fused=True)
        self.optimizers = {"critic": self.critic_opt, "value": self.value_opt, "actor": self.actor_opt}

    def features(self, batch: TorchBatch, features_given: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """Encoder features of ``s`` (with gradient, for the critics) and ``s'`` (without: only V(s') uses
        them), each computed once per batch and shared by every head."""
        if features_given:
            return batch.obs, batch.next_obs
        with torch.no_grad():
            next_feat = self.model.encoder(batch.next_obs)
        if self.train_encoder:
            return self.model.encoder(batch.obs), next_feat
        with torch.no_grad():
            return self.model.encoder(batch.obs), next_feat

    def update(self, batch: TorchBatch, *, features_given: bool = False) -> dict[str, float]:
        cfg = self.config
        feat, next_feat = self.features(batch, features_given)
        fixed, next_fixed = feat.detach(), next_feat.detach()
        state_goal = torch.cat([fixed, batch.goal], 1)
        next_state_goal = torch.cat([next_fixed, batch.next_goal], 1)
        critic_in = torch.cat([feat, batch.goal, batch.action], 1)
        fixed_in = torch.cat([fixed, batch.goal, batch.action], 1)
        total = feat.new_zeros(())
        info: dict[str, float] = {}
        for k, name in enumerate(self.model.head_names):
            head = self.model.head(name)
            with torch.no_grad():
                tq1, tq2 = self.target[name](fixed_in)
                next_v = head.v(next_state_goal)
            v = head.v(state_goal)
            lv, iv = value_loss(v, tq1, tq2, cfg.expectile)
            q1, q2 = head.q(critic_in)
            lq, iq = q_loss(q1, q2, batch.reward[:, k], batch.mask, next_v, cfg.gamma)
            log_prob = head.actor.log_prob(state_goal, batch.action)
            la, ia = awr_actor_loss(log_prob, torch.minimum(tq1, tq2), v, cfg.beta, cfg.awr_weight_cap)
            total = total + lv + lq + la
            for key, value in {**iv, **iq, **ia}.items():
                info[f"{name}/{key}"] = value
        for opt in self.optimizers.values():
            opt.zero_grad(set_to_none=True)
        total.backward()
        for opt in self.optimizers.values():
            opt.step()
        for name in self.model.head_names:
            polyak_update(self.target[name], self.model.head(name).q, cfg.polyak)
        info["terminal_fraction"] = batch.terminal_fraction
        info["collision_fraction"] = batch.collision_fraction
        return info

    def state_dict(self) -> dict[str, Any]:
        return {
            "model": self.model.state_dict(),
            "target": self.target.state_dict(),
            "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.target.load_state_dict(state["target"])
        for k, o in self.optimizers.items():
            o.load_state_dict(state["optimizers"][k])
