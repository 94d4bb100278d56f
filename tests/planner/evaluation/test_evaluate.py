"""``revind evaluate`` on the tiny demo world: every method trains and drives, the same pairs for all,
a policy that never moves scores nothing, and a killed evaluation resumes without repeating or losing."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planner.evaluation.harness import EvalSettings, Site, drive_episode, evaluate, site_pairs
from planner.evaluation.methods import METHODS
from revind.cli import main

pytest.importorskip("datatools.synth.sim", reason="the synthetic world's closed loop")

SETTINGS = EvalSettings(
    pairs_per_bin=1,
    bins=(("easy", 5.0, 40.0),),
    rewards=("grass",),
    step_factor=0.6,
    baseline_steps=4,
    record_pairs_per_bin=1,
)
VOLATILE = ("seconds",)


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from planner.demo import SETTINGS as DEMO_SETTINGS
    from planner.demo import run_pipeline

    out = tmp_path_factory.mktemp("evaluate") / "demo"
    run_pipeline(out, DEMO_SETTINGS["tiny"])
    return out


@pytest.fixture(scope="module")
def site(demo: Path) -> Site:
    from planner.demo import _heldout_world

    return Site(demo / "graph", _heldout_world(demo / "synth"))


@pytest.fixture(scope="module")
def full(demo: Path, site: Site, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("evaluate") / "full"
    rep = evaluate(out, [site], demo / "run", SETTINGS, log=lambda _: None)
    return out, rep


def records(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]


def stable(r: dict) -> dict:
    return {k: v for k, v in r.items() if k not in VOLATILE}


def test_every_method_trains_and_drives_the_same_pairs(full: tuple[Path, dict]) -> None:
    out, rep = full
    runs = json.loads((out / "evaluation.json").read_text())["runs"]
    assert set(runs) == {"bc", "fbc:grass"}
    for key, method in (("bc", "bc"), ("fbc:grass", "fbc")):
        meta = json.loads((Path(runs[key]) / "run.json").read_text())
        assert meta["method"] == method and meta["step"] == 4 and meta["status"] == "complete"
    rows = records(out)
    assert sorted(r["method"] for r in rows) == sorted(METHODS)
    pairs = json.loads((out / "pairs-0.json").read_text())["pairs"]
    assert len(pairs) == 1
    for r in rows:
        assert (r["pair"], r["start_node"], r["goal_node"]) == (0, pairs[0]["start_node"], pairs[0]["goal_node"])
        assert r["steps"] > 0 and len(r["trail"]) >= 2 and 0.0 <= r["spl"] <= 1.0
        assert r["graph"] == (None if METHODS[r["method"]].flat else "distance" if r["method"] == "ViNG" else "grass")
    assert rep["complete"] and rep["episodes"] == len(METHODS)
    assert list(rep["tables_2_3"]["grass"]) == list(METHODS)
    assert (out / "tables.md").read_text().startswith("Table 1")
    from tests.planner.test_viz_graph import read_recording

    rrd = read_recording(out / "episodes.rrd")
    assert "/site0/map" in rrd and any(p.startswith("/site0/grass/ReViND/") for p in rrd)


class StillPolicy:
    """The run's image pipeline with an actor whose waypoints are all at the robot: it never moves."""

    def __init__(self, run) -> None:
        self.run = run

    def preprocess(self, jpegs):
        return self.run.preprocess(jpegs)

    def preprocess_bgr(self, images):
        return self.run.preprocess_bgr(images)

    def encode(self, frames):
        return self.run.encode(frames)

    def policy(self, features, goals, reward=None):
        return np.zeros((len(features), 10), np.float32)


def test_a_policy_that_never_moves_scores_zero(demo: Path, site: Site, full: tuple[Path, dict]) -> None:
    from planner.graph.search import Planner
    from planner.graph.storage import load_graph
    from planner.iql.run import load_run
    from planner.navigation.synth_env import load_world

    out, _ = full
    graph, world, run = load_graph(site.graph), load_world(site.world), load_run(demo / "run")
    pair = site_pairs(out, graph, world, SETTINGS, 0)[0]
    planner, still = Planner(graph, run), StillPolicy(run)
    for method in ("BC", "ReViND"):
        r = drive_episode(planner, run, still, method, "grass", world, pair, SETTINGS, 0, (160, 120))
        assert not r["success"] and r["spl"] == 0.0 and r["path_length_m"] < 0.05, r["reason"]


