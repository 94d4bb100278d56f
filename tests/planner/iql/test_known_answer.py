"""Known answer: on a 1-D chain with one-hot observations, the learned V matches tabular expectile VI.

The data: trajectories along a chain that step +1 or +2 positions at random; a per-position reward with
"grass" cells (collisions are covered by the sampler tests: a rare -C sample only adds noise here).
Goals are 2..6 frames ahead: with goals 1 ahead, "reach t+1" (terminal) and "1 ahead" (not terminal)
samples have identical inputs and different targets, an irreducible noise that slows the fit.
The sampler, the losses and the learner are the production ones (with a vector encoder instead of
the CNN, and the action cut to 1 waypoint so Q sees only what moves the robot). The tabular side
enumerates the sampler's relabelling distribution exactly and iterates
Q(s,a,g) = E[r + γ·m·V(s',g')],  V(s,g) = expectile_τ over the data's actions of Q.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest
import torch

from planner.iql.batches import VectorBatches
from planner.iql.config import IQLConfig
from planner.iql.learner import IQLLearner
from planner.iql.networks import build_model
from planner.iql.sampler import GoalSampler, TrajectoryData

CHAIN = 10


def chain_data(seed: int = 0, trajectories: int = 24) -> tuple[TrajectoryData, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    trajs = []
    for _ in range(trajectories):
        p = int(rng.integers(0, 3))
        end = int(rng.integers(CHAIN - 4, CHAIN + 1))
        steps = []
        while p < end:
            steps.append(p)
            p += 1 if rng.random() < 0.6 else 2
        trajs.append(steps)
    ids, pos, collision = [], [], []
    for k, steps in enumerate(trajs):
        ids += [f"t{k:03d}"] * len(steps)
        pos += steps
        collision += [False] * len(steps)
    pos_a = np.asarray(pos, dtype=np.float64)
    data = TrajectoryData(
        traj_id=np.asarray(ids, dtype=object),
        px=pos_a,
        py=np.zeros_like(pos_a),
        heading=np.zeros_like(pos_a),
        collision=np.asarray(collision),
    )
    grass = np.isin(np.arange(CHAIN), [3, 4, 7])
    reward = (-1.0 + 0.75 * grass[pos_a.astype(int)]).astype(np.float32)
    return data, reward, pos_a.astype(int)


def exact_distribution(sampler: GoalSampler) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every (t, goal, reached) the sampler can draw, with its probability."""
    cfg = sampler.config
    t_list, g_list, r_list, w_list = [], [], [], []
    for t in sampler.reach_pool:
        for g in (t, min(t + 1, sampler.last[t])):
            t_list.append(t), g_list.append(g), r_list.append(True)
            w_list.append(cfg.p_reach / len(sampler.reach_pool) / 2)
    for t in sampler.far_pool:
        hi = min(cfg.goal_max_steps, sampler.last[t] - t)
        for off in range(cfg.goal_min_steps, hi + 1):
            t_list.append(t), g_list.append(t + off), r_list.append(False)
            w_list.append((1 - cfg.p_reach) / len(sampler.far_pool) / (hi - cfg.goal_min_steps + 1))
    return np.array(t_list), np.array(g_list), np.array(r_list), np.array(w_list)


def expectile(values: np.ndarray, weights: np.ndarray, tau: float) -> float:
    v = float(np.average(values, weights=weights))
    for _ in range(100):
        c = np.where(values >= v, tau, 1 - tau) * weights
        v_new = float(np.sum(c * values) / np.sum(c))
        if abs(v_new - v) < 1e-12:
            break
        v = v_new
    return v


