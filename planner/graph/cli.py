"""Commands ``revind graph build``, ``revind plan``, ``revind navigate`` and ``revind serve``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from datatools.threads import keeps_torch_threads
from planner.graph.errors import GraphError, QueryError
from planner.graph.plan import DEFAULT_MAX_JOIN_M


def add_commands(sub: argparse._SubParsersAction) -> None:
    graph = sub.add_parser("graph", help="topological graphs over a dataset of the target environment")
    graph_sub = graph.add_subparsers(dest="graph_command", metavar="{build}", required=True)
    build = graph_sub.add_parser("build", help="nodes, value-function edges, costs and pruning (Alg. 3)")
    build.add_argument("dataset", metavar="DATASET", help="traversals of the target environment")
    build.add_argument("--run", required=True, metavar="RUN_DIR", help="trained run (revind train)")
    build.add_argument("--reward", nargs="+", default=None, metavar="NAME", help="rewards (default: all the run's)")
    build.add_argument("-o", "--output", required=True, metavar="GRAPH_DIR")
    build.add_argument("--spacing", type=float, default=3.0, help="metres of travel between nodes (default 3)")
    build.add_argument(
        "--tau",
        type=float,
        default=50.0,
        help="learned edge when d < tau steps (default 50; capped at the run's goal window)",
    )
    build.add_argument("--eta", type=float, default=100.0, help="cap of the candidate radius, metres (default 100)")
    build.add_argument("--gap", type=float, default=1.0, help="no temporal edge across a gap over this (s)")
    build.add_argument("--edge-cost", choices=["undiscounted", "neg-v"], default="undiscounted")
    build.add_argument("--no-prune", action="store_true", help="keep redundant edges")
    build.add_argument(
        "--k-min", action="append", default=[], metavar="NAME=VALUE", help="per-step cost floor of a reward"
    )
    build.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    build.add_argument("--overwrite", action="store_true")
    build.add_argument("--json", action="store_true", help="print the summary as JSON")
    build.set_defaults(func=_graph_build)

    plan = sub.add_parser("plan", help="plan a route on a graph")
    plan.add_argument("graph", metavar="GRAPH_DIR")
    plan.add_argument("--start", required=True, type=_latlon, metavar="LAT,LON")
    plan.add_argument("--goal", required=True, type=_latlon, metavar="LAT,LON")
    plan.add_argument("--reward", default=None, help="which reward's graph (default: the first)")
    plan.add_argument("--heading", type=float, default=None, help="start heading, ENU radians (with --image)")
    plan.add_argument("--image", default=None, metavar="FILE", help="start camera image (JPEG): join by V")
    plan.add_argument(
        "--max-join", type=float, default=DEFAULT_MAX_JOIN_M, help="metres an endpoint may be from the graph"
    )
    plan.add_argument("--json", action="store_true")
    plan.set_defaults(func=_plan)

    nav = sub.add_parser("navigate", help="closed-loop navigation (Alg. 2) in a held-out synthetic world")
    from planner.navigation.cli import add_arguments as nav_arguments

    nav_arguments(nav)

    serve = sub.add_parser("serve", help="HTTP planning service over graph directories (SIGHUP reloads them)")
    serve.add_argument("graphs", nargs="+", metavar="GRAPH_DIR")
    serve.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--max-body-bytes", type=int, default=2 * 1024 * 1024, help="request size limit")
    serve.add_argument("--no-run", action="store_true", help="do not load the runs (GPS-only plans)")
    serve.set_defaults(func=_serve)


def _latlon(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected LAT,LON in degrees, got {text!r}") from err
    return lat, lon


def _k_min(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out[name] = float(value)
        except ValueError:
            sep = ""
        if not sep or not name:
            raise GraphError(f"expected NAME=VALUE, got {item!r}", field="--k-min")
    return out


@keeps_torch_threads
def _graph_build(args: argparse.Namespace) -> int:
    from datatools.dataset import Dataset
    from planner.graph.build import GraphConfig
    from planner.graph.storage import build_graph_dir

    output = Path(args.output)
    if output.exists() and not args.overwrite:
        from datatools.errors import OutputExistsError

        raise OutputExistsError("output exists", path=output, hint="choose another -o or pass --overwrite")
    config = GraphConfig(
        spacing_m=args.spacing,
        tau_steps=args.tau,
        eta_m=args.eta,
        gap_s=args.gap,
        edge_cost=args.edge_cost,
        prune=not args.no_prune,
    )
    from planner.navigation.cli import set_torch_threads

    set_torch_threads(args.threads)
    dataset = Dataset(args.dataset)
    model = load_run_dir(args.run)
    progress = sys.stderr.isatty() and not args.json
    result = build_graph_dir(
        dataset,
        model,
        args.run,
        output,
        config,
        rewards=args.reward,
        k_min=_k_min(args.k_min),
        overwrite=args.overwrite,
        progress=progress,
    )
    summary = {"output": str(output), **result.stats}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(
            f"wrote {output}: {result.stats['nodes']} nodes, {result.stats['temporal_edges']} temporal and "
            f"{result.stats['learned_edges']} learned edges, radius {result.radius_m:.1f} m"
        )
        sources = result.stats.get("heading_sources", {})
        if sources.get("travel") or sources.get("unknown"):
            print(
                f"  node headings: {sources.get('dataset', 0)} from the dataset, {sources.get('travel', 0)} from the "
                f"direction of travel (heading was NaN), {sources.get('unknown', 0)} unknown (robot never moved)"
            )
        for name, g in result.stats["graphs"].items():
            print(f"  {name:<16} edges {g['edges_before_pruning']} -> {g['edges_after_pruning']} after pruning")
    return 0


def load_run_dir(path: str | Path) -> Any:
    from planner.graph.provenance import open_run

    return open_run(path)


def _plan(args: argparse.Namespace) -> int:
    from planner.graph.provenance import load_model_for
    from planner.graph.search import Planner, SearchConfig

    planner = Planner.from_graph_dir(args.graph, load_run=False, config=SearchConfig(max_join_m=args.max_join))
    image = None
    if args.image is not None:
        path = Path(args.image)
        if not path.is_file():
            raise QueryError("no such file", path=path, field="--image")
        image = path.read_bytes()
        planner.model = load_model_for(planner.graph)
    plan = planner.plan(args.start, args.goal, reward=args.reward, heading=args.heading, image=image)
    print(json.dumps(plan.to_json(), indent=2) if args.json else plan.describe())
    return 0


def _serve(args: argparse.Namespace) -> int:
    from planner.graph.service import ServiceConfig, run_server

    config = ServiceConfig(max_body_bytes=args.max_body_bytes, load_runs=not args.no_run)
    run_server(args.graphs, host=args.host, port=args.port, config=config)
    return 0
