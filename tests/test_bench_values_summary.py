"""bench_values' summary (tests/benchmarks/bench_values.py): the figures the value targets are stated on, their
means over seeds and each target's verdict, from eval-values reports on disk."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.benchmarks.bench_values import head_figures, mean_figures, summarize, target_verdicts


def head(partial: float, reference: float, detour: float, view_v: float | None, view_rho: float) -> dict[str, Any]:
    h: dict[str, Any] = {
        "partial_spearman_given_rho": partial,
        "start_terrain_partial_given_rho": reference,
        "spearman_neg_v": 0.9,
        "spearman_rho": 0.85,
        "within_rho_bins_spearman": 0.4,
        "detour_set_partial_given_rho": detour,
        "detour_set_spearman_neg_v": 0.8,
        "detour_set_spearman_rho": 0.7,
    }
    if view_v is not None:  # the report has in-view figures only where synth.json records the camera
        h.update(
            {
                "detour_set_in_view_pairs": 40,
                "detour_set_in_view_spearman_neg_v": view_v,
                "detour_set_in_view_spearman_rho": view_rho,
            }
        )
    return h


def test_each_target_is_judged_on_its_own_figure() -> None:
    met = target_verdicts(head_figures(head(0.7, 0.75, 0.35, 0.6, 0.5)))
    assert met == {"partial": True, "reference": True, "detour": True, "in_view": True}
    # 0.6 >= 0.5 but below 0.9 x 0.7; detour partial and in view both short
    short = target_verdicts(head_figures(head(0.6, 0.7, 0.29, 0.5, 0.6)))
    assert short == {"partial": True, "reference": False, "detour": False, "in_view": False}
    # the distance head: no reference (uniform cost), so no partial targets; no camera, no in-view target
    distance = target_verdicts(head_figures(head(0.1, float("nan"), 0.4, None, 0.0)))
    assert distance == {"partial": None, "reference": None, "detour": True, "in_view": None}


def test_means_over_seeds_decide_the_verdict() -> None:
    runs = [head_figures(head(p, 0.6, 0.3, 0.5, 0.45)) for p in (0.45, 0.6)]
    f = mean_figures(runs)
    assert f["partial"] == pytest.approx(0.525) and (f["partial_min"], f["partial_max"]) == (0.45, 0.6)
    assert target_verdicts(f)["partial"] is True  # one seed below 0.5, the mean above


def write_run(runs: Path, name: str, heads: dict[str, dict[str, Any]]) -> Path:
    run_dir = runs / name
    run_dir.mkdir(parents=True)
    (run_dir / "run.json").write_text(json.dumps({"status": "complete", "config": {"steps": 100}}))
    (run_dir / "metrics.csv").write_text("step,steps_per_s\n100,20\n200,100\n")
    for frames in ("target", "hx"):
        (run_dir / f"eval_{frames}.json").write_text(json.dumps({"heads": heads}))
    return run_dir


def test_summary_prints_the_in_view_figures_and_the_verdicts(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    dirs = [
        write_run(tmp_path, f"C30_s{seed}", {"sunny": head(0.3 + 0.1 * seed, 0.6, 0.2, 0.41, 0.52)}) for seed in (0, 1)
    ]
    summarize(dirs)
    out = capsys.readouterr().out
    assert "0.410   0.520  -0.110" in out  # in-view -V, rho and the margin on each run's row
    mean_rows = [line for line in out.splitlines() if line.startswith("C30 ")]
    assert len(mean_rows) == 2  # one per held-out set
    assert all("partial:MISSED reference:MISSED detour:MISSED in_view:MISSED" in row for row in mean_rows)
    assert "phase 1: 100 steps in    5.0 s (  20.0 steps/s); phase 2: 100 steps in    1.0 s ( 100.0 steps/s)" in out
