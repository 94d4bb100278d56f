"""Training runs end to end on a tiny dataset: run directory, API, determinism, resume, frozen encoder."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from datatools.paper_rewards import PAPER_REWARDS
from planner.geometry import relative_goal, steps_from_value
from planner.iql.config import PRESETS, IQLConfig, cpu_preset, paper_preset, preset
from planner.iql.errors import TrainingInputError
from planner.iql.frames_cache import cache_path, decode_frame, frames_for
from planner.iql.run import load_run
from planner.iql.train import train
from revind.cli import main
from tests.planner.iql.toy_data import make_dataset, write_reward

TINY = [
    "--encoder-channels",
    "4,8,8",
    "--encoder-blocks",
    "1",
    "--feature-dim",
    "16",
    "--hidden-dims",
    "16,16",
    "--batch-size",
    "16",
    "--goal-min-steps",
    "3",
    "--goal-max-steps",
    "8",
    "--log-every",
    "5",
    "--checkpoint-every",
    "10",
    "--threads",
    "1",
    "--phase2-steps",
    "0",
    "--no-progress",
]


def tiny_config(**changes) -> IQLConfig:
    cfg = cpu_preset().replace(
        encoder_channels=(4, 8, 8),
        encoder_blocks=1,
        feature_dim=16,
        hidden_dims=(16, 16),
        batch_size=16,
        goal_min_steps=3,
        goal_max_steps=8,
        log_every=5,
        checkpoint_every=10,
        threads=1,
        steps=20,
        phase2_steps=0,
    )
    return cfg.replace(**changes)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory):
    path = tmp_path_factory.mktemp("iql") / "ds"
    ds = make_dataset(path, [40, 30, 25], collisions={1: [20]})
    write_reward(ds, "grass")
    write_reward(ds, "sunny", lambda x, y: -1.0 + 0.75 * (y > 0))
    return ds


def model_state(run_dir: Path) -> dict[str, torch.Tensor]:
    return load_run(run_dir).model.state_dict()


def same_state(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_presets_keep_the_paper_values_and_the_cpu_bounds() -> None:
    paper, cpu = paper_preset(), cpu_preset()
    assert paper.encoder_channels == (16, 32, 32) and paper.encoder_blocks == 2 and paper.batch_size == 256
    assert paper.polyak == 0.005 and paper.gamma == 0.99 and paper.expectile == 0.9 and paper.learning_rate == 3e-4
    assert paper.image_size == (64, 48) and paper.crop_pad == 4 and paper.goal_max_steps == 50
    assert cpu.goal_max_steps <= 25 and cpu.total_steps * cpu.polyak >= cpu.goal_max_steps


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_prices_a_crash_above_its_farthest_goal(name: str) -> None:
    config = preset(name)
    k_max = max(-reward.base - sum(min(w, 0.0) for _, w in reward.weights) for reward in PAPER_REWARDS.values())
    worst_goal = k_max * (1 - config.gamma**config.goal_max_steps) / (1 - config.gamma)
    assert config.collision_cost_floor(k_max) == pytest.approx(worst_goal)
    assert config.collision_cost > worst_goal
    config.check_collision_cost(k_max)


def test_a_collision_cost_at_or_below_the_bound_is_refused() -> None:
    config = cpu_preset()
    floor = config.collision_cost_floor(1.0)
    config.replace(collision_cost=floor * 1.001).check_collision_cost(1.0)
    for cost in (floor, 20.0, 10.0):
        with pytest.raises(TrainingInputError, match="collision_cost"):
            config.replace(collision_cost=cost).check_collision_cost(1.0)
    with pytest.raises(TrainingInputError):
        config.check_collision_cost(1.5)  # a reward costing up to 1.5 per step needs C above 33.3


def test_train_cli_writes_a_complete_run(dataset, tmp_path: Path, capsys) -> None:
    run_dir = tmp_path / "run"
    rc = main(
        [
            "train",
            str(dataset.path),
            "--reward",
            "grass",
            "--reward",
            "sunny",
            "-o",
            str(run_dir),
            "--steps",
            "20",
            *TINY,
        ]
    )
    assert rc == 0, capsys.readouterr().err
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["status"] == "complete" and meta["step"] == 20
    assert meta["reward_names"] == ["grass", "sunny"] and meta["head_names"] == ["grass", "sunny", "distance"]
    assert meta["dataset"]["fingerprint"] == dataset.fingerprint
    assert meta["rewards"]["grass"]["spec"] == {"expression": "grass"}
    assert 0 < meta["max_training_rho"] < 4.0  # goals <= 8 steps of 0.3 m
    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    assert [int(r["step"]) for r in rows] == [5, 10, 15, 20]
    for key in ("terminal_fraction", "collision_fraction", "grass/v_mean", "distance/q_loss", "sunny/actor_loss"):
        assert all(np.isfinite(float(r[key])) for r in rows), key
    assert 0 < np.mean([float(r["terminal_fraction"]) for r in rows]) < 0.6

    # The same command again refuses to overwrite; the error is one line.
    rc = main(["train", str(dataset.path), "--reward", "grass", "-o", str(run_dir), "--steps", "2", *TINY])
    err = capsys.readouterr().err
    assert rc == 1 and "exists" in err and len(err.strip().splitlines()) == 1


def test_user_errors_are_one_line(dataset, tmp_path: Path, capsys) -> None:
    rc = main(["train", str(dataset.path), "--reward", "nope", "-o", str(tmp_path / "r"), *TINY])
    err = capsys.readouterr().err
    assert rc == 1 and "nope" in err and len(err.strip().splitlines()) == 1
    rc = main(["train", str(dataset.path), "--reward", "distance", "-o", str(tmp_path / "r2"), *TINY])
    assert rc == 1 and "built-in" in capsys.readouterr().err
    rc = main(["train", str(dataset.path), "--reward", "grass", "-o", str(tmp_path / "r3"), "--gamma", "1.5", *TINY])
    assert rc == 1 and "gamma" in capsys.readouterr().err
    low = ["--collision-cost", "7", "--goal-max-steps", "8"]  # a goal 8 steps ahead at k = 1 costs 7.73
    rc = main(["train", str(dataset.path), "--reward", "grass", "-o", str(tmp_path / "r4"), *TINY, *low])
    err = capsys.readouterr().err
    assert rc == 1 and "collision_cost" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r4" / "run.json").exists()


def test_run_api_evaluates_heads_on_feature_goal_rows(dataset, tmp_path: Path) -> None:
    run_dir = train(dataset.path, ["grass"], tmp_path / "run", tiny_config(steps=10))
    run = load_run(run_dir)
    assert run.reward_names == ["grass"] and run.gamma == 0.99 and run.image_size == (64, 48)
    assert run.dataset_fingerprint == dataset.fingerprint and len(run.fingerprint) == 64
    jpegs = dataset.read_images([0, 5, 50])
    frames = run.preprocess(jpegs)
    assert frames.shape == (3, 48, 64, 3) and frames.dtype == np.uint8
    # Exactly the frames training saw.
    np.testing.assert_array_equal(frames, np.asarray(frames_for(dataset))[[0, 5, 50]])
    bgr = [dataset.decode(j) for j in jpegs]
    np.testing.assert_array_equal(run.preprocess_bgr(bgr), frames)
    feats = run.encode(frames)
    assert feats.shape == (3, 16) and feats.dtype == np.float32 and np.all(np.abs(feats) <= 1)
    rows = np.array([0, 0, 1, 2, 2, 1])
    goals = relative_goal(0.0, 0.0, 0.0, np.arange(6.0), np.ones(6))
    v = run.value(feats[rows], goals, "grass")
    assert v.shape == (6,)
    np.testing.assert_allclose(
        run.steps(feats[rows], goals), steps_from_value(run.distance_value(feats[rows], goals), 0.99)
    )
    actions = np.zeros((6, 10), np.float32)
    assert run.q_value(feats[rows], goals, actions, "grass").shape == (6,)
    assert run.policy(feats[rows], goals).shape == (6, 10)
    assert run.policy(feats[rows], goals, "grass").shape == (6, 10)
    # Features computed once per frame give the same values as evaluating each pair's frame afresh.
    np.testing.assert_allclose(v[1], run.value(run.encode(frames[[0]]), goals[[1]], "grass")[0], rtol=1e-5)
    with pytest.raises(Exception, match="no head"):
        run.value(feats, goals[:3], "sunny")


def test_training_is_deterministic_and_resumes_exactly(dataset, tmp_path: Path) -> None:
    cfg = tiny_config(steps=20)
    a = train(dataset.path, ["grass"], tmp_path / "a", cfg)
    b = train(dataset.path, ["grass"], tmp_path / "b", cfg)
    assert same_state(model_state(a), model_state(b))
    c = train(dataset.path, ["grass"], tmp_path / "c", cfg, stop_after=10)  # as if killed after step 10
    assert json.loads((c / "run.json").read_text())["status"] == "training"
    train(dataset.path, ["grass"], c, cfg, resume=True)
    assert same_state(model_state(a), model_state(c))
    rows_a = list(csv.DictReader((a / "metrics.csv").open()))
    rows_c = list(csv.DictReader((c / "metrics.csv").open()))
    assert [r["grass/q_loss"] for r in rows_a] == [r["grass/q_loss"] for r in rows_c]
    other = train(dataset.path, ["grass"], tmp_path / "d", cfg.replace(seed=1))
    assert not same_state(model_state(a), model_state(other))


def test_phase_two_trains_heads_on_the_phase_one_encoder_and_resumes_exactly(dataset, tmp_path: Path) -> None:
    cfg = tiny_config(steps=10, phase2_steps=15, feature_crops=2)
    whole = train(dataset.path, ["grass"], tmp_path / "whole", cfg)
    meta = json.loads((whole / "run.json").read_text())
    assert meta["status"] == "complete" and meta["step"] == 25
    rows = list(csv.DictReader((whole / "metrics.csv").open()))
    assert [int(r["step"]) for r in rows] == [5, 10, 15, 20, 25]
    phase1 = train(dataset.path, ["grass"], tmp_path / "p1", cfg, stop_after=10)
    assert json.loads((phase1 / "run.json").read_text())["status"] == "training"
    after_1, after_2 = model_state(phase1), model_state(whole)
    encoder = [k for k in after_1 if k.startswith("encoder.")]
    assert encoder and all(torch.equal(after_1[k], after_2[k]) for k in encoder)  # frozen in phase 2
    assert not all(torch.equal(after_1[k], after_2[k]) for k in after_1 if k.startswith("heads."))
    assert list((dataset.path / ".cache").glob("features-*.npy"))
    # Killed at the phase boundary and inside phase 2: the resumed run is the uninterrupted one.
    train(dataset.path, ["grass"], phase1, cfg, resume=True, stop_after=7)
    assert json.loads((phase1 / "run.json").read_text())["step"] == 17
    train(dataset.path, ["grass"], phase1, cfg, resume=True)
    assert same_state(model_state(phase1), after_2)
    # Phase 2 is what the extra steps buy: the same run without it stops at the phase-1 weights.
    alone = train(dataset.path, ["grass"], tmp_path / "alone", cfg.replace(phase2_steps=0))
    assert same_state(model_state(alone), after_1)


def test_frozen_encoder_trains_new_heads_only(dataset, tmp_path: Path) -> None:
    base = train(dataset.path, ["grass"], tmp_path / "base", tiny_config(steps=10))
    new = train(dataset.path, ["sunny"], tmp_path / "new", tiny_config(steps=10, feature_crops=2), encoder_from=base)
    src, dst = load_run(base), load_run(new)
    assert dst.reward_names == ["sunny"] and dst.meta.encoder_from.fingerprint == src.fingerprint
    enc_src = src.model.encoder.state_dict()
    enc_dst = dst.model.encoder.state_dict()
    assert all(torch.equal(enc_src[k], enc_dst[k]) for k in enc_src)
    frames = np.asarray(frames_for(dataset))[:4]
    np.testing.assert_array_equal(src.encode(frames), dst.encode(frames))


def test_frames_cache_is_written_once_and_keyed_by_fingerprint(dataset) -> None:
    frames = frames_for(dataset)
    path = cache_path(dataset)
    assert frames.shape == (dataset.num_frames, 48, 64, 3) and path.is_file()
    stamp = path.stat().st_mtime_ns
    again = frames_for(dataset)
    assert path.stat().st_mtime_ns == stamp and np.array_equal(again[:5], frames[:5])
    assert path.name.startswith("frames-64x48-")
    np.testing.assert_array_equal(frames[7], decode_frame(dataset.read_images([7])[0]))
    small = frames_for(dataset, (32, 24))
    assert small.shape[1:] == (24, 32, 3) and cache_path(dataset, (32, 24)) != path
