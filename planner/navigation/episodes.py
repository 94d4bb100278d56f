"""Episodes and their scores: start/goal pairs per distance bin, summaries, and open-loop route truth."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from datatools.paper_rewards import DISTANCE
from planner.graph.errors import QueryError
from planner.graph.search import Planner

DISTANCE_BINS_M = ((0.0, 50.0), (50.0, 150.0), (150.0, 500.0))


def sample_pairs(
    planner: Planner, count: int, rng: np.random.Generator, bins: tuple[tuple[float, float], ...] = DISTANCE_BINS_M
) -> list[tuple[int, int]]:
    """Start/goal node pairs, spread evenly over the distance bins (straight-line GPS distance)."""
    g = planner.graph
    pairs: list[tuple[int, int]] = []
    per_bin = [count // len(bins) + (1 if i < count % len(bins) else 0) for i in range(len(bins))]
    for (lo, hi), want in zip(bins, per_bin, strict=True):
        tries = 0
        found = 0
        while found < want and tries < 200 * max(want, 1):
            tries += 1
            a, b = (int(v) for v in rng.integers(0, g.num_nodes, 2))
            d = math.hypot(g.east[a] - g.east[b], g.north[a] - g.north[b])
            if lo <= d < hi and a != b:
                pairs.append((a, b))
                found += 1
    return pairs


def _finite_mean(values: list[float]) -> float | None:
    """Mean of the finite values (an episode that never moved has no fractions); None if there are none."""
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if finite else None


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def connected_pairs(
    graph: Any,
    rewards: list[str],
    count: int,
    rng: np.random.Generator,
    bins: tuple[tuple[float, float], ...] = DISTANCE_BINS_M,
) -> list[tuple[int, int]]:
    """Start/goal node pairs spread evenly over the straight-line distance bins, each with a route in every
    reward's graph.

    Recorded traversals are one-way drives, so a pair of random nodes often has no directed route at all;
    a user plans between places the map connects. Pairs are drawn from the largest set of nodes that every
    reward's graph connects both ways (strongly connected components, intersected).
    """
    from scipy.sparse.csgraph import connected_components

    labels = []
    for reward in rewards:
        _, comp = connected_components(graph.reward_graph(reward).csr, directed=True, connection="strong")
        labels.append(comp)
    joint = np.unique(np.stack(labels, axis=1), axis=0, return_inverse=True)[1].ravel()
    nodes = np.nonzero(joint == np.bincount(joint).argmax())[0]
    per_bin = [count // len(bins) + (1 if i < count % len(bins) else 0) for i in range(len(bins))]
    pairs: list[tuple[int, int]] = []
    for (lo, hi), want in zip(bins, per_bin, strict=True):
        found = 0
        for _ in range(400 * max(want, 1)):
            if found >= want:
                break
            a, b = (int(v) for v in rng.choice(nodes, 2))
            dist = float(np.hypot(graph.east[a] - graph.east[b], graph.north[a] - graph.north[b]))
            if a != b and lo <= dist < hi:
                pairs.append((a, b))
                found += 1
    return pairs


def bin_name(lo: float, hi: float) -> str:
    return f"{lo:.0f}-{hi:.0f} m"


def _rates(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    return {
        "episodes": n,
        "success_rate": sum(bool(x["success"]) for x in rows) / n if n else None,
        "collision_rate": sum(x.get("collisions", 0) > 0 for x in rows) / n if n else None,
        "spl": _finite_mean([x.get("spl", math.nan) for x in rows]) if n else None,
        "mean_grass_fraction": _finite_mean([x["grass_fraction"] for x in rows]),
        "mean_sun_fraction": _finite_mean([x["sun_fraction"] for x in rows]),
    }


def summarize(results: list[dict[str, Any]], bins: tuple[tuple[float, float], ...] = DISTANCE_BINS_M) -> dict[str, Any]:
    """Per reward: success, collision rate, SPL and true grass/sun fractions, overall and per distance bin
    (straight-line distance), plus localization error, edges removed and control steps per second."""
    out: dict[str, Any] = {}
    for r in sorted({x["reward"] for x in results}):
        rows = [x for x in results if x["reward"] == r]
        per_bin = {bin_name(lo, hi): _rates([x for x in rows if lo <= x["straight_line_m"] < hi]) for lo, hi in bins}
        errors = [e for x in rows for e in x.get("localization_error_m", []) if math.isfinite(e)]
        node_errors = [e for x in rows for e in x.get("localization_error_nodes", [])]
        map_errors = [e for x in rows for e in x.get("map_localization_error_m", []) if math.isfinite(e)]
        seconds = sum(x.get("seconds", 0.0) for x in rows)
        out[r] = {
            **_rates(rows),
            "bins": per_bin,
            "localization_error_m": _percentiles(errors),
            "localization_error_nodes": _percentiles(node_errors),
            "map_localization_error_m": _percentiles(map_errors),
            "edges_removed_per_episode": float(np.mean([x.get("edges_removed", 0) for x in rows])) if rows else None,
            "control_steps_per_s": sum(x["steps"] for x in rows) / seconds if seconds > 0 else None,
        }
    return out


def _percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p95": None}
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95))}


def reward_after_driving(results: list[dict[str, Any]], baseline: str = DISTANCE) -> dict[str, Any]:
    """Per reward: on the pairs where both it and ``baseline`` succeeded, the mean driven grass and sun
    fractions minus the baseline's (does the reward still show once the route is driven?)."""
    ok: dict[tuple[int, int], dict[str, dict[str, Any]]] = {}
    for x in results:
        if x["success"]:
            ok.setdefault((x["start_node"], x["goal_node"]), {})[x["reward"]] = x
    out: dict[str, Any] = {}
    for reward in sorted({x["reward"] for x in results} - {baseline}):
        both = [p for p in ok.values() if reward in p and baseline in p]
        out[reward] = {
            "pairs": len(both),
            "grass_gain": float(np.mean([p[reward]["grass_fraction"] - p[baseline]["grass_fraction"] for p in both]))
            if both
            else None,
            "sun_gain": float(np.mean([p[reward]["sun_fraction"] - p[baseline]["sun_fraction"] for p in both]))
            if both
            else None,
        }
    return out


