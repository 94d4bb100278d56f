"""``revind demo``: the main job, end to end, on the embedded default.

Synthesize a small world (a training world of exploration drives, a held-out world of traversals),
convert both to datasets, label grass and sunny with the HSV presets, build the rewards, train IQL
(``cpu`` preset: distance head + grass + sunny), build one graph per reward over the held-out world's
traversals, plan the same start/goal pairs under each reward, score each route against the world's true
terrain, write rerun recordings and print one table row per reward.

Every stage calls the Python API its ``revind`` command calls, with that command's defaults. Stages
whose output exists are reused, so a killed demo re-run with the same ``-o`` resumes; ``--fresh`` starts
over. ``--preset tiny`` makes a seconds-long version for tests and notebooks.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from datatools.cli import bundled_recon_sample, format_info
from datatools.dataset import Dataset
from datatools.paper_rewards import DISTANCE, LABELLED_REWARDS, PAPER_REWARDS
from datatools.recon import convert_recon
from datatools.synth.output import SynthOutput


@dataclass(frozen=True)
class DemoSettings:
    """Sizes of one demo run."""

    synth_preset: str = "demo"
    train_steps: int | None = None
    """IQL updates end to end (phase 1); None keeps the ``cpu`` preset's."""
    train_phase2_steps: int | None = None
    """IQL updates on cached encoder features (phase 2); None keeps the ``cpu`` preset's."""
    pairs: int = 24
    """Start/goal pairs planned under every reward."""
    bins: tuple[tuple[float, float], ...] = ((50.0, 150.0), (150.0, 500.0))
    seed: int = 0
    workers: int | None = None
    closed_loop_pairs: int = 4
    """Start/goal pairs driven in closed loop under every reward (``revind navigate`` measures more)."""
    closed_loop_bins: tuple[tuple[float, float], ...] = ((0.0, 50.0), (50.0, 150.0))


SETTINGS = {
    "demo": DemoSettings(),
    "tiny": DemoSettings(
        synth_preset="tiny",
        train_steps=60,
        train_phase2_steps=60,
        pairs=4,
        bins=((5.0, 40.0), (40.0, 120.0)),
        closed_loop_pairs=1,
        closed_loop_bins=((5.0, 40.0),),
    ),
}


def _stage(name: str, started: float) -> None:
    print(f"[{time.perf_counter() - started:6.1f} s] {name}", file=sys.stderr, flush=True)


def run_demo(args: argparse.Namespace) -> int:
    out = Path(args.output) if args.output else Path(tempfile.mkdtemp(prefix="revind-demo-"))
    if args.fresh and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    if args.recon_only:
        return _recon_sample(out)
    settings = replace(SETTINGS[args.preset], workers=args.workers)
    if args.steps is not None:
        settings = replace(settings, train_steps=args.steps)
    if args.phase2_steps is not None:
        settings = replace(settings, train_phase2_steps=args.phase2_steps)
    table = run_pipeline(out, settings)
    if args.json:
        print(json.dumps(table, indent=2))
    else:
        print(format_table(table))
    return 0


def _recon_sample(out: Path) -> int:
    dataset_dir = out / "recon_sample"
    report = convert_recon([bundled_recon_sample()], dataset_dir, overwrite=True, progress=False)
    print(f"converted the bundled RECON sample: {report.trajectories} trajectories, {report.frames} frames")
    print(format_info(Dataset(dataset_dir).info()))
    return 0


def _heldout_world(synth_dir: Path) -> Path:
    return SynthOutput.load(synth_dir).heldout_world()


