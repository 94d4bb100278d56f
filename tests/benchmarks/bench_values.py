"""Value quality on the synthetic benchmark set, in one run: −V beside ρ for every run asked for.

    python tests/benchmarks/bench_values.py OUT [--synth-preset bench] [--collision-cost 30 100] [--seeds 0 1]
                                                [--steps N] [--phase2-steps N] [--summary-only]

Stages under ``OUT``, each reused when its output exists (so a killed run resumes, and more seeds or costs
can be added later): ``synth/`` (``revind synth --preset bench``), three datasets (``train``: the training
worlds' exploration, with HSV grass/sunny labels and the demo's rewards; ``target``: the held-out
traversals; ``hx``: the held-out exploration, frames beside obstacles), one ``cpu``-preset run per
(collision cost, seed) under ``runs/`` and its ``revind eval-values`` report on both held-out sets
(``runs/*/eval_*.json``).

Prints, per run and held-out set, for every head: the partial Spearman of −V with the oracle cost given ρ
beside its start-terrain reference (ρ priced at the start cell's true cost: one lookup) and their ratio,
the within-ρ-bin Spearman, on the detour set (oracle path >= 1.3x the straight line) the partial Spearman
given ρ, and on its pairs whose goal is in the camera's view −V's Spearman beside ρ's; then those figures'
means over seeds per collision cost, each against its target (partial >= 0.5 and >= 0.9x the reference,
detour-set partial >= 0.3, in-view −V >= ρ); then per run the training time and steps/s of phase 1 (end
to end) and phase 2 (cached features), from its metrics.
Timing: bench synth ~6.5 min, each run ~7 min plus ~3 min of evaluation on 2 cores.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from datatools.atomic import atomic_write_json  # noqa: E402
from datatools.dataset import Dataset  # noqa: E402
from datatools.paper_rewards import PAPER_REWARDS  # noqa: E402
from datatools.recon import convert_recon  # noqa: E402
from datatools.synth.output import SynthOutput  # noqa: E402
from planner.iql.evaluate import evaluate_values  # noqa: E402
from planner.iql.run import load_run  # noqa: E402
from revind.cli import build_parser  # noqa: E402

DATASETS = {"train": ("train", "exploration"), "target": ("heldout", "traversal"), "hx": ("heldout", "exploration")}
EVAL_SETS = ("target", "hx")


def cli(argv: list[str]) -> Any:
    args = build_parser().parse_args(argv)
    return args.func(args)


def log(msg: str, started: float) -> None:
    print(f"[{time.perf_counter() - started:7.1f} s] {msg}", flush=True)


def prepare(out: Path, synth_preset: str, started: float) -> None:
    synth = out / "synth"
    if not (synth / "synth.json").is_file():
        log(f"synth --preset {synth_preset}", started)
        cli(["synth", str(synth), "--preset", synth_preset, "--workers", "2"])
    for name, (split, kind) in DATASETS.items():
        path = out / name
        if not (path / "dataset.json").is_file():
            files = SynthOutput.load(synth).drive_files(split, kind)
            log(f"convert {len(files)} {split} {kind} drives -> {name}", started)
            convert_recon(files, path, workers=2, progress=False, name=name)
    train = out / "train"
    have = set(Dataset(train).rewards())
    for label in ("grass", "sunny"):
        if label not in have:
            cli(["label", "hsv", str(train), "--preset", label, "--name", label, "--workers", "2"])
            cli(["reward", str(train), "--name", label, "--spec", PAPER_REWARDS[label].expression])


def run_name(cost: float, seed: int, steps: int | None, phase2_steps: int | None = None) -> str:
    name = f"C{cost:g}_s{seed}" + (f"_{steps}" if steps else "")
    return name + (f"_p{phase2_steps}" if phase2_steps is not None else "")


def train_and_evaluate(
    out: Path, cost: float, seed: int, steps: int | None, phase2_steps: int | None, started: float
) -> Path:
    run_dir = out / "runs" / run_name(cost, seed, steps, phase2_steps)
    status = json.loads((run_dir / "run.json").read_text())["status"] if (run_dir / "run.json").is_file() else None
    if status != "complete":
        log(f"train {run_dir.name}", started)
        argv = ["train", str(out / "train"), "--reward", "grass", "--reward", "sunny", "-o", str(run_dir)]
        argv += ["--preset", "cpu", "--collision-cost", str(cost), "--seed", str(seed), "--no-progress"]
        argv += ["--resume"] if status == "training" else ["--overwrite"]
        argv += ["--steps", str(steps)] if steps else []
        argv += ["--phase2-steps", str(phase2_steps)] if phase2_steps is not None else []
        cli(argv)
    for name in EVAL_SETS:
        report_file = run_dir / f"eval_{name}.json"
        if not report_file.is_file():
            log(f"eval-values {run_dir.name} on {name}", started)
            report = evaluate_values(load_run(run_dir), Dataset(out / name), out / "synth")
            atomic_write_json(report_file, report)
    return run_dir


PARTIAL_TARGET = 0.5
REFERENCE_SHARE = 0.9
DETOUR_PARTIAL_TARGET = 0.3
TARGETS = (
    f"targets: partial >= {PARTIAL_TARGET} and >= {REFERENCE_SHARE}x its reference (where the cost is not uniform); "
    f"detour-set partial >= {DETOUR_PARTIAL_TARGET}; detour set, goal in view: -V >= rho"
)


def head_figures(h: dict[str, Any]) -> dict[str, float]:
    """The figures the targets are stated on, from one head of an eval-values report (nan where absent)."""
    nan = float("nan")
    return {
        "v": h["spearman_neg_v"],
        "rho": h["spearman_rho"],
        "partial": h["partial_spearman_given_rho"],
        "reference": h["start_terrain_partial_given_rho"],
        "in_bin": h["within_rho_bins_spearman"],
        "detour_partial": h["detour_set_partial_given_rho"],
        "in_view_v": h.get("detour_set_in_view_spearman_neg_v", nan),
        "in_view_rho": h.get("detour_set_in_view_spearman_rho", nan),
        "in_view_pairs": float(h.get("detour_set_in_view_pairs", 0)),
    }


def mean_figures(runs: list[dict[str, float]]) -> dict[str, float]:
    """Each figure's mean over runs (seeds); ``partial_min``/``partial_max`` give the partial's range."""
    out = {k: float(np.mean([r[k] for r in runs])) for k in runs[0]}
    out["partial_min"] = min(r["partial"] for r in runs)
    out["partial_max"] = max(r["partial"] for r in runs)
    return out


def target_verdicts(f: dict[str, float]) -> dict[str, bool | None]:
    """Each target met (True), missed (False) or not applicable (None) by the figures ``f``.

    The partial targets apply where the start-terrain reference is defined (not the distance head, whose
    cost is uniform); the in-view one where the report has goal-in-view pairs.
    """
    priced = bool(np.isfinite(f["reference"]))
    seen = f["in_view_pairs"] > 0 and bool(np.isfinite(f["in_view_v"]) and np.isfinite(f["in_view_rho"]))
    return {
        "partial": f["partial"] >= PARTIAL_TARGET if priced else None,
        "reference": f["partial"] >= REFERENCE_SHARE * f["reference"] if priced else None,
        "detour": f["detour_partial"] >= DETOUR_PARTIAL_TARGET if np.isfinite(f["detour_partial"]) else False,
        "in_view": f["in_view_v"] >= f["in_view_rho"] if seen else None,
    }


def _verdict_text(v: dict[str, bool | None]) -> str:
    marks = {True: "met", False: "MISSED", None: "-"}
    return " ".join(f"{k}:{marks[x]}" for k, x in v.items())


def _row_figures(f: dict[str, float]) -> str:
    ratio = f"{f['partial'] / f['reference']:6.2f}x" if np.isfinite(f["reference"]) else f"{'-':>7}"  # nan: uniform
    return (
        f"{f['v']:6.3f} {f['rho']:6.3f} {f['partial']:8.3f} {f['reference']:9.3f} {ratio} {f['in_bin']:7.3f} "
        f"{f['detour_partial']:10.3f} "
        f"{f['in_view_v']:7.3f} {f['in_view_rho']:7.3f} {f['in_view_v'] - f['in_view_rho']:+7.3f}"
    )


FIGURES_HEADER = (
    f"{'-V':>6} {'rho':>6} {'partial':>8} {'reference':>9} {'ratio':>7} {'in-bin':>7} {'detour par':>10} "
    f"{'view -V':>7} {'view rho':>7} {'-V-rho':>7}"
)


def head_row(run: str, frames: str, head: str, h: dict[str, Any]) -> str:
    f = head_figures(h)
    return f"{run:<14} {frames:<7} {head:<9} {_row_figures(f)} {int(f['in_view_pairs']):5d}"


def summarize(run_dirs: list[Path]) -> None:
    print(f"\n{'run':<14} {'frames':<7} {'head':<9} {FIGURES_HEADER} {'view n':>6}")
    print("(-V, rho: random pairs, Spearman with the oracle cost; partial, reference: the partial Spearman given rho")
    print(" of -V and of the start-terrain reference; detour par: the detour set's partial given rho; view: its pairs")
    print(" with the goal in the camera's field of view, Spearman of -V and of rho)")
    print(f"({TARGETS})")
    by_cost: dict[tuple[str, str, str], list[dict[str, float]]] = {}
    for run_dir in run_dirs:
        for frames in EVAL_SETS:
            report = json.loads((run_dir / f"eval_{frames}.json").read_text())
            for head, h in report["heads"].items():
                print(head_row(run_dir.name, frames, head, h))
                cost, _seed, *steps = run_dir.name.split("_")  # run_name(): C<cost>_s<seed>[_<steps>]
                group = "_".join([cost, *steps])
                by_cost.setdefault((group, frames, head), []).append(head_figures(h))
    print(f"\nmean over seeds ({TARGETS})")
    print(f"{'run':<12} {'frames':<7} {'head':<9} {FIGURES_HEADER} {'partial range':>15}  seeds  verdict")
    for (cost, frames, head), runs in sorted(by_cost.items()):
        f = mean_figures(runs)
        print(
            f"{cost:<12} {frames:<7} {head:<9} {_row_figures(f)} [{f['partial_min']:6.3f},{f['partial_max']:6.3f}]  "
            f"{len(runs):5d}  {_verdict_text(target_verdicts(f))}"
        )
    print("\ntraining per phase (from metrics.csv; feature caching not counted)")
    for run_dir in run_dirs:
        print(f"{run_dir.name:<20} {phase_timing(run_dir)}")


def phase_timing(run_dir: Path) -> str:
    """Steps, seconds and steps/s of each phase, from the metrics rows' interval rates."""
    config = json.loads((run_dir / "run.json").read_text())["config"]
    phase1_end = config["steps"]
    totals = {"phase 1": [0, 0.0], "phase 2": [0, 0.0]}
    previous = 0
    for row in csv.DictReader((run_dir / "metrics.csv").open()):
        step = int(row["step"])
        total = totals["phase 1" if step <= phase1_end else "phase 2"]
        total[0] += step - previous
        total[1] += (step - previous) / float(row["steps_per_s"])
        previous = step
    return "; ".join(
        f"{label}: {steps} steps in {seconds:6.1f} s ({steps / seconds:6.1f} steps/s)"
        for label, (steps, seconds) in totals.items()
        if steps
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--synth-preset", default="bench")
    parser.add_argument("--collision-cost", type=float, nargs="+", default=[30.0, 100.0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=None, help="training steps (default: the cpu preset's)")
    parser.add_argument("--phase2-steps", type=int, default=None, help="phase-2 steps (default: the cpu preset's)")
    parser.add_argument("--summary-only", action="store_true", help="print what OUT/runs already holds")
    args = parser.parse_args()
    started = time.perf_counter()
    if args.summary_only:
        run_dirs = sorted(
            p for p in (args.out / "runs").iterdir() if all((p / f"eval_{s}.json").is_file() for s in EVAL_SETS)
        )
    else:
        prepare(args.out, args.synth_preset, started)
        run_dirs = [
            train_and_evaluate(args.out, cost, seed, args.steps, args.phase2_steps, started)
            for cost in args.collision_cost
            for seed in args.seeds
        ]
    summarize(run_dirs)
    log("done", started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
