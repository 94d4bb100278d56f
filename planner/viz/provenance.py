"""The synthetic worlds behind the graphs of a recording: each graph's world and its nodes' true positions,
found through the graph's provenance (:mod:`planner.graph.provenance`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from planner.graph.provenance import find_world_file, graph_synth_source, true_node_positions
from planner.graph.storage import Graph


def _load_world(world: Any) -> Any:
    if hasattr(world, "terrain"):
        return world
    from datatools.synth.world import World

    return World.load(Path(world))


def resolve_worlds(graphs: Sequence[Graph], world: Any) -> tuple[list[Any], list[np.ndarray | None]]:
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
