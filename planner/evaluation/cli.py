"""``revind evaluate``: BC, fBC, IQL, ViNG, fBC + graph and ReViND on the same pairs; the paper's tables."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from datatools.commandline import CommandGroup, add_config_flags, config_from_args
from planner.evaluation.errors import EvaluationError

if TYPE_CHECKING:
    from planner.evaluation.harness import Site


def register(commands: CommandGroup) -> None:
    """``evaluate``."""
    commands.add_command(
        "evaluate",
        help="the paper's Tables 1-3: the baselines and ReViND driven on the same pairs of held-out worlds",
        description="Drive BC, fBC, IQL (flat), ViNG (distance graph + BC), fBC + graph and ReViND on the same "
        "start/goal pairs of each held-out world, under each reward; baselines not given are trained on the IQL "
        "run's dataset with its preset sizes. Writes OUT/episodes.jsonl (one line per episode; a killed run "
        "resumes with the same command), OUT/tables.md and .json (with the paper's numbers) and OUT/episodes.rrd.",
        configure=_configure,
    )


def _configure(p: argparse.ArgumentParser) -> None:
    from planner.evaluation.harness import PRESETS, EvalSettings
    from planner.evaluation.methods import METHODS

    p.add_argument("--from", dest="demo_dir", metavar="DEMO_DIR", help="a `revind demo -o DIR` output")
    p.add_argument("--graph", action="append", default=[], metavar="GRAPH_DIR", help="a held-out graph (repeatable)")
    p.add_argument("--world", action="append", default=[], metavar="WORLD", help="its world .npz (one per --graph)")
    p.add_argument("--run", default=None, metavar="RUN_DIR", help="the IQL run (default: the graph's own)")
    p.add_argument(
        "--train",
        default=None,
        metavar="DATASET",
        help="the baselines' training data (default: the IQL run's dataset; --from: DEMO_DIR/train)",
    )
    p.add_argument("--bc", default=None, metavar="RUN_DIR", help="a BC run (default: trained into OUT/runs/bc)")
    p.add_argument(
        "--fbc", action="append", default=[], metavar="REWARD=RUN_DIR", help="an fBC run per reward (repeatable)"
    )
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="evaluation directory (resumed if it exists)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="demo", help="sizes (default demo)")
    p.add_argument("--method", action="append", default=None, choices=list(METHODS), help="methods (default all)")
    p.add_argument("--reward", action="append", default=None, help="rewards (default distance, grass, sunny)")
    add_config_flags(
        p, EvalSettings, base=PRESETS["demo"], skip={"methods", "rewards"}, title="sizes (default: the preset's)"
    )
    p.add_argument("--no-record", action="store_true", help="skip the rerun recording")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="processes that train the baselines and drive the episodes, one torch thread each (default 2; "
        "the log is the same for any count)",
    )
    p.add_argument("--json", action="store_true", help="print the tables as JSON")
    p.set_defaults(func=evaluate_command)


def sites_from_args(args: argparse.Namespace) -> tuple[list[Site], Path | None]:
    from planner.evaluation.harness import Site

    if args.demo_dir:
        from planner.evaluation.harness import demo_sites

        if args.graph or args.world:
            raise EvaluationError("give either --from or --graph/--world", field="--from")
        sites, run = demo_sites(Path(args.demo_dir))
        return sites, Path(args.run) if args.run else run
    if len(args.graph) != len(args.world) or not args.graph:
        raise EvaluationError(
            f"{len(args.graph)} --graph and {len(args.world)} --world", field="--world", hint="one --world per --graph"
        )
    return [Site(Path(g), Path(w)) for g, w in zip(args.graph, args.world, strict=True)], (
        Path(args.run) if args.run else None
    )


def evaluate_command(args: argparse.Namespace) -> int:
    import torch

    from planner.evaluation.harness import PRESETS, EvalSettings, evaluate

    torch.set_num_threads(max(1, args.threads))
    sites, run = sites_from_args(args)
    train_dataset = args.train or (str(Path(args.demo_dir) / "train") if args.demo_dir else None)
    chosen: dict[str, Any] = {"methods": tuple(args.method)} if args.method else {}
    if args.reward:
        chosen["rewards"] = tuple(args.reward)
    settings = config_from_args(EvalSettings, args, base=PRESETS[args.preset], **chosen)
    given: dict[str, Path] = {}
    if args.bc:
        given["bc"] = Path(args.bc)
    for item in args.fbc:
        reward, sep, path = item.partition("=")
        if not sep:
            raise EvaluationError(f"expected REWARD=RUN_DIR, got {item!r}", field="--fbc")
        given[f"fbc:{reward}"] = Path(path)
    rep = evaluate(
        args.output,
        sites,
        run,
        settings,
        baseline_runs=given,
        train_dataset=train_dataset,
        progress=sys.stderr.isatty(),
        record=not args.no_record,
        workers=max(1, args.workers),
    )
    if args.json:
        print(json.dumps({k: v for k, v in rep.items() if k != "markdown"}, indent=2))
    else:
        print(rep["markdown"])
        print(f"wrote {Path(args.output) / 'tables.md'} ({rep['episodes']} of {rep['episodes_expected']} episodes)")
    return 0