def test_a_killed_evaluation_resumes_without_repeating_or_losing(
    demo: Path, site: Site, full: tuple[Path, dict], tmp_path: Path, capsys
) -> None:
    out = tmp_path / "killed"
    settings = replace(SETTINGS, methods=("BC", "IQL", "ReViND"))
    evaluate(out, [site], demo / "run", settings, log=lambda _: None, stop_after=1, record=False)
    assert len(records(out)) == 1
    with (out / "episodes.jsonl").open("ab") as f:
        f.write(b'{"key": "0|IQL|grass|0", "succ')  # killed while writing the second
    argv = ["evaluate", "--graph", str(site.graph), "--world", str(site.world), "--run", str(demo / "run")]
    argv += ["-o", str(out), "--reward", "grass", "--pairs-per-bin", "1", "--baseline-steps", "4"]
    rc = main([*argv, "--no-record"])
    err = capsys.readouterr().err
    assert rc == 1 and "other settings" in err  # the CLI's preset differs from the settings it was started with
    rep = evaluate(out, [site], demo / "run", settings, log=lambda _: None, record=False)
    assert rep["complete"]
    rows = records(out)
    keys = [r["key"] for r in rows]
    assert len(keys) == len(set(keys)) == 3
    # deterministic for its seed: the same records as the uninterrupted run (the baselines were retrained here)
    whole = {r["key"]: stable(r) for r in records(full[0])}
    assert {r["key"]: stable(r) for r in rows} == {k: whole[k] for k in keys}


def test_scoring_reads_the_pairs_oracle_instead_of_searching_the_world(
    demo: Path, site: Site, full: tuple[Path, dict], monkeypatch: pytest.MonkeyPatch
) -> None:
    from planner.graph.search import Planner
    from planner.graph.storage import load_graph
    from planner.iql.run import load_run
    from planner.navigation.synth_env import SynthEnv, load_world

    def no_search(self, latlon):
        raise AssertionError("the pair's oracle length was searched again")

    out, _ = full
    graph, world, run = load_graph(site.graph), load_world(site.world), load_run(demo / "run")
    pair = site_pairs(out, graph, world, SETTINGS, 0)[0]
    whole = {r["key"]: stable(r) for r in records(out)}
    monkeypatch.setattr(SynthEnv, "shortest_path_m", no_search)
    r = drive_episode(Planner(graph, run), run, run, "IQL", "grass", world, pair, SETTINGS, 0, (160, 120))
    assert stable(r) == whole[r["key"]]


def test_a_reward_free_method_drives_once_for_every_reward(
    demo: Path, site: Site, full: tuple[Path, dict], tmp_path: Path
) -> None:
    out, _ = full
    runs = json.loads((out / "evaluation.json").read_text())["runs"]
    settings = replace(SETTINGS, methods=("BC",), rewards=("grass", "sunny"))
    evaluate(
        tmp_path / "shared",
        [site],
        demo / "run",
        settings,
        baseline_runs={"bc": Path(runs["bc"])},
        log=lambda _: None,
        record=False,
    )
    by_key = {r["key"]: r for r in records(tmp_path / "shared")}
    grass, sunny = by_key["0|BC|grass|0"], by_key["0|BC|sunny|0"]
    assert "same_as" not in grass and sunny["same_as"] == grass["key"] and sunny["reward"] == "sunny"
    relabelled = ("key", "reward", "same_as")
    assert {k: v for k, v in sunny.items() if k not in relabelled} == {
        k: v for k, v in grass.items() if k != "key" and k != "reward"
    }
    # driving it under sunny gives the same episode
    from planner.graph.search import Planner
    from planner.graph.storage import load_graph
    from planner.iql.run import load_run
    from planner.navigation.synth_env import load_world

    graph, world, run = load_graph(site.graph), load_world(site.world), load_run(demo / "run")
    pair = json.loads((tmp_path / "shared" / "pairs-0.json").read_text())["pairs"][0]
    driven = drive_episode(
        Planner(graph, run), run, load_run(runs["bc"]), "BC", "sunny", world, pair, settings, 0, (160, 120)
    )
    assert stable(driven) == {k: v for k, v in sunny.items() if k not in ("seconds", "same_as")}


def test_two_workers_log_what_one_does_and_resume_exactly(demo: Path, site: Site, tmp_path: Path) -> None:
    settings = replace(SETTINGS, rewards=("grass", "sunny"))
    serial = evaluate(tmp_path / "serial", [site], demo / "run", settings, log=lambda _: None, record=False)
    out = tmp_path / "parallel"
    evaluate(out, [site], demo / "run", settings, log=lambda _: None, record=False, workers=2, stop_after=5)
    assert [r["key"] for r in records(out)] == [r["key"] for r in records(tmp_path / "serial")][:5]
    rep = evaluate(out, [site], demo / "run", settings, log=lambda _: None, record=False, workers=2)
    assert rep["complete"] and rep["episodes"] == serial["episodes"] == 2 * len(METHODS)
    # the baselines trained side by side and the episodes driven by two processes: the serial records, in order
    assert [stable(r) for r in records(out)] == [stable(r) for r in records(tmp_path / "serial")]
    assert sum("same_as" in r for r in records(out)) == 2  # BC and ViNG under sunny: relabelled, not driven
