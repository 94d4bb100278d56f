"""The configs of graph building, search and the planning service: light to import, so that a command's
flags (``revind plan --help``) come without the numerics."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from planner.graph.errors import GraphError
from planner.graph.plan import DEFAULT_MAX_JOIN_M

EDGE_COST_MODES = ("undiscounted", "neg-v")


@dataclass
class GraphConfig:
    """Hyperparameters of graph building (defaults: the paper, with the corrections in docs/architecture.md)."""

    spacing_m: float = 3.0
    """Travel distance between consecutive nodes of one traversal."""
    tau_steps: float = 50.0
    """Learned edge when the distance head's step estimate d < tau, and d inside the run's goal window
    (``goal_max_steps``: the distance head and the policy are not trusted beyond the goals they trained
    on; see :meth:`effective_tau`)."""
    eta_m: float = 100.0
    """The paper's cap on the GPS distance of a learned edge."""
    rho_factor: float = 1.5
    """The candidate radius is min(eta, rho_factor x the run's 99th-percentile training distance)."""
    gap_s: float = 1.0
    """epsilon: no temporal edge across a recording gap longer than this."""
    edge_cost: str = "undiscounted"
    """``undiscounted`` (d · V_r / V_dist, floored at 0.5 · k_min · d) or ``neg-v`` (the paper's -V)."""
    prune: bool = True  # drop each edge that a path through other nodes makes redundant (no cheaper)
    batch_size: int = 8192
    """Pairs per call of the heads."""
    heading_min_travel_m: float = 0.5
    """Direction-of-travel fallback heading: displacement needed to trust it."""

    def __post_init__(self) -> None:
        if self.edge_cost not in EDGE_COST_MODES:
            raise GraphError(
                f"edge cost {self.edge_cost!r} unknown", field="edge_cost", hint=f"one of {EDGE_COST_MODES}"
            )
        for name in ("spacing_m", "tau_steps", "eta_m", "rho_factor", "gap_s"):
            if not getattr(self, name) > 0:
                raise GraphError(f"must be > 0, got {getattr(self, name)}", field=name)

    def effective_tau(self, model: Any) -> float:
        """``tau_steps``, capped at the run's ``goal_max_steps`` where the run says it."""
        window = getattr(getattr(model, "config", None), "goal_max_steps", None)
        return float(self.tau_steps if window is None else min(self.tau_steps, float(window)))

    def candidate_radius(self, max_training_rho: float) -> float:
        return float(min(self.eta_m, self.rho_factor * max_training_rho))


@dataclass
class SearchConfig:
    max_join_m: float = DEFAULT_MAX_JOIN_M
    """A start or goal farther than this from every node is refused (it is off the map)."""


@dataclass
class ServiceConfig:
    max_body_bytes: int = 2 * 1024 * 1024
    """Requests with a larger body are refused with 413 (a 640x480 JPEG in base64 is ~100 KiB)."""
    load_runs: bool = True
    """Load each graph's trained run, so starts with an image join by V; otherwise GPS-only."""
    max_join_m: float = DEFAULT_MAX_JOIN_M  # a start or goal farther than this from every node is refused
    torch_threads: int = 1
    """Torch intra-op threads of the serving process, for image requests (requests run in parallel threads
    instead); set by :func:`run_server` for as long as it serves."""