def tabular_values(sampler: GoalSampler, pos: np.ndarray, head: int) -> dict[tuple[int, float, float], float]:
    """V keyed by (position, cos φ, ρ) of the goal (on the chain, sin φ = 0)."""
    cfg = sampler.config
    t, g, reached, w = exact_distribution(sampler)
    b = sampler.batch_for(t, g, reached)
    s_key = [(int(pos[i]), *np.round(b.goal[k, 1:], 4).tolist()) for k, i in enumerate(t)]
    n_key = [(int(pos[b.next_frame[k]]), *np.round(b.next_goal[k, 1:], 4).tolist()) for k, i in enumerate(t)]
    a_key = [(s_key[k], round(float(b.action[k, 0]), 4)) for k in range(len(t))]
    r, m = b.reward[:, head].astype(np.float64), b.mask.astype(np.float64)
    by_state: dict[tuple, list[int]] = defaultdict(list)
    by_action: dict[tuple, list[int]] = defaultdict(list)
    for k in range(len(t)):
        by_state[s_key[k]].append(k)
        by_action[a_key[k]].append(k)
    v = dict.fromkeys(by_state, 0.0)
    for _ in range(500):
        targets = np.array([r[k] + cfg.gamma * m[k] * v.get(n_key[k], 0.0) for k in range(len(t))])
        q = np.empty(len(t))
        for ks in by_action.values():
            q[ks] = np.average(targets[ks], weights=w[ks])
        new = {s: expectile(q[ks], w[ks], cfg.expectile) for s, ks in by_state.items()}
        delta = max(abs(new[s] - v[s]) for s in v)
        v = new
        if delta < 1e-9:
            break
    missing = {n_key[k] for k in range(len(t)) if m[k] > 0 and n_key[k] not in v}
    assert not missing, f"bootstrapped keys outside the data: {sorted(missing)[:5]}"
    return v


@pytest.fixture
def one_thread():
    """Tiny matrices: one thread is fastest, and spares the cores other tests share."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_learned_value_matches_tabular_expectile_iteration(one_thread: None) -> None:
    torch.manual_seed(0)
    cfg = IQLConfig(
        feature_dim=32,
        hidden_dims=(128, 128),
        p_reach=0.2,
        goal_min_steps=2,
        goal_max_steps=6,
        num_waypoints=1,
        gamma=0.9,
        expectile=0.9,
        polyak=0.05,
        learning_rate=1e-3,
        batch_size=512,
        steps=2000,
    )
    data, reward, pos = chain_data()
    sampler = GoalSampler(data, {"grass": reward}, cfg, with_distance_head=False)
    obs = np.eye(CHAIN, dtype=np.float32)[pos]
    model = build_model(cfg, sampler.head_names, obs_dim=CHAIN)
    learner = IQLLearner(model, cfg)
    batches = VectorBatches(sampler, obs, cfg, np.random.default_rng(0))
    for step in range(cfg.steps):
        if step == int(0.6 * cfg.steps):  # a learning-rate drop for the last 40%, to settle SGD noise
            for opt in learner.optimizers.values():
                for group in opt.param_groups:
                    group["lr"] = cfg.learning_rate / 10
        learner.update(batches.next())

    table = tabular_values(sampler, pos, head=0)
    t, g, reached, w = exact_distribution(sampler)
    b = sampler.batch_for(t, g, reached)
    mass: dict[tuple, float] = defaultdict(float)
    for k in range(len(t)):
        mass[(int(pos[t[k]]), *np.round(b.goal[k, 1:], 4).tolist())] += w[k]
    keys = sorted(table)
    s = torch.from_numpy(np.eye(CHAIN, dtype=np.float32)[[k[0] for k in keys]])
    goals = torch.tensor([[0.0, k[1], k[2]] for k in keys])
    with torch.no_grad():
        v_net = model.heads["grass"].v(torch.cat([model.encoder(s), goals], 1)).numpy()
    v_tab = np.array([table[k] for k in keys])
    weight = np.array([mass[k] for k in keys])
    assert v_tab.min() < -1.5, "the chain must be long enough for values to matter"
    weighted_rel = np.sum(weight * np.abs(v_net - v_tab)) / np.sum(weight * np.abs(v_tab))
    rel = np.abs(v_net - v_tab) / np.maximum(np.abs(v_tab), 0.25)
    print(f"V vs tabular: data-weighted relative error {weighted_rel:.4f}, mean {rel.mean():.4f}, max {rel.max():.4f}")
    assert weighted_rel < 0.03
    assert rel.mean() < 0.03
