"""``revind synth OUT_DIR``: the command-line front of :mod:`datatools.synth.build`."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from datatools.commandline import CommandGroup, add_config_flags, given_config_fields

if TYPE_CHECKING:
    from datatools.synth.presets import SynthConfig

NESTED = ("world", "camera", "robot", "sensors", "exploration", "traversal")
"""The parts of :class:`~datatools.synth.presets.SynthConfig` that get flags of their own (``--world-size-m``)."""


def register(commands: CommandGroup) -> None:
    """``synth``; its handler is ``args.func(args) -> int``."""
    commands.add_command(
        "synth",
        help="synthetic RECON-style world: HDF5 episodes + world ground truth",
        description=(
            "Generate seeded synthetic worlds, drive a robot in them (random exploration in training "
            "worlds, scripted traversals in held-out ones) and write RECON-layout HDF5 files plus "
            "ground truth (synth.json, worlds/*/world.npz, ground_truth.parquet). Config fields default "
            "to the preset's (or, without --preset, to the values shown)."
        ),
        configure=_configure,
    )


def _configure(p: argparse.ArgumentParser) -> None:
    from datatools.synth.presets import PRESETS, SynthConfig

    p.add_argument("out_dir", metavar="OUT_DIR", type=Path, help="output directory (must not exist)")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None, help="a named configuration")
    p.add_argument("--image-size", default=None, metavar="WxH", help="camera image size (default 640x480)")
    p.add_argument("--preview", action="store_true", help="also write overhead maps and a contact sheet")
    p.add_argument("--workers", type=int, default=1, help="processes driving episodes in parallel")
    p.add_argument("--overwrite", action="store_true", help="replace OUT_DIR if it exists")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    base = SynthConfig()
    add_config_flags(
        p,
        SynthConfig,
        skip={"preset", "image_size", *NESTED},
        aliases={
            "episodes_per_world": ["--episodes"],
            "traversals_per_world": ["--traversals"],
            "heldout_episodes_per_world": ["--heldout-episodes"],
        },
    )
    for part in NESTED:
        value = getattr(base, part)
        add_config_flags(p, type(value), base=value, prefix=f"{part}_", title=f"{part} ({type(value).__name__})")
    p.set_defaults(func=run_synth_command)


def config_from_args(args: argparse.Namespace) -> SynthConfig:
    """The preset (or the defaults) with the flags given on top."""
    from datatools.synth.camera import parse_image_size
    from datatools.synth.presets import SynthConfig, preset_config

    base = preset_config(args.preset) if args.preset else SynthConfig()
    changes: dict[str, object] = dict(given_config_fields(SynthConfig, args))
    for part in NESTED:
        value = getattr(base, part)
        given = given_config_fields(type(value), args, prefix=f"{part}_")
        if given:
            changes[part] = replace(value, **given)
    if args.image_size is not None:
        changes["image_size"] = parse_image_size(args.image_size)
    return replace(base, **changes)  # type: ignore[arg-type]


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
