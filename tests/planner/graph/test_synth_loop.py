"""The navigator in the synthetic world's closed loop (renderer, unicycle with collisions, true rasters).

Prior traversals of a generated world (``datatools.synth.collect.traverse``) become a dataset; the graph is
built over it with the closed-form run double (a small candidate radius, so routes follow the drives),
and :class:`SynthEnv` drives start/goal pairs taken along the traversals.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pytest

from datatools.dataset import Dataset, DatasetWriter
from planner.graph.build import build_from_dataset
from planner.graph.config import GraphConfig
from planner.graph.search import Planner
from planner.graph.storage import load_graph, write_graph
from planner.navigation.navigator import NavConfig, Navigator
from planner.navigation.synth_env import SynthEnv, free_start
from tests.planner.graph.conftest import ClosedFormRun

world_mod = pytest.importorskip("datatools.synth.world", reason="needs the synthetic world (datatools.synth)")
collect = pytest.importorskip("datatools.synth.collect", reason="needs the synthetic world (datatools.synth)")
camera_mod = pytest.importorskip("datatools.synth.camera", reason="needs the synthetic world (datatools.synth)")
robot_mod = pytest.importorskip("datatools.synth.robot", reason="needs the synthetic world (datatools.synth)")
oracle = pytest.importorskip("datatools.synth.oracle", reason="needs the synthetic world (datatools.synth)")
pytest.importorskip("datatools.synth.sim", reason="needs the synthetic world's closed loop (datatools.synth.sim)")

EXACT = robot_mod.SensorConfig(gps_sigma_m=0.0, gps_bias_init_m=0.0, gps_dropout_prob=0.0, compass_sigma=0.0)


@pytest.fixture(scope="module")
def world_and_graph(tmp_path_factory):
    root: Path = tmp_path_factory.mktemp("synth")
    world = world_mod.World.generate(5, size_m=96)
    rng = np.random.default_rng(0)
    robot = robot_mod.RobotConfig()
    routes = collect.RoutePlanner(world, collect.TraversalConfig(distance_m=(40.0, 80.0)), robot)
    cam = camera_mod.Camera((64, 48))
    drives = []
    while len(drives) < 3:
        d = collect.traverse(world, rng, routes, robot, max_steps=400)
        if len(d) > 60 and not any(d.collision):
            drives.append(d)
    with DatasetWriter(root / "ds", origin=tuple(world.gps_origin)) as writer:
        for k, d in enumerate(drives):
            poses = np.asarray(d.poses)
            latlon = world.world_to_latlon(poses[:, :2])
            n = len(poses)
            writer.add_trajectory(
                pa.table(
                    {
                        "traj_id": [f"drive-{k}"] * n,
                        "step": pa.array(np.arange(n), pa.int32()),
                        "timestamp": 1.7e9 + k * 1e4 + np.r_[0.0, np.cumsum(d.dts[:-1])],
                        "image": pa.array([cam.render_jpeg(world, p) for p in poses], pa.binary()),
                        "lat": latlon[:, 0],
                        "lon": latlon[:, 1],
                        "x": poses[:, 0],
                        "y": poses[:, 1],
                        "yaw": poses[:, 2],
                        "linear_velocity": pa.array(d.linear, pa.float32()),
                        "angular_velocity": pa.array(d.angular, pa.float32()),
                        "collision": np.asarray(d.collision),
                        "heading": poses[:, 2],
                    }
                )
            )
    ds = Dataset(root / "ds")
    run = ClosedFormRun(max_training_rho=2.5)
    result = build_from_dataset(ds, run, None, GraphConfig(), k_min={"grass": 0.25})
    write_graph(result, root / "g", origin=ds.origin)
    return world, Planner(load_graph(root / "g"), run), run


def test_synth_env_renders_moves_and_collides(world_and_graph) -> None:
    world, planner, _ = world_and_graph
    free = ~world.blocked(0.3)
    dist = world.obstacle_distance()
    # a free cell 1.5-2 m from an obstacle, facing it
    rows, cols = np.nonzero(free & (dist > 1.5) & (dist < 2.0))
    start = world.cell_to_world(np.array([rows[0], cols[0]]))
    rs, cs = np.nonzero(world.solid_height > 0)
    solid_xy = world.cell_to_world(np.column_stack([rs, cs]))
    target = solid_xy[np.argmin(np.hypot(*(solid_xy - start).T))]
    heading = math.atan2(target[1] - start[1], target[0] - start[0])
    env = SynthEnv(world, np.r_[start, heading], (64, 48), sensors=EXACT)
    obs = env.observe()
    image = cv2.imdecode(np.frombuffer(obs.image, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (48, 64, 3)
    lat, lon = world.world_to_latlon(start)
    assert obs.lat == pytest.approx(lat) and obs.lon == pytest.approx(lon)
    assert env.true_distance((float(lat), float(lon))) == pytest.approx(0.0, abs=1e-6)
    collided = False
    for _ in range(20):
        collided = env.step(1.0, 0.0).collided
        if collided:
            break
    assert collided
    truth = env.path_truth(np.array([start, start + [3.0, 0.0]]))
    assert 0.0 <= truth["grass"] <= 1.0 and truth["length_m"] == pytest.approx(3.0)


def test_navigator_follows_prior_traversals_to_the_goal(world_and_graph) -> None:
    world, planner, run = world_and_graph
    g = planner.graph
    traj = np.asarray(g.nodes.column("traj_id").to_pylist())
    results = []
    for name in sorted(set(traj))[:2]:
        idx = np.flatnonzero(traj == name)
        a, b = int(idx[1]), int(idx[-2])
        start = free_start(world, (g.lat[a], g.lon[a]), g.heading[a])
        env = SynthEnv(world, start, (64, 48), sensors=EXACT)
        res = Navigator(planner, run, "distance", NavConfig(goal_radius_m=2.0)).run(env, (g.lat[b], g.lon[b]))
        results.append(res)
    assert all(r.success for r in results), [(r.reason, r.final_distance_m, r.collisions, r.steps) for r in results]
    assert all(r.path_length_m > 20 for r in results)
    assert all(0.0 <= r.grass_fraction <= 1.0 and 0.0 <= r.sun_fraction <= 1.0 for r in results), results


def test_revind_navigate_writes_per_episode_results(world_and_graph, tmp_path: Path, monkeypatch, capsys) -> None:
    import json

    from planner.graph import search
    from revind import cli as revind_cli

    world, planner, run = world_and_graph
    world_file = tmp_path / "world.npz"
    world.save(world_file)
    monkeypatch.setattr(search, "load_model_for", lambda graph: run)
    out = tmp_path / "episodes.jsonl"
    argv = ["navigate", str(planner.graph.path), "--world", str(world_file), "--pairs", "2", "--reward", "distance"]
    argv += ["--render-size", "64x48", "-o", str(out), "--json"]
    assert revind_cli.main(argv) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) == 2
    for row in rows:
        assert {"success", "path_length_m", "collisions", "grass_fraction", "sun_fraction", "straight_line_m"} <= set(
            row
        )
        assert row["reward"] == "distance"
    report = json.loads(capsys.readouterr().out)
    summary = report["navigator"]["rewards"]["distance"]
    assert summary["episodes"] == 2
    assert set(summary["bins"]) == {"0-50 m", "50-150 m", "150-500 m"}
    assert {"success_rate", "collision_rate", "spl", "mean_grass_fraction", "mean_sun_fraction"} <= set(summary)
    for row in rows:
        assert 0.0 <= row["spl"] <= 1.0 and row["shortest_path_m"] > 0
        assert row["spl"] == 0.0 or row["success"]
    assert revind_cli.main(argv) == 1  # output exists


def test_revind_navigate_plans_only_scores_planned_routes(world_and_graph, tmp_path: Path, monkeypatch, capsys) -> None:
    import json

    from planner.graph import search
    from revind import cli as revind_cli

    world, planner, run = world_and_graph
    world_file = tmp_path / "world.npz"
    world.save(world_file)
    monkeypatch.setattr(search, "load_model_for", lambda graph: run)
    out = tmp_path / "routes.jsonl"
    argv = ["navigate", str(planner.graph.path), "--world", str(world_file), "--plans-only", "--pairs", "6"]
    argv += ["--bins", "10,40,90", "-o", str(out), "--json"]
    assert revind_cli.main(argv) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert {r["reward"] for r in rows} == {"grass", "distance"} and len(rows) == 12
    summary = json.loads(capsys.readouterr().out)
    planned = [r for r in rows if r["planned"]]
    assert planned and all(0 <= r["grass_fraction"] <= 1 and r["route_length_m"] > 0 for r in planned)
    by_pair = {}
    for r in planned:
        by_pair.setdefault((r["start_node"], r["goal_node"]), {})[r["reward"]] = r
    both = [p for p in by_pair.values() if len(p) == 2]
    gain = np.mean([p["grass"]["grass_fraction"] - p["distance"]["grass_fraction"] for p in both])
    assert summary["grass"]["grass_gain_over_distance"] == pytest.approx(gain)
