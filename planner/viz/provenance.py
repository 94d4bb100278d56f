"""The synthetic world behind a graph: graph.json's dataset, the ``revind synth`` output it was converted
from (:meth:`datatools.synth.output.SynthOutput.of_dataset`), the true positions of the nodes' frames and
the world most of them were recorded in."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.graph.storage import Graph

if TYPE_CHECKING:
    from datatools.synth.output import SynthOutput


def graph_synth_source(graph: Graph) -> SynthOutput | None:
    """The ``revind synth`` output a graph's dataset (graph.json ``dataset.path``) was converted from, or None."""
    from datatools.dataset import META_FILE, Dataset
    from datatools.synth.output import SynthOutput

    ds_path = (graph.meta.get("dataset") or {}).get("path")
    if not ds_path or not (Path(ds_path) / META_FILE).is_file():
        return None
    return SynthOutput.of_dataset(Dataset(ds_path))


def true_node_positions(graph: Graph, synth: SynthOutput) -> np.ndarray | None:
    """(N, 2) true world metres of each node's frame from the synth ground truth (NaN where missing)."""
    import pyarrow.parquet as pq

    path = synth.ground_truth
    if not path.is_file() or not {"traj_id", "step", "x", "y"} <= set(pq.read_schema(path).names):
        return None
    gt = pq.read_table(path, columns=["traj_id", "step", "x", "y"])
    index = {
        (t, int(k)): i
        for i, (t, k) in enumerate(zip(gt.column("traj_id").to_pylist(), gt.column("step").to_pylist(), strict=True))
    }
    rows = np.array(
        [
            index.get((t, int(k)), -1)
            for t, k in zip(
                graph.nodes.column("traj_id").to_pylist(), graph.nodes.column("step").to_pylist(), strict=True
            )
        ],
        dtype=np.int64,
    )
    xy = np.column_stack([gt.column("x").to_numpy(), gt.column("y").to_numpy()]).astype(np.float64)
    out = np.where((rows >= 0)[:, None], xy[np.maximum(rows, 0)], np.nan)
    return out if np.isfinite(out).any() else None


def find_world_file(graph: Graph, synth: SynthOutput | None = None) -> Path | None:
    """The synthetic world a graph was built in: through graph.json's dataset, the synth output it was
    converted from, and the world most of the graph's nodes were recorded in. None for other graphs."""
    from collections import Counter

    synth = synth if synth is not None else graph_synth_source(graph)
    if synth is None:
        return None
    files = synth.world_files()
    counts = Counter(files[t] for t in graph.nodes.column("traj_id").to_pylist() if t in files)
    if not counts:
        return None
    path = counts.most_common(1)[0][0]
    return path if path.is_file() else None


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
