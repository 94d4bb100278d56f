"""Loss values, the Polyak update, and the rank statistics of the evaluation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from planner.iql.evaluate import partial_spearman, spearman, within_bins_spearman
from planner.iql.losses import awr_actor_loss, expectile_loss, polyak_update, q_loss, value_loss


def test_expectile_loss_values() -> None:
    diff = torch.tensor([2.0, -2.0, 0.5, -1.0])
    # tau * u^2 for u > 0, (1 - tau) * u^2 for u < 0, averaged.
    expected = (0.9 * 4 + 0.1 * 4 + 0.9 * 0.25 + 0.1 * 1) / 4
    assert expectile_loss(diff, 0.9).item() == pytest.approx(expected)
    assert expectile_loss(diff, 0.5).item() == pytest.approx(0.5 * np.mean(diff.numpy() ** 2))


def test_expectile_minimiser_is_the_expectile() -> None:
    q = torch.tensor([0.0, 0.0, 0.0, -10.0])
    v = torch.zeros(1, requires_grad=True)
    opt = torch.optim.SGD([v], lr=0.1)
    for _ in range(2000):
        opt.zero_grad()
        expectile_loss(q - v, 0.9).backward()
        opt.step()
    # Expectile: 0.9 * 3 * (0 - v) = 0.1 * (v + 10) -> v = -1 / 2.8
    assert v.item() == pytest.approx(-1 / 2.8, abs=1e-4)


def test_value_loss_uses_the_twin_minimum() -> None:
    v = torch.tensor([0.0, 0.0])
    loss, info = value_loss(v, torch.tensor([1.0, -1.0]), torch.tensor([2.0, -3.0]), 0.9)
    assert loss.item() == pytest.approx((0.9 * 1 + 0.1 * 9) / 2)
    assert info["v_mean"] == 0.0


def test_q_loss_target_and_mask() -> None:
    q = torch.tensor([-1.0, -1.0])
    loss, _ = q_loss(q, q, torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 0.0]), torch.tensor([-10.0, -10.0]), 0.9)
    # targets: -1 + 0.9 * -10 = -10 (mask 1); 0 (terminal)
    assert loss.item() == pytest.approx(2 * ((9.0**2 + 1.0**2) / 2))


def test_awr_weights_are_exp_beta_advantage_capped() -> None:
    log_prob = torch.tensor([-1.0, -1.0, -1.0])
    q = torch.tensor([1.0, 0.0, 10.0])
    v = torch.zeros(3)
    loss, info = awr_actor_loss(log_prob, q, v, beta=1.0, weight_cap=100.0)
    assert loss.item() == pytest.approx((np.e + 1.0 + 100.0) / 3)
    assert info["awr_capped"] == pytest.approx(1 / 3)


def test_polyak_update() -> None:
    src, tgt = nn.Linear(2, 1), nn.Linear(2, 1)
    with torch.no_grad():
        src.weight.fill_(1.0), src.bias.fill_(1.0), tgt.weight.fill_(0.0), tgt.bias.fill_(0.0)
    polyak_update(tgt, src, 0.25)
    assert torch.allclose(tgt.weight, torch.full((1, 2), 0.25))
    polyak_update(tgt, src, 0.25)
    assert torch.allclose(tgt.bias, torch.tensor([0.25 + 0.75 * 0.25]))


def test_partial_spearman_removes_the_shared_distance() -> None:
    rng = np.random.default_rng(0)
    rho = rng.uniform(1, 10, 2000)
    detour = rng.uniform(0, 5, 2000)
    cost = rho + detour
    only_rho = rho + rng.normal(0, 0.01, 2000)
    knows_detour = rho + detour + rng.normal(0, 0.3, 2000)
    assert spearman(only_rho, cost) > 0.7  # distance alone scores high ...
    assert abs(partial_spearman(only_rho, cost, rho)) < 0.1  # ... but explains nothing beyond itself
    assert partial_spearman(knows_detour, cost, rho) > 0.8
    assert within_bins_spearman(knows_detour, cost, rho) > within_bins_spearman(only_rho, cost, rho) + 0.5
