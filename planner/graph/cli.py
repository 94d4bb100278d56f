"""Commands ``revind graph build``, ``revind plan``, ``revind navigate`` and ``revind serve``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from datatools.commandline import CommandGroup, add_config_flags, command_group, config_from_args, lat_lon, name_value
from datatools.threads import keeps_torch_threads
from planner.graph.errors import QueryError


def register(commands: CommandGroup) -> None:
    """``graph build``, ``plan``, ``navigate`` and ``serve``."""
    commands.add_command(
        "graph", help="topological graphs over a dataset of the target environment", configure=_configure_graph
    )
    commands.add_command("plan", help="plan a route on a graph", configure=_configure_plan)
    commands.add_command(
        "navigate", help="closed-loop navigation (Alg. 2) in a held-out synthetic world", configure=_configure_navigate
    )
    commands.add_command(
        "serve", help="HTTP planning service over graph directories (SIGHUP reloads them)", configure=_configure_serve
    )


GRAPH_FLAGS = {"spacing_m": ["--spacing"], "tau_steps": ["--tau"], "eta_m": ["--eta"], "gap_s": ["--gap"]}
"""The short flags ``graph build`` has always had."""


def _configure_graph(parser: argparse.ArgumentParser) -> None:
    group = command_group(parser, dest="graph_command", title="graph commands")
    group.add_command(
        "build", help="nodes, value-function edges, costs and pruning (Alg. 3)", configure=_configure_build
    )


def _configure_build(build: argparse.ArgumentParser) -> None:
    from planner.graph.config import EDGE_COST_MODES, GraphConfig

    build.add_argument("dataset", metavar="DATASET", help="traversals of the target environment")
    build.add_argument("--run", required=True, metavar="RUN_DIR", help="trained run (revind train)")
    build.add_argument("--reward", nargs="+", default=None, metavar="NAME", help="rewards (default: all the run's)")
    build.add_argument("-o", "--output", required=True, metavar="GRAPH_DIR")
    add_config_flags(
        build,
        GraphConfig,
        aliases=GRAPH_FLAGS,
        choices={"edge_cost": EDGE_COST_MODES},
        skip={"batch_size"},
        title="graph",
    )
    build.add_argument(
        "--k-min",
        action="append",
        default=[],
        type=name_value,
        metavar="NAME=VALUE",
        help="per-step cost floor of a reward",
    )
    build.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    build.add_argument("--overwrite", action="store_true")
    build.add_argument("--json", action="store_true", help="print the summary as JSON")
    build.set_defaults(func=_graph_build)


def _configure_plan(plan: argparse.ArgumentParser) -> None:
    from planner.graph.config import SearchConfig

    plan.add_argument("graph", metavar="GRAPH_DIR")
    plan.add_argument("--start", required=True, type=lat_lon, metavar="LAT,LON")
    plan.add_argument("--goal", required=True, type=lat_lon, metavar="LAT,LON")
    plan.add_argument("--reward", default=None, help="which reward's graph (default: the first)")
    plan.add_argument("--heading", type=float, default=None, help="start heading, ENU radians (with --image)")
    plan.add_argument("--image", default=None, metavar="FILE", help="start camera image (JPEG): join by V")
    add_config_flags(plan, SearchConfig, aliases={"max_join_m": ["--max-join"]})
    plan.add_argument("--json", action="store_true")
    plan.set_defaults(func=_plan)


def _configure_navigate(nav: argparse.ArgumentParser) -> None:
    from planner.navigation.cli import add_arguments

    add_arguments(nav)


def _configure_serve(serve: argparse.ArgumentParser) -> None:
    from planner.graph.config import ServiceConfig

    serve.add_argument("graphs", nargs="+", metavar="GRAPH_DIR")
    serve.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1: this machine only)")
    serve.add_argument("--port", type=int, default=8000)
    add_config_flags(serve, ServiceConfig, skip={"load_runs"}, aliases={"max_join_m": ["--max-join"]})
    serve.add_argument("--no-run", action="store_true", help="do not load the runs (GPS-only plans)")
    serve.set_defaults(func=_serve)


@keeps_torch_threads
def _graph_build(args: argparse.Namespace) -> int:
    from datatools.dataset import Dataset
    from planner.graph.config import GraphConfig
    from planner.graph.storage import build_graph_dir

    output = Path(args.output)
    if output.exists() and not args.overwrite:
        from datatools.errors import OutputExistsError

        raise OutputExistsError("output exists", path=output, hint="choose another -o or pass --overwrite")
    config = config_from_args(GraphConfig, args)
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
        k_min=dict(args.k_min),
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
    from planner.graph.config import SearchConfig
    from planner.graph.provenance import load_model_for
    from planner.graph.search import Planner

    planner = Planner.from_graph_dir(args.graph, load_run=False, config=config_from_args(SearchConfig, args))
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
    from planner.graph.config import ServiceConfig
    from planner.graph.service import run_server

    config = config_from_args(ServiceConfig, args, load_runs=not args.no_run)
    run_server(args.graphs, host=args.host, port=args.port, config=config)
    return 0
