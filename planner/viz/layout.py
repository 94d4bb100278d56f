"""The default blueprint of a graph recording: a map per reward, the overhead maps, the routes table and
the graph views.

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

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import rerun.blueprint as rrb

from datatools.viz import (
    entity_part,
)

MAP_PANEL_PX = (600, 330)
"""One reward's map in a 1920x1080 window with the default layout (width, height), for its zoom."""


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
