"""Benchmark of the synthetic world: render speed, `revind synth` throughput, oracle speed, and the
world's measured properties (collision rate, blocked pairs, grass detours), each beside its target as a ratio.

    python tests/benchmarks/bench_synth.py [--quick]

Runs on one core (CPU affinity 0, OpenCV single-threaded). The machine's load average is printed
with the timings, since other processes on the same cores slow everything down.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from datatools.paper_rewards import PAPER_REWARDS  # noqa: E402
from datatools.synth import oracle  # noqa: E402
from datatools.synth.build import run_synth  # noqa: E402
from datatools.synth.camera import Camera, Exposure  # noqa: E402
from datatools.synth.collect import ExplorationConfig, RoutePlanner, TraversalConfig, explore, traverse  # noqa: E402
from datatools.synth.presets import preset_config  # noqa: E402
from datatools.synth.robot import RobotConfig  # noqa: E402
from datatools.synth.world import GRASS, PARKING, World  # noqa: E402
from tests.datatools.synth.test_drives import blocked_pair_fraction  # noqa: E402
from tests.datatools.synth.test_output import _detector  # noqa: E402


def line(name: str, ours: float, target: float, unit: str, higher_is_better: bool = True) -> None:
    ratio = ours / target if higher_is_better else target / max(ours, 1e-12)
    print(f"{name:<58} {ours:10.3f} {unit:<10} target {target:>8.3f}  ratio {ratio:5.2f}")


def bench_render(world: World, size: tuple[int, int], n: int) -> tuple[float, float]:
    cam = Camera(size)
    rng = np.random.default_rng(0)
    free = np.argwhere(~world.blocked(0.3))
    poses = [np.array([*world.cell_to_world(free[rng.integers(len(free))]), rng.uniform(-3, 3)]) for _ in range(n)]
    ex = Exposure.random(rng)
    cam.render(world, poses[0], ex)
    t = time.perf_counter()
    for p in poses:
        cam.render(world, p, ex)
    render = n / (time.perf_counter() - t)
    t = time.perf_counter()
    for p in poses:
        cam.render_jpeg(world, p, ex)
    with_jpeg = n / (time.perf_counter() - t)
    return render, with_jpeg


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer frames and episodes")
    args = ap.parse_args()
    os.sched_setaffinity(0, {0})
    cv2.setNumThreads(1)
    print(f"load average at start: {os.getloadavg()[0]:.1f} (cores: {os.cpu_count()}; pinned to core 0)")
    t = time.perf_counter()
    world = World.generate(500, 400.0)
    world.texture()
    print(f"world generation 400 m (1600x1600 cells) + texture: {time.perf_counter() - t:.2f} s")

    n = 100 if args.quick else 300
    r160, j160 = bench_render(world, (160, 120), n)
    r640, j640 = bench_render(world, (640, 480), n // 4)
    line("render 160x120 frames/s (1 core)", r160, 100, "frames/s")
    line("render+JPEG 160x120 frames/s (1 core)", j160, 100, "frames/s")
    line("render 640x480 frames/s (1 core)", r640, 20, "frames/s")
    line("render+JPEG 640x480 frames/s (1 core)", j640, 20, "frames/s")

    t = time.perf_counter()
    oracle.oracle_graph(world, PAPER_REWARDS["grass"].terrain)
    t_graph = time.perf_counter() - t
    t = time.perf_counter()
    oracle.cost_to_go(world, np.array([200.0, 200.0]), PAPER_REWARDS["grass"].terrain)
    t_dij = time.perf_counter() - t
    print(f"oracle 1600x1600: graph build {t_graph:.2f} s, one single-source Dijkstra {t_dij:.2f} s")

    # The world's properties on held-out-style and training-style worlds.
    robot = RobotConfig()
    rng = np.random.default_rng(0)
    n_eps = 100 if args.quick else 300
    train = World.generate(0, 400.0)
    eps = [explore(train, rng, ExplorationConfig(), robot) for _ in range(n_eps)]
    line("exploration episodes ending in a collision (fraction)", np.mean([e.collision[-1] for e in eps]), 0.2, "")
    line(
        "10-50-step pairs with straight segment blocked (r=0.3 m)",
        blocked_pair_fraction(train, eps, train.blocked(robot.radius_m)),
        0.15,
        "",
    )
    print(
        f"{'  same, raw obstacles (no robot radius)':<58} "
        f"{blocked_pair_fraction(train, eps, train.solid_height > 0):10.3f}"
    )
    planner = RoutePlanner(world, TraversalConfig(), robot)
    trs = [d for d in (traverse(world, rng, planner, robot) for _ in range(10 if args.quick else 20)) if len(d)]
    xy = np.concatenate([np.asarray(d.poses)[:, :2] for d in trs])
    terr = world.terrain_at(xy)
    print(
        f"traversals: {len(trs)}, frames on grass {np.mean(terr == GRASS):.3f}, on parking "
        f"{np.mean(terr == PARKING):.3f}, mean length {np.mean([len(d) for d in trs]) * 0.28:.0f} m"
    )
    diffs = []
    free = np.argwhere(~world.blocked(0.3))
    for _ in range(4 if args.quick else 8):
        s = world.cell_to_world(free[rng.integers(len(free))])
        cand = world.cell_to_world(free[rng.integers(len(free), size=400)])
        dist = np.linalg.norm(cand - s, axis=1)
        far = cand[(dist > 110) & (dist < 420)][:8]
        for d, g in zip(
            oracle.optimal_paths(world, s, far, PAPER_REWARDS["distance"].terrain),
            oracle.optimal_paths(world, s, far, PAPER_REWARDS["grass"].terrain),
            strict=True,
        ):
            if d is not None and g is not None and 150 <= d[4] <= 500:
                diffs.append(g[2] - d[2])
    line(
        f"150-500 m pairs with grass difference >= 0.3 ({len(diffs)} pairs)", np.mean(np.asarray(diffs) >= 0.3), 0.7, ""
    )

    # `revind synth` throughput and HSV agreement on its output (160x120, one worker).
    with tempfile.TemporaryDirectory() as tmp:
        episodes = 20 if args.quick else 60
        cfg = preset_config(
            "bench", train_worlds=1, heldout_worlds=1, episodes_per_world=episodes, traversals_per_world=2
        )
        s = run_synth(Path(tmp) / "out", cfg, workers=1, progress=False)
        print(f"revind synth: {s['episodes_per_min']:.1f} drives/min (160x120, 1 worker, {s['files']} drives)")
        print(
            f"  {s['frames']} frames in {s['seconds_drives']:.1f} s of driving "
            f"= {s['frames'] / s['seconds_drives']:.1f} frames/s"
        )
        print(f"  worlds {s['seconds_worlds']:.1f} s, total {s['seconds_total']:.1f} s")
        import h5py
        import pyarrow.parquet as pq

        out = Path(tmp) / "out"
        gt = pq.read_table(out / "ground_truth.parquet").to_pydict()
        key = {(t_, st): i for i, (t_, st) in enumerate(zip(gt["traj_id"], gt["step"], strict=True))}
        ag, asun = [], []
        for p in sorted((out / "hdf5").glob("*.hdf5")):
            with h5py.File(p, "r") as h:
                for st, jpg in enumerate(h["images/rgb_left"][()]):
                    g, su = _detector(bytes(jpg))
                    i = key[(p.stem, st)]
                    ag.append(g == gt["grass"][i])
                    asun.append(su == gt["sunny"][i])
        print(
            f"HSV detector vs footprint truth over {len(ag)} frames: grass {np.mean(ag):.3f}, "
            f"sunny {np.mean(asun):.3f} (target 0.85-0.97)"
        )
    print(f"load average at end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
