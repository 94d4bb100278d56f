"""Graph building (Alg. 3 with our corrections, docs/architecture.md): nodes, candidate pairs, edges, costs, pruning.

Nodes are frames of the target environment's traversals, one every ``spacing_m`` metres of travel.
Encoder features are computed once per node; the distance head and the value heads are evaluated in
batches, only for candidate pairs from a KD-tree (GPS distance under the candidate radius), never all N².
Edges are directed: i->j and j->i are separate evaluations.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa
from scipy.spatial import cKDTree

from datatools.dataset import Dataset
from datatools.paper_rewards import DISTANCE
from labelers.rewards import load_reward
from planner.geometry import relative_goal, value_from_steps
from planner.graph.config import GraphConfig
from planner.graph.errors import GraphError
from planner.graph.model import ValueModel, edge_costs
from planner.graph.prune import prune_edges

KIND_TEMPORAL = 0
KIND_LEARNED = 1
KIND_NAMES = {KIND_TEMPORAL: "temporal", KIND_LEARNED: "learned"}
FUSED_POSITION = ("fused_lat", "fused_lon")
"""Frame columns of the position fused from odometry and GPS; nodes take them (and their east/north) where
a frame has them, so that node poses keep the recording's odometry geometry."""


# ------------------------------------------------------------------------------------------------ nodes


@dataclass
class NodeSet:
    """Graph nodes: one dataset frame each, in traversal order."""

    row: np.ndarray
    """Global dataset row of each node's frame (int64)."""
    traj_id: list[str]
    step: np.ndarray
    timestamp: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    east: np.ndarray
    north: np.ndarray
    heading: np.ndarray
    heading_source: list[str]
    """``dataset`` (the world-frame heading column) or ``travel`` (direction of travel: heading was NaN)."""
    temporal: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    """(M, 2) node index pairs (i, i+1) joined by a temporal edge."""
    temporal_frames: list[tuple[int, int]] = field(default_factory=list)
    """Global (first, last) dataset rows of the recording between the two nodes of each temporal edge."""

    def __len__(self) -> int:
        return len(self.row)

    def to_table(self) -> pa.Table:
        return pa.table(
            {
                "node": pa.array(np.arange(len(self), dtype=np.int32)),
                "row": pa.array(self.row, pa.int64()),
                "traj_id": pa.array(self.traj_id, pa.string()),
                "step": pa.array(self.step, pa.int32()),
                "timestamp": pa.array(self.timestamp, pa.float64()),
                "lat": pa.array(self.lat, pa.float64()),
                "lon": pa.array(self.lon, pa.float64()),
                "east": pa.array(self.east, pa.float64()),
                "north": pa.array(self.north, pa.float64()),
                "heading": pa.array(self.heading, pa.float64()),
                "heading_source": pa.array(self.heading_source, pa.string()),
            }
        )


