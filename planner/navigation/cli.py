"""``revind navigate``: drive a graph's routes in a held-out synthetic world and score the episodes."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from datatools.commandline import add_config_flags, config_from_args, size_wh
from datatools.paper_rewards import DISTANCE
from datatools.threads import keeps_torch_threads
from planner.graph.errors import GraphError
from planner.graph.provenance import graph_node_truth
from planner.graph.search import Planner
from planner.navigation.episodes import (
    _fmt,
    compare_routes,
    connected_pairs,
    planned_route_truth,
    reward_after_driving,
    summarize,
)
from planner.navigation.navigator import NavConfig, Navigator
from planner.navigation.synth_env import SynthEnv, free_start, load_world

VARIANTS = ("navigator", "noise-free sensors", "pursuit")
"""``navigator``: as configured, with the recordings' GPS and compass noise; ``noise-free sensors``: the same
navigator with exact GPS and compass; ``pursuit``: the same subgoals, driven by straight pursuit instead of
the policy (what the policy adds)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("graph", metavar="GRAPH_DIR", help="graph of the held-out world (revind graph build)")
    parser.add_argument("--world", required=True, metavar="WORLD", help="the held-out synthetic world (World.load)")
    parser.add_argument("--reward", nargs="+", default=None, help="rewards to drive under (default: all)")
    parser.add_argument(
        "--pairs", type=int, default=12, help="start/goal pairs (the same for every reward), spread over the bins"
    )
    parser.add_argument(
        "--bins", default="0,50,150,500", help="distance bin edges in metres for the pairs (default 0,50,150,500)"
    )
    parser.add_argument(
        "--compare",
        action="store_true",
        help="also drive every episode with noise-free sensors and by straight pursuit of the same subgoals",
    )
    parser.add_argument(
        "--hops",
        type=int,
        default=0,
        help="also measure hop success: this many hops 10-25 frames ahead of held-out recorded frames "
        "(needs the synth ground truth of the graph's dataset)",
    )
    parser.add_argument(
        "--plans-only",
        action="store_true",
        help="open loop: score each reward's planned route by the world's true grass/sun instead of driving it",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--render-size",
        type=size_wh,
        default=(160, 120),
        metavar="WxH",
        help="camera image size, as the recorded drives (default 160x120)",
    )
    add_config_flags(parser, NavConfig, aliases={"goal_radius_m": ["--goal-radius"]}, title="navigator")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads (default 1: one frame at a time gains nothing from more)"
    )
    parser.add_argument("-o", "--output", required=True, metavar="RESULTS.jsonl", help="one JSON line per episode")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(func=navigate_command)


def _bins(text: str) -> tuple[tuple[float, float], ...]:
    try:
        edges = [float(v) for v in text.split(",")]
    except ValueError as err:
        raise GraphError(f"expected comma-separated metres, got {text!r}", field="--bins") from err
    if len(edges) < 2 or edges != sorted(edges):
        raise GraphError(f"bin edges must be increasing, got {text!r}", field="--bins")
    return tuple(zip(edges[:-1], edges[1:], strict=True))


