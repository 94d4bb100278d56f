"""Search over a loaded graph: join the start and the goal, Dijkstra over the reward's CSR, the answer.

The start joins from lat/lon + heading + image by the value function (UpdateGraph: edges start->node
where the distance head says d < tau, within the candidate radius, costed like the graph's own edges),
or without an image snaps to the nearest node; the goal snaps to the nearest node by GPS. Dijkstra is
scipy's compiled one on the stored CSR (one call per query; with an image the start is one extra row).
"""

from __future__ import annotations

import math
from collections.abc import Collection
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from datatools.paper_rewards import DISTANCE
from planner.geometry import relative_goal
from planner.graph.config import SearchConfig
from planner.graph.errors import NoRouteError, QueryError
from planner.graph.model import ValueModel, edge_costs
from planner.graph.plan import Join, Plan, Waypoint
from planner.graph.provenance import load_model_for
from planner.graph.storage import Graph, RewardGraph, load_graph


def check_latlon(lat: float, lon: float, what: str) -> None:
    if not (isinstance(lat, int | float) and isinstance(lon, int | float)):
        raise QueryError("latitude and longitude must be numbers", field=what)
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise QueryError("latitude and longitude must be finite", field=what)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise QueryError(f"({lat}, {lon}) is not a latitude in [-90, 90] and a longitude in [-180, 180]", field=what)


def shortest_path(csr: sp.csr_matrix, source: int, target: int) -> tuple[list[int], float]:
    """Node path and cost from ``source`` to ``target``; ([], inf) when unreachable."""
    dist, pred = dijkstra(csr, directed=True, indices=source, return_predecessors=True)
    if not np.isfinite(dist[target]):
        return [], math.inf
    path = [target]
    while path[-1] != source:
        path.append(int(pred[path[-1]]))
    path.reverse()
    return path, float(dist[target])


def without_edges(csr: sp.csr_matrix, edges: Collection[tuple[int, int]]) -> sp.csr_matrix:
    """A copy of ``csr`` without the directed edges ``(u, v)`` in ``edges`` (absent ones are ignored)."""
    if not edges:
        return csr
    out = csr.copy()
    for u, v in edges:
        lo, hi = out.indptr[u], out.indptr[u + 1]
        hit = np.flatnonzero(out.indices[lo:hi] == v)
        out.data[lo + hit] = 0.0
    out.eliminate_zeros()
    return out


def with_extra_source(csr: sp.csr_matrix, targets: np.ndarray, costs: np.ndarray) -> sp.csr_matrix:
    """``csr`` plus one node (index n) with edges to ``targets``; nothing points back to it."""
    n = csr.shape[0]
    order = np.argsort(targets, kind="stable")
    indptr = np.r_[csr.indptr, csr.indptr[-1] + len(targets)]
    indices = np.r_[csr.indices, targets[order].astype(csr.indices.dtype)]
    data = np.r_[csr.data, costs[order]]
    return sp.csr_matrix((data, indices, indptr), shape=(n + 1, n + 1))