def select_nodes(frames: pa.Table, config: GraphConfig, row_offset: int = 0) -> NodeSet:
    """Nodes every ``spacing_m`` of travel along each traversal of ``frames`` (sorted by traj_id, step).

    ``frames`` needs traj_id, step, timestamp, lat, lon, east, north, heading, and optionally the
    odometry x, y and the fused position (:data:`FUSED_POSITION`, which then replaces lat/lon). Travel is
    measured on odometry where both frames have it: summed over frames, GPS noise (~1 m per fix) would add
    more than a metre of false travel per step and put nodes every frame or two. Frames without a position
    cannot be nodes. A recording gap over ``gap_s`` starts a new chain (no temporal edge across it).
    """
    traj, cols = _node_columns(frames)
    step = frames.column("step").to_numpy(zero_copy_only=False)
    n = len(traj)
    if n == 0:
        raise GraphError("the dataset has no frames", field="frames")
    starts = np.flatnonzero(np.r_[True, traj[1:] != traj[:-1]])
    ends = np.r_[starts[1:], n]
    picked: list[int] = []
    headings: list[float] = []
    sources: list[str] = []
    temporal: list[tuple[int, int]] = []
    temporal_frames: list[tuple[int, int]] = []
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        e, nn, t = cols["east"][a:b], cols["north"][a:b], cols["timestamp"][a:b]
        ox, oy = cols["x"][a:b], cols["y"][a:b]
        has_odom = np.isfinite(ox) & np.isfinite(oy)
        valid = np.isfinite(e) & np.isfinite(nn) & np.isfinite(cols["lat"][a:b]) & np.isfinite(cols["lon"][a:b])
        gap_after = np.r_[np.diff(t) > config.gap_s, False]
        last: int | None = None  # local index of the previous node of this chain
        travelled = 0.0
        prev_valid: int | None = None
        for k in range(b - a):
            if valid[k]:
                if prev_valid is not None:
                    if has_odom[k] and has_odom[prev_valid]:
                        travelled += float(np.hypot(ox[k] - ox[prev_valid], oy[k] - oy[prev_valid]))
                    else:
                        travelled += float(np.hypot(e[k] - e[prev_valid], nn[k] - nn[prev_valid]))
                if last is None or travelled >= config.spacing_m:
                    node = len(picked)
                    picked.append(a + k)
                    h, src = _node_heading(e, nn, cols["heading"][a:b], valid, k, config.heading_min_travel_m)
                    headings.append(h)
                    sources.append(src)
                    if last is not None:
                        temporal.append((node - 1, node))
                        temporal_frames.append((a + last, a + k))
                    last, travelled = k, 0.0
                prev_valid = k
            if gap_after[k]:
                last, travelled, prev_valid = None, 0.0, None
    if not picked:
        raise GraphError("no frame has a GPS fix: a graph needs positions", field="lat", hint="use a dataset with GPS")
    idx = np.asarray(picked, dtype=np.int64)
    return NodeSet(
        row=idx + row_offset,
        traj_id=[str(s) for s in traj[idx]],
        step=step[idx].astype(np.int32),
        timestamp=cols["timestamp"][idx],
        lat=cols["lat"][idx],
        lon=cols["lon"][idx],
        east=cols["east"][idx],
        north=cols["north"][idx],
        heading=np.asarray(headings, dtype=np.float64),
        heading_source=sources,
        temporal=np.asarray(temporal, dtype=np.int64).reshape(-1, 2),
        temporal_frames=[(f + row_offset, g + row_offset) for f, g in temporal_frames],
    )


def _node_columns(frames: pa.Table) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """traj_id, and the float columns a node takes: lat/lon (the fused position where there is one), east,
    north, heading, timestamp and the odometry x, y (NaN where the dataset has none)."""
    traj = np.asarray(frames.column("traj_id").to_pylist(), dtype=object)
    cols = {
        c: frames.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
        for c in ("timestamp", "lat", "lon", "east", "north", "heading")
    }
    if all(c in frames.column_names for c in FUSED_POSITION):
        fused_lat, fused_lon = (
            frames.column(c).to_numpy(zero_copy_only=False).astype(np.float64) for c in FUSED_POSITION
        )
        has = np.isfinite(fused_lat) & np.isfinite(fused_lon)
        cols["lat"] = np.where(has, fused_lat, cols["lat"])
        cols["lon"] = np.where(has, fused_lon, cols["lon"])
    for c in ("x", "y"):
        cols[c] = (
            frames.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
            if c in frames.column_names
            else np.full(len(traj), np.nan)
        )
    return traj, cols


def _node_heading(
    east: np.ndarray, north: np.ndarray, heading: np.ndarray, valid: np.ndarray, k: int, min_travel: float
) -> tuple[float, str]:
    if np.isfinite(heading[k]):
        return float(heading[k]), "dataset"
    dist = np.hypot(east - east[k], north - north[k])
    far = valid & (dist >= min_travel)
    ahead = np.flatnonzero(far[k + 1 :])
    if ahead.size:
        j = k + 1 + int(ahead[0])
        return float(np.arctan2(north[j] - north[k], east[j] - east[k])), "travel"
    behind = np.flatnonzero(far[:k])
    if behind.size:
        j = int(behind[-1])
        return float(np.arctan2(north[k] - north[j], east[k] - east[j])), "travel"
    return 0.0, "unknown"


# ---------------------------------------------------------------------------------------------- edges