def run_episodes(
    planner: Planner,
    model: Any,
    world: Any,
    pairs: list[tuple[int, int]],
    rewards: list[str],
    variants: tuple[str, ...] = ("navigator",),
    *,
    config: NavConfig | None = None,
    image_size: tuple[int, int] = (160, 120),
    seed: int = 0,
    node_truth: np.ndarray | None = None,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """Drive every pair under every reward and variant (see :data:`VARIANTS`); one row per episode."""
    from tqdm import tqdm

    from datatools.synth.robot import SensorConfig

    exact = SensorConfig(gps_sigma_m=0.0, gps_bias_init_m=0.0, gps_dropout_prob=0.0, compass_sigma=0.0)
    g = planner.graph
    rows: list[dict[str, Any]] = []
    jobs = [(v, r, p) for v in variants for r in rewards for p in pairs]
    for variant, reward, (a, b) in tqdm(jobs, desc="navigate", unit="episode", disable=not progress):
        nav = Navigator(planner, model, reward, config, pursuit=variant == "pursuit")
        start = free_start(world, (float(g.lat[a]), float(g.lon[a])), float(g.heading[a]))
        sensors = exact if variant == "noise-free sensors" else None
        env = SynthEnv(world, start, image_size, seed=seed + a, sensors=sensors, to_en=g.to_en)
        res = nav.run(env, (float(g.lat[b]), float(g.lon[b])), node_truth=node_truth)
        rows.append({"variant": variant, "start_node": a, "goal_node": b, **asdict(res)})
    return rows


@keeps_torch_threads
def navigate_command(args: argparse.Namespace) -> int:
    from datatools.atomic import atomic_write_bytes
    from datatools.errors import OutputExistsError

    out = Path(args.output)
    if out.exists():
        raise OutputExistsError("output exists", path=out, hint="choose another -o")
    size = args.render_size
    bins = _bins(args.bins)
    set_torch_threads(args.threads)
    planner = Planner.from_graph_dir(args.graph)
    graph, model = planner.graph, planner.model
    world = load_world(args.world)
    rewards = args.reward or graph.rewards
    rewards = [DISTANCE] + [r for r in rewards if r != DISTANCE] if DISTANCE in rewards else rewards
    pairs = connected_pairs(graph, rewards, args.pairs, np.random.default_rng(args.seed), bins)
    if args.plans_only:
        return _plans_only(planner, world, pairs, rewards, out, args.json)
    node_truth = graph_node_truth(graph)
    variants = VARIANTS if args.compare else VARIANTS[:1]
    progress = sys.stderr.isatty() and not args.json
    rows = run_episodes(
        planner,
        model,
        world,
        pairs,
        rewards,
        variants,
        config=config_from_args(NavConfig, args),
        image_size=size,
        seed=args.seed,
        node_truth=node_truth,
        progress=progress,
    )
    report: dict[str, Any] = {
        variant: {
            "rewards": summarize([r for r in rows if r["variant"] == variant], bins),
            "reward_after_driving": reward_after_driving([r for r in rows if r["variant"] == variant]),
        }
        for variant in variants
    }
    if args.hops:
        report["hops"] = _hops(graph, model, world, args.hops, size, args.seed)
    atomic_write_bytes(out, "".join(json.dumps(r) + "\n" for r in rows).encode())
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_report(report))
        print(f"wrote {out}")
    return 0


def format_report(report: dict[str, Any]) -> str:
    """The navigation report as text: per variant, one line per reward and bin."""
    lines: list[str] = []
    for variant, part in report.items():
        if variant == "hops":
            continue
        lines.append(f"== {variant}")
        lines.append(
            f"{'reward':<10} {'bin':<11} {'episodes':>8} {'success':>8} {'collide':>8} {'SPL':>6} "
            f"{'grass':>6} {'sun':>6}"
        )
        for reward, s in part["rewards"].items():
            for name, b in [*s["bins"].items(), ("all", s)]:
                if not b["episodes"]:
                    continue
                lines.append(
                    f"{reward:<10} {name:<11} {b['episodes']:>8} {_fmt(b['success_rate']):>8} "
                    f"{_fmt(b['collision_rate']):>8} {_fmt(b['spl']):>6} {_fmt(b['mean_grass_fraction']):>6} "
                    f"{_fmt(b['mean_sun_fraction']):>6}"
                )
            loc, nodes = s["localization_error_m"], s["localization_error_nodes"]
            on_map = s.get("map_localization_error_m") or {"median": None, "p95": None}
            lines.append(
                f"{'':<10} localization error median {_fmt(loc['median'])} m (p95 {_fmt(loc['p95'])}), "
                f"against the map {_fmt(on_map['median'])} m (p95 {_fmt(on_map['p95'])}), "
                f"{_fmt(nodes['median'])} nodes (p95 {_fmt(nodes['p95'])}); edges removed per episode "
                f"{_fmt(s['edges_removed_per_episode'])}; {_fmt(s['control_steps_per_s'])} control steps/s"
            )
        for reward, gain in part["reward_after_driving"].items():
            lines.append(
                f"{reward:<10} driven vs {DISTANCE} on {gain['pairs']} pairs both reached: grass "
                f"{_signed(gain['grass_gain'])}, sun {_signed(gain['sun_gain'])}"
            )
    hops = report.get("hops")
    if hops:
        for who, h in hops.items():
            lines.append(
                f"hop success ({who}): obstacle on the straight line {_fmt(h['obstacle']['success_rate'])} of "
                f"{h['obstacle']['hops']}, clear {_fmt(h['clear']['success_rate'])} of {h['clear']['hops']}"
            )
    return "\n".join(lines)


