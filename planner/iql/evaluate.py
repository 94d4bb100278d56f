"""How well −V ranks true costs on a held-out synthetic world (the synthetic-world ground truth).

Pairs: goal frames drawn from the held-out world's drives, and for each goal start frames of any drive
within ``min_rho..max_rho`` metres (default max: the run's 99th-percentile training ρ, since V is not
trusted beyond what it was trained on). Goal vectors come from the TRUE poses (ground truth x, y, yaw),
so this measures the value function, not the world-frame derivation.

Per reward, against the oracle's optimal cost-to-go on the true raster (``datatools.synth.oracle``):

* Spearman of −V and of ρ alone (the straight-line baseline) with the oracle cost;
* partial Spearman of −V controlling for ρ (ranks, then the partial correlation);
* both Spearmans on "detour" pairs, whose oracle distance path is ≥ 1.3x the straight line: those
  among the random pairs, and a set of its own (within ``max_rho`` such pairs are rare, so goals are
  searched until enough are found; the report gives how many were searched);
* within ρ bins, the rank correlation of −V with the oracle cost (does it rank the costlier routes
  higher at equal distance?), averaged over bins weighted by their pair counts;
* a reference for the partial Spearman: ρ priced at the per-step cost of the start's own cell
  ("start terrain", one ground-truth lookup: what a value that knew only the terrain under the robot
  and ρ would score). It is undefined (nan) for the distance reward, whose cost is the same everywhere.

On the detour set the report also gives the partial Spearman given ρ and, where ``synth.json`` records
the camera, both Spearmans on the pairs whose goal lies inside the start frame's field of view: V sees
only the image ahead and the goal vector, so an obstacle between a start and a goal behind it is not in
its input.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
from scipy.stats import spearmanr
from tqdm import tqdm

from datatools.dataset import Dataset
from datatools.paper_rewards import DISTANCE, PAPER_REWARDS
from datatools.synth.errors import SynthInputError
from planner.geometry import relative_goal
from planner.iql.errors import RunError, TrainingInputError
from planner.iql.frames_cache import frames_for
from planner.iql.trained import TrainedRun

DETOUR_RATIO = 1.3


@dataclass
class Pairs:
    start: np.ndarray
    """Dataset rows of the start frames."""
    goal: np.ndarray
    world: np.ndarray
    start_xy: np.ndarray
    goal_xy: np.ndarray
    goal_vec: np.ndarray
    rho: np.ndarray


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    if len(a) < 3:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def partial_spearman(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> float:
    """Rank correlation of x and y with the (rank-linear) effect of z removed."""
    rxy, rxz, ryz = spearman(x, y), spearman(x, z), spearman(y, z)
    denom = np.sqrt(max(1e-12, (1 - rxz**2) * (1 - ryz**2)))
    return float((rxy - rxz * ryz) / denom)


def within_bins_spearman(x: np.ndarray, y: np.ndarray, rho: np.ndarray, bins: int = 5) -> float:
    """Pair-count-weighted mean Spearman of x and y within quantile bins of rho."""
    edges = np.quantile(rho, np.linspace(0, 1, bins + 1))
    which = np.clip(np.searchsorted(edges, rho, side="right") - 1, 0, bins - 1)
    total, weight = 0.0, 0
    for b in range(bins):
        sel = which == b
        if sel.sum() >= 10:
            total += spearman(x[sel], y[sel]) * sel.sum()
            weight += int(sel.sum())
    return total / weight if weight else float("nan")


def ground_truth_for(dataset: Dataset, synth_dir: Path) -> dict[str, np.ndarray]:
    """Ground-truth columns aligned with the dataset's rows (joined on traj_id, step)."""
    gt = pq.read_table(synth_dir / "ground_truth.parquet", columns=["traj_id", "step", "world_id", "x", "y", "yaw"])
    key = {
        (t, int(s)): i
        for i, (t, s) in enumerate(zip(gt.column("traj_id").to_pylist(), gt.column("step").to_pylist(), strict=True))
    }
    frames = dataset.read_columns(["traj_id", "step"])
    rows = [
        key.get((t, int(s)), -1)
        for t, s in zip(frames.column("traj_id").to_pylist(), frames.column("step").to_pylist(), strict=True)
    ]
    rows_a = np.asarray(rows)
    if (rows_a < 0).any():
        raise TrainingInputError(
            f"{int((rows_a < 0).sum())} frames have no ground truth",
            path=synth_dir,
            hint="convert the synth output's HDF5 files into this dataset",
        )
    return {
        c: np.asarray(gt.column(c).to_pylist() if c == "world_id" else gt.column(c).to_numpy())[rows_a]
        for c in ("world_id", "x", "y", "yaw")
    }


