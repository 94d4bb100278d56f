"""Where a graph came from: graph -> run, graph -> dataset -> the ``revind synth`` output behind it.

``graph.json`` links the run whose heads gave the edges (:class:`~planner.graph.storage.RunLink`) and the
dataset the nodes came from (:class:`~planner.graph.storage.DatasetLink`). Each link is followed here,
in one function, through the owning package's loader: :func:`open_run` (and :func:`load_model_for`, which
checks the fingerprint) through ``planner.iql.run.load_run``, :func:`graph_dataset` through
``datatools.dataset.Dataset``, :func:`graph_synth_source` through ``datatools.synth.output.SynthOutput``.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.graph.errors import GraphError
from planner.graph.model import ValueModel
from planner.graph.storage import Graph

if TYPE_CHECKING:
    from datatools.synth.output import SynthOutput


def open_run(run_dir: str | Path) -> ValueModel:
    """A trained run directory, loaded for evaluation (the one place the graph side opens one)."""
    try:
        from planner.iql.run import load_run
    except ImportError as err:
        raise GraphError("the IQL package is not available", field="run", hint="install revind fully") from err
    return load_run(run_dir)


def load_model_for(graph: Graph) -> ValueModel:
    """The trained run a graph was built with (``graph.json`` run.path), checked by fingerprint."""
    link = graph.meta.run
    if not link.path:
        raise GraphError("graph.json names no run", path=graph.path, field="run.path")
    model = open_run(link.path)
    if not link.matches(model):
        raise GraphError(
            "the run changed since the graph was built (fingerprint differs)",
            path=link.path,
            field="run.fingerprint",
            hint="rebuild the graph with `revind graph build`",
        )
    return model


def graph_dataset(graph: Graph) -> Any:
    """The dataset the graph's nodes came from (``graph.json`` dataset.path), or None where it is gone."""
    from datatools.dataset import META_FILE, Dataset

    path = graph.meta.dataset.path
    if not path or not (Path(path) / META_FILE).is_file():
        return None
    return Dataset(path)


def graph_synth_source(graph: Graph) -> SynthOutput | None:
    """The ``revind synth`` output the graph's dataset was converted from, or None."""
    from datatools.synth.output import SynthOutput

    dataset = graph_dataset(graph)
    return None if dataset is None else SynthOutput.of_dataset(dataset)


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


def graph_node_truth(graph: Graph) -> np.ndarray | None:
    """True world positions of the graph's node frames, where its dataset came from ``revind synth``."""
    synth = graph_synth_source(graph)
    return true_node_positions(graph, synth) if synth is not None else None


def find_world_file(graph: Graph, synth: SynthOutput | None = None) -> Path | None:
    """The synthetic world a graph was built in: through graph.json's dataset, the synth output it was
    converted from, and the world most of the graph's nodes were recorded in. None for other graphs."""
    synth = synth if synth is not None else graph_synth_source(graph)
    if synth is None:
        return None
    files = synth.world_files()
    counts = Counter(files[t] for t in graph.nodes.column("traj_id").to_pylist() if t in files)
    if not counts:
        return None
    path = counts.most_common(1)[0][0]
    return path if path.is_file() else None
