"""Pruning never changes a shortest-path cost (property test against networkx on random graphs)."""

from __future__ import annotations

import networkx as nx
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.graph.prune import prune_edges


def _all_pairs(n: int, src, dst, cost) -> dict:
    g = nx.DiGraph()
    g.add_nodes_from(range(n))
    for u, v, w in zip(src.tolist(), dst.tolist(), cost.tolist(), strict=True):
        if u != v and (not g.has_edge(u, v) or g[u][v]["weight"] > w):
            g.add_edge(u, v, weight=w)
    return dict(nx.all_pairs_dijkstra_path_length(g))


@st.composite
def random_graphs(draw):
    n = draw(st.integers(2, 14))
    m = draw(st.integers(0, 60))
    src = np.array(draw(st.lists(st.integers(0, n - 1), min_size=m, max_size=m)), dtype=np.int64)
    dst = np.array(draw(st.lists(st.integers(0, n - 1), min_size=m, max_size=m)), dtype=np.int64)
    # Small integer costs make ties (equal alternative paths) common: the hard case for pruning.
    ints = draw(st.booleans())
    elems = st.integers(1, 4).map(float) if ints else st.floats(0.01, 10.0, allow_nan=False)
    cost = np.array(draw(st.lists(elems, min_size=m, max_size=m)), dtype=np.float64)
    return n, src, dst, cost


@settings(max_examples=300, deadline=None)
@given(random_graphs())
def test_pruning_keeps_every_shortest_path_cost(graph) -> None:
    n, src, dst, cost = graph
    before = _all_pairs(n, src, dst, cost)
    keep = prune_edges(n, src, dst, cost)
    after = _all_pairs(n, src[keep], dst[keep], cost[keep])
    for u in range(n):
        assert set(before[u]) == set(after[u])
        for v, d in before[u].items():
            assert after[u][v] == np.float64(d) or abs(after[u][v] - d) <= 1e-9 * max(1.0, d)


@settings(max_examples=200, deadline=None)
@given(random_graphs())
def test_every_pruned_edge_has_an_alternative_no_costlier(graph) -> None:
    n, src, dst, cost = graph
    keep = prune_edges(n, src, dst, cost)
    kept = _all_pairs(n, src[keep], dst[keep], cost[keep])
    for e in np.flatnonzero(~keep):
        u, v = int(src[e]), int(dst[e])
        if u == v:
            continue
        assert kept[u][v] <= cost[e] * (1 + 1e-9)
    # and nothing kept is itself redundant: removing any kept edge would lengthen some route
    for e in np.flatnonzero(keep):
        u, v = int(src[e]), int(dst[e])
        others = keep.copy()
        others[e] = False
        alt = _all_pairs(n, src[others], dst[others], cost[others])
        assert alt[u].get(v, np.inf) > cost[e]


def test_triangle_with_a_costlier_shortcut_loses_the_shortcut() -> None:
    src = np.array([0, 1, 0])
    dst = np.array([1, 2, 2])
    cost = np.array([1.0, 1.0, 2.5])
    assert prune_edges(3, src, dst, cost).tolist() == [True, True, False]
    cost = np.array([1.0, 1.0, 1.5])
    assert prune_edges(3, src, dst, cost).tolist() == [True, True, True]


def test_parallel_edges_keep_the_cheapest() -> None:
    keep = prune_edges(2, np.array([0, 0, 1]), np.array([1, 1, 0]), np.array([3.0, 2.0, 1.0]))
    assert keep.tolist() == [False, True, True]