def goal_in_view(goal_vec: np.ndarray, hfov_deg: float) -> np.ndarray:
    """Whether each goal ``[sin φ, cos φ, ρ]`` lies within the camera's horizontal field of view."""
    phi = np.degrees(np.arctan2(goal_vec[:, 0], goal_vec[:, 1]))
    return np.abs(phi) <= hfov_deg / 2.0


def sample_frame_pairs(
    gt: Mapping[str, np.ndarray], goals: int, starts_per_goal: int, min_rho: float, max_rho: float, seed: int = 0
) -> Pairs:
    """Start/goal frame pairs: up to ``starts_per_goal`` starts ``min_rho..max_rho`` m from each goal, same world."""
    rng = np.random.default_rng(seed)
    xy = np.stack([gt["x"], gt["y"]], 1)
    n = len(xy)
    start, goal = [], []
    for g in rng.permutation(n):
        d = np.hypot(*(xy - xy[g]).T)
        ok = np.nonzero((d >= min_rho) & (d <= max_rho) & (gt["world_id"] == gt["world_id"][g]))[0]
        if len(ok) < starts_per_goal // 2:
            continue
        pick = rng.choice(ok, size=min(starts_per_goal, len(ok)), replace=False)
        start += pick.tolist()
        goal += [g] * len(pick)
        if len(set(goal)) >= goals:
            break
    return _make_pairs(gt, start, goal)


def _make_pairs(gt: Mapping[str, np.ndarray], start: list[int], goal: list[int]) -> Pairs:
    s, gl = np.asarray(start, dtype=np.int64), np.asarray(goal, dtype=np.int64)
    xy = np.stack([gt["x"], gt["y"]], 1)
    vec = relative_goal(gt["x"][s], gt["y"][s], gt["yaw"][s], gt["x"][gl], gt["y"][gl])
    return Pairs(s, gl, np.asarray(gt["world_id"])[gl], xy[s], xy[gl], vec, vec[:, 2].astype(np.float64))


class SynthWorlds:
    """The worlds of a ``revind synth`` output, each loaded once (with it the oracle graphs it caches)."""

    def __init__(self, synth_dir: Path) -> None:
        from datatools.synth.output import SynthOutput

        output = SynthOutput.load(synth_dir)
        self.files = output.world_paths()
        self.hfov_deg: float | None = output.hfov_deg
        """The camera's horizontal field of view (None where synth.json does not record it)."""
        self._loaded: dict[str, Any] = {}

    def __getitem__(self, world_id: str) -> Any:
        if world_id not in self._loaded:
            from datatools.synth.world import World

            self._loaded[world_id] = World.load(self.files[world_id])
        return self._loaded[world_id]


def _search_limit(max_rho: float) -> float:
    """A cost (in steps) beyond any pair's optimal path: per-step costs are <= 1, paths < 3x rho."""
    return 3.0 * max_rho / _nominal_step() + 10.0


