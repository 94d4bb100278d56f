"""The Spearman evaluation end to end on a hand-made world: a wall that makes some pairs detour."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from datatools.dataset import Dataset
from datatools.synth.world import GRASS, PAVEMENT, World
from planner.iql.evaluate import ValueEvalConfig, evaluate_values, format_report, goal_in_view
from planner.iql.run import load_run
from planner.iql.train import train
from tests.planner.iql.test_train_run import tiny_config
from tests.planner.iql.toy_data import make_dataset, write_reward

CELL = 0.25
SIZE = 160  # cells: a 40 m square


def walled_world() -> World:
    terrain = np.full((SIZE, SIZE), PAVEMENT, dtype=np.uint8)
    terrain[:, SIZE // 2 :] = GRASS
    solid = np.zeros((SIZE, SIZE), dtype=np.float32)
    solid[40:120, 78:82] = 2.0  # a 20 m wall at x = 20 m
    zeros = np.zeros((SIZE, SIZE), dtype=np.float32)
    return World(
        world_id="w0",
        seed=0,
        m_per_cell=CELL,
        terrain=terrain,
        solid_height=solid,
        canopy_bottom=zeros,
        canopy_top=zeros,
        sunny=np.ones((SIZE, SIZE), bool),
        markings=np.zeros((SIZE, SIZE), np.uint8),
        solid_bgr=np.zeros((SIZE, SIZE, 3), np.uint8),
        canopy_bgr=np.zeros((SIZE, SIZE, 3), np.uint8),
        sun_azimuth=0.0,
        sun_elevation=0.8,
    )


@pytest.fixture(scope="module")
def synth_like(tmp_path_factory: pytest.TempPathFactory) -> tuple[Dataset, Path]:
    root = tmp_path_factory.mktemp("evalworld")
    ds = make_dataset(root / "ds", [60, 60, 60], seed=3)
    write_reward(ds, "grass")
    world = walled_world()
    (root / "synth" / "worlds").mkdir(parents=True)
    world.save(root / "synth" / "worlds" / "w0.npz")
    (root / "synth" / "synth.json").write_text(
        json.dumps(
            {
                "format": "revind-synth",
                "version": 1,
                "camera": {"hfov_deg": 90.0},
                "worlds": [{"world_id": "w0", "split": "heldout", "world_file": "worlds/w0.npz"}],
            }
        )
    )
    # True poses: frames scattered on both sides of the wall (the dataset's own odometry is irrelevant).
    rng = np.random.default_rng(0)
    t = ds.read_columns(["traj_id", "step"])
    n = t.num_rows
    x = np.where(rng.random(n) < 0.5, rng.uniform(14, 19, n), rng.uniform(21, 26, n))
    gt = pa.table(
        {
            "traj_id": t.column("traj_id"),
            "step": t.column("step"),
            "world_id": ["w0"] * n,
            "x": x,
            "y": rng.uniform(12, 28, n),
            "yaw": rng.uniform(-np.pi, np.pi, n),
        }
    )
    pq.write_table(gt, root / "synth" / "ground_truth.parquet")
    return ds, root / "synth"


def test_evaluation_reports_every_statistic(synth_like, tmp_path: Path) -> None:
    ds, synth = synth_like
    run = load_run(train(ds.path, ["grass"], tmp_path / "run", tiny_config(steps=5)))
    report = evaluate_values(
        run,
        ds,
        synth,
        {"grass": "grass", "distance": "distance"},
        ValueEvalConfig(goals=15, starts_per_goal=20, min_rho=1.0, max_rho=8.0, detour_pairs=60),
    )
    assert report["pairs"] >= 200 and set(report["heads"]) == {"grass", "distance"}
    dist = report["heads"]["distance"]
    # Across the wall the oracle detours: those pairs exist, and there rho alone ranks worse than overall.
    assert dist["detour_pairs"] > 20
    assert dist["spearman_rho"] > 0.5 and dist["detour_spearman_rho"] < dist["spearman_rho"]
    for h in report["heads"].values():
        for key in ("spearman_neg_v", "partial_spearman_given_rho", "within_rho_bins_spearman"):
            assert np.isfinite(h[key]) and -1 <= h[key] <= 1
    # Grass lies east of x = 20 m: the start's own terrain already ranks grass costs beyond rho.
    assert report["heads"]["grass"]["start_terrain_partial_given_rho"] > 0.3
    assert np.isnan(dist["start_terrain_partial_given_rho"])
    # The detour set: as many pairs as asked for, all of them across the wall (x = 20 m).
    assert report["detour_set"]["pairs"] == 60 and dist["detour_set_pairs"] == 60
    assert dist["detour_set_spearman_rho"] < dist["spearman_rho"]
    assert -1 <= dist["detour_set_partial_given_rho"] <= 1
    # Random yaws: about a quarter of the goals lie inside a 90 degree field of view.
    assert 3 <= dist["detour_set_in_view_pairs"] <= 35
    assert "detour set: 60 pairs" in format_report(report)
    assert f"goal in view on {dist['detour_set_in_view_pairs']} pairs" in format_report(report)
    assert "distance" in format_report(report)


def test_goal_in_view_is_the_bearing_within_half_the_field_of_view() -> None:
    bearings = np.radians([0.0, 44.0, -44.0, 46.0, -90.0, 180.0])
    goals = np.stack([np.sin(bearings), np.cos(bearings), np.full(6, 3.0)], axis=1)
    assert goal_in_view(goals, 90.0).tolist() == [True, True, True, False, False, False]
    assert goal_in_view(goals, 180.0).tolist() == [True, True, True, True, True, False]


def test_the_command_passes_its_pair_flags_as_the_config(synth_like, tmp_path: Path, capsys) -> None:
    from revind.cli import main

    ds, synth = synth_like
    run_dir = train(ds.path, ["grass"], tmp_path / "run", tiny_config(steps=2))
    flags = ["--goals", "8", "--starts-per-goal", "10", "--min-rho", "1", "--max-rho", "8", "--detour-pairs", "20"]
    assert main(["eval-values", str(run_dir), "--dataset", str(ds.path), "--synth", str(synth), *flags, "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    config = ValueEvalConfig(goals=8, starts_per_goal=10, min_rho=1.0, max_rho=8.0, detour_pairs=20)
    expected = evaluate_values(load_run(run_dir), ds, synth, None, config)
    assert json.dumps(printed, sort_keys=True) == json.dumps(expected, sort_keys=True)
