"""The graph directory, typed: graph.json read back field for field, its version checked, the run link."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from planner.graph.build import build_from_dataset
from planner.graph.config import GraphConfig
from planner.graph.errors import GraphError
from planner.graph.search import Planner
from planner.graph.storage import DatasetLink, GraphDir, GraphMeta, RunLink, build_graph_dir, load_graph, write_graph
from tests.planner.graph.conftest import ClosedFormRun


@pytest.fixture
def graph_dir(two_route_dataset, tmp_path: Path) -> Path:
    out = tmp_path / "graph"
    build_graph_dir(two_route_dataset, ClosedFormRun(), tmp_path / "run", out, GraphConfig())
    return out


def test_graph_json_reads_back_as_written(graph_dir: Path, two_route_dataset) -> None:
    raw = json.loads((graph_dir / "graph.json").read_text())
    meta = GraphMeta.from_json(raw, graph_dir / "graph.json")
    assert meta.to_json() == raw
    assert list(meta.to_json()) == list(raw)
    assert meta.run.fingerprint == ClosedFormRun.fingerprint
    assert meta.run.path == str((graph_dir.parent / "run").resolve())
    assert meta.dataset == DatasetLink(str(two_route_dataset.path.resolve()), two_route_dataset.fingerprint)
    assert GraphDir(graph_dir).read_meta() == meta == load_graph(graph_dir).meta


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [("version", 2, "version 2 not supported"), ("format", "revind-run", "format is 'revind-run'")],
)
def test_an_unknown_format_or_version_is_refused_naming_the_file_and_field(
    graph_dir: Path, field: str, value: object, message: str
) -> None:
    path = graph_dir / "graph.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), field: value}))
    for read in (lambda: load_graph(graph_dir), GraphDir(graph_dir).read_meta):
        with pytest.raises(GraphError) as err:
            read()
        line = err.value.one_line()
        assert str(path) in line and field in line and message in line and "\n" not in line


def test_a_missing_field_is_named(graph_dir: Path) -> None:
    path = graph_dir / "graph.json"
    raw = json.loads(path.read_text())
    del raw["thresholds"]
    path.write_text(json.dumps(raw))
    with pytest.raises(GraphError, match="thresholds"):
        load_graph(graph_dir)


def test_is_fresh_against_the_run_it_was_built_with(graph_dir: Path) -> None:
    class Retrained(ClosedFormRun):
        fingerprint = "retrained"

    assert GraphDir(graph_dir).is_fresh(ClosedFormRun())
    assert not GraphDir(graph_dir).is_fresh(Retrained())
    assert RunLink().matches(Retrained())  # a graph that recorded no run fingerprint cannot be stale


def test_planner_from_graph_dir(graph_dir: Path, two_route_dataset, tmp_path: Path) -> None:
    run = ClosedFormRun()
    gps_only = Planner.from_graph_dir(graph_dir, load_run=False)
    assert gps_only.model is None and gps_only.graph.num_nodes == load_graph(graph_dir).num_nodes
    assert Planner.from_graph_dir(graph_dir, model=run).model is run
    unlinked = tmp_path / "unlinked"
    result = build_from_dataset(two_route_dataset, run, None, GraphConfig())

    write_graph(result, unlinked, origin=two_route_dataset.origin)
    with pytest.raises(GraphError, match="names no run"):
        Planner.from_graph_dir(unlinked)
