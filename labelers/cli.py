"""Commands of the labelers: ``revind label hsv|manual|classifier|export-tasks|suggest|report``, ``revind reward``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from datatools.commandline import (
    CommandGroup,
    add_config_flags,
    command_group,
    config_from_args,
    given_config_fields,
    size_wh,
)
from datatools.engines import add_engine_arguments, engine_from_args
from labelers.errors import LabelInputError

if TYPE_CHECKING:
    from datatools.dataset import Dataset
    from labelers.engine import RunResult


def register(commands: CommandGroup) -> None:
    """``label`` (its labelers and tools) and ``reward``."""
    commands.add_command(
        "label", help="label frames: HSV thresholds, manual labels, a learned classifier", configure=_configure_label
    )
    commands.add_command(
        "reward",
        help="per-step reward r(s) < 0 from label sets: an inline expression or a TOML spec",
        description="SPEC: an expression over label sets by name, e.g. '-1 + 0.75*grass', or a TOML file with "
        "expression, description and a [fill] table. A spec whose reward can reach >= 0 is refused; NaN labels "
        "need a fill.",
        configure=_configure_reward,
    )


def _configure_label(parser: argparse.ArgumentParser) -> None:
    labelers = command_group(parser, dest="labeler", title="labelers")
    labelers.add_command(
        "hsv",
        help="HSV colour thresholds on the bottom-middle ninth of the 64x48 view (ReViND's grass/sunny)",
        description="Label each frame 1 when more than FRACTION of the region's pixels are within the HSV "
        "bounds (OpenCV HSV: H 0..179, S and V 0..255).",
        configure=_configure_hsv,
    )
    labelers.add_command(
        "manual",
        help="labels a person made: interval CSV, per-frame CSV or Label Studio JSON export",
        description="FILE: traj_id,start_step,end_step,value (steps inclusive) | traj_id,step,value | a Label "
        "Studio JSON / JSON-MIN export of tasks from `revind label export-tasks`. Values in [0, 1]; frames the file "
        "does not mention stay NaN.",
        configure=_configure_manual,
    )
    labelers.add_command(
        "classifier",
        help="train a small CNN on the frames a label set has labelled; label every frame",
        description="Trains on the labelled frames of --train-on (trajectory split for held-out accuracy/F1, "
        "stored in meta.json) and writes value = probability and confidence for every frame. The set keeps "
        "its weights (classifier.pt) and training frame list (training_frames.csv); --from re-scores this "
        "dataset with another set's weights, unchanged.",
        configure=_configure_classifier,
    )
    labelers.add_command(
        "export-tasks",
        help="write frames and a Label Studio import file so a person can label them",
        description="SELECTION (comma-separated union): all | TRAJ | TRAJ:START-END | every:N | random:N[:SEED] | "
        "@FILE.csv (traj_id,step columns, e.g. from `revind label suggest`).",
        configure=_configure_export_tasks,
    )
    labelers.add_command(
        "suggest",
        help="rank unlabelled frames whose labels would help the classifier most (uncertainty)",
        configure=_configure_suggest,
    )
    labelers.add_command(
        "report",
        help="coverage and class balance of every label set; accuracy against ground truth if given",
        configure=_configure_report,
    )


def _common(p: argparse.ArgumentParser, *, workers_default: str = "all cores") -> None:
    p.add_argument("dataset", metavar="DATASET")
    p.add_argument("--name", required=True, help="name of the label set to write (labels/NAME/)")
    p.add_argument("--workers", type=int, default=None, help=f"processes, one shard each (default: {workers_default})")
    p.add_argument("--force", action="store_true", help="recompute even when the set is current")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


# ------------------------------------------------------------------------------------------------ hsv


def _configure_hsv(p: argparse.ArgumentParser) -> None:
    from datatools.images import INTERPOLATIONS
    from labelers.hsv import DECODE_MODES, OUTPUTS, PRESETS, HsvConfig

    presets = "; ".join(f"{name} = {config.describe_bounds()}" for name, config in PRESETS.items())
    p.description = f"{p.description} Presets: {presets}."
    _common(p)
    p.add_argument("--preset", choices=list(PRESETS), default=None, help="start from a ReViND preset")
    add_config_flags(
        p,
        HsvConfig,
        types={"lower": _triple, "upper": _triple, "region": _floats(4), "size": size_wh},
        metavars={"lower": "H,S,V", "upper": "H,S,V", "region": "TOP,BOTTOM,LEFT,RIGHT", "size": "WxH"},
        choices={"interpolation": INTERPOLATIONS, "decode": DECODE_MODES, "output": OUTPUTS},
        title="detector (default: the preset's)",
    )
    add_engine_arguments(p)
    p.set_defaults(func=_hsv)


def _hsv(args: argparse.Namespace) -> int:
    from labelers import hsv

    overrides = given_config_fields(hsv.HsvConfig, args)
    if args.preset is None:
        if "lower" not in overrides or "upper" not in overrides:
            raise LabelInputError("give --preset, or both --lower and --upper", field="preset")
        config = hsv.HsvConfig(**overrides).validate()
    else:
        config = hsv.preset(args.preset, **overrides)
    engine = engine_from_args(args)
    ds = _dataset(args)
    result = hsv.run_hsv(
        ds, args.name, config, workers=args.workers, force=args.force, progress=_tty(args), engine=engine
    )
    return _print_result(result, ds, args.json)


# --------------------------------------------------------------------------------------------- manual


def _configure_manual(p: argparse.ArgumentParser) -> None:
    _common(p, workers_default="1")
    p.add_argument("--from", dest="source", required=True, metavar="FILE")
    p.set_defaults(func=_manual)


def _manual(args: argparse.Namespace) -> int:
    from labelers.manual import run_manual

    ds = _dataset(args)
    result = run_manual(ds, args.name, args.source, workers=args.workers or 1, force=args.force, progress=_tty(args))
    return _print_result(result, ds, args.json)


# ----------------------------------------------------------------------------------------- classifier


def _configure_classifier(p: argparse.ArgumentParser) -> None:
    from labelers.classifier.config import ClassifierConfig

    _common(p)
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--train-on", metavar="LABEL", help="label set whose labelled frames train it")
    source.add_argument(
        "--from",
        dest="weights_from",
        metavar="LABELSET",
        help="a classifier label set folder (DATASET/labels/NAME) whose weights label this dataset",
    )
    add_config_flags(p, ClassifierConfig, types={"size": size_wh}, metavars={"size": "WxH"}, title="training")
    add_engine_arguments(p)
    p.set_defaults(func=_classifier)


def _classifier(args: argparse.Namespace) -> int:
    from labelers.classifier.config import ClassifierConfig
    from labelers.classifier.labeler import run_classifier
    from labelers.classifier.stored import run_classifier_from

    if args.weights_from:
        ds = _dataset(args)
        result = run_classifier_from(
            ds, args.name, args.weights_from, workers=args.workers, force=args.force, progress=_tty(args)
        )
        return _print_result(result, ds, args.json)
    config = config_from_args(ClassifierConfig, args)
    engine = engine_from_args(args)
    ds = _dataset(args)
    result = run_classifier(
        ds,
        args.name,
        args.train_on,
        config,
        workers=args.workers,
        force=args.force,
        progress=_tty(args),
        engine=engine,
    )
    return _print_result(result, ds, args.json)


# ------------------------------------------------------------------------------------ export / suggest


def _configure_export_tasks(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DATASET")
    p.add_argument("--name", required=True, help="the label a person will give (shown in the task)")
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    p.add_argument("--frames", default="all", metavar="SELECTION")
    p.add_argument(
        "--predictions",
        default=None,
        metavar="LABEL",
        help="pre-annotate with this label set's values (e.g. a classifier's)",
    )
    p.add_argument(
        "--image-url",
        default=None,
        metavar="PREFIX",
        help="URL prefix of DIR's files (default: Label Studio local files)",
    )
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_export_tasks)


def _export_tasks(args: argparse.Namespace) -> int:
    from labelers.frames import FrameIndex, selected_rows
    from labelers.label_studio import export_tasks

    ds = _dataset(args)
    rows = selected_rows(FrameIndex.of(ds), args.frames)
    predictions = None
    if args.predictions:
        p = ds.read_column_set("labels", args.predictions, ["value"]).column("value").to_numpy()
        predictions = {int(r): float(p[r]) for r in rows if p[r] == p[r]}
    res = export_tasks(
        ds,
        args.name,
        args.output,
        rows,
        image_url=args.image_url,
        predictions=predictions,
        overwrite=args.overwrite,
        model_version=args.predictions or "",
    )
    print(f"wrote {res.tasks} tasks to {res.path} (see {Path(res.path) / 'README.txt'})")
    return 0


def _configure_suggest(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DATASET")
    p.add_argument("--name", required=True, help="a classifier's label set")
    p.add_argument("-k", type=int, default=50, help="how many frames")
    p.add_argument("--min-gap", type=int, default=5, help="fewest steps between two picks of one trajectory")
    p.add_argument("-o", "--output", default=None, metavar="FILE.csv", help="write the ranking here (default stdout)")
    p.add_argument("--export", default=None, metavar="DIR", help="also write them as Label Studio tasks")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=_suggest)


def _suggest(args: argparse.Namespace) -> int:
    import numpy as np

    from datatools.atomic import atomic_write_bytes
    from labelers.label_studio import export_tasks, suggest, suggestions_csv

    ds = _dataset(args)
    picks = suggest(ds, args.name, args.k, min_gap=args.min_gap)
    text = suggestions_csv(picks)
    if args.output:
        atomic_write_bytes(Path(args.output), text.encode())
    else:
        sys.stdout.write(text)
    if args.export:
        meta = ds.column_set("labels", args.name).meta
        train_on = meta.get("train_on") or meta.get("weights_from", {}).get("train_on") or args.name
        res = export_tasks(
            ds,
            train_on,
            args.export,
            np.array([s.row for s in picks], np.int64),
            predictions={s.row: s.probability for s in picks},
            overwrite=args.overwrite,
            model_version=args.name,
        )
        print(f"wrote {res.tasks} tasks to {res.path}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------------------- report


def _configure_report(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DATASET")
    p.add_argument(
        "--truth",
        default=None,
        metavar="GROUND_TRUTH.parquet",
        help="per-frame truth (e.g. the synthetic world's ground_truth.parquet)",
    )
    p.add_argument(
        "--compare",
        action="append",
        default=None,
        metavar="LABEL=COLUMN",
        help="also compare LABEL with truth COLUMN (repeatable); columns naming a label pair by themselves",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_report)


def _report(args: argparse.Namespace) -> int:
    from labelers.report import format_report, label_report

    compare: dict[str, list[str]] = {}
    for item in args.compare or []:
        label, sep, column = item.partition("=")
        if not sep or not label or not column:
            raise LabelInputError(f"--compare {item!r} is not LABEL=COLUMN", field="compare")
        compare.setdefault(label, []).append(column)
    ds = _dataset(args)
    report = label_report(ds, truth=args.truth, compare=compare)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


# ---------------------------------------------------------------------------------------------- reward


def _configure_reward(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DATASET")
    p.add_argument("--name", required=True, help="name of the reward set (rewards/NAME/)")
    p.add_argument("--spec", required=True, metavar="SPEC")
    p.add_argument(
        "--fill",
        action="append",
        default=None,
        metavar="LABEL=VALUE",
        help="value for NaN (unlabelled) frames of LABEL; repeatable",
    )
    p.add_argument("--workers", type=int, default=None, help="processes (default 1: rewards are arithmetic)")
    p.add_argument("--force", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_reward)


def _reward(args: argparse.Namespace) -> int:
    from labelers.rewards import run_reward
    from labelers.specs import parse_fill_options, parse_spec

    spec = parse_spec(args.spec, fill=parse_fill_options(args.fill))
    ds = _dataset(args)
    result = run_reward(ds, args.name, spec, workers=args.workers or 1, force=args.force, progress=_tty(args))
    return _print_result(result, ds, args.json)


# ---------------------------------------------------------------------------------------------- helpers


def _dataset(args: argparse.Namespace) -> Dataset:
    from datatools.dataset import Dataset

    return Dataset(args.dataset)


def _tty(args: argparse.Namespace) -> bool:
    return not getattr(args, "json", False) and sys.stderr.isatty()


def _print_result(result: RunResult, ds: Dataset, as_json: bool) -> int:
    summary: dict[str, Any] = {
        "path": str(result.path),
        "kind": result.kind,
        "name": result.name,
        "skipped": result.skipped,
        "computed_shards": len(result.computed),
        "resumed_shards": len(result.resumed),
        "frames": ds.num_frames,
    }
    counts = ds.label_counts(result.name) if result.kind == "labels" else None
    if counts is not None:
        summary["counts"] = counts
    if as_json:
        summary["meta"] = result.meta
        print(json.dumps(summary, indent=2, default=str))
        return 0
    what = f"{result.kind}/{result.name}"
    if result.skipped:
        print(f"{what} is current (same parameters, same frames); nothing to do (--force to recompute)")
        return 0
    resumed = f", resumed {len(result.resumed)} staged shard(s)" if result.resumed else ""
    print(f"wrote {result.path}: {ds.num_frames} frames, {len(result.computed)} shard(s) computed{resumed}")
    if counts is not None:
        pos, neg, nan = counts["positive"], counts["negative"], counts["nan"]
        print(f"{result.name}: {pos} positive, {neg} negative, {nan} not labelled")
    meta = result.meta
    if result.kind == "rewards":
        obs = meta.get("observed", {})
        observed = f"[{obs.get('min')}, {obs.get('max')}]"
        print(f"reward {meta['spec']['expression']}: bounds {meta['bounds']}, observed {observed}")
    elif meta.get("labeler") == "classifier" and meta.get("heldout"):
        h = meta["heldout"]
        print(
            f"held-out ({h['frames']} frames of {len(meta['heldout_trajectories'])} trajectories): "
            f"accuracy {_fmt(h['accuracy'])}, balanced {_fmt(h['balanced_accuracy'])}, F1 {_fmt(h['f1'])}"
        )
    return 0


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def _triple(text: str) -> tuple[int, int, int]:
    parts = text.split(",")
    try:
        values = tuple(int(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"{text!r} is not H,S,V (three integers)")
    return values


def _floats(n: int) -> Any:
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(p) for p in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n:
            raise argparse.ArgumentTypeError(f"{text!r} is not {n} comma-separated numbers")
        return values

    return parse
