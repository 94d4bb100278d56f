"""Labeler accuracy on the synthetic world: HSV against the truth, and a classifier trained on <= 5% of frames.

    python tests/benchmarks/bench_labelers_synth.py [--synth OUT_DIR | --preset demo] [--work DIR]

1. ``revind synth OUT --preset PRESET`` (unless ``--synth`` names an existing output), then
   ``revind convert recon`` of its episodes.
2. ``revind label hsv`` grass and sunny, compared with the camera-footprint truth (the ground the
   bottom-middle ninth sees; truth label = fraction > 1/3, the detector's own rule) and, separately,
   with the under-robot truth (fraction > 0.5).
3. Trajectories split (seeded) into labelled ones and held-out ones (never labelled, never trained
   on). On the labelled ones every N-th frame gets the footprint-truth grass label, N chosen so that
   at most ``--label-fraction`` (5%) of all frames are labelled; the labels go in as a per-frame CSV
   through ``revind label manual``; ``revind label classifier`` trains on them; its balanced accuracy
   is measured on every frame of the held-out trajectories. Target: >= 0.95.
Also prints the reduced-vs-full JPEG decode agreement of the HSV presets on these frames.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from datatools.dataset import Dataset  # noqa: E402
from datatools.recon import convert_recon  # noqa: E402
from labelers import hsv  # noqa: E402
from labelers.classifier.config import ClassifierConfig  # noqa: E402
from labelers.classifier.evaluation import binary_metrics, split_trajectories  # noqa: E402
from labelers.classifier.labeler import run_classifier  # noqa: E402
from labelers.frames import FrameIndex  # noqa: E402
from labelers.manual import run_manual  # noqa: E402
from labelers.report import format_report, label_report, load_truth  # noqa: E402
from revind.cli import main as revind  # noqa: E402


def truth_column(columns: list[str], *words: str) -> str | None:
    for c in columns:
        tokens = c.lower().split("_")
        if all(w in tokens for w in words):
            return c
    return None


def _split_of_trajectories(gt: Path) -> dict[str, str]:
    import pyarrow.parquet as pq

    t = pq.read_table(gt, columns=["traj_id", "split"]) if "split" in pq.read_schema(gt).names else None
    if t is None:
        return {}
    return dict(zip(t.column("traj_id").to_pylist(), t.column("split").to_pylist(), strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--synth", default=None, help="an existing `revind synth` output folder")
    parser.add_argument("--preset", default="demo")
    parser.add_argument("--work", default="/tmp/revind-bench-labelers-synth")
    parser.add_argument("--label-fraction", type=float, default=0.05)
    parser.add_argument("--holdout", type=float, default=0.3, help="fraction of trajectories never labelled")
    parser.add_argument("--epochs", type=int, default=ClassifierConfig().epochs)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--image-size", default=None, help="WxH for revind synth (default: the preset's)")
    args = parser.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    out = (
        Path(args.synth)
        if args.synth
        else work / f"synth_{args.preset}{'_' + args.image_size if args.image_size else ''}"
    )
    if not out.exists():
        t0 = time.perf_counter()
        argv = ["synth", str(out), "--preset", args.preset, "--workers", str(args.workers or 2)]
        if args.image_size:
            argv += ["--image-size", args.image_size]
        if revind(argv) != 0:
            raise SystemExit("revind synth failed")
        print(f"revind synth --preset {args.preset}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    ds_path = work / f"{out.name}_dataset"
    if not (ds_path / "dataset.json").is_file():
        episodes = sorted(p for p in out.rglob("*.hdf5"))
        print(f"converting {len(episodes)} drives", file=sys.stderr)
        convert_recon(episodes, ds_path, workers=args.workers, progress=False)
    ds = Dataset(ds_path)
    gt_files = sorted(out.rglob("ground_truth.parquet"))
    if not gt_files:
        raise SystemExit(f"no ground_truth.parquet under {out}")
    gt = gt_files[0]
    truth = load_truth(ds, gt)
    fp_grass = truth_column(list(truth), "fp", "grass")
    under_grass = "under_grass" if "under_grass" in truth else None
    print(
        f"dataset {ds.path}: {ds.num_frames} frames, {ds.meta.num_trajectories} trajectories, "
        f"{ds.image_size[0]}x{ds.image_size[1]}; truth {gt} columns {sorted(truth)}"
    )

    # -- HSV against the truth
    t0 = time.perf_counter()
    for name in ("grass", "sunny"):
        hsv.run_hsv(ds, name, hsv.preset(name), workers=args.workers, progress=False)
    hsv_s = time.perf_counter() - t0
    compare: dict[str, list[str]] = {}
    print(f"HSV grass + sunny: {2 * ds.num_frames / hsv_s:.0f} frames/s")

    # -- classifier on <= 5% of frames, labelled from the footprint truth, trajectory split
    if fp_grass is None:
        raise SystemExit("no footprint grass truth column")
    index = FrameIndex.of(ds)
    split = _split_of_trajectories(gt)
    train_world_ids = [t for t in index.traj_ids if split.get(t, "train") == "train"]
    labelled_ids, heldout_ids = split_trajectories(train_world_ids, args.holdout, args.seed)
    other_world_ids = [t for t in index.traj_ids if t not in set(train_world_ids)]
    held = set(heldout_ids) | set(other_world_ids)
    traj_of_row = np.array(index.traj_of_rows())
    in_labelled = np.array([index.traj_ids[t] not in held for t in traj_of_row])
    budget = int(args.label_fraction * ds.num_frames)
    stride = max(1, int(np.ceil(in_labelled.sum() / max(1, budget))))
    rows = np.nonzero(in_labelled)[0]
    steps = rows - index.starts[traj_of_row[rows]]
    picked = rows[steps % stride == stride // 2]
    truth_grass = truth[fp_grass]
    picked = picked[np.isfinite(truth_grass[picked])]
    csv_path = work / "footprint_grass_labels.csv"
    trajs, psteps = index.traj_and_step(picked)
    with csv_path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["traj_id", "step", "value"])
        for t, s, r in zip(trajs, psteps, picked, strict=True):
            w.writerow([t, int(s), int(truth_grass[r] > 1 / 3)])
    run_manual(ds, "grass_truth_sparse", csv_path, force=True, progress=False)
    t0 = time.perf_counter()
    res = run_classifier(
        ds,
        "grass_cnn",
        "grass_truth_sparse",
        ClassifierConfig(epochs=args.epochs, seed=args.seed),
        workers=args.workers,
        force=True,
        progress=False,
    )
    cnn_s = time.perf_counter() - t0
    compare["grass_cnn"] = [c for c in (fp_grass, under_grass) if c]
    report = label_report(ds, truth=gt, compare=compare)
    print(format_report(report))

    p = ds.read_column_set("labels", "grass_cnn").column("value").to_numpy()
    g = ds.read_column_set("labels", "grass").column("value").to_numpy()
    traj_names = np.array(index.traj_ids)[traj_of_row]
    groups = {
        "held-out trajectories of the training world(s)": np.isin(traj_names, heldout_ids),
        "held-out world(s) (traversals)": np.isin(traj_names, other_world_ids),
    }
    print(
        f"classifier: {len(picked)} labelled frames = {100 * len(picked) / ds.num_frames:.2f}% of {ds.num_frames} "
        f"(every {stride}th frame of {len(labelled_ids)} trajectories), trained + applied in {cnn_s:.0f} s; "
        f"internal held-out {res.meta['heldout']['balanced_accuracy'] if res.meta.get('heldout') else None}"
    )
    for title, sel in groups.items():
        rows_sel = sel & np.isfinite(truth_grass)
        if not rows_sel.any():
            continue
        t_sel = (truth_grass[rows_sel] > 1 / 3).astype(float)
        cnn = binary_metrics(t_sel, p[rows_sel])
        hsv_sel = binary_metrics(t_sel, g[rows_sel])
        n_traj = len(set(traj_names[sel]))
        print(f"{title}: {n_traj} trajectories, {int(rows_sel.sum())} frames, {int(t_sel.sum())} grass by footprint")
        print(
            f"  classifier balanced accuracy {cnn['balanced_accuracy']:.4f}, accuracy {cnn['accuracy']:.4f}, "
            f"F1 {cnn['f1']:.4f}  (target >= 0.95)"
        )
        print(
            f"  HSV grass  balanced accuracy {hsv_sel['balanced_accuracy']:.4f}, accuracy {hsv_sel['accuracy']:.4f}, "
            f"F1 {hsv_sel['f1']:.4f}  (same frames)"
        )
    sample = ds.read_images(np.linspace(0, ds.num_frames - 1, min(1000, ds.num_frames)).astype(int))
    for name in ("grass", "sunny"):
        d = hsv.decode_agreement(sample, hsv.preset(name), ds.image_size)
        print(
            f"decode {name}: max count diff {d['max_count_diff']}/{d['region_pixels']} px, plain reduced agrees "
            f"{100 * d['reduced_label_agreement']:.2f}%, auto {100 * d['auto_label_agreement']:.2f}% "
            f"({d['auto_full_decodes']} full re-decodes of {d['frames']})"
        )


if __name__ == "__main__":
    main()
