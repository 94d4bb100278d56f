"""The graph directory and its loading into CSR.

::

    GRAPH_DIR/
      graph.json       format, version, rewards, run and dataset fingerprints, thresholds, edge counts
      nodes.parquet    node, row, traj_id, step, timestamp, lat, lon, east, north, heading, heading_source
      edges.parquet    reward, src, dst, cost, kind ("temporal"|"learned"), d; sorted by (reward, src, dst)
      features.npy     (N, F) float32 encoder features of the nodes (joining a start image by V)

One graph per reward over the same nodes: the ``reward`` column selects the edges of one.
:class:`GraphDir` owns the paths, :class:`GraphMeta` is ``graph.json`` typed (its ``run`` and ``dataset``
links name what the graph was built from), :func:`load_graph` reads the directory into a :class:`Graph`.
"""

from __future__ import annotations

import io
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import scipy.sparse as sp
from scipy.spatial import cKDTree

from datatools.atomic import atomic_dir, atomic_write_json
from datatools.dataset import Dataset
from datatools.errors import OutputExistsError
from datatools.geo import en_to_latlon, latlon_to_en
from planner.graph.build import KIND_NAMES, BuildResult, build_from_dataset
from planner.graph.config import GraphConfig
from planner.graph.errors import GraphError
from planner.graph.model import ValueModel

FORMAT_NAME = "revind-graph"
FORMAT_VERSION = 1
GRAPH_FILE = "graph.json"
NODES_FILE = "nodes.parquet"
EDGES_FILE = "edges.parquet"
FEATURES_FILE = "features.npy"


@dataclass(frozen=True)
class RunLink:
    """``graph.json`` ``run``: the trained run whose heads gave the edges (a field is None when not recorded)."""

    path: str | None = None
    fingerprint: str | None = None
    dataset_fingerprint: str | None = None
    reward_names: list[str] | None = None
    gamma: float | None = None
    max_training_rho: float | None = None

    @classmethod
    def of(cls, model: Any, path: str | Path) -> RunLink:
        """The link to a loaded run (a :class:`~planner.graph.model.ValueModel`) read from ``path``."""
        return cls(
            path=str(Path(path).resolve()),
            fingerprint=model.fingerprint,
            dataset_fingerprint=model.dataset_fingerprint,
            reward_names=list(model.reward_names),
            gamma=float(model.gamma),
            max_training_rho=float(model.max_training_rho),
        )

    def matches(self, model: Any) -> bool:
        """Whether ``model`` is the run the graph was built with (by fingerprint, where one is recorded)."""
        return not self.fingerprint or model.fingerprint == self.fingerprint

    def to_json(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if v is not None}


@dataclass(frozen=True)
class DatasetLink:
    """``graph.json`` ``dataset``: the dataset the nodes came from."""

    path: str | None = None
    fingerprint: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if v is not None}


@dataclass(frozen=True)
class Thresholds:
    """``graph.json`` ``thresholds``: what the build used (``tau_steps`` capped at the run's goal window)."""

    tau_steps: float
    radius_m: float
    eta_m: float
    gap_s: float
    spacing_m: float


@dataclass(frozen=True)
class GraphMeta:
    """``graph.json``, typed; :meth:`from_json` checks the format and version."""

    name: str
    rewards: list[str]
    num_nodes: int
    origin: tuple[float, float]
    thresholds: Thresholds
    edge_cost: str
    k_min: dict[str, float]
    run: RunLink = field(default_factory=RunLink)
    dataset: DatasetLink = field(default_factory=DatasetLink)
    config: dict[str, Any] = field(default_factory=dict)
    """Every ``GraphConfig`` field."""
    stats: dict[str, Any] = field(default_factory=dict)
    """Counts before and after pruning; ``stats["graphs"][reward]`` per graph."""
    created_at: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "name": self.name,
            "created_at": self.created_at,
            "rewards": list(self.rewards),
            "num_nodes": self.num_nodes,
            "origin": [float(self.origin[0]), float(self.origin[1])],
            "run": self.run.to_json(),
            "dataset": self.dataset.to_json(),
            "config": _jsonable(self.config),
            "thresholds": asdict(self.thresholds),
            "edge_cost": self.edge_cost,
            "k_min": dict(self.k_min),
            "stats": _jsonable(self.stats),
        }

    @classmethod
    def from_json(cls, data: Any, path: Path) -> GraphMeta:
        """``graph.json``'s object read from ``path``; a wrong format, version or field is a :class:`GraphError`."""
        if not isinstance(data, dict):
            raise GraphError("not a JSON object", path=path)
        if data.get("format") != FORMAT_NAME:
            raise GraphError(f"format is {data.get('format')!r}, expected {FORMAT_NAME!r}", path=path, field="format")
        if data.get("version") != FORMAT_VERSION:
            raise GraphError(f"version {data.get('version')!r} not supported", path=path, field="version")
        rewards = data.get("rewards")
        if not isinstance(rewards, list) or not rewards or not all(isinstance(r, str) for r in rewards):
            raise GraphError("rewards must be a non-empty list of names", path=path, field="rewards")
        try:
            return cls(
                name=str(data.get("name") or path.parent.name),
                rewards=list(rewards),
                num_nodes=int(data["num_nodes"]),
                origin=(float(data["origin"][0]), float(data["origin"][1])),
                thresholds=Thresholds(**data["thresholds"]),
                edge_cost=str(data["edge_cost"]),
                k_min={str(k): float(v) for k, v in data["k_min"].items()},
                run=RunLink(**(data.get("run") or {})),
                dataset=DatasetLink(**(data.get("dataset") or {})),
                config=dict(data.get("config") or {}),
                stats=dict(data.get("stats") or {}),
                created_at=data.get("created_at"),
            )
        except KeyError as err:
            raise GraphError("missing field", path=path, field=str(err.args[0]), hint="rebuild the graph") from err
        except (TypeError, ValueError, IndexError, AttributeError) as err:
            raise GraphError(f"malformed ({err})", path=path, hint="rebuild the graph") from err


