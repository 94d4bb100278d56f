"""What the graph needs from a trained run (the IQL/graph contract), and the edge-cost formulas.

:class:`ValueModel` is the part of ``planner.iql.trained.TrainedRun`` that the graph builder, the planner and
the navigator call; anything with these members works (the tests use closed-form doubles).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from planner.graph.config import EDGE_COST_MODES


@runtime_checkable
class ValueModel(Protocol):
    reward_names: list[str]
    gamma: float
    fingerprint: str
    dataset_fingerprint: str
    max_training_rho: float
    image_size: tuple[int, int]

    def preprocess(self, jpegs: Sequence[bytes]) -> np.ndarray: ...

    def preprocess_bgr(self, images: Sequence[np.ndarray]) -> np.ndarray: ...

    def encode(self, frames: np.ndarray) -> np.ndarray: ...

    def value(self, features: np.ndarray, goals: np.ndarray, reward: str) -> np.ndarray: ...

    def distance_value(self, features: np.ndarray, goals: np.ndarray) -> np.ndarray: ...

    def steps(self, features: np.ndarray, goals: np.ndarray) -> np.ndarray: ...

    def policy(self, features: np.ndarray, goals: np.ndarray, reward: str | None = None) -> np.ndarray: ...


MIN_EDGE_STEPS = 1.0
"""Any move between two different nodes takes at least one control step; keeps every cost > 0."""


def edge_costs(
    steps: np.ndarray,
    value_r: np.ndarray | None,
    value_dist: np.ndarray | None,
    k_min: float,
    mode: str,
) -> np.ndarray:
    """Edge weights for one reward, strictly positive.

    ``undiscounted`` (docs/architecture.md): ``d · V_r / V_dist`` (the ratio of the two discounted returns is the
    average per-step cost along the way), floored at ``0.5 · k_min · d``; with ``value_r`` None (the
    distance graph) the cost is ``d`` itself. ``neg-v``: the paper's ``-V_r``, floored likewise.
    ``d`` is clipped to :data:`MIN_EDGE_STEPS` first.
    """
    d = np.maximum(np.asarray(steps, dtype=np.float64), MIN_EDGE_STEPS)
    floor = 0.5 * k_min * d
    with np.errstate(invalid="ignore", divide="ignore"):
        return _costs(d, floor, value_r, value_dist, mode)


def _costs(d: np.ndarray, floor: np.ndarray, value_r: Any, value_dist: Any, mode: str) -> np.ndarray:
    if value_r is None:
        cost = d if mode == "undiscounted" else -np.asarray(value_dist, dtype=np.float64)
    elif mode == "undiscounted":
        vr = np.asarray(value_r, dtype=np.float64)
        vd = np.asarray(value_dist, dtype=np.float64)
        # V_dist is negative for any real pair; where it is ~0 the ratio is meaningless: fall back to the floor.
        ok = vd < -1e-6
        ratio = np.where(ok, vr / np.where(ok, vd, -1.0), 0.0)
        cost = d * ratio
    elif mode == "neg-v":
        cost = -np.asarray(value_r, dtype=np.float64)
    else:
        raise ValueError(f"edge cost mode must be one of {EDGE_COST_MODES}, not {mode!r}")
    cost = np.where(np.isfinite(cost), cost, floor)
    return np.maximum(cost, floor)