class Planner:
    """Answers plan queries on one loaded graph; ``model`` (the graph's run) is needed only for images."""

    def __init__(self, graph: Graph, model: ValueModel | None = None, config: SearchConfig | None = None) -> None:
        self.graph = graph
        self.model = model
        self.config = config or SearchConfig()
        _ = graph.tree  # build the spatial index once, not on the first query

    @classmethod
    def from_graph_dir(
        cls,
        path: str | Path,
        *,
        model: ValueModel | None = None,
        load_run: bool = True,
        config: SearchConfig | None = None,
        features: bool = False,
    ) -> Planner:
        """A planner on ``GRAPH_DIR``: the graph, and ``model`` or else (with ``load_run``) the run it was
        built with (:func:`load_model_for`); without either, GPS-only plans."""
        graph = load_graph(path, features=features)
        if model is None and load_run:
            model = load_model_for(graph)
        return cls(graph, model, config)

    # -- joining
    def nearest(self, east: float, north: float, what: str) -> tuple[int, float]:
        dist, node = self.graph.tree.query([east, north])
        if not dist <= self.config.max_join_m:
            raise QueryError(
                f"{dist:.0f} m from the nearest graph node (limit {self.config.max_join_m:.0f} m)",
                field=what,
                hint="the position is outside the area the graph covers",
            )
        return int(node), float(dist)

    def start_edges(
        self, east: float, north: float, heading: float, image: Any, reward: str
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """UpdateGraph: nodes the start reaches by V (d < tau within the radius), their costs and d."""
        model = self.model
        if model is None:
            raise QueryError(
                "this graph's trained run is not loaded, so a start image cannot be used",
                field="start.image",
                hint="send the start without an image (it snaps to the nearest node) or load the run",
            )
        th = self.graph.meta.thresholds
        near = np.asarray(self.graph.tree.query_ball_point([east, north], th.radius_m), dtype=np.int64)
        if near.size == 0:
            return near, np.zeros(0), np.zeros(0)
        if isinstance(image, bytes | bytearray):
            try:
                frames = model.preprocess([bytes(image)])
            except Exception as err:  # noqa: BLE001 - any decoder failure is the caller's image
                raise QueryError(f"the image does not decode as a JPEG ({err})", field="start.image") from err
        else:
            frames = model.preprocess_bgr([image])
        feats = np.asarray(model.encode(frames), dtype=np.float32)
        goals = relative_goal(east, north, heading, self.graph.east[near], self.graph.north[near])
        rep = np.repeat(feats, len(near), axis=0)
        d = np.asarray(model.steps(rep, goals), dtype=np.float64)
        ok = d < th.tau_steps
        near, d, goals, rep = near[ok], d[ok], goals[ok], rep[ok]
        if near.size == 0:
            return near, d, d
        v_dist = model.distance_value(rep, goals)
        v_r = None if reward == DISTANCE else model.value(rep, goals, reward)
        k_min = float(self.graph.meta.k_min[reward])
        return near, edge_costs(d, v_r, v_dist, k_min, self.graph.meta.edge_cost), d

    # -- the query
    def plan(
        self,
        start: tuple[float, float],
        goal: tuple[float, float],
        *,
        reward: str | None = None,
        heading: float | None = None,
        image: bytes | np.ndarray | None = None,
        start_node: int | None = None,
        exclude: Collection[tuple[int, int]] = (),
    ) -> Plan:
        """Route from ``start`` (lat, lon) to ``goal`` (lat, lon) under ``reward`` (default: the first).

        ``start_node`` starts the route at that node instead of joining the start position; ``exclude``
        lists directed edges ``(u, v)`` the route may not use (edges found undrivable).
        """
        check_latlon(*start, "start")
        check_latlon(*goal, "goal")
        if heading is not None and not math.isfinite(heading):
            raise QueryError("heading must be finite (radians, ENU, counter-clockwise from east)", field="heading")
        rg = self.graph.reward_graph(reward)
        csr = without_edges(rg.csr, exclude)
        se, sn = (float(v) for v in self.graph.to_en(start[0], start[1]))
        ge, gn = (float(v) for v in self.graph.to_en(goal[0], goal[1]))
        goal_node, goal_dist = self.nearest(ge, gn, "goal")
        goal_join = Join("nearest", goal_node, goal_dist)
        start_costs: dict[int, tuple[float, float]] = {}
        join: Join | None = None
        note = ""
        if start_node is not None:
            if not 0 <= start_node < self.graph.num_nodes:
                raise QueryError(f"no node {start_node} in this graph", field="start_node")
            dist = float(np.hypot(self.graph.east[start_node] - se, self.graph.north[start_node] - sn))
            join = Join("node", int(start_node), dist)
            path, total = shortest_path(csr, int(start_node), goal_node)
            if not path:
                raise NoRouteError("no route from the start node to the goal node on this graph", field="goal")
        elif image is not None:
            if heading is None:
                raise QueryError("a start image needs the start heading", field="start.heading")
            targets, costs, d = self.start_edges(se, sn, heading, image, rg.name)
            if targets.size:
                path, total = shortest_path(with_extra_source(csr, targets, costs), self.graph.num_nodes, goal_node)
                if not path:
                    raise NoRouteError("no route from the start to the goal on this graph", field="goal")
                path = path[1:]
                start_costs = {int(t): (float(c), float(dd)) for t, c, dd in zip(targets, costs, d, strict=True)}
                first = path[0]
                dist0 = float(np.hypot(self.graph.east[first] - se, self.graph.north[first] - sn))
                join = Join("image", first, dist0, edges=int(targets.size))
            else:
                note = "the value function accepted no start edge (d >= tau everywhere): snapped instead"
        if join is None:
            node, dist = self.nearest(se, sn, "start")
            path, total = shortest_path(csr, node, goal_node)
            if not path:
                raise NoRouteError("no route from the start node to the goal node on this graph", field="goal")
            join = Join("nearest", node, dist, note=note)
        return self._answer(rg, path, total, join, goal_join, (se, sn), start_costs)

    def _answer(
        self,
        rg: RewardGraph,
        path: list[int],
        total: float,
        start: Join,
        goal: Join,
        start_en: tuple[float, float],
        start_costs: dict[int, tuple[float, float]],
    ) -> Plan:
        g = self.graph
        costs: list[float] = []
        kinds: list[str] = []
        if start.method == "image":
            costs.append(start_costs[path[0]][0])
            kinds.append("start")
        k = rg.edge_indices(np.asarray(path[:-1]), np.asarray(path[1:]))
        costs += rg.csr.data[k].tolist()
        kinds += ["learned" if x else "temporal" for x in rg.kind[k].tolist()]
        se, sn = start_en
        pts: list[Waypoint] = []
        if start.method == "image":
            lat, lon = g.to_latlon(se, sn)
            pts.append(Waypoint(-1, float(lat), float(lon), se, sn, 0.0, 0.0))
        for node in path:
            e, n = float(g.east[node]), float(g.north[node])
            pts.append(Waypoint(node, float(g.lat[node]), float(g.lon[node]), e, n, e - se, n - sn))
        en = np.array([[w.east, w.north] for w in pts])
        length = float(np.hypot(*np.diff(en, axis=0).T).sum()) if len(pts) > 1 else 0.0
        return Plan(
            graph=g.name,
            reward=rg.name,
            node_path=[int(p) for p in path],
            waypoints=pts,
            edge_costs=costs,
            edge_kinds=kinds,
            total_cost=float(total),
            predicted_utility=-float(total),
            edge_cost_mode=g.meta.edge_cost,
            start=start,
            goal=goal,
            origin=g.origin,
            length_m=length,
        )
