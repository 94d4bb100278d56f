"""Command-line commands of datatools: ``convert recon|bag|gnm``, ``export gnm``, ``info``, ``synth``.

:func:`register` adds them to ``revind`` (see :mod:`datatools.commandline`). Handlers take the parsed
arguments and return an exit code; user errors are raised as :class:`~datatools.errors.RevindError` and
printed as one line. Modules a command needs are imported when it runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from importlib import resources
from pathlib import Path
from typing import Any

from datatools.commandline import CommandGroup, command_group
from datatools.engines import add_engine_arguments, engine_from_args


def bundled_recon_sample() -> Path:
    """Folder of the three real RECON episodes shipped with the package."""
    return Path(str(resources.files("datatools") / "data" / "recon_sample"))


def register(commands: CommandGroup) -> None:
    """``convert``, ``info``, ``synth`` and ``export``."""
    commands.add_command("convert", help="convert recorded drives into a dataset", configure=_configure_convert)
    commands.add_command("info", help="counts, columns, labels and rewards of a dataset", configure=_configure_info)
    from datatools.synth import cli as synth_cli

    synth_cli.register(commands)
    commands.add_command(
        "export", help="write a dataset in another project's training layout", configure=_configure_export
    )


def _configure_convert(parser: argparse.ArgumentParser) -> None:
    from datatools.bags import cli as bags_cli
    from datatools.gnm import cli as gnm_cli

    converters = command_group(parser, dest="converter", title="converters")
    converters.add_command("recon", help="RECON HDF5 files or folders of them", configure=_configure_recon)
    bags_cli.register_convert(converters)
    gnm_cli.register_convert(converters)


def _configure_export(parser: argparse.ArgumentParser) -> None:
    from datatools.gnm import cli as gnm_cli

    gnm_cli.register_export(command_group(parser, dest="exporter", title="layouts"))


def _configure_recon(recon: argparse.ArgumentParser) -> None:
    recon.add_argument("sources", nargs="+", metavar="SRC", help=".hdf5 files or folders (searched recursively)")
    recon.add_argument("-o", "--output", required=True, metavar="DATASET")
    recon.add_argument("--camera", choices=["left", "right"], default="left")
    recon.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    recon.add_argument("--on-error", choices=["fail", "skip"], default="fail")
    recon.add_argument("--overwrite", action="store_true", help="replace an existing output dataset")
    recon.add_argument("--name", default=None, help="dataset name (default: the output folder's name)")
    recon.add_argument("--json", action="store_true", help="print the report as JSON")
    add_engine_arguments(recon)
    recon.set_defaults(func=_convert_recon)


def _configure_info(info: argparse.ArgumentParser) -> None:
    info.add_argument("dataset", metavar="DATASET")
    info.add_argument("--json", action="store_true")
    info.add_argument("--check", action="store_true", help="validate the whole dataset; exit 1 on problems")
    info.set_defaults(func=_info)


def _convert_recon(args: argparse.Namespace) -> int:
    from datatools.recon import convert_recon

    report = convert_recon(
        args.sources,
        args.output,
        camera=args.camera,
        workers=args.workers,
        on_error=args.on_error,
        overwrite=args.overwrite,
        progress=not args.json and sys.stderr.isatty(),
        name=args.name,
        engine=engine_from_args(args),
    )
    return print_conversion_report(report, args.json)


def skip_reason(source: str, reason: str) -> str:
    """The reason a source was skipped, without the source's path that the error line starts with."""
    return reason[len(source) + 2 :] if reason.startswith(f"{source}: ") else reason


def world_frame_report(output: str | Path) -> dict[str, Any]:
    """Heading coverage of a written dataset and, per trajectory that lacks a heading somewhere, why."""
    from datatools.dataset import Dataset

    wf = Dataset(output).meta.world_frame
    return {
        "heading_coverage": wf.get("heading_coverage", 0.0),
        "trajectories_without_heading": wf.get("trajectories_without_heading", 0),
        "missing": [
            {"traj_id": w.get("traj_id"), "heading_coverage": w.get("heading_coverage"), "reason": w.get("reason")}
            for w in wf.get("trajectories", [])
            if w.get("reason")
        ],
    }


