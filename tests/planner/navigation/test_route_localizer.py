"""Localization on a route with a closed-form distance model, subgoals, edge removal, and what the
navigator may import."""

from __future__ import annotations

import ast
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from datatools.geo import en_to_latlon
from planner.graph.build import build_from_dataset, select_nodes
from planner.graph.config import GraphConfig
from planner.graph.search import Planner
from planner.graph.storage import load_graph, write_graph
from planner.navigation.localization import RouteLocalizer, choose_subgoal
from planner.navigation.navigator import NavConfig, Navigator
from tests.planner.graph.conftest import ORIGIN, ClosedFormRun, polyline, trajectory_table, two_route_tables
from tests.planner.navigation.test_navigator import FlatWorld

FEATURES = np.ones((1, 2), np.float32)  # ClosedFormRun's step estimate does not look at the image


def chain(n: int = 11, spacing: float = 3.0) -> RouteLocalizer:
    east = np.arange(n) * spacing
    return RouteLocalizer(ClosedFormRun(), east, np.zeros(n), NavConfig())


def test_localization_moves_along_the_chain_monotonically() -> None:
    route = chain()
    seen = []
    for x in np.arange(0.0, 30.0, 0.3):
        seen.append(route.update(FEATURES, (float(x), 0.2), 0.0))
        assert not route.lost
    assert seen == sorted(seen), "progress along the route never goes back"
    assert seen[-1] == 10
    # at every step the localized node is at most one hop (plus the reached radius) ahead, never behind
    reached_m = NavConfig().reached_steps * 0.3
    for x, k in zip(np.arange(0.0, 30.0, 0.3), seen, strict=True):
        assert x - 3.0 - 1e-9 <= 3.0 * k <= x + 3.0 + reached_m + 1e-9, (x, k)


def test_hysteresis_holds_the_node_when_the_estimate_wobbles() -> None:
    route = chain()
    route.update(FEATURES, (10.0, 0.0), 0.0)
    held = route.index
    for dx in (-1.2, 0.8, -0.9, 0.5):  # GPS-like wobble around x = 10 m
        assert route.update(FEATURES, (10.0 + dx, 0.0), 0.0) >= held


def test_lost_when_every_window_node_is_far_and_found_again_near_the_route() -> None:
    route = chain(n=21)
    for x in np.arange(0.0, 9.0, 0.3):
        route.update(FEATURES, (float(x), 0.0), 0.0)
    assert route.index <= 4
    route.update(FEATURES, (30.0, 25.0), 0.0)  # the estimate jumps 25 m off the route: nothing in the gate
    assert route.lost
    before = route.relocalizations
    route.update(FEATURES, (45.2, 0.5), 0.0)  # back near node 15, beyond the old window (±4 around 3)
    assert route.relocalizations == before + 1
    assert route.index in (15, 16)
    assert not route.lost or route.update(FEATURES, (45.5, 0.5), 0.0) in (15, 16)


def test_subgoal_stays_inside_the_goal_window_and_never_cuts_a_corner() -> None:
    # an L-shaped route: 5 nodes east, then 5 nodes north
    east = np.r_[np.arange(5) * 3.0, np.full(5, 12.0)]
    north = np.r_[np.zeros(5), np.arange(1, 6) * 3.0]
    run = ClosedFormRun()
    route = RouteLocalizer(run, east, north, NavConfig())
    route.update(FEATURES, (6.0, 0.0), 0.0)
    k, target = choose_subgoal(route, (6.0, 0.0), 25.0, NavConfig())
    steps = run.steps(FEATURES, np.array([[0.0, 1.0, float(np.hypot(*(target - (6.0, 0.0))))]]))[0]
    assert steps <= 25.0
    assert k == 4  # the corner node: the next one (12, 3) would cut the corner by more than the corridor
    route.update(FEATURES, (11.8, 0.0), 0.0)
    k, _ = choose_subgoal(route, (11.8, 0.2), 25.0, NavConfig())
    assert k >= 5 and north[k] > 0  # round the corner, heading north


def test_long_hop_gives_a_subgoal_at_the_window_reach() -> None:
    east = np.array([0.0, 20.0])
    route = RouteLocalizer(ClosedFormRun(), east, np.zeros(2), NavConfig())
    route.update(FEATURES, (1.0, 0.0), 0.0)
    k, target = choose_subgoal(route, (1.0, 0.0), 25.0, NavConfig())
    assert k == 1
    reach = 0.8 * 25.0 * NavConfig().nominal_step_m
    assert target[0] == pytest.approx(1.0 + reach, abs=1e-6) and target[1] == 0.0


@pytest.fixture(scope="module")
def walled_planner(tmp_path_factory) -> Planner:
    from tests.planner.graph.conftest import write_dataset

    root: Path = tmp_path_factory.mktemp("walled")
    ds = write_dataset(root / "ds", two_route_tables())
    run = ClosedFormRun()
    write_graph(build_from_dataset(ds, run, None, GraphConfig()), root / "g", origin=ds.origin)
    return Planner(load_graph(root / "g"), run)


def test_an_undrivable_edge_is_dropped_and_the_route_replanned(walled_planner: Planner) -> None:
    goal = tuple(float(v) for v in en_to_latlon(60.0, 0.0, ORIGIN))
    # The distance reward prefers the straight route A -> B; a wall stands across it at x = 30 m.
    env = FlatWorld((0.0, 0.0, 0.0), wall=(30.0, 0.0, 2.0))
    config = NavConfig(stop_on_collision=False, stuck_steps=10, max_removals=20, max_steps=3000)
    r = Navigator(walled_planner, walled_planner.model, "distance", config).run(env, goal)
    assert r.edges_removed >= 1 and r.replans >= 2
    assert r.reason == "goal", r
    assert r.path_length_m > 75.0  # it went round by the arc (the straight line is 60 m)


def test_graph_nodes_take_the_fused_position() -> None:
    en = polyline([(0, 0), (30, 0)])
    t = trajectory_table("a", en)
    t = t.append_column("east", pa.array(en[:, 0])).append_column("north", pa.array(en[:, 1]))
    fused_lat, fused_lon = en_to_latlon(en[:, 0], en[:, 1] + 1.5, ORIGIN)  # the fusion moved it 1.5 m north
    t = t.append_column("fused_lat", pa.array(fused_lat)).append_column("fused_lon", pa.array(fused_lon))
    nodes = select_nodes(t, GraphConfig())
    assert np.allclose(nodes.lat, fused_lat[nodes.row]) and np.allclose(nodes.lon, fused_lon[nodes.row])


NAVIGATOR = Path(__file__).resolve().parents[3] / "planner" / "navigation" / "navigator.py"


def test_the_navigator_does_not_import_the_world_or_the_oracle() -> None:
    tree = ast.parse(NAVIGATOR.read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [m for m in names if m.startswith("datatools.synth") or "oracle" in m or "world" in m], names
    code = (
        "import sys, planner.navigation.navigator; print([m for m in sys.modules if m.startswith('datatools.synth')])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"
    assert math.isfinite(NavConfig().gate_m)
