"""Search: joining start and goal, Dijkstra on CSR, the answer, and the `revind plan` / `graph build` commands."""

from __future__ import annotations

import json
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from datatools.geo import en_to_latlon
from planner.graph import cli as graph_cli
from planner.graph.build import build_from_dataset
from planner.graph.config import GraphConfig
from planner.graph.errors import NoRouteError, QueryError
from planner.graph.search import Planner
from planner.graph.storage import RunLink, load_graph, write_graph
from revind import cli as revind_cli
from tests.planner.graph.conftest import (
    GREEN_RGB,
    GREY_RGB,
    ORIGIN,
    ClosedFormRun,
    jpeg,
    polyline,
    trajectory_table,
    write_dataset,
)


def _graph_dir(ds, tmp_path: Path, run: ClosedFormRun | None = None, **config) -> Path:
    run = run or ClosedFormRun()
    result = build_from_dataset(ds, run, None, GraphConfig(**config))
    out = tmp_path / "graph"
    write_graph(result, out, origin=ds.origin, run=RunLink(fingerprint=run.fingerprint))
    return out


def _ll(east: float, north: float) -> tuple[float, float]:
    lat, lon = en_to_latlon(east, north, ORIGIN)
    return float(lat), float(lon)


@pytest.fixture
def planner(two_route_dataset, tmp_path: Path) -> Planner:
    return Planner(load_graph(_graph_dir(two_route_dataset, tmp_path)), ClosedFormRun())


def _nx_cost(graph, reward: str, u: int, v: int) -> float:
    coo = graph.graphs[reward].csr.tocoo()
    g = nx.DiGraph()
    g.add_weighted_edges_from(zip(coo.row.tolist(), coo.col.tolist(), coo.data.tolist(), strict=True))
    return float(nx.dijkstra_path_length(g, u, v))


def test_grass_route_differs_from_the_distance_route_and_both_are_shortest(planner: Planner) -> None:
    a, b = _ll(0.5, 0.0), _ll(59.5, 0.0)
    grass = planner.plan(a, b, reward="grass")
    dist = planner.plan(a, b, reward="distance")
    g = planner.graph
    assert np.mean(g.north[grass.node_path] > 4) > 0.6  # mostly over the grass arc
    assert np.all(np.abs(g.north[dist.node_path]) < 1.0)  # straight across
    assert dist.length_m < grass.length_m
    for p in (grass, dist):
        assert p.total_cost == pytest.approx(_nx_cost(g, p.reward, p.node_path[0], p.node_path[-1]), rel=1e-9)
        assert p.total_cost == pytest.approx(sum(p.edge_costs), rel=1e-9)
        assert p.predicted_utility == pytest.approx(-p.total_cost)
        assert p.start.method == "nearest" and p.start.distance_m == pytest.approx(0.5, abs=0.35)
        assert len(p.waypoints) == len(p.node_path) and len(p.edge_costs) == len(p.node_path) - 1
        w0 = p.waypoints[0]
        assert abs(w0.x) < 1.0 and abs(w0.y) < 1.0  # local metres about the start


def test_start_image_joins_by_value_and_picks_the_cheapest_join(planner: Planner) -> None:
    g = planner.graph
    start_en = (1.0, 1.0)
    goal = _ll(59.5, 0.0)
    p = planner.plan(_ll(*start_en), goal, reward="grass", heading=0.0, image=jpeg(GREY_RGB))
    assert p.start.method == "image" and p.start.edges > 0
    assert p.edge_kinds[0] == "start" and p.waypoints[0].node == -1
    targets, costs, _ = planner.start_edges(*start_en, 0.0, jpeg(GREY_RGB), "grass")
    best = min(
        c + _nx_cost(g, "grass", int(t), p.goal.node) if t != p.goal.node else c
        for t, c in zip(targets, costs, strict=True)
    )
    assert p.total_cost == pytest.approx(best, rel=1e-9)
    # a green start image makes the first step cheaper
    p_green = planner.plan(_ll(*start_en), goal, reward="grass", heading=0.0, image=jpeg(GREEN_RGB))
    assert p_green.edge_costs[0] < p.edge_costs[0] or p_green.node_path != p.node_path


def test_bad_queries_are_query_errors(planner: Planner) -> None:
    a, b = _ll(0.0, 0.0), _ll(59.0, 0.0)
    for start, goal in [((float("nan"), a[1]), b), (a, (95.0, 0.0)), (a, (b[0], 200.0))]:
        with pytest.raises(QueryError):
            planner.plan(start, goal)
    with pytest.raises(QueryError, match="nearest graph node"):
        planner.plan(a, _ll(500.0, 500.0))
    with pytest.raises(QueryError, match="heading"):
        planner.plan(a, b, image=jpeg(GREY_RGB))
    with pytest.raises(QueryError, match="JPEG"):
        planner.plan(a, b, heading=0.0, image=b"\xff\xd8 not really a jpeg")
    with pytest.raises(QueryError, match="heading must be finite"):
        planner.plan(a, b, heading=float("inf"))
    with pytest.raises(Exception, match="no graph for reward"):
        planner.plan(a, b, reward="sunny")


def test_image_needs_the_run(planner: Planner) -> None:
    no_run = Planner(planner.graph, None)
    with pytest.raises(QueryError, match="not loaded"):
        no_run.plan(_ll(0, 0), _ll(59, 0), heading=0.0, image=jpeg(GREY_RGB))


def test_disconnected_parts_give_no_route(tmp_path: Path) -> None:
    tables = [
        trajectory_table("a", polyline([(0, 0), (20, 0)])),
        trajectory_table("b", polyline([(0, 40), (20, 40)]), t0=1.7e9),
    ]
    ds = write_dataset(tmp_path / "d", tables)
    planner = Planner(load_graph(_graph_dir(ds, tmp_path, ClosedFormRun(max_training_rho=8.0))))
    with pytest.raises(NoRouteError):
        planner.plan(_ll(0, 0), _ll(20, 40))
    # a temporal chain is one-way: driving it backwards needs learned edges, which exist here
    p = planner.plan(_ll(20, 0), _ll(0, 0), reward="distance")
    assert p.node_path[0] != p.node_path[-1]


def test_revind_plan_and_graph_build_commands(two_route_dataset, tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(graph_cli, "load_run_dir", lambda path: ClosedFormRun())
    out = tmp_path / "g"
    argv = ["graph", "build", str(two_route_dataset.path), "--run", str(tmp_path), "-o", str(out), "--json"]
    assert revind_cli.main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["graphs"]["grass"]["edges_after_pruning"] < summary["graphs"]["grass"]["edges_before_pruning"]
    assert revind_cli.main(argv) == 1  # output exists: one line, exit 1
    assert "output exists" in capsys.readouterr().err
    a, b = _ll(0.5, 0.0), _ll(59.5, 0.0)
    rc = revind_cli.main(["plan", str(out), "--start", f"{a[0]},{a[1]}", "--goal", f"{b[0]},{b[1]}", "--json"])
    assert rc == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["reward"] == "grass" and answer["total_cost"] > 0 and answer["waypoints"]
    rc = revind_cli.main(["plan", str(out), "--start", f"{a[0]},{a[1]}", "--goal", "10,10"])
    assert rc == 1
    assert "nearest graph node" in capsys.readouterr().err
