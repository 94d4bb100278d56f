"""Rerun recordings of graphs and routes, and the ``revind viz`` command group (``dataset``, ``graph``).

A graph recording holds, per graph directory ``<g>`` and reward ``<r>`` (all static: a graph has no time)::

    graph/<g>/<r>                 GraphNodes + GraphEdges (directed): the topology, for a graph view
    map/<g>/nodes                 GeoPoints: the nodes at their GPS positions
    map/<g>/<r>/edges             GeoLineStrings: one per edge, coloured by its cost per step (cost / d)
    map/<g>/<r>/routes/<id>       GeoLineStrings: the route of one --plan pair under <r> (ids R1, R2, ...)
    overhead/<g>/image            EncodedImage: the overhead map of the synthetic world <g> was built in
    overhead/<g>/<r>/routes       LineStrips2D: the same routes in the overhead map's pixels, labelled by id
    routes                        TextDocument: the table of routes (id, length, true grass/sunny fractions)

The default blueprint, and why:

- One map per reward side by side (its edges and routes), the overhead maps below them when there is a
  world, the routes table under those; the graph views in further tabs.
- A route pair has one id and one colour (:data:`ROUTE_COLORS`, none of them in the edge colours) under
  every reward, on the maps, on the overhead images and in the table, so a row can be found on screen.
- Edges are thin and coloured by cost per step on viridis from its blue end (the darkest purple does not
  read on an empty dark map); each map's title gives the cost at both ends of the scale. Nodes are
  small grey dots: the map view draws points after lines, so larger dots would hide the routes.
- Each map opens framed on its graph (zoom computed from the nodes for the panel the layout gives it).
- Graph views draw nodes without their ids (about a thousand labels are an unreadable blob); hovering a
  node still names it.
- The blueprint, selection and time panels start collapsed or hidden: a graph has no time.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from datatools.commandline import config_from_args
from datatools.errors import InputError
from datatools.images import encode_jpeg
from datatools.viz import (
    colormap,
    entity_part,
    fit_map_zoom,
    log_dataset,
    recording_file,
    stop_viewer,
    view_recording,
    web_viewer_url,
)
from planner.graph.errors import QueryError
from planner.graph.plan import DEFAULT_MAX_JOIN_M
from planner.graph.provenance import find_world_file, graph_synth_source, true_node_positions
from planner.graph.search import Planner, SearchConfig
from planner.graph.storage import Graph, load_graph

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
NODE_RGBA = (150, 150, 150, 255)
NODE_RADIUS_PX = 1.5
EDGE_RADIUS_PX = 0.75
ROUTE_RADIUS_PX = 3.0
EDGE_ALPHA = 200
EDGE_COLORMAP_START = 0.25
"""Edge colours use viridis from here to 1 (its darkest quarter does not read on a dark, tile-less map)."""
MAP_PANEL_PX = (600, 330)
"""One reward's map in a 1920x1080 window with the default layout (width, height), for its zoom."""
OVERHEAD_MAX_PX = 1024
GRAPH_VIEW_SCALE = 20.0
"""Graph-view units per metre: the view draws arrow heads and node discs at a fixed size in its units."""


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


@dataclass
class GraphRecordingSummary:
    path: Path
    graphs: list[str]
    rewards: dict[str, list[str]]
    edges: dict[str, dict[str, int]]
    routes: list[RouteSummary]

    def table(self) -> str:
        return routes_table(self.routes)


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


# ------------------------------------------------------------------------------------------ planning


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
            summary = RouteSummary(graph.name, reward, tuple(start), tuple(goal), pair=pair)
            try:
                plan = planner.plan(tuple(start), tuple(goal), reward=reward)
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


# ------------------------------------------------------------------------------------------- logging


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


