"""``revind synth OUT_DIR``: the command-line front of :mod:`datatools.synth.build`."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from datatools.synth.camera import parse_image_size
from datatools.synth.presets import PRESETS, SynthConfig, preset_config


def add_synth_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``synth`` subcommand; its handler is ``args.func(args) -> int``."""
    p = subparsers.add_parser(
        "synth",
        help="synthetic RECON-style world: HDF5 episodes + world ground truth",
        description=(
            "Generate seeded synthetic worlds, drive a robot in them (random exploration in training "
            "worlds, scripted traversals in held-out ones) and write RECON-layout HDF5 files plus "
            "ground truth (synth.json, worlds/*/world.npz, ground_truth.parquet)."
        ),
    )
    p.add_argument("out_dir", metavar="OUT_DIR", type=Path, help="output directory (must not exist)")
    p.add_argument("--seed", type=int, default=None, help="master seed (default 0)")
    p.add_argument("--episodes", type=int, default=None, help="exploration episodes per training world")
    p.add_argument("--traversals", type=int, default=None, help="traversals per held-out world")
    p.add_argument(
        "--heldout-episodes",
        type=int,
        default=None,
        help="exploration episodes per held-out world too (frames for evaluating values near obstacles)",
    )
    p.add_argument("--image-size", default=None, metavar="WxH", help="camera image size (default 640x480)")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None, help="a named configuration")
    p.add_argument("--preview", action="store_true", help="also write overhead maps and a contact sheet")
    p.add_argument("--workers", type=int, default=1, help="processes driving episodes in parallel")
    p.add_argument("--overwrite", action="store_true", help="replace OUT_DIR if it exists")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run_synth_command)


def config_from_args(args: argparse.Namespace) -> SynthConfig:
    overrides: dict[str, object] = {}
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.episodes is not None:
        overrides["episodes_per_world"] = args.episodes
    if args.traversals is not None:
        overrides["traversals_per_world"] = args.traversals
    if args.heldout_episodes is not None:
        overrides["heldout_episodes_per_world"] = args.heldout_episodes
    if args.image_size is not None:
        overrides["image_size"] = parse_image_size(args.image_size)
    if args.preset:
        return preset_config(args.preset, **overrides)
    return replace(SynthConfig(), **overrides)  # type: ignore[arg-type]


def run_synth_command(args: argparse.Namespace) -> int:
    from datatools.synth.build import run_synth

    cfg = config_from_args(args)
    summary = run_synth(args.out_dir, cfg, workers=args.workers, overwrite=args.overwrite, preview=args.preview)
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"wrote {summary['files']} drives ({summary['exploration_episodes']} exploration, "
            f"{summary['traversals']} traversals, {summary['frames']} frames) in {summary['worlds']} worlds "
            f"to {summary['out_dir']} in {summary['seconds_total']:.1f} s",
            file=sys.stdout,
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m datatools.synth.cli``) until the lead wires ``revind synth``."""
    from datatools.errors import RevindError

    parser = argparse.ArgumentParser(prog="revind")
    sub = parser.add_subparsers(dest="command", required=True)
    add_synth_parser(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except RevindError as err:
        print(f"error: {err.one_line()}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
