"""The paper's Tables 1-3 on the synthetic benchmark set, in one run: ``revind evaluate --preset bench``.

    python tests/benchmarks/bench_evaluate.py OUT [--synth-preset bench] [--steps N] [--pairs-per-bin N]
        [--workers 2] [--eval-dir eval] [--prepare-only]

Stages under ``OUT``, each reused when its output exists (a killed run resumes): ``synth/`` (``revind
synth``), ``train/`` (the training worlds' exploration drives, HSV grass/sunny labels, the demo's rewards),
``run/`` (IQL, ``cpu`` preset), per held-out world ``target-<world>/`` (its traversals, labelled) and
``graph-<world>/`` (``--prepare-only`` stops here), then ``eval/`` (``revind evaluate`` over every held-out
world: the baselines trained with the IQL run's preset sizes, ten pairs per bin and reward; baseline runs
already in ``--eval-dir``'s ``runs/`` are reused). Prints the tables beside the paper's, the
ordering checks and the wall time of each stage.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from datatools.dataset import Dataset  # noqa: E402
from datatools.paper_rewards import PAPER_REWARDS  # noqa: E402
from datatools.recon import convert_recon  # noqa: E402
from planner.evaluation.harness import PRESETS, Site, evaluate, with_overrides  # noqa: E402
from revind.cli import build_parser  # noqa: E402


def cli(argv: list[str]) -> Any:
    args = build_parser().parse_args(argv)
    return args.func(args)


def log(msg: str, started: float) -> None:
    print(f"[{time.perf_counter() - started:7.1f} s] {msg}", flush=True)


def label(path: Path) -> None:
    have = set(Dataset(path).rewards())
    for name in ("grass", "sunny"):
        if name not in have:
            cli(["label", "hsv", str(path), "--preset", name, "--name", name, "--workers", "1"])
            cli(["reward", str(path), "--name", name, "--spec", PAPER_REWARDS[name].expression])


def world_files(synth: Path, world: dict[str, Any], kind: str) -> list[Path]:
    return [synth / "hdf5" / f["file"] for f in world["files"] if f["kind"] == kind]


def prepare(out: Path, synth_preset: str, steps: int | None, started: float) -> list[Site]:
    synth = out / "synth"
    if not (synth / "synth.json").is_file():
        log(f"synth --preset {synth_preset}", started)
        cli(["synth", str(synth), "--preset", synth_preset, "--workers", "1"])
    manifest = json.loads((synth / "synth.json").read_text())
    train = out / "train"
    if not (train / "dataset.json").is_file():
        files = [p for w in manifest["worlds"] if w["split"] == "train" for p in world_files(synth, w, "exploration")]
        log(f"convert {len(files)} training drives", started)
        convert_recon(files, train, workers=1, progress=False, name="train")
    label(train)
    run = out / "run"
    status = json.loads((run / "run.json").read_text())["status"] if (run / "run.json").is_file() else None
    if status != "complete":
        log("train IQL (cpu preset)", started)
        argv = ["train", str(train), "--reward", "grass", "--reward", "sunny", "-o", str(run), "--preset", "cpu"]
        argv += ["--no-progress", "--resume" if status == "training" else "--overwrite"]
        argv += ["--steps", str(steps)] if steps else []
        cli(argv)
    sites = []
    for w in manifest["worlds"]:
        if w["split"] != "heldout":
            continue
        target, graph = out / f"target-{w['world_id']}", out / f"graph-{w['world_id']}"
        if not (target / "dataset.json").is_file():
            log(f"convert the traversals of {w['world_id']}", started)
            convert_recon(world_files(synth, w, "traversal"), target, workers=1, progress=False, name=target.name)
        label(target)
        if not (graph / "graph.json").is_file():
            log(f"graph build {graph.name}", started)
            cli(["graph", "build", str(target), "--run", str(run), "-o", str(graph), "--overwrite"])
        sites.append(Site(graph, synth / w["world_file"]))
    return sites


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--synth-preset", default="bench")
    parser.add_argument("--steps", type=int, default=None, help="IQL and baseline updates (default: cpu preset's)")
    parser.add_argument("--pairs-per-bin", type=int, default=None, help="default: the bench preset's 10")
    parser.add_argument("--workers", type=int, default=2, help="evaluation processes (baselines, drives)")
    parser.add_argument("--eval-dir", default="eval", help="the evaluation's folder under OUT (default eval)")
    parser.add_argument("--prepare-only", action="store_true", help="stop after the graphs (no evaluation)")
    args = parser.parse_args()
    started = time.perf_counter()
    sites = prepare(args.out, args.synth_preset, args.steps, started)
    if args.prepare_only:
        log(f"prepared {len(sites)} held-out worlds", started)
        return 0
    settings = with_overrides(PRESETS["bench"], pairs_per_bin=args.pairs_per_bin, baseline_steps=args.steps)
    log(f"evaluate {len(sites)} held-out worlds", started)
    rep = evaluate(
        args.out / args.eval_dir,
        sites,
        args.out / "run",
        settings,
        train_dataset=args.out / "train",
        progress=True,
        workers=args.workers,
    )
    print(rep["markdown"])
    log(f"done: {rep['episodes']} episodes", started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