def world_frame_lines(world: dict[str, Any]) -> list[str]:
    """The text form of :func:`world_frame_report` (or of ``info``'s world frame)."""
    lines = [f"heading      {100 * world['heading_coverage']:.1f}% of frames"]
    missing = world.get("missing") or []
    for w in missing[:MAX_LISTED]:
        lines.append(f"  {w['traj_id']}: {100 * (w.get('heading_coverage') or 0.0):.0f}% with heading; {w['reason']}")
    if len(missing) > MAX_LISTED:
        lines.append(f"  ... and {len(missing) - MAX_LISTED} more trajectories without a full heading (see --json)")
    return lines


def print_conversion_report(report: Any, as_json: bool) -> int:
    world = world_frame_report(report.output)
    out = {
        "output": str(report.output),
        "trajectories": report.trajectories,
        "frames": report.frames,
        "world_frame": world,
        "skipped": [{"source": s, "reason": skip_reason(s, r)} for s, r in report.skipped],
    }
    if as_json:
        print(json.dumps(out, indent=2))
    else:
        print(f"wrote {report.output}: {report.trajectories} trajectories, {report.frames} frames")
        print("\n".join(world_frame_lines(world)))
        for source, reason in report.skipped:
            print(f"skipped {source}: {skip_reason(source, reason)}", file=sys.stderr)
    return 0


MAX_LISTED = 10


def _origin_text(origin: list[float] | None) -> str:
    return "no GPS fix" if origin is None else f"origin {origin[0]:.6f}, {origin[1]:.6f}"


def format_info(info: dict[str, Any]) -> str:
    img = info["image"]
    lines = [
        f"dataset      {info['name']}  ({info['path']})",
        f"format       {info['format']} v{info['version']}, {info['shards']} shard(s)",
        f"fingerprint  {info['fingerprint'][:16]}",
        f"trajectories {info['trajectories']}",
        f"frames       {info['frames']}",
        f"duration     {info['duration_s']:.1f} s",
        f"image        {img['width']}x{img['height']} {img['encoding']}",
        f"gps coverage {100 * info['gps_coverage']:.1f}% of frames ({_origin_text(info['origin'])})",
    ]
    wf = info.get("world_frame") or {}
    if info["gps_coverage"] == 0:
        lines[-1] = "gps coverage none: lat/lon (and east/north) are NaN in every frame"
    lines += world_frame_lines({**wf, "heading_coverage": info["heading_coverage"]})
    sources = wf.get("heading_sources") or {}
    if sources:
        names = {
            "fused": "odometry fused with GPS",
            "compass": "compass (GPS spread too small)",
            "odometry_yaw": "odometry yaw (no GPS: not a world heading)",
            "revind_extras": "restored from a GNM export's extras",
            "none": "none",
        }
        by = ", ".join(f"{names.get(k, k)}: {v}" for k, v in sorted(sources.items()))
        lines.append(f"world frame  trajectories by heading source: {by}")
    res = (wf.get("fused_residual_m") or {}).get("median")
    if res is not None:
        lines.append(f"             GPS fixes lie {res:.2f} m RMS from the fused track (median over trajectories)")
    lines.append("columns      " + ", ".join(info["columns"]))
    empty = info.get("all_nan_columns") or []
    if empty:
        why = []
        if {"linear_velocity", "angular_velocity"} & set(empty):
            why.append("commanded velocities: no command topic was converted")
        if {"x", "y", "yaw"} & set(empty):
            why.append("no pose source: training refuses this dataset")
        lines.append(f"all NaN      {', '.join(empty)}" + (f" ({'; '.join(why)})" if why else ""))
    for kind in ("labels", "rewards"):
        sets = info[kind]
        if not sets:
            lines.append(f"{kind:<12} none")
            continue
        for i, (n, v) in enumerate(sets.items()):
            counts = v.get("counts")
            extra = ""
            if counts:
                extra = f"; {counts['positive']} positive, {counts['negative']} negative, {counts['nan']} not labelled"
            lines.append(f"{kind if i == 0 else '':<12} {n} ({v['kind']}{'' if v['fresh'] else ', STALE'}){extra}")
    return "\n".join(lines)


def _info(args: argparse.Namespace) -> int:
    from datatools.dataset import Dataset
    from datatools.errors import DatasetError

    ds = Dataset(args.dataset)
    problems = ds.check() if args.check else None
    if problems:
        for p in problems:
            print(p, file=sys.stderr)
        raise DatasetError(f"{len(problems)} problem(s) found", path=args.dataset, hint="see the lines above")
    info = ds.info()
    if args.json:
        if problems is not None:
            info["problems"] = problems
        print(json.dumps(info, indent=2))
    else:
        print(format_info(info))
        if problems is not None:
            print("check        ok")
    return 0
