"""The answer to a plan query: a route over the graph with its costs."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

DEFAULT_MAX_JOIN_M = 50.0
"""A start or goal farther than this from every node is refused (it is off the map)."""


@dataclass
class Waypoint:
    node: int
    """Graph node, or -1 for the query's own start pose."""
    lat: float
    lon: float
    east: float
    north: float
    """Metres about the graph's origin (local tangent plane)."""
    x: float
    y: float
    """Metres east and north of the start position."""


@dataclass
class Join:
    """How an endpoint of the query joined the graph."""

    method: str
    """``image`` (start connected by V, UpdateGraph), ``nearest`` (snapped to the closest node), ``node`` (given)."""
    node: int
    """The node it joined (for ``image``: the first node of the route)."""
    distance_m: float
    """GPS distance from the query position to that node."""
    edges: int = 0
    """For ``image``: how many start edges the value function accepted (d < tau)."""
    note: str = ""


@dataclass
class Plan:
    graph: str
    reward: str
    node_path: list[int]
    waypoints: list[Waypoint]
    edge_costs: list[float]
    """Cost of each step of the route (the start edge first when the start joined by image)."""
    edge_kinds: list[str]
    total_cost: float
    predicted_utility: float
    """Predicted return of the route under the reward: minus the total undiscounted cost."""
    edge_cost_mode: str
    start: Join
    goal: Join
    origin: tuple[float, float]
    length_m: float
    extras: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        # Built by hand: dataclasses.asdict deep-copies recursively and costs more than the search itself.
        return {
            "graph": self.graph,
            "reward": self.reward,
            "node_path": self.node_path,
            "waypoints": [
                {"node": w.node, "lat": w.lat, "lon": w.lon, "east": w.east, "north": w.north, "x": w.x, "y": w.y}
                for w in self.waypoints
            ],
            "edge_costs": self.edge_costs,
            "edge_kinds": self.edge_kinds,
            "total_cost": self.total_cost,
            "predicted_utility": self.predicted_utility,
            "edge_cost_mode": self.edge_cost_mode,
            "start": asdict(self.start),
            "goal": asdict(self.goal),
            "origin": list(self.origin),
            "length_m": self.length_m,
            **({"extras": self.extras} if self.extras else {}),
        }

    def describe(self) -> str:
        s, g = self.start, self.goal
        lines = [
            f"route on {self.graph!r} under reward {self.reward!r}: {len(self.node_path)} nodes, "
            f"{self.length_m:.1f} m, cost {self.total_cost:.2f} ({self.edge_cost_mode}), "
            f"predicted utility {self.predicted_utility:.2f}",
            f"start joined by {s.method} at node {s.node} ({s.distance_m:.1f} m away"
            + (f", {s.edges} value edges" if s.method == "image" else "")
            + ")"
            + (f"; {s.note}" if s.note else ""),
            f"goal snapped to node {g.node} ({g.distance_m:.1f} m away)",
        ]
        for w in self.waypoints:
            lines.append(f"  {w.node:>6}  {w.lat:.7f} {w.lon:.7f}  x {w.x:8.1f} m  y {w.y:8.1f} m")
        return "\n".join(lines)
