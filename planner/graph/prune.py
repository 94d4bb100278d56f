"""Pruning of redundant edges: an edge u->v goes when a path u->...->v through other nodes is no costlier.

With strictly positive costs, every edge on such an alternative path is strictly cheaper than the edge it
replaces, so removing all redundant edges at once (each judged against the full graph) leaves every
shortest-path cost unchanged: by induction on cost, each removed edge still has an alternative made of
kept edges or of cheaper removed edges that themselves have one.

For an edge u->v the cheapest path through other nodes is ``min over in-edges x->v, x != u, of
dist(u, x) + w(x, v)``; a shortest path to x that used u->v would cost more than w(u, v) anyway, so plain
single-source distances from u suffice. Dijkstra runs from batches of sources with the search bounded by
the largest out-edge cost of the batch, so only the neighbourhood is explored.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

_DIST_MATRIX_BUDGET = 4_000_000
"""Entries of the (batch x nodes) distance matrix per Dijkstra call."""


def dedupe_min(n: int, src: np.ndarray, dst: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """Mask keeping, for each (src, dst), only its cheapest edge (parallel costlier copies are redundant)."""
    order = np.lexsort((cost, dst, src))
    key = src[order].astype(np.int64) * n + dst[order]
    first = np.r_[True, key[1:] != key[:-1]]
    keep = np.zeros(len(src), dtype=bool)
    keep[order[first]] = True
    return keep


def prune_edges(n: int, src: np.ndarray, dst: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """Boolean mask of the edges to keep. Costs must be strictly positive; self-loops are dropped."""
    src = np.asarray(src, dtype=np.int64)
    dst = np.asarray(dst, dtype=np.int64)
    cost = np.asarray(cost, dtype=np.float64)
    if len(src) == 0:
        return np.zeros(0, dtype=bool)
    if not np.all(cost > 0):
        raise ValueError("pruning needs strictly positive edge costs")
    keep = dedupe_min(n, src, dst, cost) & (src != dst)
    idx = np.flatnonzero(keep)
    s, t, w = src[idx], dst[idx], cost[idx]
    graph = sp.csr_matrix((w, (s, t)), shape=(n, n))
    in_order = np.argsort(t, kind="stable")
    in_src, in_cost = s[in_order], w[in_order]
    in_ptr = np.r_[0, np.cumsum(np.bincount(t, minlength=n))]
    sources = np.unique(s)
    batch = max(1, min(1024, _DIST_MATRIX_BUDGET // max(n, 1)))
    redundant = np.zeros(len(idx), dtype=bool)
    by_src = np.argsort(s, kind="stable")
    src_ptr = np.r_[0, np.cumsum(np.bincount(s, minlength=n))]
    for a in range(0, len(sources), batch):
        group = sources[a : a + batch]
        edge_sel = np.concatenate([by_src[src_ptr[u] : src_ptr[u + 1]] for u in group])
        limit = float(w[edge_sel].max())
        dist = dijkstra(graph, directed=True, indices=group, limit=limit * (1 + 1e-9))
        row_of = np.full(n, -1, dtype=np.int64)
        row_of[group] = np.arange(len(group))
        e_src, e_dst = s[edge_sel], t[edge_sel]
        counts = in_ptr[e_dst + 1] - in_ptr[e_dst]  # >= 1: the edge itself is an in-edge of its head
        rep = np.repeat(np.arange(len(edge_sel)), counts)
        within = np.arange(len(rep)) - np.repeat(np.cumsum(counts) - counts, counts)
        k = in_ptr[e_dst][rep] + within
        via = in_src[k]
        alt = dist[row_of[e_src][rep], via] + in_cost[k]
        alt[via == e_src[rep]] = np.inf
        best = np.minimum.reduceat(alt, np.r_[0, np.cumsum(counts)[:-1]])
        redundant[edge_sel] = best <= w[edge_sel]
    keep[idx[redundant]] = False
    return keep