@dataclass
class EdgeSet:
    """Directed edges of one reward's graph."""

    src: np.ndarray
    dst: np.ndarray
    cost: np.ndarray
    kind: np.ndarray
    """uint8: 0 temporal, 1 learned."""
    d: np.ndarray
    """Step estimate of the distance head (learned) or the recorded step count (temporal)."""

    def __len__(self) -> int:
        return len(self.src)

    def take(self, keep: np.ndarray) -> EdgeSet:
        return EdgeSet(self.src[keep], self.dst[keep], self.cost[keep], self.kind[keep], self.d[keep])

    def sorted(self) -> EdgeSet:
        order = np.lexsort((self.dst, self.src))
        return self.take(order)


@dataclass
class BuildResult:
    nodes: NodeSet
    features: np.ndarray
    edges: dict[str, EdgeSet]
    """Reward name (the run's, plus :data:`DISTANCE`) -> pruned edges."""
    stats: dict[str, Any]
    config: GraphConfig
    radius_m: float
    k_min: dict[str, float]
    tau_steps: float = math.inf
    """The step threshold the learned edges were chosen with (:meth:`GraphConfig.effective_tau`)."""


def candidate_pairs(east: np.ndarray, north: np.ndarray, radius_m: float) -> np.ndarray:
    """Directed pairs (i, j), i != j, whose GPS distance is under ``radius_m``: (M, 2), sorted."""
    tree = cKDTree(np.column_stack([east, north]))
    pairs = tree.query_pairs(radius_m, output_type="ndarray").astype(np.int64)
    both = np.concatenate([pairs, pairs[:, ::-1]])
    order = np.lexsort((both[:, 1], both[:, 0]))
    return both[order]


