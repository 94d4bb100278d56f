"""``revind train``: goal-conditioned IQL heads per reward (plus the distance head) on a dataset, or, with
``--method bc|fbc``, the paper's behaviour-cloning baselines in the same run format."""

from __future__ import annotations

import argparse
import sys

from datatools import commandline
from datatools.commandline import CommandGroup, add_config_flags
from planner.iql.config import PRESETS, IQLConfig, preset


def register(commands: CommandGroup) -> None:
    """``train`` and ``eval-values``."""
    commands.add_command(
        "train",
        help="train goal-conditioned IQL value functions, one head per reward, plus the distance head",
        description="Train V(s,g), Q(s,a,g) and pi(a|s,g) per reward on a shared encoder; every run also "
        "trains the distance head (reward -1 per step). --method bc trains a goal-conditioned behaviour-cloning "
        "policy (no reward), --method fbc one on the trajectories in the top half by mean per-step reward of "
        "one --reward; both with the same sampler, encoder and preset sizes. Config fields default to the preset.",
        configure=_configure_train,
    )
    commands.add_command(
        "eval-values",
        help="rank correlation of -V with the oracle's true cost-to-go on a held-out synthetic world",
        description="Spearman of -V (and of the straight-line distance, the baseline) against the synthetic "
        "world's optimal cost-to-go, per head, on pairs of held-out frames within the run's training range.",
        configure=_configure_eval_values,
    )


def _configure_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DATASET")
    p.add_argument(
        "--reward", action="append", default=[], metavar="NAME", help="reward set (repeatable; fbc: exactly one)"
    )
    p.add_argument(
        "--method",
        choices=("iql", "bc", "fbc"),
        default=None,
        help="iql (default), bc or fbc (with --resume: the run's own)",
    )
    p.add_argument("-o", "--output", required=True, metavar="RUN_DIR")
    p.add_argument("--preset", choices=PRESETS, default="cpu", help="hyperparameter preset (default: cpu)")
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR from its last checkpoint")
    p.add_argument("--overwrite", action="store_true", help="replace an existing RUN_DIR")
    p.add_argument(
        "--encoder-from",
        metavar="RUN_DIR",
        default=None,
        help="train only the heads, on the frozen encoder of that run (cached crop features)",
    )
    p.add_argument("--no-progress", action="store_true")
    add_config_flags(p, IQLConfig, base=preset("cpu"), skip={"preset"}, title="config (default: the cpu preset's)")
    p.set_defaults(func=_train)


def _configure_eval_values(e: argparse.ArgumentParser) -> None:
    e.add_argument("run", metavar="RUN_DIR")
    e.add_argument("--dataset", required=True, metavar="DATASET", help="dataset converted from the held-out drives")
    e.add_argument("--synth", required=True, metavar="SYNTH_DIR", help="the `revind synth` output (ground truth)")
    e.add_argument(
        "--oracle",
        action="append",
        default=None,
        metavar="HEAD=REWARD",
        help="oracle reward (distance, grass, sunny) of a head; default: heads named like one",
    )
    e.add_argument("--json", action="store_true")
    from planner.iql.evaluate import ValueEvalConfig

    add_config_flags(e, ValueEvalConfig, title="pairs")
    e.set_defaults(func=_eval_values)


def config_from_args(args: argparse.Namespace) -> IQLConfig:
    """The preset (or, with --resume, the run's stored config) with the flags given on top."""
    if args.resume:
        from planner.iql.run import RunDir

        config = RunDir(args.output).meta.config
    else:
        config = preset(args.preset)
    return commandline.config_from_args(IQLConfig, args, base=config)


def _train(args: argparse.Namespace) -> int:
    from planner.iql.errors import TrainingInputError
    from planner.iql.train import train

    config = config_from_args(args)
    method = args.method
    if args.resume:
        from planner.iql.errors import RunError
        from planner.iql.run import RunDir

        stored = RunDir(args.output).meta.method
        if method is not None and method != stored:
            raise RunError(
                f"is a {stored} run, not {method}",
                path=args.output,
                field="method",
                hint=f"resume with --method {stored}",
            )
        method = stored
    method = method or "iql"
    progress = not args.no_progress and sys.stderr.isatty()
    if method != "iql":
        from planner.baselines.train import train_baseline

        if args.encoder_from:
            raise TrainingInputError(
                f"{method} trains its own encoder", field="encoder-from", hint="drop --encoder-from"
            )
        run_dir = train_baseline(
            args.dataset,
            method,
            args.reward,
            args.output,
            config,
            resume=args.resume,
            overwrite=args.overwrite,
            progress=progress,
        )
        what = f"filtered by {args.reward[0]}" if args.reward else "no reward"
        print(f"trained {run_dir}: {method} policy ({what})")
        return 0
    if not args.reward and not args.resume:
        raise TrainingInputError("no reward given", field="reward", hint="pass --reward NAME (see `revind info`)")
    run_dir = train(
        args.dataset,
        args.reward,
        args.output,
        config,
        resume=args.resume,
        overwrite=args.overwrite,
        encoder_from=args.encoder_from,
        progress=progress,
    )
    print(f"trained {run_dir}: rewards {', '.join(args.reward) if not args.resume else '(resumed)'} + distance head")
    return 0


def _eval_values(args: argparse.Namespace) -> int:
    import json

    from datatools.dataset import Dataset
    from planner.iql.evaluate import ValueEvalConfig, evaluate_values, format_report
    from planner.iql.run import load_run

    rewards = None
    if args.oracle:
        rewards = dict(item.split("=", 1) for item in args.oracle)
    report = evaluate_values(
        load_run(args.run),
        Dataset(args.dataset),
        args.synth,
        rewards,
        commandline.config_from_args(ValueEvalConfig, args),
        progress=not args.json and sys.stderr.isatty(),
    )
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0
