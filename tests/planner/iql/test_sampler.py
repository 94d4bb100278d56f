"""Goal relabelling: ranges, terminal and collision samples, goal and waypoint frames, crops."""

from __future__ import annotations

import numpy as np
import pytest

from datatools.paper_rewards import DISTANCE
from planner.iql.config import IQLConfig
from planner.iql.errors import TrainingInputError
from planner.iql.sampler import GoalSampler, TrajectoryData, random_crop, segment_bounds


def straight_line(lengths: list[int], collision_at: dict[int, list[int]] | None = None) -> TrajectoryData:
    """Trajectories along +x at 1 m per step, facing +x; trajectory k starts at y = 10 k."""
    ids, xs, ys, flags = [], [], [], []
    for k, n in enumerate(lengths):
        ids += [f"t{k}"] * n
        xs += list(range(n))
        ys += [10.0 * k] * n
        f = [False] * n
        for s in (collision_at or {}).get(k, []):
            f[s] = True
        flags += f
    x = np.asarray(xs, dtype=np.float64)
    return TrajectoryData(np.asarray(ids, dtype=object), x, np.asarray(ys), np.zeros_like(x), np.asarray(flags))


def test_segments_split_at_trajectories_and_missing_poses() -> None:
    valid = np.array([True, True, False, True, True, True, True])
    first, last = segment_bounds(np.array(["a", "a", "a", "a", "b", "b", "b"], dtype=object), valid)
    assert first.tolist() == [0, 0, -1, 3, 4, 4, 4]
    assert last.tolist() == [1, 1, -1, 3, 6, 6, 6]


def test_relabel_ranges_and_reach_fraction() -> None:
    cfg = IQLConfig(p_reach=0.1, goal_min_steps=10, goal_max_steps=50)
    sampler = GoalSampler(straight_line([80, 30]), {"r": np.full(110, -1.0, np.float32)}, cfg)
    b = sampler.sample(np.random.default_rng(0), 20_000)
    offset = b.goal_frame - b.frame
    same_traj = sampler.first[b.goal_frame] == sampler.first[b.frame]
    assert same_traj.all()
    assert set(np.unique(offset[b.reached])) <= {0, 1}
    far = offset[~b.reached]
    assert far.min() == 10 and far.max() == 50
    # The 30-frame trajectory only offers goals up to its end.
    short = ~b.reached & (b.frame >= 80)
    assert (b.goal_frame[short] <= 109).all() and offset[short].max() == 29 - 0
    assert abs(b.reached.mean() - 0.1) < 0.01
    assert b.terminal_fraction == pytest.approx(b.reached.mean())
    # Far goals are uniform over the offsets a frame allows: frame 0 of an 80-frame trajectory, 10..50.
    sampled = np.bincount(far[b.frame[~b.reached] == 0], minlength=51)[10:]
    assert sampled.sum() > 0 and (sampled > 0).sum() > 20


def test_terminal_samples_have_zero_reward_and_mask() -> None:
    cfg = IQLConfig(p_reach=0.5, goal_min_steps=2, goal_max_steps=5)
    reward = np.full(40, -0.25, np.float32)
    sampler = GoalSampler(straight_line([40]), {"grass": reward}, cfg)
    b = sampler.sample(np.random.default_rng(1), 2000)
    assert sampler.head_names == ["grass", DISTANCE]
    assert (b.reward[b.reached] == 0).all() and (b.mask[b.reached] == 0).all()
    assert (b.reward[~b.reached, 0] == -0.25).all() and (b.reward[~b.reached, 1] == -1.0).all()
    assert (b.mask[~b.reached] == 1).all()
    # Reaching the next frame: the goal is 1 m ahead; reaching the current one: on the robot.
    nxt = b.reached & (b.goal_frame == b.frame + 1)
    np.testing.assert_allclose(b.goal[nxt], np.tile([0.0, 1.0, 1.0], (nxt.sum(), 1)), atol=1e-6)
    here = b.reached & (b.goal_frame == b.frame)
    np.testing.assert_allclose(b.goal[here], np.tile([0.0, 1.0, 0.0], (here.sum(), 1)), atol=1e-6)


