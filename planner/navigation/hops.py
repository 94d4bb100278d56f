"""Hop success: can the policy reach a goal 10-25 frames ahead of a recorded frame, in the simulator?

A hop starts the robot at the true pose of a held-out recorded frame and gives it the goal vector of a
later frame of the same recording (exact, from the true poses: this measures the policy, not the
sensors). It succeeds when the robot comes within ``reach_m`` of the goal without a collision before
``2 x frames + 20`` steps. Hops are split by whether an obstacle (inflated by the robot's radius) lies on
the straight segment from start to goal, where a policy that only aims at the goal would crash.

Measure with ``revind navigate GRAPH --world WORLD --hops N`` (beside straight pursuit of the same goals).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.geometry import relative_goal
from planner.navigation.navigator import NavConfig, PolicySource
from planner.navigation.tracker import WaypointTracker, straight_waypoints


@dataclass(frozen=True)
class Hop:
    start: np.ndarray
    """(x, y, yaw) true pose of the start frame in the world."""
    goal: np.ndarray
    """(x, y) true position of the goal frame."""
    frames: int
    obstacle: bool
    """An obstacle lies on the straight segment from start to goal."""


@dataclass(frozen=True)
class HopResult:
    obstacle: bool
    success: bool
    collided: bool
    steps: int
    final_distance_m: float


def segment_blocked(world: Any, blocked: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the straight segment a -> b (world metres) crosses a ``blocked`` cell of ``world``."""
    length = float(np.hypot(*(b - a)))
    n = max(2, int(length / (0.5 * world.m_per_cell)) + 1)
    pts = a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]
    rc = world.world_to_cell(pts)
    rows = np.clip(rc[:, 0], 0, blocked.shape[0] - 1)
    cols = np.clip(rc[:, 1], 0, blocked.shape[1] - 1)
    return bool(blocked[rows, cols].any())


def sample_hops(
    world: Any,
    truth: dict[str, np.ndarray],
    count: int,
    rng: np.random.Generator,
    frames: tuple[int, int] = (10, 25),
    radius_m: float = 0.3,
) -> list[Hop]:
    """``count`` hops from the recorded frames ``truth`` (traj_id, x, y, yaw in recording order), half of
    them (as far as the recordings allow) with an obstacle on the straight segment."""
    traj = np.asarray(truth["traj_id"], dtype=object)
    xyyaw = np.column_stack([truth["x"], truth["y"], truth["yaw"]]).astype(np.float64)
    ends = np.r_[np.flatnonzero(traj[1:] != traj[:-1]) + 1, len(traj)]
    last = np.repeat(ends - 1, np.diff(np.r_[0, ends]))
    blocked = world.blocked(radius_m)
    want = {True: count // 2, False: count - count // 2}
    hops: list[Hop] = []
    for _ in range(200 * max(count, 1)):
        if not any(want.values()):
            break
        t = int(rng.integers(0, len(traj)))
        k = int(rng.integers(frames[0], frames[1] + 1))
        if t + k > last[t]:
            continue
        start, goal = xyyaw[t], xyyaw[t + k, :2]
        rc = world.world_to_cell(start[None, :2])[0]
        if blocked[int(rc[0]), int(rc[1])]:
            continue
        obstacle = segment_blocked(world, blocked, start[:2], goal)
        if want[obstacle] > 0:
            want[obstacle] -= 1
            hops.append(Hop(start.copy(), goal.copy(), k, obstacle))
    return hops


def drive_hop(
    env_factory: Any, hop: Hop, policy: PolicySource | None, config: NavConfig, reward: str | None, reach_m: float
) -> HopResult:
    """One hop; ``policy`` None = straight pursuit of the goal (no policy)."""
    env = env_factory(hop.start)
    tracker = WaypointTracker(config)
    obs = env.observe()
    limit = 2 * hop.frames + 20
    for step in range(1, limit + 1):
        pose = env.true_pose()
        goal = relative_goal(pose[0], pose[1], pose[2], hop.goal[0], hop.goal[1])
        if policy is None:
            action = straight_waypoints(goal)
        else:
            frames = policy.preprocess([bytes(obs.image)])
            action = np.asarray(policy.policy(policy.encode(frames), goal[None, :], reward))[0]
        obs = env.step(*tracker.command(action))
        distance = float(np.hypot(*(env.true_xy() - hop.goal)))
        if obs.collided:
            return HopResult(hop.obstacle, False, True, step, distance)
        if distance <= reach_m:
            return HopResult(hop.obstacle, True, False, step, distance)
    return HopResult(hop.obstacle, False, False, limit, float(np.hypot(*(env.true_xy() - hop.goal))))


def hop_summary(results: list[HopResult]) -> dict[str, Any]:
    """Success and collision rates, with and without an obstacle on the straight segment."""
    out: dict[str, Any] = {}
    for name, sel in (("obstacle", True), ("clear", False)):
        rows = [r for r in results if r.obstacle == sel]
        out[name] = {
            "hops": len(rows),
            "success_rate": sum(r.success for r in rows) / len(rows) if rows else math.nan,
            "collision_rate": sum(r.collided for r in rows) / len(rows) if rows else math.nan,
        }
    return out
