"""``revind convert bag SRC... -o DATASET``."""

from __future__ import annotations

import argparse
import json
import sys

from datatools.commandline import CommandGroup, add_config_flags, config_from_args
from datatools.engines import add_engine_arguments, engine_from_args

SYNC_FLAGS = {
    "rate_hz": ["--rate"],
    "spacing_m": ["--spacing"],
    "tolerance_s": ["--tolerance"],
    "gps_tolerance_s": ["--gps-tolerance"],
    "cmd_timeout_s": ["--cmd-timeout"],
    "max_gap_s": ["--max-gap"],
    "split_on_stop_s": ["--split-on-stop"],
    "stop_speed_mps": ["--stop-speed"],
    "max_frames": ["--max-segment-frames"],
    "min_frames": ["--min-segment-frames"],
}
"""The short flags ``convert bag`` has always had for the synchronisation fields."""


def register_convert(converters: CommandGroup) -> None:
    """``convert bag``."""
    converters.add_command(
        "bag",
        help="ROS1 .bag, ROS2 bag folders, .db3, .mcap",
        description="Convert ROS1/ROS2 bags and MCAP files into a dataset (one trajectory per bag segment).",
        configure=_configure,
    )


def _configure(p: argparse.ArgumentParser) -> None:
    from datatools.bags.sync import SyncConfig
    from datatools.bags.topics import PROFILES, ROLES

    p.add_argument("sources", nargs="+", metavar="SRC", help=".bag/.db3/.mcap files, rosbag2 folders, folders of them")
    p.add_argument("-o", "--output", required=True, metavar="DATASET")
    p.add_argument("--profile", choices=sorted(PROFILES), default="generic", help="topic names of a known dataset")
    helps = {
        "image": "camera topic (CompressedImage JPEG/PNG or Image; depth and 16-bit are refused)",
        "odom": "pose source: Odometry, PoseStamped, PoseWithCovarianceStamped or /tf "
        "('none': images without poses, NaN x, y, yaw)",
    }
    for role in ROLES:
        p.add_argument(
            f"--{role}-topic", default=None, metavar="TOPIC", help=helps.get(role, f"{role} topic ('none': leave out)")
        )
    p.add_argument(
        "--pose-frames",
        default="odom,base_link",
        metavar="PARENT,CHILD",
        help="the transform that is the pose when the pose source is /tf (default odom,base_link)",
    )
    p.add_argument("--clock", choices=["header", "log"], default="header", help="header stamps or recording time")
    p.add_argument("--jpeg-quality", type=int, default=90, help="for raw and PNG images (JPEG passes through)")
    p.add_argument("--workers", type=int, default=1, help="processes over independent bags")
    p.add_argument(
        "--merge", action="store_true", help="the sources are one recording (split bags): read them as one stream"
    )
    p.add_argument("--on-error", choices=["fail", "skip"], default="fail")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output dataset")
    p.add_argument("--name", default=None, help="dataset name (default: the output folder's name)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    add_config_flags(p, SyncConfig, aliases=SYNC_FLAGS, title="synchronisation and splitting")
    add_engine_arguments(p)
    p.set_defaults(func=_convert_bag)


def _convert_bag(args: argparse.Namespace) -> int:
    from datatools.bags.convert import BagOptions, convert_bags
    from datatools.bags.sync import SyncConfig
    from datatools.bags.topics import ROLES
    from datatools.cli import print_conversion_report, skip_reason, world_frame_report

    sync = config_from_args(SyncConfig, args)
    topics = {r: getattr(args, f"{r}_topic") for r in ROLES if getattr(args, f"{r}_topic") is not None}
    options = BagOptions(
        sync=sync,
        clock=args.clock,
        topics=topics,
        profile=args.profile,
        jpeg_quality=args.jpeg_quality,
        pose_frames=tuple(f.strip() for f in args.pose_frames.split(",")),
    )
    report = convert_bags(
        args.sources,
        args.output,
        options,
        workers=args.workers,
        on_error=args.on_error,
        overwrite=args.overwrite,
        progress=not args.json and sys.stderr.isatty(),
        name=args.name,
        merge=args.merge,
        engine=engine_from_args(args),
    )
    if args.json:
        out = {
            "output": str(report.output),
            "trajectories": report.trajectories,
            "frames": report.frames,
            "world_frame": world_frame_report(report.output),
            "skipped": [{"source": s, "reason": skip_reason(s, r)} for s, r in report.skipped],
            "bags": [b.to_json() for b in report.bags],
        }
        print(json.dumps(out, indent=2))
        return 0
    code = print_conversion_report(report, False)
    for b in report.bags:
        s = b.sync
        print(
            f"  {b.source} [{b.container}]: {b.trajectories} trajectories, {b.frames} frames from {s.images} images "
            f"({s.dropped_no_odom} without odometry, {s.gps_missing} without GPS, {s.dropped_in_stops} in long stops)"
            + (" [fallback reader]" if b.fallback_used else ""),
            file=sys.stderr,
        )
        for topic, (promised, got) in b.count_mismatch.items():
            print(f"  warning: {b.source}: {topic}: index promises {promised} messages, read {got}", file=sys.stderr)
    return code