def sample_detour_pairs(
    synth_dir: Path,
    gt: Mapping[str, np.ndarray],
    wanted: int,
    min_rho: float,
    max_rho: float,
    max_goals: int = 4000,
    per_goal: int = 10,
    seed: int = 1,
    progress: bool = False,
    worlds: SynthWorlds | None = None,
) -> tuple[Pairs, int]:
    """Pairs whose oracle distance path is >= DETOUR_RATIO x the straight line (and the goals searched)."""
    from datatools.synth.oracle import cost_to_go

    rng = np.random.default_rng(seed)
    xy = np.stack([gt["x"], gt["y"]], 1)
    worlds = worlds if worlds is not None else SynthWorlds(synth_dir)
    start: list[int] = []
    goal: list[int] = []
    searched = 0
    bar = tqdm(total=wanted, desc="detour pairs", disable=not progress)
    for g in rng.permutation(len(xy))[:max_goals]:
        if len(start) >= wanted:
            break
        d = np.hypot(*(xy - xy[g]).T)
        near = np.nonzero((d >= min_rho) & (d <= max_rho) & (gt["world_id"] == gt["world_id"][g]))[0]
        if len(near) == 0:
            continue
        world = worlds[str(gt["world_id"][g])]
        searched += 1
        try:
            field = cost_to_go(world, xy[g], PAPER_REWARDS[DISTANCE].terrain, limit=_search_limit(max_rho))
        except SynthInputError:  # a goal frame in collision, off the free space
            continue
        rc = world.world_to_cell(xy[near])
        path_m = field[rc[:, 0], rc[:, 1]] * _nominal_step()
        ok = near[np.isfinite(path_m) & (path_m >= DETOUR_RATIO * d[near])]
        if len(ok):
            pick = rng.choice(ok, size=min(per_goal, len(ok), wanted - len(start)), replace=False)
            start += pick.tolist()
            goal += [int(g)] * len(pick)
            bar.update(len(pick))
    bar.close()
    return _make_pairs(gt, start, goal), searched


def start_terrain_reference(pairs: Pairs, terrain_reward: Mapping[str, float], worlds: SynthWorlds) -> np.ndarray:
    """ρ times the oracle's per-step cost at each pair's start cell (see the module docstring)."""
    from datatools.synth.oracle import reward_raster

    out = np.full(len(pairs.start), np.nan)
    for world_id in np.unique(pairs.world):
        sel = np.nonzero(pairs.world == world_id)[0]
        world = worlds[str(world_id)]
        rc = world.world_to_cell(pairs.start_xy[sel])
        rows = np.clip(rc[:, 0], 0, world.shape[0] - 1)
        cols = np.clip(rc[:, 1], 0, world.shape[1] - 1)
        out[sel] = -reward_raster(world, terrain_reward)[rows, cols] * pairs.rho[sel]
    return out


def oracle_costs(
    synth_dir: Path,
    pairs: Pairs,
    terrain_reward: Mapping[str, float],
    progress: bool = False,
    limit: float = np.inf,
    worlds: SynthWorlds | None = None,
) -> np.ndarray:
    """Optimal cost from each pair's start to its goal on the true raster (one Dijkstra per goal)."""
    from datatools.synth.oracle import cost_to_go

    worlds = worlds if worlds is not None else SynthWorlds(synth_dir)
    out = np.full(len(pairs.start), np.inf)
    goals = np.unique(pairs.goal)
    for g in tqdm(goals, desc="oracle", disable=not progress):
        sel = np.nonzero(pairs.goal == g)[0]
        world = worlds[str(pairs.world[sel[0]])]
        field = cost_to_go(world, pairs.goal_xy[sel[0]], terrain_reward, limit=limit)
        rc = world.world_to_cell(pairs.start_xy[sel])
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < field.shape[0]) & (rc[:, 1] >= 0) & (rc[:, 1] < field.shape[1])
        vals = np.full(len(sel), np.inf)
        vals[inside] = field[rc[inside, 0], rc[inside, 1]]
        out[sel] = vals
    return out


@dataclass(frozen=True)
class ValueEvalConfig:
    """How the value evaluation draws its pairs of start and goal frames."""

    goals: int = 40
    """Goal frames of the random pairs."""
    starts_per_goal: int = 60
    """Start frames drawn per goal."""
    min_rho: float = 1.0
    """Smallest straight-line distance from a start to its goal (metres)."""
    max_rho: float | None = None
    """Largest such distance (metres); none: the run's 99th-percentile training ρ."""
    detour_pairs: int = 300
    """Size of the set of pairs whose true path detours (at least 1.3x the straight line)."""
    detour_goals: int = 4000
    """At most this many goals searched for them."""
    seed: int = 0
    """Seed of the random pairs (the detour set uses ``seed + 1``)."""


def _oracle_rewards_for(run: TrainedRun, rewards: Mapping[str, str] | None) -> Mapping[str, str]:
    """Head -> oracle reward name, checked; by default every head named like an oracle reward."""
    if rewards is None:
        return {h: h for h in run.head_names if h in PAPER_REWARDS}
    for head, oracle in rewards.items():
        if head not in run.head_names:
            raise RunError(f"no head {head!r}", path=run.run_dir, field="reward")
        if oracle not in PAPER_REWARDS:
            raise TrainingInputError(
                f"unknown oracle reward {oracle!r}", field="reward", hint=f"one of {sorted(PAPER_REWARDS)}"
            )
    return rewards


