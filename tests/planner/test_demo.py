"""The demo's training stage resumes a run that was killed while training, with the run's own config."""

from __future__ import annotations

from pathlib import Path

from planner.demo import DemoSettings, train_run
from planner.iql.config import IQLConfig
from planner.iql.run import RunDir
from planner.iql.train import train
from tests.planner.iql.test_train_run import tiny_config
from tests.planner.iql.toy_data import make_dataset, write_reward


def test_train_run_resumes_a_killed_run_with_its_recorded_config(tmp_path: Path) -> None:
    ds = make_dataset(tmp_path / "ds", [30, 25])
    write_reward(ds, "grass")
    write_reward(ds, "sunny", lambda x, y: -1.0 + 0.75 * (y > 0))
    run_dir = tmp_path / "run"
    cfg = tiny_config(steps=12)
    train(ds.path, ["grass", "sunny"], run_dir, cfg, stop_after=6)  # as if killed after step 6
    assert RunDir(run_dir).status() == "training"
    train_run(Path(ds.path), run_dir, DemoSettings(train_steps=12), resume=True)
    run = RunDir(run_dir)
    assert run.status() == "complete"
    assert IQLConfig.from_json(run.meta.config_json) == cfg
