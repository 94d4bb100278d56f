"""Closed loop: reset, velocity steps, waypoint steps, collisions, observations."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from datatools.synth.errors import SynthInputError
from datatools.synth.sim import SimEnv
from datatools.synth.world import World


@pytest.fixture(scope="module")
def env() -> SimEnv:
    return SimEnv(World.generate(41, 80.0), image_size=(96, 72), seed=0)


def test_reset_rejects_obstacles_and_outside(env: SimEnv) -> None:
    solid = np.argwhere(env.world.solid_height > 0)[0]
    xy = env.world.cell_to_world(solid)
    with pytest.raises(SynthInputError):
        env.reset(np.array([xy[0], xy[1], 0.0]))
    with pytest.raises(SynthInputError):
        env.reset(np.array([-1.0, 5.0, 0.0]))


def test_velocity_steps_and_observation(env: SimEnv) -> None:
    free = np.argwhere(env.world.obstacle_distance() > 6)[0]
    xy = env.world.cell_to_world(free)
    obs = env.reset(np.array([xy[0], xy[1], 0.5]))
    im = cv2.imdecode(np.frombuffer(obs.jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert im.shape == (72, 96, 3)
    obs2 = env.step(1.0, 0.0, dt=0.28)
    moved = obs2.true_pose[:2] - obs.true_pose[:2]
    assert np.linalg.norm(moved) == pytest.approx(0.28, abs=1e-6)
    assert math.atan2(moved[1], moved[0]) == pytest.approx(0.5, abs=1e-6)
    assert not obs2.collision
    true_ll = env.world.world_to_latlon(obs2.true_pose[:2])
    if not math.isnan(obs2.lat):
        err_m = np.linalg.norm(env.world.latlon_to_world(np.array([obs2.lat, obs2.lon])) - obs2.true_pose[:2])
        assert err_m < 10 and abs(obs2.lat - true_ll[0]) < 1e-3
    assert abs((obs2.heading - 0.5 + math.pi) % (2 * math.pi) - math.pi) < 0.4


def test_driving_into_an_obstacle_collides_and_stops(env: SimEnv) -> None:
    w = env.world
    dist = w.obstacle_distance()
    rc = np.argwhere((dist > 2.0) & (dist < 2.5))[0]
    xy = w.cell_to_world(rc)
    # head for the nearest obstacle cell
    obst = w.cell_to_world(np.argwhere(w.solid_height > 0))
    target = obst[np.argmin(np.linalg.norm(obst - xy, axis=1))]
    yaw = math.atan2(target[1] - xy[1], target[0] - xy[0])
    env.reset(np.array([xy[0], xy[1], yaw]))
    hit = False
    for _ in range(20):
        obs = env.step(1.0, 0.0)
        if obs.collision:
            hit = True
            break
    assert hit
    assert not w.blocked(0.3)[tuple(w.world_to_cell(obs.true_pose[:2]))]
    assert np.linalg.norm(obs.true_pose[:2] - target) < 1.0


def test_waypoint_steps_reach_the_target(env: SimEnv) -> None:
    free = np.argwhere(env.world.obstacle_distance() > 6)[0]
    xy = env.world.cell_to_world(free)
    env.reset(np.array([xy[0], xy[1], 0.0]))
    target = xy + np.array([-2.0, 2.0])  # behind and to the left: turn, then drive
    for _ in range(40):
        obs = env.step_towards(target)
        if np.linalg.norm(obs.true_pose[:2] - target) < 0.3:
            break
    assert np.linalg.norm(obs.true_pose[:2] - target) < 0.3


def test_gps_bias_wanders_but_stays_bounded() -> None:
    from datatools.synth.robot import SensorConfig, gps_bias, gps_bias_step

    cfg = SensorConfig()
    rng = np.random.default_rng(0)
    runs = np.stack([gps_bias(rng, 1500, cfg) for _ in range(300)])  # (300, T, 2)
    for t in (0, 600, 1499):  # stationary: the same spread at the start and after a long traversal
        assert np.std(runs[:, t]) == pytest.approx(cfg.gps_bias_init_m, rel=0.12)
    lag = int(cfg.gps_bias_tau_steps)
    corr = np.mean(runs[:, 500] * runs[:, 500 + lag]) / np.var(runs[:, 500])
    assert corr == pytest.approx(np.exp(-1.0), abs=0.12)
    b = np.zeros(2)  # the closed loop's one-step form has the same spread
    tail = []
    for k in range(6000):
        b = gps_bias_step(b, rng, cfg)
        if k > 1000:
            tail.append(b.copy())
    assert np.std(tail) == pytest.approx(cfg.gps_bias_init_m, rel=0.25)