def test_collision_within_two_steps_is_terminal_with_minus_c() -> None:
    cfg = IQLConfig(p_reach=0.3, goal_min_steps=2, goal_max_steps=5, gamma=0.99)
    data = straight_line([30, 30], collision_at={0: [10]})
    sampler = GoalSampler(data, {"r": np.full(60, -1.0, np.float32)}, cfg)
    frames = np.arange(60)
    expected = (frames >= 8) & (frames <= 10)
    assert (sampler.collision_ahead == expected).all()
    b = sampler.sample(np.random.default_rng(2), 5000)
    hit = np.isin(b.frame, [8, 9, 10])
    assert hit.any() and (b.collided == hit).all()
    assert (b.reward[hit] == -100.0).all() and (b.mask[hit] == 0).all()  # the paper preset's C
    assert not (b.reward[hit] == 0).any()  # a collision never looks like arriving, even when reached
    assert b.collision_fraction == pytest.approx(hit.mean())


def test_goal_and_waypoints_in_the_robot_frame() -> None:
    # One trajectory turning: poses along a known path, robot facing +y (yaw = pi/2) at frame 0.
    x = np.array([0.0, 0.0, 0.0, -1.0, -2.0, -3.0, -4.0, -5.0])
    y = np.array([0.0, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0])
    yaw = np.full(8, np.pi / 2)
    data = TrajectoryData(np.array(["a"] * 8, dtype=object), x, y, yaw, np.zeros(8, bool))
    cfg = IQLConfig(p_reach=0.0, goal_min_steps=3, goal_max_steps=3, num_waypoints=5)
    sampler = GoalSampler(data, {}, cfg)
    b = sampler.batch_for(np.array([0, 5]), np.array([3, 7]), np.array([False, False]))
    # From frame 0 (facing +y), frame 3 at (-1, 2) is 2 ahead and 1 to the left.
    phi = np.arctan2(1.0, 2.0)
    np.testing.assert_allclose(b.goal[0], [np.sin(phi), np.cos(phi), np.sqrt(5)], atol=1e-6)
    # s' = frame 1 at (0, 1): the goal is 1 ahead and 1 left.
    np.testing.assert_allclose(b.next_goal[0], [np.sqrt(0.5), np.sqrt(0.5), np.sqrt(2)], atol=1e-6)
    # Waypoints: frames 1..5 as (ahead, left) = (y, -x) in this frame.
    np.testing.assert_allclose(b.action[0], [1, 0, 2, 0, 2, 1, 2, 2, 2, 3], atol=1e-9)
    # Past the end of the trajectory the last pose repeats: frame 5 -> frames 6, 7, 7, 7, 7.
    np.testing.assert_allclose(b.action[1], [0, 1, 0, 2, 0, 2, 0, 2, 0, 2], atol=1e-9)


def test_missing_poses_split_segments_and_too_little_data_is_an_error() -> None:
    data = straight_line([30])
    heading = np.zeros(30)
    heading[15] = np.nan  # e.g. no GPS heading at this frame
    cfg = IQLConfig(p_reach=0.2, goal_min_steps=3, goal_max_steps=20)
    sampler = GoalSampler(TrajectoryData(data.traj_id, data.px, data.py, heading, data.collision), {}, cfg)
    b = sampler.sample(np.random.default_rng(0), 5000)
    crosses = (b.frame < 15) & (b.goal_frame >= 15)
    assert not crosses.any() and not (b.frame == 15).any() and not (b.next_frame == 15).any()
    with pytest.raises(TrainingInputError, match="2 frames"):
        GoalSampler(TrajectoryData(data.traj_id, data.px, data.py, np.full(30, np.nan), data.collision), {}, cfg)


def test_random_crop_shifts_within_the_padding() -> None:
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (64, 48, 64, 3), dtype=np.uint8)
    out = random_crop(images, 4, rng)
    assert out.shape == images.shape and out.dtype == np.uint8
    # The centre of every crop is the centre of its image shifted by at most 4 pixels.
    for i in range(8):
        found = any(
            np.array_equal(out[i, 8:40, 8:56], images[i, 8 + dy : 40 + dy, 8 + dx : 56 + dx])
            for dy in range(-4, 5)
            for dx in range(-4, 5)
        )
        assert found
    assert not all(np.array_equal(out[i], images[i]) for i in range(64))
    assert np.array_equal(random_crop(images, 0, rng), images)


def test_training_rho_percentile() -> None:
    cfg = IQLConfig(p_reach=0.0, goal_min_steps=10, goal_max_steps=20)
    sampler = GoalSampler(straight_line([200]), {}, cfg)
    p99 = sampler.goal_distance_percentile(99.0)
    assert 19.0 <= p99 <= 20.0
