"""``revind demo``: the main job, end to end, on the embedded default data."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from datatools.cli import bundled_recon_sample, format_info
from datatools.dataset import Dataset
from datatools.recon import convert_recon


def add_commands(sub: argparse._SubParsersAction) -> None:
    demo = sub.add_parser("demo", help="run the main job end to end on the bundled data")
    demo.add_argument("-o", "--output", default=None, metavar="DIR", help="where to write (default: a temp dir)")
    demo.set_defaults(func=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    out = Path(args.output) if args.output else Path(tempfile.mkdtemp(prefix="revind-demo-"))
    out.mkdir(parents=True, exist_ok=True)
    dataset_dir = out / "recon_sample"
    report = convert_recon([bundled_recon_sample()], dataset_dir, overwrite=True, progress=False)
    print(f"converted the bundled RECON sample: {report.trajectories} trajectories, {report.frames} frames")
    print(format_info(Dataset(dataset_dir).info()))
    return 0
