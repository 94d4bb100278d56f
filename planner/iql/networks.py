"""Networks of goal-conditioned IQL: one shared encoder, and per reward a value, twin-Q and actor head.

Encoder (trained only by the critics): Impala CNN -> Dense(feature_dim) -> LayerNorm -> tanh. Every head
takes ``concat(features, goal)`` (and the action, for Q). Value and actor heads are fed detached features
(the stop-gradient of ReViND), so only the Q losses shape the encoder.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import cast

import torch
from torch import nn

from planner.iql.config import IQLConfig

GOAL_DIM = 3
LOG_STD_RANGE = (-5.0, 2.0)


class ResidualBlock(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv0 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv1(torch.relu(self.conv0(torch.relu(x))))


class ImpalaEncoder(nn.Module):
    """uint8 images ``(B, h, w, 3)`` -> features ``(B, feature_dim)`` in [-1, 1]."""

    def __init__(self, channels: Sequence[int], blocks: int, feature_dim: int, image_size: tuple[int, int]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for c in channels:
            layers += [nn.Conv2d(c_in, c, 3, padding=1), nn.MaxPool2d(3, stride=2, padding=1)]
            layers += [ResidualBlock(c) for _ in range(blocks)]
            c_in = c
        self.conv = nn.Sequential(*layers)
        w, h = image_size
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, 3, h, w)).numel()
        self.flat_dim = flat
        self.project = nn.Sequential(nn.Linear(flat, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images.permute(0, 3, 1, 2).float().mul_(1.0 / 255.0).sub_(0.5)
        x = torch.relu(self.conv(x))
        return self.project(x.flatten(1))


class VectorEncoder(nn.Module):
    """Low-dimensional observations -> features, with the same Dense -> LayerNorm -> tanh projection."""

    def __init__(self, obs_dim: int, feature_dim: int) -> None:
        super().__init__()
        self.project = nn.Sequential(nn.Linear(obs_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.project(obs.float())


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h), nn.ReLU()]
        in_dim = h
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class TwinQ(nn.Module):
    def __init__(self, in_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.q1 = mlp(in_dim, hidden, 1)
        self.q2 = mlp(in_dim, hidden, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


class GaussianActor(nn.Module):
    """π(a | s, g) = N(mean(s, g), diag(exp(log_std))²), log_std state-independent."""

    def __init__(self, in_dim: int, hidden: Sequence[int], action_dim: int) -> None:
        super().__init__()
        self.mean = mlp(in_dim, hidden, action_dim)
        self.log_std = nn.Parameter(torch.zeros(action_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mean(x)

    def log_prob(self, x: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        mean = self.mean(x)
        log_std = self.log_std.clamp(*LOG_STD_RANGE)
        z = (action - mean) * torch.exp(-log_std)
        return (-0.5 * z.pow(2) - log_std - 0.5 * torch.log(torch.tensor(2 * torch.pi))).sum(-1)


class Head(nn.Module):
    """Value, twin Q and actor of one reward, on ``concat(features, goal[, action])``."""

    def __init__(self, feature_dim: int, action_dim: int, hidden: Sequence[int]) -> None:
        super().__init__()
        sg = feature_dim + GOAL_DIM
        self.value = mlp(sg, hidden, 1)
        self.q = TwinQ(sg + action_dim, hidden)
        self.actor = GaussianActor(sg, hidden, action_dim)

    def v(self, feat_goal: torch.Tensor) -> torch.Tensor:
        return self.value(feat_goal).squeeze(-1)


class IQLModel(nn.Module):
    """Shared encoder + one :class:`Head` per name (rewards, then the distance head)."""

    def __init__(
        self, encoder: nn.Module, head_names: Sequence[str], feature_dim: int, action_dim: int, hidden: Sequence[int]
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.head_names = list(head_names)
        self.heads = nn.ModuleDict({name: Head(feature_dim, action_dim, hidden) for name in head_names})
        self.feature_dim = feature_dim
        self.action_dim = action_dim

    def head(self, name: str) -> Head:
        """The named head, typed (``heads[name]`` is a plain ``nn.Module`` to a type checker)."""
        return cast(Head, self.heads[name])

    def target_q(self) -> nn.ModuleDict:
        """A frozen copy of every head's twin Q (the Polyak target), on the same (detached) features."""
        target = nn.ModuleDict({name: copy.deepcopy(self.head(name).q) for name in self.head_names})
        for p in target.parameters():
            p.requires_grad_(False)
        return target


def build_encoder(config: IQLConfig, obs_dim: int | None = None) -> nn.Module:
    """The Impala image encoder of ``config`` (or a vector-observation one when ``obs_dim`` is given)."""
    if obs_dim is None:
        return ImpalaEncoder(config.encoder_channels, config.encoder_blocks, config.feature_dim, config.image_size)
    return VectorEncoder(obs_dim, config.feature_dim)


def build_model(config: IQLConfig, head_names: Sequence[str], obs_dim: int | None = None) -> IQLModel:
    """The image model of ``config`` (or a vector-observation one when ``obs_dim`` is given)."""
    encoder = build_encoder(config, obs_dim)
    return IQLModel(encoder, head_names, config.feature_dim, 2 * config.num_waypoints, config.hidden_dims)
