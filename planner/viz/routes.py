"""Routes to show: planned per (start, goal) pair and reward over GPS joins, their ids and colours, the
true grass and sunny fractions in a synthetic world, and their Markdown table."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.graph.config import SearchConfig
from planner.graph.errors import QueryError
from planner.graph.plan import DEFAULT_MAX_JOIN_M
from planner.graph.search import Planner
from planner.graph.storage import Graph

LatLon = tuple[float, float]
ROUTE_COLORS: tuple[tuple[str, tuple[int, int, int, int]], ...] = (
    ("red", (255, 50, 50, 255)),
    ("white", (255, 255, 255, 255)),
    ("orange", (255, 150, 0, 255)),
    ("magenta", (255, 0, 220, 255)),
    ("cyan", (0, 230, 255, 255)),
    ("pink", (255, 150, 200, 255)),
    ("lime", (170, 255, 60, 255)),
    ("brown", (170, 100, 40, 255)),
)
"""(name, colour) of route pair i, in order (repeating after the last)."""


@dataclass
class RouteSummary:
    """One planned route: under which graph and reward, its length and (synthetic worlds) true fractions."""

    graph: str
    reward: str
    start: LatLon
    goal: LatLon
    nodes: list[int] = field(default_factory=list)
    latlon: np.ndarray | None = None
    length_m: float = math.nan
    cost: float = math.nan
    true_grass: float = math.nan
    true_sunny: float = math.nan
    error: str = ""
    true_xy: np.ndarray | None = None
    """Synthetic worlds: the route through the true positions of its nodes' frames (world metres), when
    the ground truth has them; the true fractions and the overhead drawing use it instead of GPS."""
    pair: int = 0
    """Index of the (start, goal) pair among the plans: the route's id and colour."""

    @property
    def route_id(self) -> str:
        return route_id(self.pair)

    @property
    def color(self) -> tuple[int, int, int, int]:
        return route_color(self.pair)[1]


def route_id(pair: int) -> str:
    """The id of route pair ``pair`` (0-based): R1, R2, ..."""
    return f"R{pair + 1}"


def route_color(pair: int) -> tuple[str, tuple[int, int, int, int]]:
    return ROUTE_COLORS[pair % len(ROUTE_COLORS)]


def routes_table(routes: Sequence[RouteSummary]) -> str:
    """A Markdown table of routes: route id and colour, graph (when there are several), reward, start ->
    goal, length, cost, true grass/sunny."""
    several = len({r.graph for r in routes}) > 1
    head = ["route", *(["graph"] if several else []), "reward", "plan", "length m", "cost", "true grass", "true sunny"]
    align = ["---", *(["---"] if several else []), "---", "---", "---:", "---:", "---:", "---:"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(align) + "|"]

    def fmt(v: float, digits: int = 2) -> str:
        return "" if not math.isfinite(v) else f"{v:.{digits}f}"

    for r in routes:
        plan = f"({r.start[0]:.6f}, {r.start[1]:.6f}) -> ({r.goal[0]:.6f}, {r.goal[1]:.6f})"
        cells = [f"{r.route_id} ({route_color(r.pair)[0]})", *([r.graph] if several else []), r.reward, plan]
        if r.error:
            cells += [r.error, "", "", ""]
        else:
            cells += [fmt(r.length_m, 1), fmt(r.cost), fmt(r.true_grass), fmt(r.true_sunny)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _latlon(point: Sequence[float]) -> LatLon:
    lat, lon = point
    return (lat, lon)


def plan_routes(
    graph: Graph,
    plans: Sequence[tuple[LatLon, LatLon]],
    rewards: Sequence[str],
    *,
    max_join_m: float = DEFAULT_MAX_JOIN_M,
) -> list[RouteSummary]:
    """Routes for every (start, goal) pair under every reward (GPS joins, no images); an unanswerable
    query becomes a summary with ``error`` set rather than an exception, so the other routes still show."""
    planner = Planner(graph, None, SearchConfig(max_join_m=max_join_m))
    out: list[RouteSummary] = []
    for pair, (start, goal) in enumerate(plans):
        for reward in rewards:
            summary = RouteSummary(graph.name, reward, _latlon(start), _latlon(goal), pair=pair)
            try:
                plan = planner.plan(_latlon(start), _latlon(goal), reward=reward)
            except QueryError as err:
                summary.error = err.problem
            else:
                summary.nodes = list(plan.node_path)
                summary.latlon = np.array([[w.lat, w.lon] for w in plan.waypoints], dtype=np.float64)
                summary.length_m = float(plan.length_m)
                summary.cost = float(plan.total_cost)
            out.append(summary)
    return out


def route_world_xy(route: RouteSummary, world: Any) -> np.ndarray | None:
    """The route in world metres: through its nodes' true positions when known, else their GPS fixes."""
    if route.true_xy is not None:
        return route.true_xy
    if route.latlon is None or len(route.latlon) < 2:
        return None
    return world.latlon_to_world(route.latlon)


def add_true_fractions(routes: Sequence[RouteSummary], world: Any, node_xy: np.ndarray | None = None) -> None:
    """Length-weighted true grass and sunny fractions of each route on a synthetic world's rasters.

    With ``node_xy`` (true world positions of the graph's nodes) a route is measured through the true
    positions of its nodes; otherwise through their GPS fixes, whose noise can put a route on a lawn it
    never crossed (or through a building).
    """
    from datatools.synth.oracle import path_stats

    for r in routes:
        if node_xy is not None and r.nodes and r.latlon is not None and len(r.latlon) == len(r.nodes):
            xy = node_xy[np.asarray(r.nodes)]
            if np.isfinite(xy).all():
                r.true_xy = xy
        xy = route_world_xy(r, world)
        if xy is not None and len(xy) >= 2:
            _, r.true_grass, r.true_sunny = path_stats(world, xy)