def _signed(value: float | None) -> str:
    return "-" if value is None else f"{value:+.2f}"


def _hops(graph: Any, model: Any, world: Any, count: int, size: tuple[int, int], seed: int) -> dict[str, Any]:
    import pyarrow.parquet as pq

    from datatools.synth.robot import SensorConfig
    from planner.graph.provenance import graph_synth_source
    from planner.navigation.hops import drive_hop, hop_summary, sample_hops

    synth = graph_synth_source(graph)
    if synth is None or not synth.ground_truth.is_file():
        raise GraphError(
            "hop success needs the synthetic ground truth of the graph's dataset",
            path=graph.path,
            field="--hops",
            hint="build the graph over a dataset converted from `revind synth` output",
        )
    names = set(graph.nodes.column("traj_id").to_pylist())
    gt = pq.read_table(synth.ground_truth, columns=["traj_id", "x", "y", "yaw"])
    keep = np.isin(np.asarray(gt.column("traj_id").to_pylist(), dtype=object), list(names))
    truth = {
        c: np.asarray(gt.column(c).to_pylist() if c == "traj_id" else gt.column(c).to_numpy())[keep]
        for c in ("traj_id", "x", "y", "yaw")
    }
    hops = sample_hops(world, truth, count, np.random.default_rng(seed))
    exact = SensorConfig(gps_sigma_m=0.0, gps_bias_init_m=0.0, gps_dropout_prob=0.0, compass_sigma=0.0)

    def env_at(start: np.ndarray) -> SynthEnv:
        return SynthEnv(world, start, size, seed=seed, sensors=exact)

    config = NavConfig()
    return {
        who: hop_summary([drive_hop(env_at, h, policy, config, None, 1.0) for h in hops])
        for who, policy in (("policy", model), ("straight pursuit", None))
    }


def _plans_only(
    planner: Planner, world: Any, pairs: list[tuple[int, int]], rewards: list[str], out: Path, as_json: bool
) -> int:
    from datatools.atomic import atomic_write_bytes

    rows = planned_route_truth(planner, world, pairs, rewards, node_xy=graph_node_truth(planner.graph))
    atomic_write_bytes(out, ("\n".join(json.dumps(r) for r in rows) + "\n").encode())
    summary = compare_routes(rows)
    if as_json:
        print(json.dumps(summary, indent=2))
    else:
        for reward, s in summary.items():
            gain_g, gain_s = s.get(f"grass_gain_over_{DISTANCE}"), s.get(f"sun_gain_over_{DISTANCE}")
            gains = "" if gain_g is None else f"; vs {DISTANCE}: grass {gain_g:+.2f}, sun {gain_s:+.2f}"
            print(
                f"{reward:<12} {s['pairs']} routes, mean {s['mean_length_m']:.0f} m, grass "
                f"{s['mean_grass_fraction']:.2f}, sun {s['mean_sun_fraction']:.2f}{gains}"
            )
        print(f"wrote {out}")
    return 0


def set_torch_threads(n: int | None) -> None:
    if n is None:
        return
    import torch

    torch.set_num_threads(max(1, int(n)))