def pair_goals(nodes: NodeSet, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Goal vector ``[sin φ, cos φ, ρ]`` of node ``dst`` seen from node ``src`` (world frame)."""
    return relative_goal(nodes.east[src], nodes.north[src], nodes.heading[src], nodes.east[dst], nodes.north[dst])


def evaluate_pairs(
    model: ValueModel,
    features: np.ndarray,
    nodes: NodeSet,
    pairs: np.ndarray,
    rewards: Sequence[str] | None,
    batch_size: int,
    progress: Callable[[int], None] | None = None,
    steps: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Heads on directed pairs, in batches: ``steps`` (the distance head, unless given) and, unless
    ``rewards`` is None, ``v_dist`` and ``v:<reward>`` arrays (M,).

    ``v_dist`` is ``value_from_steps(steps)``: the contract's step estimate is ``steps_from_value`` of the
    distance head's V, and the two are exact inverses, so the distance head runs once per pair, not twice.
    """
    m = len(pairs)
    out = {"steps": np.empty(m) if steps is None else np.asarray(steps, dtype=np.float64)}
    if rewards is not None:
        out |= {f"v:{r}": np.empty(m) for r in rewards}
    for a in range(0, m, batch_size):
        b = min(m, a + batch_size)
        src, dst = pairs[a:b, 0], pairs[a:b, 1]
        feats = features[src]
        goals = pair_goals(nodes, src, dst)
        if steps is None:
            out["steps"][a:b] = model.steps(feats, goals)
        for r in rewards or ():
            out[f"v:{r}"][a:b] = model.value(feats, goals, r)
        if progress is not None:
            progress(b - a)
    if rewards is not None:
        out["v_dist"] = value_from_steps(out["steps"], model.gamma)
    return out


def build_graph(
    nodes: NodeSet,
    features: np.ndarray,
    model: ValueModel,
    rewards: Sequence[str],
    k_min: dict[str, float],
    config: GraphConfig,
    recorded_costs: dict[str, np.ndarray] | None = None,
    progress: bool = False,
) -> BuildResult:
    """Edges of every reward's graph (plus the distance head's) over the same ``nodes``.

    ``k_min[r]`` is the smallest per-step cost of reward ``r`` (its floor). ``recorded_costs[r]`` gives,
    where the dataset has the reward set, the true undiscounted cost of each temporal edge's recording
    (aligned with ``nodes.temporal``); otherwise temporal edges are costed by the model like learned ones.
    """
    from tqdm import tqdm

    rewards = list(rewards)
    missing = [r for r in rewards if r not in k_min]
    if missing:
        raise GraphError(f"no per-step cost floor k_min for {missing}", field="k_min", hint="pass --k-min NAME=VALUE")
    radius = config.candidate_radius(model.max_training_rho)
    cand = candidate_pairs(nodes.east, nodes.north, radius)
    temporal = nodes.temporal
    # Temporal pairs are edges whatever d says; they are evaluated with the value heads below (without a
    # reward set their cost comes from the model), so they leave the candidates here.
    if len(cand):
        keys = cand[:, 0] * len(nodes) + cand[:, 1]
        tkeys = temporal[:, 0] * len(nodes) + temporal[:, 1] if len(temporal) else np.zeros(0, np.int64)
        cand = cand[~np.isin(keys, tkeys)]
    graph_rewards = [r for r in rewards if r != DISTANCE]
    nt = len(temporal)
    # The distance head decides which pairs become edges; the value heads run only on those.
    both = np.concatenate([temporal, cand])
    with tqdm(total=len(both), desc="distance head on candidate pairs", unit="pair", disable=not progress) as bar:
        all_steps = evaluate_pairs(model, features, nodes, both, None, config.batch_size, bar.update)["steps"]
    tau = config.effective_tau(model)
    learned_mask = all_steps[nt:] < tau
    keep = np.r_[np.ones(nt, dtype=bool), learned_mask]
    pairs = both[keep]
    with tqdm(total=len(pairs), desc="value heads on edges", unit="pair", disable=not progress) as bar:
        heads = evaluate_pairs(
            model, features, nodes, pairs, graph_rewards, config.batch_size, bar.update, steps=all_steps[keep]
        )
    kind = np.where(np.arange(len(pairs)) < nt, KIND_TEMPORAL, KIND_LEARNED).astype(np.uint8)
    d = heads["steps"].copy()
    if nt:
        d[:nt] = _recorded_steps(nodes)
    all_graphs = [*graph_rewards, DISTANCE]
    k_all = {**k_min, DISTANCE: 1.0}
    edges: dict[str, EdgeSet] = {}
    stats: dict[str, Any] = {
        "nodes": len(nodes),
        "candidate_pairs": int(len(cand)),
        "temporal_edges": int(nt),
        "learned_edges": int(learned_mask.sum()),
        "radius_m": radius,
        "graphs": {},
    }
    for r in all_graphs:
        vr = None if r == DISTANCE else heads[f"v:{r}"]
        cost = edge_costs(d, vr, heads["v_dist"], k_all[r], config.edge_cost)
        temporal_source = "model"
        if nt and recorded_costs and r in recorded_costs and config.edge_cost == "undiscounted":
            cost[:nt] = np.maximum(recorded_costs[r], 0.5 * k_all[r] * np.maximum(d[:nt], 1.0))
            temporal_source = "reward set"
        es = EdgeSet(pairs[:, 0], pairs[:, 1], cost, kind, d.astype(np.float32)).sorted()
        before = len(es)
        if config.prune:
            es = es.take(prune_edges(len(nodes), es.src, es.dst, es.cost))
        edges[r] = es
        stats["graphs"][r] = {
            "edges_before_pruning": int(before),
            "edges_after_pruning": int(len(es)),
            "temporal_after_pruning": int((es.kind == KIND_TEMPORAL).sum()),
            "k_min": k_all[r],
            "temporal_cost_source": temporal_source,
        }
    return BuildResult(nodes, features, edges, stats, config, radius, k_all, tau)


def _recorded_steps(nodes: NodeSet) -> np.ndarray:
    return np.asarray([g - f for f, g in nodes.temporal_frames], dtype=np.float64)


def recorded_temporal_costs(nodes: NodeSet, rewards_per_frame: np.ndarray) -> np.ndarray:
    """Undiscounted cost of each temporal edge's recording: the sum of -r over its frames [first, last)."""
    k = -np.asarray(rewards_per_frame, dtype=np.float64)
    csum = np.r_[0.0, np.cumsum(k)]
    first = np.asarray([f for f, _ in nodes.temporal_frames], dtype=np.int64)
    last = np.asarray([g for _, g in nodes.temporal_frames], dtype=np.int64)
    return csum[last] - csum[first]


# ------------------------------------------------------------------------------------ dataset -> graph


def node_features(
    dataset: Dataset, nodes: NodeSet, model: ValueModel, batch: int = 256, progress: bool = False
) -> np.ndarray:
    """Encoder features of every node's frame, computed once per node.

    Frames come from the IQL frames cache when it already exists for this dataset (training made it);
    otherwise only the node frames are decoded, by the run's own ``preprocess`` (the same recipe): nodes are
    about one frame in ten, so building the whole cache for them would decode ten times too much.
    """
    from tqdm import tqdm

    cache = _existing_frames_cache(dataset, model)
    out: list[np.ndarray] = []
    for a in tqdm(range(0, len(nodes), batch), desc="node features", unit="batch", disable=not progress):
        rows = nodes.row[a : a + batch]
        frames = np.asarray(cache[rows]) if cache is not None else model.preprocess(dataset.read_images(rows))
        out.append(np.asarray(model.encode(frames), dtype=np.float32))
    return np.concatenate(out) if out else np.zeros((0, 0), np.float32)


def _existing_frames_cache(dataset: Dataset, model: ValueModel) -> np.ndarray | None:
    try:
        from planner.iql.frames_cache import cache_path, frames_for
    except ImportError:
        return None
    w, h = model.image_size
    size = (w, h)
    if not cache_path(dataset, size).is_file():
        return None
    return frames_for(dataset, size=size)


def reward_floors(dataset: Dataset, rewards: Iterable[str], given: dict[str, float]) -> tuple[dict, dict]:
    """k_min per reward (given > the dataset's reward set) and, where present, per-frame rewards."""
    floors: dict[str, float] = {}
    per_frame: dict[str, np.ndarray] = {}
    have = set(dataset.rewards())
    for r in rewards:
        if r == DISTANCE:
            continue
        if r in have:
            reward = load_reward(dataset, r)
            per_frame[r] = reward.values.astype(np.float64)
            floors[r] = reward.k_min
        if r in given:
            floors[r] = float(given[r])
        if r in floors and not floors[r] > 0:
            raise GraphError(f"k_min of {r!r} is {floors[r]}, must be > 0", field=f"rewards/{r}")
    return floors, per_frame


def build_from_dataset(
    dataset: Dataset,
    model: ValueModel,
    rewards: Sequence[str] | None = None,
    config: GraphConfig | None = None,
    k_min: dict[str, float] | None = None,
    progress: bool = False,
) -> BuildResult:
    """Nodes from ``dataset``'s traversals, features once per node, then :func:`build_graph`."""
    config = config or GraphConfig()
    rewards = list(rewards) if rewards else list(model.reward_names)
    unknown = [r for r in rewards if r not in model.reward_names and r != DISTANCE]
    if unknown:
        raise GraphError(
            f"the run has no value head for {unknown} (it has {model.reward_names})",
            field="reward",
            hint="pick rewards the run was trained on",
        )
    if dataset.origin is None:
        raise GraphError("the dataset has no GPS origin", path=dataset.path, field="origin")
    wanted = ["traj_id", "step", "timestamp", "lat", "lon", "east", "north", "heading", "x", "y"]
    fused = [c for c in FUSED_POSITION if c in dataset.columns()]
    frames = dataset.read_columns(wanted + fused)
    nodes = select_nodes(frames, config)
    floors, per_frame = reward_floors(dataset, rewards, k_min or {})
    recorded = {r: recorded_temporal_costs(nodes, v) for r, v in per_frame.items()} if len(nodes.temporal) else {}
    features = node_features(dataset, nodes, model, progress=progress)
    result = build_graph(nodes, features, model, rewards, floors, config, recorded, progress)
    result.stats["heading_sources"] = {s: nodes.heading_source.count(s) for s in sorted(set(nodes.heading_source))}
    return result


def config_dict(config: GraphConfig) -> dict[str, Any]:
    return asdict(config)
