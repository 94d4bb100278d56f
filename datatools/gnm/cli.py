"""``revind export gnm DATASET -o DIR`` and ``revind convert gnm DIR -o DATASET``."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING

from datatools.commandline import CommandGroup, add_config_flags, config_from_args

if TYPE_CHECKING:
    from datatools.gnm.export import ExportReport


def register_export(exporters: CommandGroup) -> None:
    """``export gnm``."""
    exporters.add_command(
        "gnm",
        help="GNM/ViNT/NoMaD (visualnav-transformer) training layout",
        description=(
            "Write trajectory folders (0.jpg ... and traj_data.pkl), train/test splits and data_config.yaml "
            "for visualnav-transformer's train.py; --where keeps only the stretches where a label/reward "
            "condition holds."
        ),
        configure=_configure_export,
    )


def register_convert(converters: CommandGroup) -> None:
    """``convert gnm``."""
    converters.add_command(
        "gnm",
        help="GNM/ViNT/NoMaD data folders (trajectory folders of JPEGs and traj_data.pkl)",
        description=(
            "Convert a GNM-layout data folder (or a `revind export gnm` output) into a dataset: odometry "
            "poses and images; no GPS unless the folder carries revind's extras."
        ),
        configure=_configure_convert,
    )


def _configure_export(p: argparse.ArgumentParser) -> None:
    from datatools.gnm.export import ExportConfig

    p.add_argument("dataset", metavar="DATASET")
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    p.add_argument("--image-size", default="160x120", metavar="WxH", help="output size, or 'native' (default 160x120)")
    add_config_flags(p, ExportConfig, skip={"image_size"})
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_export_gnm)


def _configure_convert(p: argparse.ArgumentParser) -> None:
    from datatools.gnm.importer import DEFAULT_RATE_HZ

    p.add_argument("source", metavar="DIR")
    p.add_argument("-o", "--output", required=True, metavar="DATASET")
    p.add_argument(
        "--rate",
        type=float,
        default=DEFAULT_RATE_HZ,
        help=f"frames per second for timestamps (default {DEFAULT_RATE_HZ})",
    )
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--on-error", choices=["fail", "skip"], default="fail")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output dataset")
    p.add_argument("--name", default=None, help="dataset name (default: the output folder's name)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_convert_gnm)


def format_export_report(report: ExportReport) -> str:
    w, h = report.image_size
    lines = [
        f"wrote {report.output}: {report.trajectories} trajectories, {report.frames} of {report.source_frames} "
        f"frames at {w}x{h} ({report.train} train, {report.test} test)",
        f"data_config.yaml: {report.name}: metric_waypoint_spacing {report.metric_waypoint_spacing}",
    ]
    for reason, count in report.dropped.items():
        if count:
            lines.append(f"dropped {count} frames: {reason}")
    lines += [f"note: {n}" for n in report.notes]
    return "\n".join(lines)


def _export_gnm(args: argparse.Namespace) -> int:
    from datatools.gnm.export import ExportConfig, export_gnm, parse_image_size

    config = config_from_args(ExportConfig, args, image_size=parse_image_size(args.image_size))
    report = export_gnm(args.dataset, args.output, config, progress=not args.json and sys.stderr.isatty())
    print(json.dumps(report.to_json(), indent=2) if args.json else format_export_report(report))
    return 0


def _convert_gnm(args: argparse.Namespace) -> int:
    from datatools.gnm.importer import convert_gnm

    report = convert_gnm(
        args.source,
        args.output,
        rate_hz=args.rate,
        workers=args.workers,
        on_error=args.on_error,
        overwrite=args.overwrite,
        progress=not args.json and sys.stderr.isatty(),
        name=args.name,
    )
    out = {
        "output": str(report.output),
        "trajectories": report.trajectories,
        "frames": report.frames,
        "restored_extras": report.restored_extras,
        "restored_sets": report.restored_sets,
        "skipped": [{"source": s, "reason": r} for s, r in report.skipped],
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"wrote {report.output}: {report.trajectories} trajectories, {report.frames} frames")
        if report.restored_sets:
            print("restored from the export's extras: " + ", ".join(report.restored_sets))
        if report.restored_extras < report.trajectories:
            print(
                f"{report.trajectories - report.restored_extras} trajectories without revind extras: no GPS "
                "(lat/lon NaN), heading = odometry yaw, timestamps = step / --rate"
            )
        for source, reason in report.skipped:
            print(f"skipped {source}: {reason}", file=sys.stderr)
    return 0