@dataclass
class Overhead:
    """A synthetic world's overhead map, north up: pixel (col, row) = (x, size - y) / m_per_px."""

    jpeg: bytes
    m_per_px: float
    size_m: float

    def to_px(self, world_xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(world_xy, dtype=np.float64)
        return np.column_stack([xy[:, 0] / self.m_per_px, (self.size_m - xy[:, 1]) / self.m_per_px])


def overhead_map(world: Any, max_px: int = OVERHEAD_MAX_PX) -> Overhead:
    """Ground texture (with shade), buildings and tree trunks in their colours, crowns half-blended."""
    import cv2

    img = world.texture().bgr.copy()
    solid = world.solid_height > 0
    img[solid] = world.solid_bgr[solid]
    crown = (world.canopy_top > 0) & ~solid
    img[crown] = (0.5 * img[crown] + 0.5 * world.canopy_bgr[crown]).astype(np.uint8)
    img = img[::-1]  # row 0 is the southern edge: flip so north is up
    rows = img.shape[0]
    factor = max(1, math.ceil(rows / max_px))
    if factor > 1:
        img = cv2.resize(img, (img.shape[1] // factor, rows // factor), interpolation=cv2.INTER_AREA)
    m_per_px = world.size_m / img.shape[0]
    return Overhead(encode_jpeg(np.ascontiguousarray(img), quality=85), m_per_px, world.size_m)


def log_overhead(
    rec: rr.RecordingStream,
    overhead: Overhead,
    world: Any,
    key: str,
    routes: Sequence[RouteSummary],
    rewards: Sequence[str],
) -> None:
    rec.log(f"overhead/{key}/image", rr.EncodedImage(contents=overhead.jpeg, media_type="image/jpeg"), static=True)
    for reward in rewards:
        drawn = [(r, route_world_xy(r, world)) for r in routes if r.reward == reward]
        drawn = [(r, xy) for r, xy in drawn if xy is not None and len(xy) >= 2]
        if drawn:
            rec.log(
                f"overhead/{key}/{entity_part(reward)}/routes",
                rr.LineStrips2D(
                    [overhead.to_px(xy) for _, xy in drawn],
                    colors=[r.color for r, _ in drawn],
                    labels=[r.route_id for r, _ in drawn],
                    show_labels=True,
                    radii=-2.0,
                ),
                static=True,
            )


@dataclass
class MapScale:
    """A reward's edge-cost scale (low, high cost per step) and the zoom that frames its graphs."""

    lo: float
    hi: float
    zoom: float | None = None

    def title(self, reward: str) -> str:
        if self.hi - self.lo <= 1e-6 * max(abs(self.hi), 1.0):
            return f"{reward}: edges (one cost per step, {self.hi:.2f}) and routes"
        return f"{reward}: edges by cost per step, blue {self.lo:.2f} to yellow {self.hi:.2f}; routes"


def graphs_blueprint(
    keys: Sequence[str],
    rewards: Sequence[str],
    world_keys: Sequence[str],
    has_routes: bool,
    scales: dict[str, MapScale] | None = None,
    graph_bounds: dict[str, tuple[tuple[float, float], tuple[float, float]]] | None = None,
) -> rrb.Blueprint:
    """One map per reward side by side; under them the overhead maps (one row per graph on a synthetic
    world, one view per reward); graph views and the routes table in tabs. The rules are in the module
    docstring."""
    scales = scales or {}
    maps = []
    for reward in rewards:
        part = entity_part(reward)
        contents = [f"map/{k}/nodes" for k in keys] + [f"map/{k}/{part}/**" for k in keys]
        scale = scales.get(reward)
        maps.append(
            rrb.MapView(
                origin="map",
                contents=contents,
                name=scale.title(reward) if scale else f"{reward}: edges and routes",
                zoom=scale.zoom if scale else None,
            )
        )
    rows: list[Any] = [rrb.Horizontal(*maps)]
    for k in world_keys:
        over = [
            rrb.Spatial2DView(
                origin=f"overhead/{k}",
                contents=[f"overhead/{k}/image", f"overhead/{k}/{entity_part(r)}/**"],
                name=f"{reward_label(k, r, keys)}: overhead",
            )
            for r in rewards
        ]
        rows.append(rrb.Horizontal(*over))
    shares = [1.5] + [1.2] * len(world_keys)
    if has_routes:
        rows.append(rrb.TextDocumentView(origin="routes", name="routes"))
        shares.append(0.8)
    bounds = graph_bounds or {}
    graph_views = [
        rrb.GraphView(
            origin=f"graph/{k}/{entity_part(r)}",
            name=f"{k} {r}",
            visual_bounds=rrb.VisualBounds2D(x_range=bounds[k][0], y_range=bounds[k][1]) if k in bounds else None,
        )
        for k in keys
        for r in rewards
    ]
    return rrb.Blueprint(
        rrb.Tabs(rrb.Vertical(*rows, name="routes by reward", row_shares=shares), *graph_views),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="hidden"),
    )


def reward_label(key: str, reward: str, keys: Sequence[str]) -> str:
    return reward if len(keys) == 1 else f"{key} {reward}"


def _load_world(world: Any) -> Any:
    if hasattr(world, "terrain"):
        return world
    from datatools.synth.world import World

    return World.load(Path(world))


def _resolve_worlds(graphs: Sequence[Graph], world: Any) -> tuple[list[Any], list[np.ndarray | None]]:
    """Per graph: its synthetic world (or None) and its nodes' true positions (or None); see log_graphs."""
    if world is None:
        return [None] * len(graphs), [None] * len(graphs)
    auto = isinstance(world, str) and world == "auto"
    loaded: dict[str, Any] = {} if auto else {"given": _load_world(world)}
    worlds: list[Any] = []
    node_xy: list[np.ndarray | None] = []
    for g in graphs:
        synth = graph_synth_source(g)
        node_xy.append(true_node_positions(g, synth) if synth is not None else None)
        key = "given"
        if auto:
            found = find_world_file(g, synth)
            key = str(found) if found is not None else ""
            if found is not None and key not in loaded:
                loaded[key] = _load_world(found)
        worlds.append(loaded.get(key))
    return worlds, node_xy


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
    worlds, node_xy = _resolve_worlds(graphs, world)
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
            for r in g_routes:
                r.graph = key  # two graph directories may share a name; their keys differ
            log_routes(rec, key, g_routes, g_rewards)
            if g_world is not None:
                add_true_fractions(g_routes, g_world, g_xy)
                log_overhead(rec, overheads[id(g_world)], g_world, key, g_routes, g_rewards)
            routes += g_routes
        if routes:
            rec.log("routes", rr.TextDocument(routes_table(routes), media_type="text/markdown"), static=True)
    return GraphRecordingSummary(Path(path_rrd), keys, reward_map, edges, routes)


# ---------------------------------------------------------------------------------------- commands


def _open_viewer(args: argparse.Namespace, path: Path) -> None:
    if args.spawn:
        view_recording(path)
    elif args.serve:
        proc = view_recording(path, serve=True, port=args.port, web_port=args.web_port, bind=args.bind)
        url = web_viewer_url(args.port, args.web_port, "127.0.0.1" if args.bind in ("0.0.0.0", "::") else args.bind)
        print(
            f"serving {path} at {url} (Ctrl-C to stop; renderer=webgl works without a GPU, "
            "renderer=webgpu is faster where the browser has one)",
            file=sys.stderr,
        )
        try:
            proc.wait()
        except KeyboardInterrupt:
            stop_viewer(proc)


def viz_dataset_command(args: argparse.Namespace) -> int:
    s = log_dataset(
        args.dataset,
        args.output,
        labels=args.labels,
        rewards=args.rewards,
        traj=args.traj,
        every=args.every,
        ground_truth=None if args.ground_truth == "none" else args.ground_truth,
        color_by=args.color_by,
        overwrite=args.overwrite,
    )
    print(
        f"wrote {s.path}: {s.frames} frames of {s.trajectories} trajectories, {s.images} images, "
        f"labels [{', '.join(s.labels)}], rewards [{', '.join(s.rewards)}]"
        + (f", ground truth [{', '.join(s.ground_truth)}]" if s.ground_truth else "")
    )
    _open_viewer(args, s.path)
    return 0


def viz_graph_command(args: argparse.Namespace) -> int:
    s = log_graphs(
        args.graphs,
        args.output,
        plans=[tuple(p) for p in args.plan],
        rewards=args.reward,
        world=None if args.world == "none" else args.world,
        max_join_m=config_from_args(SearchConfig, args).max_join_m,
        overwrite=args.overwrite,
    )
    edges = "; ".join(f"{k}: " + ", ".join(f"{r} {n}" for r, n in e.items()) for k, e in s.edges.items())
    print(f"wrote {s.path}: {len(s.graphs)} graph(s), edges {edges}")
    if s.routes:
        print(s.table())
    _open_viewer(args, s.path)
    return 0