@dataclass(frozen=True)
class GraphDir:
    """A graph directory's paths; :meth:`load` reads it, :meth:`is_fresh` checks it against a run."""

    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))

    @property
    def meta_file(self) -> Path:
        return self.path / GRAPH_FILE

    @property
    def nodes_file(self) -> Path:
        return self.path / NODES_FILE

    @property
    def edges_file(self) -> Path:
        return self.path / EDGES_FILE

    @property
    def features_file(self) -> Path:
        return self.path / FEATURES_FILE

    def exists(self) -> bool:
        return self.meta_file.is_file()

    def read_meta(self) -> GraphMeta:
        """``graph.json`` alone (the nodes and edges unread)."""
        if not self.meta_file.is_file():
            raise GraphError(
                f"missing {GRAPH_FILE}", path=self.path, hint="not a graph directory (`revind graph build`)"
            )
        return _parse_meta(self.meta_file.read_bytes(), self.meta_file)

    def load(self, *, features: bool = False) -> Graph:
        return load_graph(self.path, features=features)

    def is_fresh(self, run: Any) -> bool:
        """Whether the graph was built with ``run`` (a loaded run) as it is now."""
        return self.read_meta().run.matches(run)


def write_graph(
    result: BuildResult,
    output: str | Path,
    *,
    origin: tuple[float, float],
    run: RunLink | None = None,
    dataset: DatasetLink | None = None,
    overwrite: bool = False,
) -> Path:
    """Write a built graph atomically into ``output``."""
    output = Path(output)
    if output.exists() and not overwrite:
        raise OutputExistsError("output exists", path=output, hint="choose another -o or pass --overwrite")
    rewards = list(result.edges)
    tables = []
    for r in rewards:
        es = result.edges[r]
        tables.append(
            pa.table(
                {
                    "reward": pa.array([r] * len(es), pa.string()),
                    "src": pa.array(es.src, pa.int32()),
                    "dst": pa.array(es.dst, pa.int32()),
                    "cost": pa.array(es.cost, pa.float64()),
                    "kind": pa.array([KIND_NAMES[int(k)] for k in es.kind], pa.string()),
                    "d": pa.array(es.d, pa.float32()),
                }
            )
        )
    meta = GraphMeta(
        name=output.name,
        created_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        rewards=rewards,
        num_nodes=len(result.nodes),
        origin=(float(origin[0]), float(origin[1])),
        run=run or RunLink(),
        dataset=dataset or DatasetLink(),
        config=result.config.__dict__,
        thresholds=Thresholds(
            tau_steps=min(result.config.tau_steps, result.tau_steps),
            radius_m=result.radius_m,
            eta_m=result.config.eta_m,
            gap_s=result.config.gap_s,
            spacing_m=result.config.spacing_m,
        ),
        edge_cost=result.config.edge_cost,
        k_min=result.k_min,
        stats=result.stats,
    )
    with atomic_dir(output, replace=overwrite) as tmp:
        pq.write_table(result.nodes.to_table(), tmp / NODES_FILE, compression="zstd")
        pq.write_table(pa.concat_tables(tables), tmp / EDGES_FILE, compression="zstd", row_group_size=65536)
        np.save(tmp / FEATURES_FILE, np.ascontiguousarray(result.features, dtype=np.float32))
        atomic_write_json(tmp / GRAPH_FILE, meta.to_json())
    return output


