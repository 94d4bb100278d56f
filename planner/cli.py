"""Commands of the planner: ``train``, ``eval-values``, ``graph build``, ``plan``, ``navigate``, ``serve``,
``evaluate``, ``viz dataset|graph`` and ``demo``. :func:`register` adds them to ``revind``."""

from __future__ import annotations

import argparse

from datatools.commandline import CommandGroup, add_config_flags, command_group, lat_lon, name_list


def register(commands: CommandGroup) -> None:
    from planner.evaluation import cli as evaluation_cli
    from planner.graph import cli as graph_cli
    from planner.iql import cli as iql_cli

    commands.add_command("demo", help="run the main job end to end on the embedded default", configure=_configure_demo)
    graph_cli.register(commands)
    commands.add_command("viz", help="write rerun recordings (.rrd) of datasets and graphs", configure=_configure_viz)
    iql_cli.register(commands)
    evaluation_cli.register(commands)


def _configure_demo(demo: argparse.ArgumentParser) -> None:
    from planner.demo import SETTINGS, run_demo

    demo.add_argument("-o", "--output", default=None, metavar="DIR", help="where to write (default: a temp dir)")
    demo.add_argument("--preset", choices=sorted(SETTINGS), default="demo", help="demo (default) or tiny (tests)")
    demo.add_argument("--steps", type=int, default=None, help="IQL updates end to end (default: the cpu preset's)")
    demo.add_argument(
        "--phase2-steps", type=int, default=None, help="IQL updates on cached features (default: the cpu preset's)"
    )
    demo.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    demo.add_argument("--fresh", action="store_true", help="redo every stage even if its output exists")
    demo.add_argument("--recon-only", action="store_true", help="only convert and describe the bundled RECON sample")
    demo.add_argument("--json", action="store_true", help="print the route table as JSON")
    demo.set_defaults(func=run_demo)


def _configure_viz(parser: argparse.ArgumentParser) -> None:
    group = command_group(parser, dest="viz_command", title="recordings")
    group.add_command(
        "dataset",
        help="camera, labels, rewards, ground truth, GPS map, odometry, collisions",
        configure=_configure_viz_dataset,
    )
    group.add_command(
        "graph", help="graph nodes, edges by cost, and routes per reward side by side", configure=_configure_viz_graph
    )


def _configure_viz_dataset(ds: argparse.ArgumentParser) -> None:
    from planner.viz.commands import viz_dataset_command

    ds.add_argument("dataset", metavar="DATASET")
    ds.add_argument("-o", "--output", required=True, metavar="FILE.rrd")
    ds.add_argument("--labels", type=name_list, default=None, metavar="A,B", help="label sets to show (default: all)")
    ds.add_argument("--rewards", type=name_list, default=None, metavar="C,D", help="reward sets to show (default: all)")
    ds.add_argument("--traj", nargs="+", default=None, metavar="ID", help="only these trajectories")
    ds.add_argument("--every", type=int, default=1, metavar="N", help="one image every N steps (0: none)")
    ds.add_argument("--color-by", default=None, metavar="LABEL", help="label that colours the GPS track")
    ds.add_argument(
        "--ground-truth", default="auto", metavar="FILE|auto|none",
        help="a synthetic world's ground_truth.parquet (default auto: found when the dataset came from revind synth)",
    )  # fmt: skip
    _viewer_arguments(ds)
    ds.set_defaults(func=viz_dataset_command)


def _configure_viz_graph(gr: argparse.ArgumentParser) -> None:
    from planner.graph.config import SearchConfig
    from planner.viz.commands import viz_graph_command

    gr.add_argument("graphs", nargs="+", metavar="GRAPH_DIR")
    gr.add_argument("-o", "--output", required=True, metavar="FILE.rrd")
    gr.add_argument(
        "--plan", nargs=2, action="append", default=[], type=lat_lon, metavar=("START", "GOAL"),
        help="plan START GOAL (LAT,LON each) under every reward; repeatable",
    )  # fmt: skip
    gr.add_argument("--reward", nargs="+", default=None, metavar="NAME", help="rewards to show (default: all)")
    gr.add_argument(
        "--world", default="auto", metavar="WORLD.npz|auto|none",
        help="synthetic world for the overhead map and true fractions (default auto: the graph's own, if synthetic)",
    )  # fmt: skip
    add_config_flags(gr, SearchConfig, aliases={"max_join_m": ["--max-join"]})
    _viewer_arguments(gr)
    gr.set_defaults(func=viz_graph_command)


def _viewer_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--spawn", action="store_true", help="also open the recording in a native rerun viewer")
    view.add_argument("--serve", action="store_true", help="also serve it to a web viewer (until Ctrl-C)")
    p.add_argument("--port", type=int, default=9876, help="gRPC port of --serve (default 9876)")
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port of --serve (default 9090)")
    p.add_argument("--bind", default="127.0.0.1", help="address --serve listens on (default: this machine only)")
