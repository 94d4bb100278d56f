"""What ``revind viz dataset`` and ``revind viz graph`` run: write a recording, optionally open it in a viewer."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from datatools.commandline import config_from_args
from datatools.viz import log_dataset, stop_viewer, view_recording, web_viewer_url
from planner.graph.config import SearchConfig
from planner.viz.recording import log_graphs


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


def viz_dataset_command(args: argparse.Namespace) -> int:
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


def viz_graph_command(args: argparse.Namespace) -> int:
    s = log_graphs(
        args.graphs,
        args.output,
        plans=[tuple(p) for p in args.plan],
        rewards=args.reward,
        world=None if args.world == "none" else args.world,
        max_join_m=config_from_args(SearchConfig, args).max_join_m,
        overwrite=args.overwrite,
    )
    edges = "; ".join(f"{k}: " + ", ".join(f"{r} {n}" for r, n in e.items()) for k, e in s.edges.items())
    print(f"wrote {s.path}: {len(s.graphs)} graph(s), edges {edges}")
    if s.routes:
        print(s.table())
    _open_viewer(args, s.path)
    return 0