def _random_set_scores(
    neg_v: np.ndarray, cost: np.ndarray, path_m: np.ndarray, pairs: Pairs, oracle: str, worlds: SynthWorlds
) -> dict[str, Any]:
    """Scores on the random pairs, their detour subset and the start-terrain reference."""
    rho = pairs.rho
    ok = np.isfinite(cost) & np.isfinite(path_m)
    detour = ok & (path_m >= DETOUR_RATIO * rho)
    reference = start_terrain_reference(pairs, PAPER_REWARDS[oracle].terrain, worlds)
    priced = ok.any() and np.ptp(reference[ok] / rho[ok]) > 0  # not where cost is uniform
    reference_partial = partial_spearman(reference[ok], cost[ok], rho[ok]) if priced else float("nan")
    return {
        "pairs": int(ok.sum()),
        "spearman_neg_v": spearman(neg_v[ok], cost[ok]),
        "spearman_rho": spearman(rho[ok], cost[ok]),
        "partial_spearman_given_rho": partial_spearman(neg_v[ok], cost[ok], rho[ok]),
        "detour_pairs": int(detour.sum()),
        "detour_spearman_neg_v": spearman(neg_v[detour], cost[detour]),
        "detour_spearman_rho": spearman(rho[detour], cost[detour]),
        "within_rho_bins_spearman": within_bins_spearman(neg_v[ok], cost[ok], rho[ok]),
        "start_terrain_partial_given_rho": reference_partial,
    }


def _detour_set_scores(
    neg_v: np.ndarray, cost: np.ndarray, path_m: np.ndarray, pairs: Pairs, hfov_deg: float | None
) -> dict[str, Any]:
    """Scores on the detour set, and on its pairs whose goal is in view where the camera is known."""
    rho = pairs.rho
    ok = np.isfinite(cost) & np.isfinite(path_m)
    out: dict[str, Any] = {
        "detour_set_pairs": int(ok.sum()),
        "detour_set_spearman_neg_v": spearman(neg_v[ok], cost[ok]),
        "detour_set_spearman_rho": spearman(rho[ok], cost[ok]),
        "detour_set_partial_given_rho": partial_spearman(neg_v[ok], cost[ok], rho[ok]),
    }
    if hfov_deg is not None:
        seen = ok & goal_in_view(pairs.goal_vec, hfov_deg)
        out.update(
            {
                "detour_set_in_view_pairs": int(seen.sum()),
                "detour_set_in_view_spearman_neg_v": spearman(neg_v[seen], cost[seen]),
                "detour_set_in_view_spearman_rho": spearman(rho[seen], cost[seen]),
            }
        )
    return out


def _neg_values(run: TrainedRun, features: np.ndarray, pairs: Pairs, head: str) -> np.ndarray:
    """−V(s, g) of each pair under ``head``; ``features`` is row-aligned with ``pairs.start``."""
    return -run.value(features, pairs.goal_vec, head) if len(pairs.start) else np.zeros(0)


