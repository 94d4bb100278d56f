"""BC and fBC: the loss, the trajectory filter, training through ``revind train --method``, the run format."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from planner.baselines.bc import BC_HEAD, bc_loss, top_trajectories
from planner.baselines.train import train_baseline
from planner.iql.errors import RunError
from planner.iql.run import RunDir, load_run
from planner.iql.sampler import GoalSampler, TrajectoryData
from revind.cli import main
from tests.planner.iql.test_train_run import TINY, tiny_config
from tests.planner.iql.toy_data import make_dataset, write_reward


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory):
    ds = make_dataset(tmp_path_factory.mktemp("bc") / "ds", [40, 30, 25, 35])
    write_reward(ds, "grass")
    return ds


def test_bc_loss_is_the_negative_log_likelihood() -> None:
    log_prob = torch.tensor([-1.0, -3.0], requires_grad=True)
    mean = torch.zeros(2, 10)
    action = torch.ones(2, 10)
    loss, info = bc_loss(log_prob, mean, action)
    assert loss.item() == pytest.approx(2.0) and info["bc_loss"] == pytest.approx(2.0)
    assert info["waypoint_mse"] == pytest.approx(1.0)
    loss.backward()
    assert torch.allclose(log_prob.grad, torch.tensor([-0.5, -0.5]))


def test_top_half_by_mean_per_step_reward_not_by_sum() -> None:
    # "long" has the best per-step reward but the lowest sum (it is 10x longer): the mean keeps it.
    ids = ["long"] * 20 + ["short_bad"] * 2 + ["short_mid"] * 2 + ["tie_a"] * 2 + ["tie_b"] * 2
    reward = [-0.3] * 20 + [-1.0] * 2 + [-0.6] * 2 + [-0.8] * 2 + [-0.8] * 2
    chosen = top_trajectories(ids, np.array(reward))
    assert chosen.kept == ["long", "short_mid", "tie_a"]  # ceil(5 / 2) = 3; the tie goes by id
    assert chosen.threshold == pytest.approx(-0.8)
    assert chosen.keep.sum() == 24 and chosen.keep[:20].all() and not chosen.keep[20:22].any()
    assert chosen.scores["long"] == pytest.approx(-0.3)


def test_fbc_sampler_never_draws_a_dropped_trajectory(dataset) -> None:
    cfg = tiny_config()
    data = TrajectoryData.from_dataset(dataset)
    reward = dataset.read_column_set("rewards", "grass", ["reward"]).column("reward").to_numpy()
    chosen = top_trajectories(data.traj_id, reward)
    data.px = np.where(chosen.keep, data.px, np.nan)
    sampler = GoalSampler(data, {}, cfg, with_distance_head=False)
    batch = sampler.sample(np.random.default_rng(0), 4000)
    assert chosen.keep[batch.frame].all() and chosen.keep[batch.goal_frame].all()
    assert len(set(np.asarray(data.traj_id)[batch.frame])) == len(chosen.kept)


def test_train_method_bc_and_fbc_write_runs_that_load_run_opens(dataset, tmp_path: Path, capsys) -> None:
    for method, extra in (("bc", []), ("fbc", ["--reward", "grass"])):
        out = tmp_path / method
        rc = main(["train", str(dataset.path), "--method", method, *extra, "-o", str(out), "--steps", "10", *TINY])
        assert rc == 0, capsys.readouterr().err
        meta = json.loads((out / "run.json").read_text())
        assert meta["method"] == method and meta["version"] == 2 and meta["status"] == "complete"
        run = load_run(out)
        assert run.method == method and not run.has_values
        # the IQL run's encoder and actor sizes (the preset's)
        assert run.config.encoder_channels == (4, 8, 8) and run.config.hidden_dims == (16, 16)
        frames = run.preprocess([dataset.read_columns(["image"]).column("image")[0].as_py()])
        feats = run.encode(frames)
        goals = np.array([[0.0, 1.0, 2.0]], np.float32)
        assert run.policy(feats, goals, "grass").shape == (1, 10)
        assert run.policy(feats, goals).shape == (1, 10)
        with pytest.raises(RunError, match="no value heads"):
            run.steps(feats, goals)
        with pytest.raises(RunError, match="no value heads"):
            run.value(feats, goals, "grass")
    fbc = json.loads((tmp_path / "fbc" / "run.json").read_text())
    assert fbc["filter"]["kept_trajectories"] == 2 and fbc["filter"]["total_trajectories"] == 4
    assert fbc["filter"]["aggregate"].startswith("mean per-step reward")
    assert RunDir(tmp_path / "bc").meta.head_names == [BC_HEAD]
    # BC: every reward runs its one actor; fBC refuses a reward it was not filtered by.
    bc, f = load_run(tmp_path / "bc"), load_run(tmp_path / "fbc")
    x = np.zeros((1, bc.config.feature_dim), np.float32)
    g = np.array([[0.0, 1.0, 2.0]], np.float32)
    assert np.array_equal(bc.policy(x, g, "sunny"), bc.policy(x, g, None))
    with pytest.raises(RunError, match="filtered by one reward"):
        f.policy(x, g, "sunny")


def test_iql_runs_stay_version_1_with_a_method(dataset, tmp_path: Path) -> None:
    from planner.iql.train import train

    out = train(dataset.path, ["grass"], tmp_path / "iql", tiny_config(steps=2))
    meta = json.loads((out / "run.json").read_text())
    assert meta["version"] == 1 and meta["method"] == "iql"
    del meta["method"]  # a run written before methods existed
    (out / "run.json").write_text(json.dumps(meta))
    assert load_run(out).has_values
    meta.update(method="bc")  # a baseline claiming version 1 is refused, not misread
    (out / "run.json").write_text(json.dumps(meta))
    with pytest.raises(RunError, match="not a version 1 run"):
        _ = RunDir(out).meta


def test_baseline_training_resumes_to_the_same_weights(dataset, tmp_path: Path) -> None:
    cfg = tiny_config(steps=20)
    whole = train_baseline(dataset.path, "bc", [], tmp_path / "whole", cfg)
    part = train_baseline(dataset.path, "bc", [], tmp_path / "part", cfg, stop_after=10)
    assert RunDir(part).status() == "training"
    train_baseline(dataset.path, "bc", [], tmp_path / "part", cfg, resume=True)
    a, b = load_run(whole).model.state_dict(), load_run(part).model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_baseline_user_errors_are_one_line(dataset, tmp_path: Path, capsys) -> None:
    cases = [
        (["--method", "bc", "--reward", "grass"], "BC uses no reward"),
        (["--method", "fbc"], "exactly one reward"),
        (["--method", "fbc", "--reward", "grass", "--encoder-from", str(tmp_path)], "trains its own encoder"),
    ]
    for k, (flags, text) in enumerate(cases):
        rc = main(["train", str(dataset.path), *flags, "-o", str(tmp_path / f"r{k}"), "--steps", "2", *TINY])
        err = capsys.readouterr().err
        assert rc == 1 and text in err and len(err.strip().splitlines()) == 1, err
    train_baseline(dataset.path, "bc", [], tmp_path / "bc", tiny_config(steps=2))
    rc = main(["train", str(dataset.path), "--method", "iql", "--resume", "-o", str(tmp_path / "bc"), *TINY])
    err = capsys.readouterr().err
    assert rc == 1 and "is a bc run" in err