def planned_route_truth(
    planner: Planner,
    world: Any,
    pairs: list[tuple[int, int]],
    rewards: list[str],
    node_xy: np.ndarray | None = None,
) -> list[dict[str, Any]]:
    """Open loop: the true grass and sun fractions of each reward's planned route.

    A route is measured along the polyline through the true world positions of its nodes' frames when
    ``node_xy`` (N, 2) has them (the ground truth of a synthetic world), else along its GPS waypoints,
    which carry the fixes' noise and bias (metres: enough to move a route off a 3 m footpath).
    """
    from datatools.synth.oracle import path_stats

    g = planner.graph
    rows: list[dict[str, Any]] = []
    for a, b in pairs:
        straight = math.hypot(g.east[a] - g.east[b], g.north[a] - g.north[b])
        for reward in rewards:
            row: dict[str, Any] = {"start_node": a, "goal_node": b, "reward": reward, "straight_line_m": straight}
            try:
                plan = planner.plan((g.lat[a], g.lon[a]), (g.lat[b], g.lon[b]), reward=reward)
            except QueryError as err:
                rows.append({**row, "planned": False, "error": err.one_line()})
                continue
            xy = node_xy[np.asarray(plan.node_path)] if node_xy is not None else None
            if xy is None or not np.isfinite(xy).all():
                xy = world.latlon_to_world(np.array([[w.lat, w.lon] for w in plan.waypoints]))
            length, grass, sunny = path_stats(world, xy)
            rows.append(
                {
                    **row,
                    "planned": True,
                    "route_length_m": length,
                    "grass_fraction": min(grass, 1.0),
                    "sun_fraction": min(sunny, 1.0),
                    "total_cost": plan.total_cost,
                    "nodes": len(plan.node_path),
                }
            )
    return rows


def compare_routes(rows: list[dict[str, Any]], baseline: str = DISTANCE) -> dict[str, Any]:
    """Per reward: mean true fractions, and the mean gain over the baseline's route on the same pairs."""
    by_pair: dict[tuple[int, int], dict[str, dict[str, Any]]] = {}
    for r in rows:
        if r.get("planned"):
            by_pair.setdefault((r["start_node"], r["goal_node"]), {})[r["reward"]] = r
    out: dict[str, Any] = {}
    for reward in sorted({r["reward"] for r in rows}):
        both = [p for p in by_pair.values() if reward in p and baseline in p]
        mine = [p[reward] for p in by_pair.values() if reward in p]
        out[reward] = {
            "pairs": len(mine),
            "mean_grass_fraction": float(np.mean([m["grass_fraction"] for m in mine])) if mine else None,
            "mean_sun_fraction": float(np.mean([m["sun_fraction"] for m in mine])) if mine else None,
            "mean_length_m": float(np.mean([m["route_length_m"] for m in mine])) if mine else None,
            f"grass_gain_over_{baseline}": float(
                np.mean([p[reward]["grass_fraction"] - p[baseline]["grass_fraction"] for p in both])
            )
            if both
            else None,
            f"sun_gain_over_{baseline}": float(
                np.mean([p[reward]["sun_fraction"] - p[baseline]["sun_fraction"] for p in both])
            )
            if both
            else None,
        }
    return out