def evaluate_values(
    run: TrainedRun,
    dataset: Dataset,
    synth_dir: str | Path,
    rewards: Mapping[str, str] | None = None,
    config: ValueEvalConfig | None = None,
    *,
    progress: bool = False,
) -> dict[str, Any]:
    """The Spearman report of ``run`` on the held-out frames of ``dataset`` (see the module docstring).

    ``rewards`` maps a head name to an oracle reward name (``distance``, ``grass``, ``sunny``); by default
    every head whose name is one of those.
    """
    config = config if config is not None else ValueEvalConfig()
    synth_dir = Path(synth_dir)
    rewards = _oracle_rewards_for(run, rewards)
    gt = ground_truth_for(dataset, synth_dir)
    min_rho = config.min_rho
    max_rho = float(config.max_rho if config.max_rho is not None else run.max_training_rho)
    limit = _search_limit(max_rho)
    pairs = sample_frame_pairs(gt, config.goals, config.starts_per_goal, min_rho, max_rho, config.seed)
    worlds = SynthWorlds(synth_dir)
    detour_set, searched = sample_detour_pairs(
        synth_dir,
        gt,
        config.detour_pairs,
        min_rho,
        max_rho,
        max_goals=config.detour_goals,
        seed=config.seed + 1,
        progress=progress,
        worlds=worlds,
    )
    frames = frames_for(dataset, run.image_size, progress=progress)
    rows = np.unique(np.concatenate([pairs.start, detour_set.start]))
    feats = run.encode(np.asarray(frames[rows]))
    row_of = {int(r): i for i, r in enumerate(rows)}
    report: dict[str, Any] = {
        "pairs": int(len(pairs.start)),
        "goals": int(len(np.unique(pairs.goal))),
        "rho_range_m": [min_rho, max_rho],
        "detour_set": {"pairs": int(len(detour_set.start)), "goals_searched": searched, "ratio": DETOUR_RATIO},
        "heads": {},
    }
    sets = {"random": pairs, "detour": detour_set}
    distance = {
        name: oracle_costs(synth_dir, ps, PAPER_REWARDS[DISTANCE].terrain, progress, limit=limit, worlds=worlds)
        for name, ps in sets.items()
    }
    features = {
        name: feats[[row_of[int(r)] for r in ps.start]] if len(ps.start) else feats[:0] for name, ps in sets.items()
    }
    for head, oracle in rewards.items():
        out: dict[str, Any] = {"oracle": oracle}
        for name, ps in sets.items():
            cost = distance[name]
            if oracle != DISTANCE:
                cost = oracle_costs(synth_dir, ps, PAPER_REWARDS[oracle].terrain, progress, limit=limit, worlds=worlds)
            path_m = distance[name] * _nominal_step()
            neg_v = _neg_values(run, features[name], ps, head)
            if name == "random":
                out.update(_random_set_scores(neg_v, cost, path_m, ps, oracle, worlds))
            else:
                out.update(_detour_set_scores(neg_v, cost, path_m, ps, worlds.hfov_deg))
        report["heads"][head] = out
    report["distance_head_is"] = DISTANCE
    return report


def _nominal_step() -> float:
    from datatools.synth.oracle import NOMINAL_STEP_M

    return NOMINAL_STEP_M


def format_report(report: dict[str, Any]) -> str:
    lines = [
        f"{report['pairs']} pairs ({report['goals']} goals), rho {report['rho_range_m'][0]:.1f}.."
        f"{report['rho_range_m'][1]:.1f} m"
    ]
    lines.append(
        f"{'head':<10} {'oracle':<8} {'-V':>6} {'rho':>6} {'partial':>8} {'detour -V':>10} "
        f"{'detour rho':>10} {'in-bin -V':>10} {'start terrain':>13}"
    )
    for head, h in report["heads"].items():
        lines.append(
            f"{head:<10} {h['oracle']:<8} {h['spearman_neg_v']:6.3f} {h['spearman_rho']:6.3f} "
            f"{h['partial_spearman_given_rho']:8.3f} {h['detour_spearman_neg_v']:10.3f} "
            f"{h['detour_spearman_rho']:10.3f} {h['within_rho_bins_spearman']:10.3f} "
            f"{h['start_terrain_partial_given_rho']:13.3f}   "
            f"(detour pairs {h['detour_pairs']})"
        )
    d = report.get("detour_set")
    if d:
        lines.append(
            f"detour set: {d['pairs']} pairs whose oracle path is >= {d['ratio']}x the straight line "
            f"(from {d['goals_searched']} goals searched)"
        )
        lines.append(
            f"{'head':<10} {'oracle':<8} {'-V':>6} {'rho':>6} {'partial':>8} {'in-view -V':>11} {'in-view rho':>11}"
        )
        for head, h in report["heads"].items():
            row = (
                f"{head:<10} {h['oracle']:<8} {h['detour_set_spearman_neg_v']:6.3f} "
                f"{h['detour_set_spearman_rho']:6.3f} {h['detour_set_partial_given_rho']:8.3f}"
            )
            if "detour_set_in_view_pairs" in h:
                row += (
                    f" {h['detour_set_in_view_spearman_neg_v']:11.3f} {h['detour_set_in_view_spearman_rho']:11.3f}"
                    f"   (goal in view on {h['detour_set_in_view_pairs']} pairs)"
                )
            lines.append(row)
    return "\n".join(lines)