def run_pipeline(out: Path, settings: DemoSettings) -> dict[str, Any]:
    """Every stage of the demo under ``out``; returns the route table (per reward)."""
    started = time.perf_counter()
    synth_dir = out / "synth"
    if not SynthOutput.is_output(synth_dir):
        _stage(f"synthesize the {settings.synth_preset} world", started)
        synthesize(synth_dir, settings)
    datasets = {"train": (out / "train", "train", "exploration"), "target": (out / "target", "heldout", "traversal")}
    for key, (path, split, kind) in datasets.items():
        if not (path / "dataset.json").is_file():
            _stage(f"convert the {split} world's {kind} drives -> {path.name}", started)
            files = SynthOutput.load(synth_dir).drive_files(split, kind)
            convert_recon(files, path, workers=settings.workers, progress=sys.stderr.isatty(), name=key)
        label_and_reward(path, settings)
    _stage("labels and rewards done", started)

    run_dir = out / "run"
    status = _run_status(run_dir)
    if status != "complete":
        _stage("train IQL (cpu preset): distance head + grass + sunny", started)
        train_run(out / "train", run_dir, settings, resume=status == "training")
    graph_dir = out / "graph"
    if not (graph_dir / "graph.json").is_file():
        _stage("build the graphs over the held-out traversals", started)
        build_graphs(out / "target", run_dir, graph_dir)

    _stage("plan the same pairs under each reward and score them on the true terrain", started)
    rows = plan_routes(graph_dir, _heldout_world(synth_dir), settings)
    (out / "routes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    table = route_table(rows)

    _stage("drive a few of them in closed loop under each reward", started)
    episodes = drive_routes(graph_dir, _heldout_world(synth_dir), settings)
    (out / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in episodes))
    table["closed_loop"] = closed_loop_table(episodes)

    _stage("write rerun recordings", started)
    from datatools.viz import log_dataset
    from planner.viz import log_graphs

    log_dataset(
        out / "train",
        out / "train.rrd",
        labels=["grass", "sunny"],
        rewards=["grass", "sunny"],
        every=5,
        ground_truth=SynthOutput.load(synth_dir).ground_truth,
        overwrite=True,
    )
    pairs = sorted({(r["start_node"], r["goal_node"]) for r in rows})[:6]
    log_graphs(
        [graph_dir],
        out / "graph.rrd",
        plans=_plan_endpoints(graph_dir, pairs),
        world=_heldout_world(synth_dir),
        overwrite=True,
    )
    table["wall_time_s"] = round(time.perf_counter() - started, 1)
    table["output"] = str(out)
    _stage(f"done: {out}", started)
    return table


def synthesize(synth_dir: Path, settings: DemoSettings) -> None:
    """``revind synth SYNTH_DIR --preset P --seed S``."""
    from datatools.synth.build import run_synth
    from datatools.synth.presets import preset_config

    config = preset_config(settings.synth_preset, seed=settings.seed)
    run_synth(synth_dir, config, workers=1 if settings.workers is None else settings.workers)


def label_and_reward(dataset_dir: Path, settings: DemoSettings) -> None:
    """``revind label hsv --preset L --name L`` for grass and sunny, then ``revind reward`` for each spec
    (each skipped where its set is current)."""
    from labelers.hsv import preset, run_hsv
    from labelers.rewards import run_reward
    from labelers.specs import parse_spec

    progress = sys.stderr.isatty()
    for label in LABELLED_REWARDS:
        run_hsv(Dataset(dataset_dir), label, preset(label), workers=settings.workers, progress=progress)
    for name in LABELLED_REWARDS:
        spec = parse_spec(PAPER_REWARDS[name].expression)
        run_reward(Dataset(dataset_dir), name, spec, workers=settings.workers or 1, progress=progress)


def train_run(dataset_dir: Path, run_dir: Path, settings: DemoSettings, *, resume: bool) -> None:
    """``revind train DATASET --reward grass --reward sunny -o RUN_DIR --preset cpu`` (``--resume`` a run
    still training, else ``--overwrite``)."""
    from planner.iql.config import IQLConfig, preset
    from planner.iql.run import RunDir
    from planner.iql.train import train

    config = IQLConfig.from_json(RunDir(run_dir).meta.config_json) if resume else preset("cpu")
    if settings.train_steps is not None:
        config = config.replace(steps=settings.train_steps)
    if settings.train_phase2_steps is not None:
        config = config.replace(phase2_steps=settings.train_phase2_steps)
    progress = sys.stderr.isatty()
    train(dataset_dir, ["grass", "sunny"], run_dir, config, resume=resume, overwrite=not resume, progress=progress)


def build_graphs(dataset_dir: Path, run_dir: Path, graph_dir: Path) -> None:
    """``revind graph build DATASET --run RUN_DIR -o GRAPH_DIR --overwrite``, every reward of the run."""
    from planner.graph.provenance import open_run
    from planner.graph.storage import build_graph_dir

    dataset = Dataset(dataset_dir)
    build_graph_dir(dataset, open_run(run_dir), run_dir, graph_dir, overwrite=True, progress=sys.stderr.isatty())


def _run_status(run_dir: Path) -> str | None:
    from planner.iql.run import RunDir

    if not run_dir.is_dir():
        return None
    try:
        return RunDir(run_dir).status()
    except Exception:  # noqa: BLE001 - an unreadable run is redone
        return None


def plan_routes(graph_dir: Path, world_file: Path, settings: DemoSettings) -> list[dict[str, Any]]:
    from datatools.synth.world import World
    from planner.graph.provenance import graph_node_truth
    from planner.graph.search import Planner
    from planner.navigation.episodes import connected_pairs, planned_route_truth

    planner = Planner.from_graph_dir(graph_dir)
    graph = planner.graph
    node_xy = graph_node_truth(graph)
    world = World.load(world_file)
    rng = np.random.default_rng(settings.seed)
    rewards = [DISTANCE] + [r for r in graph.rewards if r != DISTANCE]
    pairs = connected_pairs(graph, rewards, settings.pairs, rng, settings.bins)
    return planned_route_truth(planner, world, pairs, rewards, node_xy=node_xy)


