"""``revind viz dataset`` and ``revind viz graph``: write a recording, optionally open it in a viewer."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from datatools.viz import (
    log_dataset,
    stop_viewer,
    view_recording,
    web_viewer_url,
)
from planner.viz.recording import log_graphs
from planner.viz.routes import LatLon


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Register ``revind viz dataset`` and ``revind viz graph``."""
    viz = sub.add_parser("viz", help="write rerun recordings (.rrd) of datasets and graphs")
    viz_sub = viz.add_subparsers(dest="viz_command", metavar="{dataset,graph}", required=True)

    ds = viz_sub.add_parser("dataset", help="camera, labels, rewards, ground truth, GPS map, odometry, collisions")
    ds.add_argument("dataset", metavar="DATASET")
    ds.add_argument("-o", "--output", required=True, metavar="FILE.rrd")
    ds.add_argument("--labels", type=_names, default=None, metavar="A,B", help="label sets to show (default: all)")
    ds.add_argument("--rewards", type=_names, default=None, metavar="C,D", help="reward sets to show (default: all)")
    ds.add_argument("--traj", nargs="+", default=None, metavar="ID", help="only these trajectories")
    ds.add_argument("--every", type=int, default=1, metavar="N", help="one image every N steps (0: none)")
    ds.add_argument("--color-by", default=None, metavar="LABEL", help="label that colours the GPS track")
    ds.add_argument(
        "--ground-truth", default="auto", metavar="FILE|auto|none",
        help="a synthetic world's ground_truth.parquet (default auto: found when the dataset came from revind synth)",
    )  # fmt: skip
    _viewer_arguments(ds)
    ds.set_defaults(func=_viz_dataset)

    gr = viz_sub.add_parser("graph", help="graph nodes, edges by cost, and routes per reward side by side")
    gr.add_argument("graphs", nargs="+", metavar="GRAPH_DIR")
    gr.add_argument("-o", "--output", required=True, metavar="FILE.rrd")
    gr.add_argument(
        "--plan", nargs=2, action="append", default=[], type=_latlon, metavar=("START", "GOAL"),
        help="plan START GOAL (LAT,LON each) under every reward; repeatable",
    )  # fmt: skip
    gr.add_argument("--reward", nargs="+", default=None, metavar="NAME", help="rewards to show (default: all)")
    gr.add_argument(
        "--world", default="auto", metavar="WORLD.npz|auto|none",
        help="synthetic world for the overhead map and true fractions (default auto: the graph's own, if synthetic)",
    )  # fmt: skip
    gr.add_argument("--max-join", type=float, default=50.0, help="metres an endpoint may be from the graph")
    _viewer_arguments(gr)
    gr.set_defaults(func=_viz_graph)


def _viewer_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--spawn", action="store_true", help="also open the recording in a native rerun viewer")
    view.add_argument("--serve", action="store_true", help="also serve it to a web viewer (until Ctrl-C)")
    p.add_argument("--port", type=int, default=9876, help="gRPC port of --serve (default 9876)")
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port of --serve (default 9090)")
    p.add_argument("--bind", default="127.0.0.1", help="address --serve listens on (default: this machine only)")


def _names(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _latlon(text: str) -> LatLon:
    parts = text.split(",")
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected LAT,LON in degrees, got {text!r}") from err
    return lat, lon


def _open_viewer(args: argparse.Namespace, path: Path) -> None:
    if args.spawn:
        view_recording(path)
    elif args.serve:
        proc = view_recording(path, serve=True, port=args.port, web_port=args.web_port, bind=args.bind)
        url = web_viewer_url(args.port, args.web_port, "127.0.0.1" if args.bind in ("0.0.0.0", "::") else args.bind)
        print(
            f"serving {path} at {url} (Ctrl-C to stop; renderer=webgl works without a GPU, "
            "renderer=webgpu is faster where the browser has one)",
            file=sys.stderr,
        )
        try:
            proc.wait()
        except KeyboardInterrupt:
            stop_viewer(proc)


def _viz_dataset(args: argparse.Namespace) -> int:
    s = log_dataset(
        args.dataset,
        args.output,
        labels=args.labels,
        rewards=args.rewards,
        traj=args.traj,
        every=args.every,
        ground_truth=None if args.ground_truth == "none" else args.ground_truth,
        color_by=args.color_by,
        overwrite=args.overwrite,
    )
    print(
        f"wrote {s.path}: {s.frames} frames of {s.trajectories} trajectories, {s.images} images, "
        f"labels [{', '.join(s.labels)}], rewards [{', '.join(s.rewards)}]"
        + (f", ground truth [{', '.join(s.ground_truth)}]" if s.ground_truth else "")
    )
    _open_viewer(args, s.path)
    return 0


def _viz_graph(args: argparse.Namespace) -> int:
    s = log_graphs(
        args.graphs,
        args.output,
        plans=[tuple(p) for p in args.plan],
        rewards=args.reward,
        world=None if args.world == "none" else args.world,
        max_join_m=args.max_join,
        overwrite=args.overwrite,
    )
    edges = "; ".join(f"{k}: " + ", ".join(f"{r} {n}" for r, n in e.items()) for k, e in s.edges.items())
    print(f"wrote {s.path}: {len(s.graphs)} graph(s), edges {edges}")
    if s.routes:
        print(s.table())
    _open_viewer(args, s.path)
    return 0
