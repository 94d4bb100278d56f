"""The losses of IQL (Kostrikov et al. 2022) as ReViND uses them, one small pure function each.

Each returns ``(loss, info)`` where ``info`` holds detached scalars for logging. Notation: ``s`` state,
``g`` goal, ``a`` action, ``r`` reward, ``m`` mask (0 on terminal samples), ``Q̂`` the Polyak target Q.
"""

from __future__ import annotations

import math

import torch
from torch import nn

Info = dict[str, float]


def expectile_loss(diff: torch.Tensor, tau: float) -> torch.Tensor:
    """L₂^τ(u) = |τ − 1(u < 0)| · u², averaged; ``diff`` is u = Q − V."""
    weight = torch.where(diff < 0, 1.0 - tau, tau)
    return (weight * diff.pow(2)).mean()


def value_loss(
    v: torch.Tensor, target_q1: torch.Tensor, target_q2: torch.Tensor, tau: float
) -> tuple[torch.Tensor, Info]:
    """L_V = E[ L₂^τ( min(Q̂₁, Q̂₂)(s, a, g) − V(s, g) ) ]."""
    q = torch.minimum(target_q1, target_q2).detach()
    loss = expectile_loss(q - v, tau)
    return loss, {
        "value_loss": loss.item(),
        "v_mean": v.mean().item(),
        "v_min": v.min().item(),
        "v_max": v.max().item(),
    }


def q_loss(
    q1: torch.Tensor, q2: torch.Tensor, reward: torch.Tensor, mask: torch.Tensor, next_v: torch.Tensor, gamma: float
) -> tuple[torch.Tensor, Info]:
    """L_Q = E[ (r + γ · m · V(s', g) − Q_i(s, a, g))² ] summed over the twins i = 1, 2."""
    target = (reward + gamma * mask * next_v).detach()
    loss = (q1 - target).pow(2).mean() + (q2 - target).pow(2).mean()
    return loss, {"q_loss": loss.item(), "q_mean": q1.mean().item()}


def awr_actor_loss(
    log_prob: torch.Tensor, target_q: torch.Tensor, v: torch.Tensor, beta: float, weight_cap: float
) -> tuple[torch.Tensor, Info]:
    """L_π = −E[ min(exp(β · (Q̂(s, a, g) − V(s, g))), cap) · log π(a | s, g) ] (multiply form of β)."""
    advantage = (target_q - v).detach()
    weight = torch.exp(beta * advantage).clamp(max=weight_cap)
    loss = -(weight * log_prob).mean()
    return loss, {
        "actor_loss": loss.item(),
        "adv_mean": advantage.mean().item(),
        "awr_capped": (beta * advantage >= math.log(weight_cap)).float().mean().item(),
    }


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, rate: float) -> None:
    """θ̂ ← (1 − rate) · θ̂ + rate · θ, parameter by parameter."""
    for t, s in zip(target.parameters(), source.parameters(), strict=True):
        t.mul_(1.0 - rate).add_(s, alpha=rate)