def build_graph_dir(
    dataset: Dataset,
    model: ValueModel,
    run_dir: str | Path,
    output: str | Path,
    config: GraphConfig | None = None,
    *,
    rewards: list[str] | None = None,
    k_min: dict[str, float] | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> BuildResult:
    """Build the graphs over ``dataset`` with ``model``, the run loaded from ``run_dir``, and write them
    into ``output``, linked to both (``revind graph build``)."""
    result = build_from_dataset(dataset, model, rewards, config, k_min, progress=progress)
    origin = dataset.origin
    if origin is None:  # build_from_dataset refuses such a dataset first
        raise GraphError("the dataset has no GPS origin", path=dataset.path, field="origin")
    write_graph(
        result,
        output,
        origin=origin,
        run=RunLink.of(model, run_dir),
        dataset=DatasetLink(path=str(Path(dataset.path).resolve()), fingerprint=dataset.fingerprint),
        overwrite=overwrite,
    )
    return result


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


@dataclass
class RewardGraph:
    """One reward's directed graph in CSR form; ``kind``/``d`` are aligned with ``csr.data``."""

    name: str
    csr: sp.csr_matrix
    kind: np.ndarray
    """uint8, 0 temporal, 1 learned (aligned with csr.data)."""
    d: np.ndarray

    @property
    def num_edges(self) -> int:
        return int(self.csr.nnz)

    _keys: np.ndarray | None = field(default=None, repr=False)

    def edge_indices(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Positions in ``csr.data`` of the edges u[k] -> v[k] (KeyError if one is missing)."""
        n = self.csr.shape[0]
        if self._keys is None:
            rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(self.csr.indptr))
            self._keys = rows * n + self.csr.indices  # sorted: CSR rows in order, columns sorted within a row
        want = np.asarray(u, dtype=np.int64) * n + np.asarray(v, dtype=np.int64)
        k = np.searchsorted(self._keys, want)
        if len(k) and (k.max() >= len(self._keys) or np.any(self._keys[k] != want)):
            raise KeyError("edge not in the graph")
        return k


@dataclass
class Graph:
    """A loaded graph directory: nodes, one CSR graph per reward, lazily the node features."""

    path: Path
    meta: GraphMeta
    nodes: pa.Table
    east: np.ndarray
    north: np.ndarray
    heading: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    graphs: dict[str, RewardGraph]
    _features: np.ndarray | None = field(default=None, repr=False)
    _tree: cKDTree | None = field(default=None, repr=False)

    @property
    def name(self) -> str:
        return self.meta.name or self.path.name

    @property
    def directory(self) -> GraphDir:
        return GraphDir(self.path)

    @property
    def rewards(self) -> list[str]:
        return list(self.graphs)

    @property
    def num_nodes(self) -> int:
        return len(self.east)

    @property
    def origin(self) -> tuple[float, float]:
        return self.meta.origin

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(np.column_stack([self.east, self.north]))
        return self._tree

    @property
    def features(self) -> np.ndarray:
        if self._features is None:
            path = self.path / FEATURES_FILE
            if not path.is_file():
                raise GraphError("missing", path=path, hint="rebuild the graph with `revind graph build`")
            self._features = np.load(path, mmap_mode="r")
        return self._features

    def to_en(self, lat: Any, lon: Any) -> tuple[np.ndarray, np.ndarray]:
        return latlon_to_en(lat, lon, self.origin)

    def to_latlon(self, east: Any, north: Any) -> tuple[np.ndarray, np.ndarray]:
        return en_to_latlon(east, north, self.origin)

    def reward_graph(self, reward: str | None) -> RewardGraph:
        if reward is None:
            return self.graphs[self.rewards[0]]
        if reward not in self.graphs:
            raise GraphError(
                f"no graph for reward {reward!r} (have: {', '.join(self.rewards)})",
                path=self.path,
                field="reward",
                hint="build it with `revind graph build --reward NAME`",
            )
        return self.graphs[reward]

    def summary(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "rewards": self.rewards,
            "nodes": self.num_nodes,
            "edges": {r: g.num_edges for r, g in self.graphs.items()},
            "origin": list(self.origin),
            "edge_cost": self.meta.edge_cost,
            "thresholds": asdict(self.meta.thresholds),
            "run": {k: v for k, v in self.meta.run.to_json().items() if k != "path"},
            "stats": {r: self.meta.stats.get("graphs", {}).get(r, {}) for r in self.rewards},
            "bounds": {
                "east": [float(self.east.min()), float(self.east.max())],
                "north": [float(self.north.min()), float(self.north.max())],
            },
        }


def load_graph(path: str | Path, *, features: bool = False) -> Graph:
    """Load ``GRAPH_DIR``: nodes and one CSR per reward (and the node features now, with ``features``).

    Every file is opened through one handle on the directory, so a directory replaced by a rename while it
    loads is read whole from the old one, or fails to load (a file the replacement removed), never mixed.
    Without ``features`` they are read from the path on first use.
    """
    path = Path(path)
    try:
        dir_fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except (FileNotFoundError, NotADirectoryError) as err:
        raise GraphError(
            f"missing {GRAPH_FILE}", path=path, hint="not a graph directory (`revind graph build`)"
        ) from err
    try:
        return _load_graph(path, dir_fd, features)
    finally:
        os.close(dir_fd)


def _parse_meta(data: bytes, meta_path: Path) -> GraphMeta:
    try:
        raw = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise GraphError(f"invalid JSON ({err})", path=meta_path) from err
    return GraphMeta.from_json(raw, meta_path)


def _read_file(path: Path, dir_fd: int, name: str, hint: str = "rebuild the graph") -> bytes:
    try:
        fd = os.open(name, os.O_RDONLY, dir_fd=dir_fd)
    except FileNotFoundError as err:
        raise GraphError("missing", path=path / name, hint=hint) from err
    with os.fdopen(fd, "rb") as f:
        return f.read()


def _read_parquet(path: Path, dir_fd: int, name: str) -> pa.Table:
    data = _read_file(path, dir_fd, name)
    try:
        return pq.read_table(pa.BufferReader(data))
    except (pa.ArrowException, OSError, ValueError) as err:
        raise GraphError(f"unreadable parquet ({err})", path=path / name, hint="rebuild the graph") from err


def _load_graph(path: Path, dir_fd: int, load_features: bool) -> Graph:
    data = _read_file(path, dir_fd, GRAPH_FILE, hint="not a graph directory (`revind graph build`)")
    meta = _parse_meta(data, path / GRAPH_FILE)
    rewards = meta.rewards
    nodes = _read_parquet(path, dir_fd, NODES_FILE)
    n = nodes.num_rows
    if n != meta.num_nodes:
        raise GraphError(f"{n} nodes, graph.json says {meta.num_nodes}", path=path / NODES_FILE)
    edges = _read_parquet(path, dir_fd, EDGES_FILE)
    try:
        reward_col = np.asarray(edges.column("reward").to_pylist(), dtype=object)
        src = edges.column("src").to_numpy().astype(np.int64)
        dst = edges.column("dst").to_numpy().astype(np.int64)
        cost = edges.column("cost").to_numpy()
        kind = (np.asarray(edges.column("kind").to_pylist(), dtype=object) == "learned").astype(np.uint8)
        d = edges.column("d").to_numpy()
    except (KeyError, pa.ArrowException) as err:
        raise GraphError(f"bad edge columns ({err})", path=path / EDGES_FILE, hint="rebuild the graph") from err
    if len(src) and (src.min() < 0 or dst.min() < 0 or src.max() >= n or dst.max() >= n):
        raise GraphError("edge endpoints outside the node range", path=path / EDGES_FILE, field="src")
    if len(cost) and not np.all(cost > 0):
        raise GraphError("edge costs must be strictly positive", path=path / EDGES_FILE, field="cost")
    graphs: dict[str, RewardGraph] = {}
    for r in rewards:
        sel = np.flatnonzero(reward_col == r)
        order = sel[np.lexsort((dst[sel], src[sel]))]
        indptr = np.r_[0, np.cumsum(np.bincount(src[order], minlength=n))].astype(np.int64)
        csr = sp.csr_matrix((cost[order], dst[order].astype(np.int32), indptr), shape=(n, n))
        graphs[r] = RewardGraph(r, csr, kind[order], d[order])

    def col(c: str) -> np.ndarray:
        try:
            return nodes.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
        except KeyError as err:
            raise GraphError("missing column", path=path / NODES_FILE, field=c, hint="rebuild the graph") from err

    features = None
    if load_features:
        try:
            features = np.load(io.BytesIO(_read_file(path, dir_fd, FEATURES_FILE)), allow_pickle=False)
        except ValueError as err:
            raise GraphError(f"unreadable ({err})", path=path / FEATURES_FILE, hint="rebuild the graph") from err
        if features.ndim != 2 or len(features) != n:
            raise GraphError(f"shape {features.shape}, expected ({n}, F)", path=path / FEATURES_FILE)
    graph = Graph(path, meta, nodes, col("east"), col("north"), col("heading"), col("lat"), col("lon"), graphs)
    graph._features = features
    return graph
