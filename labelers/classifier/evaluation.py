"""Held-out evaluation of the classifier: the trajectory split and the binary metrics."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray


def binary_metrics(truth: NDArray[np.floating], prob: NDArray[np.floating]) -> dict[str, Any]:
    """Accuracy, balanced accuracy, precision, recall, F1 of ``prob >= 0.5`` against ``truth >= 0.5``."""
    t = np.asarray(truth) >= 0.5
    p = np.asarray(prob) >= 0.5
    tp, tn = int(np.sum(t & p)), int(np.sum(~t & ~p))
    fp, fn = int(np.sum(~t & p)), int(np.sum(t & ~p))
    n = len(t)
    tpr = tp / (tp + fn) if tp + fn else None
    tnr = tn / (tn + fp) if tn + fp else None
    precision = tp / (tp + fp) if tp + fp else None
    f1 = 2 * tp / (2 * tp + fp + fn) if (2 * tp + fp + fn) else None
    return {
        "frames": n,
        "positives": int(t.sum()),
        "accuracy": (tp + tn) / n if n else None,
        "balanced_accuracy": (tpr + tnr) / 2 if tpr is not None and tnr is not None else None,
        "precision": precision,
        "recall": tpr,
        "f1": f1,
        "confusion": {"tp": tp, "fp": fp, "tn": tn, "fn": fn},
    }


def split_trajectories(traj_ids: list[str], holdout: float, seed: int) -> tuple[list[str], list[str]]:
    """(training, held-out) trajectory ids, seeded."""
    ids = sorted(set(traj_ids))
    if len(ids) < 2 or holdout <= 0:
        return ids, []
    rng = np.random.default_rng(seed)
    perm = [ids[i] for i in rng.permutation(len(ids))]
    k = min(len(ids) - 1, max(1, math.ceil(holdout * len(ids))))
    return sorted(perm[k:]), sorted(perm[:k])
