"""``log_graphs``: one recording of graph directories with the routes of the planned pairs (its content
and layout: :mod:`planner.viz`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from datatools.errors import InputError
from datatools.viz import (
    entity_part,
    fit_map_zoom,
    recording_file,
)
from planner.graph.plan import DEFAULT_MAX_JOIN_M
from planner.graph.storage import Graph, load_graph
from planner.viz.layout import MAP_PANEL_PX, MapScale, graphs_blueprint
from planner.viz.log import cost_scale, edge_cost_per_step, graph_view_bounds, log_graph, log_routes
from planner.viz.overhead import log_overhead, overhead_map
from planner.viz.provenance import resolve_worlds
from planner.viz.routes import LatLon, RouteSummary, add_true_fractions, plan_routes, routes_table


@dataclass
class GraphRecordingSummary:
    path: Path
    graphs: list[str]
    rewards: dict[str, list[str]]
    edges: dict[str, dict[str, int]]
    routes: list[RouteSummary]

    def table(self) -> str:
        return routes_table(self.routes)


def _graph_keys(graphs: Sequence[Graph]) -> list[str]:
    keys: list[str] = []
    for g in graphs:
        base = entity_part(g.name)
        key, n = base, 2
        while key in keys:
            key, n = f"{base}_{n}", n + 1
        keys.append(key)
    return keys


def log_graphs(
    graph_dirs: Sequence[str | Path],
    path_rrd: str | Path,
    *,
    plans: Sequence[tuple[LatLon, LatLon]] = (),
    rewards: Sequence[str] | None = None,
    world: Any | str | Path | None = "auto",
    max_join_m: float = DEFAULT_MAX_JOIN_M,
    overwrite: bool = False,
) -> GraphRecordingSummary:
    """Write a recording of graph directories, with the routes of ``plans`` (start, goal lat/lon pairs)
    under each reward drawn side by side. ``world``: a synthetic ``World`` or its .npz, for every graph;
    ``"auto"`` (default): each graph's own world where it was built from ``revind synth`` data
    (:func:`find_world_file`); None: none. A world adds the overhead map with the routes on it and the
    routes' true grass/sunny fractions. ``rewards``: the graphs' rewards to show (default all)."""
    if not graph_dirs:
        raise InputError("no graph directory given", field="GRAPH_DIR")
    graphs = [load_graph(p) for p in graph_dirs]
    keys = _graph_keys(graphs)
    all_rewards: list[str] = []
    for g in graphs:
        all_rewards += [r for r in g.rewards if r not in all_rewards]
    shown = list(rewards) if rewards else all_rewards
    for r in shown:
        if not any(r in g.rewards for g in graphs):
            raise InputError(f"no graph has reward {r!r} (have: {', '.join(all_rewards)})", field="--reward")
    worlds, node_xy = resolve_worlds(graphs, world)
    routes: list[RouteSummary] = []
    edges: dict[str, dict[str, int]] = {}
    reward_map: dict[str, list[str]] = {}
    overheads = {id(w): overhead_map(w) for w in worlds if w is not None}
    world_keys = [k for k, w in zip(keys, worlds, strict=True) if w is not None]
    scales: dict[str, MapScale] = {}
    for reward in shown:
        costs = [edge_cost_per_step(g, reward)[2] for g in graphs if reward in g.rewards]
        lo, hi = cost_scale(np.concatenate(costs))
        with_reward = [g for g in graphs if reward in g.rewards]
        zoom = fit_map_zoom(
            np.concatenate([g.lat for g in with_reward]), np.concatenate([g.lon for g in with_reward]), MAP_PANEL_PX
        )
        scales[reward] = MapScale(lo, hi, zoom)
    bounds = {k: graph_view_bounds(g) for k, g in zip(keys, graphs, strict=True)}
    with recording_file(path_rrd, overwrite=overwrite) as rec:
        rec.send_blueprint(graphs_blueprint(keys, shown, world_keys, bool(plans), scales, bounds))
        for g, key, g_world, g_xy in zip(graphs, keys, worlds, node_xy, strict=True):
            g_rewards = [r for r in shown if r in g.rewards]
            reward_map[key] = g_rewards
            edges[key] = log_graph(rec, g, key, g_rewards)
            g_routes = plan_routes(g, plans, g_rewards, max_join_m=max_join_m) if plans else []
            for route in g_routes:
                route.graph = key  # two graph directories may share a name; their keys differ
            log_routes(rec, key, g_routes, g_rewards)
            if g_world is not None:
                add_true_fractions(g_routes, g_world, g_xy)
                log_overhead(rec, overheads[id(g_world)], g_world, key, g_routes, g_rewards)
            routes += g_routes
        if routes:
            rec.log("routes", rr.TextDocument(routes_table(routes), media_type="text/markdown"), static=True)
    return GraphRecordingSummary(Path(path_rrd), keys, reward_map, edges, routes)
