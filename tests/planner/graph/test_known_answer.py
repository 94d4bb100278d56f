"""Known answer: with the oracle's true costs as edge weights, graph routes cost what the raster oracle says.

A synthetic world (datatools.synth) and nodes on a jittered 3 m grid of its free space. The run double
answers every head query with the raster oracle's exact cost between the two nodes (it recovers the goal
node from the source pose and the goal vector), so :func:`build_graph` produces edges whose weight is the
true optimal cost of that hop, within the candidate radius and tau. Then the graph's shortest route between
two nodes must cost at least the oracle's optimum (each edge is a real path) and, for pairs whose oracle
path stays within 3 m of nodes, at most 5% more.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from datatools.paper_rewards import PAPER_REWARDS
from planner.geometry import value_from_steps
from planner.graph.build import NodeSet, build_graph
from planner.graph.config import GraphConfig
from planner.graph.search import shortest_path

synth_world = pytest.importorskip("datatools.synth.world", reason="needs the synthetic world (datatools.synth)")
oracle = pytest.importorskip("datatools.synth.oracle", reason="needs the synthetic world's oracle")

RADIUS_M = 10.0


class OracleCosts:
    """Run double whose heads return the raster oracle's costs between nodes (features = node index)."""

    gamma = 0.99
    fingerprint = "oracle"
    dataset_fingerprint = "oracle"
    image_size = (64, 48)
    max_training_rho = RADIUS_M / 1.5

    def __init__(self, world, xy: np.ndarray, heading: np.ndarray, rewards: dict[str, dict]) -> None:
        self.reward_names = [r for r in rewards if r != "distance"]
        self.xy, self.heading = xy, heading
        self.tree = cKDTree(xy)
        self.cost: dict[str, np.ndarray] = {}
        for name, terrain_reward in rewards.items():
            graph, _, free = oracle.oracle_graph(world, terrain_reward)
            cells = np.array([oracle.nearest_free_cell(world, p, free) for p in xy])
            # per-step costs are <= 1, so a hop with d < tau = 50 steps costs < 50 under every reward
            limit = 50.0
            c = np.full((len(xy), len(xy)), np.inf)
            for a in range(0, len(xy), 64):
                dist = dijkstra(graph, directed=True, indices=cells[a : a + 64], limit=limit)
                c[a : a + 64] = dist[:, cells]
            self.cost[name] = c
        self.cells = cells

    def _pair(self, features: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = features[:, 0].astype(np.int64)
        phi = np.arctan2(goals[:, 0], goals[:, 1])
        rho = goals[:, 2].astype(np.float64)
        c, s = np.cos(self.heading[i]), np.sin(self.heading[i])
        lx, ly = rho * np.cos(phi), rho * np.sin(phi)
        goal_xy = self.xy[i] + np.column_stack([c * lx - s * ly, s * lx + c * ly])
        dist, j = self.tree.query(goal_xy)
        assert np.all(dist < 1e-3)
        return i, j

    def steps(self, features, goals):
        i, j = self._pair(features, goals)
        return self.cost["distance"][i, j]  # steps of the distance reward (-1 per step)

    def distance_value(self, features, goals):
        return value_from_steps(self.steps(features, goals), self.gamma)

    def value(self, features, goals, reward):
        i, j = self._pair(features, goals)
        d = self.cost["distance"][i, j]
        return self.distance_value(features, goals) * self.cost[reward][i, j] / np.maximum(d, 1e-9)


def _nodes(world, rng: np.random.Generator) -> NodeSet:
    free = ~world.blocked(0.3)
    side = world.size_m
    g = np.arange(1.5, side - 1.5, 3.0)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2) + rng.uniform(-0.8, 0.8, (len(g) ** 2, 2))
    rc = world.world_to_cell(xy)
    xy = xy[free[rc[:, 0], rc[:, 1]]]
    n = len(xy)
    return NodeSet(
        row=np.arange(n),
        traj_id=["grid"] * n,
        step=np.zeros(n, np.int32),
        timestamp=np.zeros(n),
        lat=np.zeros(n),
        lon=np.zeros(n),
        east=xy[:, 0],
        north=xy[:, 1],
        heading=rng.uniform(-np.pi, np.pi, n),
        heading_source=["dataset"] * n,
    )


def test_graph_routes_with_true_costs_match_the_raster_oracle() -> None:
    world = synth_world.World.generate(11, size_m=48)
    rng = np.random.default_rng(0)
    nodes = _nodes(world, rng)
    rewards = {"distance": PAPER_REWARDS["distance"].terrain, "grass": PAPER_REWARDS["grass"].terrain}
    model = OracleCosts(world, np.column_stack([nodes.east, nodes.north]), nodes.heading, rewards)
    features = np.arange(len(nodes), dtype=np.float32)[:, None]
    k_min = {"grass": 0.25}
    result = build_graph(nodes, features, model, ["grass"], k_min, GraphConfig(tau_steps=50.0))
    assert result.radius_m == pytest.approx(RADIUS_M)
    n = len(nodes)
    tree = cKDTree(np.column_stack([nodes.east, nodes.north]))
    checked = 0
    worst = 0.0
    for name in ("grass", "distance"):
        es = result.edges[name]
        assert (
            result.stats["graphs"][name]["edges_after_pruning"] < result.stats["graphs"][name]["edges_before_pruning"]
        )
        csr = csr_matrix((es.cost, (es.src, es.dst)), shape=(n, n))
        starts = rng.choice(n, 8, replace=False)
        for a in starts:
            far = np.flatnonzero(np.hypot(nodes.east - nodes.east[a], nodes.north - nodes.north[a]) > 20)
            goals = rng.choice(far, min(8, len(far)), replace=False)
            start_xy = np.array([nodes.east[a], nodes.north[a]])
            goal_xy = np.column_stack([nodes.east[goals], nodes.north[goals]])
            for b, truth in zip(goals, oracle.optimal_paths(world, start_xy, goal_xy, rewards[name]), strict=True):
                if truth is None:
                    continue
                path_xy, true_cost = truth[0], truth[1]
                path, cost = shortest_path(csr, int(a), int(b))
                assert path, "the oracle connects them, so must the graph"
                assert cost >= true_cost * (1 - 1e-9)  # every edge is a real path: never cheaper than optimal
                if np.max(tree.query(path_xy)[0]) <= 3.0:
                    checked += 1
                    worst = max(worst, cost / true_cost)
                    assert cost <= 1.05 * true_cost, (name, a, b, cost, true_cost)
    assert checked >= 20, checked
    assert worst > 1.0  # the comparison is not vacuous: detours through nodes do cost a little
