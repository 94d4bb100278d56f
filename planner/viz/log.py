"""A graph and its routes in a recording: the topology for a graph view, the nodes and edges (coloured by
cost per step) on the map, and the routes of each reward."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr

from datatools.viz import (
    colormap,
    entity_part,
)
from planner.graph.storage import Graph
from planner.viz.routes import RouteSummary

NODE_RGBA = (150, 150, 150, 255)
NODE_RADIUS_PX = 1.5
EDGE_RADIUS_PX = 0.75
ROUTE_RADIUS_PX = 3.0
EDGE_ALPHA = 200
EDGE_COLORMAP_START = 0.25
"""Edge colours use viridis from here to 1 (its darkest quarter does not read on a dark, tile-less map)."""
GRAPH_VIEW_SCALE = 20.0
"""Graph-view units per metre: the view draws arrow heads and node discs at a fixed size in its units."""


def edge_cost_per_step(graph: Graph, reward: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(src, dst, cost / max(d, 1)) of a reward's edges: the per-step cost the colour shows."""
    rg = graph.reward_graph(reward)
    coo = rg.csr.tocoo()
    # csr.tocoo keeps the data order of the CSR, which ``d`` is aligned with
    per_step = coo.data / np.maximum(np.asarray(rg.d, dtype=np.float64), 1.0)
    return coo.row.astype(np.int64), coo.col.astype(np.int64), per_step


def cost_scale(per_step: np.ndarray) -> tuple[float, float]:
    """The (low, high) cost per step that the edge colours span; one cost for all (the distance graph)
    gives an empty scale, drawn in one colour."""
    if not len(per_step):
        return (0.0, 0.0)
    return float(np.min(per_step)), float(np.max(per_step))


def edge_colors(per_step: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """RGBA of edges by cost per step: viridis from :data:`EDGE_COLORMAP_START` (low) to its yellow end
    (high), a little transparent; the middle of that range where all edges cost the same."""
    if hi - lo <= 1e-6 * max(abs(hi), 1.0):
        t = np.full(len(per_step), 0.5)
    else:
        t = (np.asarray(per_step, dtype=np.float64) - lo) / (hi - lo)
    rgba = colormap(EDGE_COLORMAP_START + (1.0 - EDGE_COLORMAP_START) * np.clip(t, 0.0, 1.0))
    rgba[:, 3] = EDGE_ALPHA
    return rgba


def log_graph(rec: rr.RecordingStream, graph: Graph, key: str, rewards: Sequence[str]) -> dict[str, int]:
    """Nodes on the map and per reward: the topology (graph view, no node labels) and the edges coloured
    by cost per step. Returns the edge count per reward."""
    lat, lon = graph.lat, graph.lon
    ids = np.arange(graph.num_nodes).astype(str)  # numpy arrays take rerun's fast conversion paths
    rec.log(
        f"map/{key}/nodes",
        rr.GeoPoints(lat_lon=np.column_stack([lat, lon]), radii=-NODE_RADIUS_PX, colors=[NODE_RGBA]),
        static=True,
    )
    positions = GRAPH_VIEW_SCALE * np.column_stack([graph.east, -graph.north])  # y down: north up
    counts: dict[str, int] = {}
    for reward in rewards:
        src, dst, per_step = edge_cost_per_step(graph, reward)
        part = entity_part(reward)
        rec.log(
            f"graph/{key}/{part}",
            rr.GraphNodes(
                ids, positions=positions, radii=0.25 * GRAPH_VIEW_SCALE, colors=[NODE_RGBA], show_labels=False
            ),
            static=True,
        )
        pairs = np.column_stack([ids[src], ids[dst]])
        rec.log(f"graph/{key}/{part}", rr.GraphEdges(pairs, graph_type="directed"), static=True)
        strips = np.stack([np.column_stack([lat[src], lon[src]]), np.column_stack([lat[dst], lon[dst]])], axis=1)
        if len(strips):
            rec.log(
                f"map/{key}/{part}/edges",
                rr.GeoLineStrings(
                    lat_lon=strips, colors=edge_colors(per_step, *cost_scale(per_step)), radii=-EDGE_RADIUS_PX
                ),
                static=True,
            )
        counts[reward] = len(src)
    return counts


def graph_view_bounds(graph: Graph, margin: float = 0.05) -> tuple[tuple[float, float], tuple[float, float]]:
    """The (x, y) ranges of a graph view that frame its nodes (as :func:`log_graph` places them)."""
    x = GRAPH_VIEW_SCALE * np.asarray(graph.east, dtype=np.float64)
    y = -GRAPH_VIEW_SCALE * np.asarray(graph.north, dtype=np.float64)
    ok = np.isfinite(x) & np.isfinite(y)
    if not ok.any():
        return (-1.0, 1.0), (-1.0, 1.0)
    lo, hi = np.array([x[ok].min(), y[ok].min()]), np.array([x[ok].max(), y[ok].max()])
    pad = margin * max(float((hi - lo).max()), 1.0)
    return (float(lo[0] - pad), float(hi[0] + pad)), (float(lo[1] - pad), float(hi[1] + pad))


def log_routes(rec: rr.RecordingStream, key: str, routes: Sequence[RouteSummary], rewards: Sequence[str]) -> None:
    """Each route under each reward as its own entity ``map/<g>/<r>/routes/<id>``, in its pair's colour."""
    for reward in rewards:
        for r in routes:
            if r.reward != reward or r.latlon is None or len(r.latlon) < 2:
                continue
            rec.log(
                f"map/{key}/{entity_part(reward)}/routes/{r.route_id}",
                rr.GeoLineStrings(lat_lon=[r.latlon], colors=[r.color], radii=-ROUTE_RADIUS_PX),
                static=True,
            )