def drive_routes(graph_dir: Path, world_file: Path, settings: DemoSettings) -> list[dict[str, Any]]:
    """Closed-loop episodes (``revind navigate``'s) on a few connected pairs, the same under every reward."""
    from datatools.synth.world import World
    from planner.graph.search import Planner
    from planner.navigation.cli import run_episodes
    from planner.navigation.episodes import connected_pairs

    planner = Planner.from_graph_dir(graph_dir)
    graph, model = planner.graph, planner.model
    rewards = [DISTANCE] + [r for r in graph.rewards if r != DISTANCE]
    rng = np.random.default_rng(settings.seed + 1)
    pairs = connected_pairs(graph, rewards, settings.closed_loop_pairs, rng, settings.closed_loop_bins)
    return run_episodes(planner, model, World.load(world_file), pairs, rewards, seed=settings.seed)


def closed_loop_table(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Per reward: episodes, successes, collisions and the mean true grass/sun fractions driven."""
    out: dict[str, Any] = {}
    for reward in dict.fromkeys(e["reward"] for e in episodes):
        mine = [e for e in episodes if e["reward"] == reward]
        out[reward] = {
            "episodes": len(mine),
            "successes": sum(bool(e["success"]) for e in mine),
            "collisions": sum(e["collisions"] > 0 for e in mine),
        }
    return out


def _plan_endpoints(
    graph_dir: Path, pairs: list[tuple[int, int]]
) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    from planner.graph.storage import load_graph

    g = load_graph(graph_dir)
    return [((float(g.lat[a]), float(g.lon[a])), (float(g.lat[b]), float(g.lon[b]))) for a, b in pairs]


def route_table(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per reward, over the pairs every reward could plan: mean route length and true fractions."""
    rewards = sorted({r["reward"] for r in rows}, key=lambda r: (r != DISTANCE, r))
    by_pair: dict[tuple[int, int], dict[str, dict[str, Any]]] = {}
    for r in rows:
        if r.get("planned"):
            by_pair.setdefault((r["start_node"], r["goal_node"]), {})[r["reward"]] = r
    common = [p for p in by_pair.values() if all(rw in p for rw in rewards)]
    table: dict[str, Any] = {
        "pairs_planned_by_all": len(common),
        "pairs_sampled": len({(r["start_node"], r["goal_node"]) for r in rows}),
        "rewards": {},
    }
    for rw in rewards:
        mine = [p[rw] for p in common]
        entry = {
            "route_length_m": float(np.mean([m["route_length_m"] for m in mine])) if mine else None,
            "true_grass_fraction": float(np.mean([m["grass_fraction"] for m in mine])) if mine else None,
            "true_sunny_fraction": float(np.mean([m["sun_fraction"] for m in mine])) if mine else None,
        }
        if mine and rw != DISTANCE:
            entry["grass_gain_over_distance"] = float(
                np.mean([p[rw]["grass_fraction"] - p[DISTANCE]["grass_fraction"] for p in common])
            )
            entry["sunny_gain_over_distance"] = float(
                np.mean([p[rw]["sun_fraction"] - p[DISTANCE]["sun_fraction"] for p in common])
            )
        table["rewards"][rw] = entry
    return table


def format_table(table: dict[str, Any]) -> str:
    def f(v: float | None, fmt: str) -> str:
        width = int(fmt.lstrip("+").split(".")[0])
        return "-".rjust(width) if v is None else format(v, fmt)

    loop = table.get("closed_loop", {})
    lines = [
        f"routes planned under every reward on {table['pairs_planned_by_all']} of {table['pairs_sampled']} "
        "start/goal pairs of the held-out world (true terrain from the world rasters)",
        f"{'reward':<10} {'length m':>9} {'grass':>7} {'sunny':>7} {'grass vs dist':>14} {'sunny vs dist':>14}"
        + (f" {'closed loop (reached / crashed / driven)':>41}" if loop else ""),
    ]
    for rw, e in table["rewards"].items():
        drive = loop.get(rw)
        lines.append(
            f"{rw:<10} {f(e['route_length_m'], '9.1f')} {f(e['true_grass_fraction'], '7.2f')} "
            f"{f(e['true_sunny_fraction'], '7.2f')} {f(e.get('grass_gain_over_distance'), '+14.2f')} "
            f"{f(e.get('sunny_gain_over_distance'), '+14.2f')}"
            + (f" {drive['successes']:>27} / {drive['collisions']} / {drive['episodes']}" if drive else "")
        )
    if "wall_time_s" in table:
        lines.append(f"wall time {table['wall_time_s']:.0f} s; everything is in {table['output']}")
    return "\n".join(lines)
