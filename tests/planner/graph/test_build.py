"""Graph building: nodes, candidate pairs, temporal and learned edges, costs, storage."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from scipy.spatial.distance import cdist

from datatools.errors import OutputExistsError
from planner.graph.build import (
    KIND_LEARNED,
    KIND_TEMPORAL,
    GraphConfig,
    build_from_dataset,
    candidate_pairs,
    pair_goals,
    select_nodes,
)
from planner.graph.errors import GraphError
from planner.graph.model import edge_costs
from planner.graph.storage import RunLink, load_graph, write_graph
from tests.planner.graph.conftest import (
    STEP_M,
    ClosedFormRun,
    polyline,
    trajectory_table,
    write_dataset,
)


def _frames(ds):
    return ds.read_columns(["traj_id", "step", "timestamp", "lat", "lon", "east", "north", "heading", "x", "y"])


def test_nodes_every_spacing_metres_and_temporal_edges_stop_at_gaps(tmp_path: Path) -> None:
    en = polyline([(0, 0), (30, 0), (30, 30)])
    ds = write_dataset(tmp_path / "d", [trajectory_table("t", en, gaps=[50])], grass_reward=False)
    nodes = select_nodes(_frames(ds), GraphConfig(spacing_m=3.0))
    pos = np.column_stack([nodes.east, nodes.north])
    i, j = nodes.temporal[:, 0], nodes.temporal[:, 1]
    travelled = (nodes.row[j] - nodes.row[i]) * STEP_M  # steps of 0.3 m along the polyline
    assert np.all(travelled >= 3.0 - 1e-6)
    assert np.all(travelled <= 3.0 + STEP_M + 1e-6)
    assert nodes.step[0] == 0
    # 5 s pass before step 50: the node chain restarts there, with no temporal edge across
    after = int(np.argmax(nodes.step >= 50))
    assert nodes.step[after] == 50
    pairs = {tuple(p) for p in nodes.temporal.tolist()}
    assert (after - 1, after) not in pairs
    assert len(pairs) == len(nodes) - 2
    for (i, j), (f, g) in zip(nodes.temporal.tolist(), nodes.temporal_frames, strict=True):
        assert j == i + 1 and (f, g) == (nodes.row[i], nodes.row[j])
    assert np.all(np.isfinite(pos))


def test_spacing_is_measured_on_odometry_not_on_noisy_gps(tmp_path: Path) -> None:
    en = polyline([(0, 0), (60, 0)])
    noisy = en + np.random.default_rng(0).normal(0, 0.8, en.shape)  # GPS white noise like the synthetic world's
    t = trajectory_table("t", noisy)
    for name, values in (("x", en[:, 0]), ("y", en[:, 1])):  # odometry stays true
        t = t.set_column(t.schema.get_field_index(name), name, pa.array(values))
    frames = _frames(write_dataset(tmp_path / "d", [t], grass_reward=False))
    nodes = select_nodes(frames, GraphConfig(spacing_m=3.0))
    assert len(nodes) == pytest.approx(60 / 3.0 + 1, abs=1)
    # summed over fixes, the noise alone travels ~1.4 m per 0.3 m step: about four times too many nodes
    gps_only = select_nodes(frames.drop(["x", "y"]), GraphConfig(spacing_m=3.0))
    assert len(gps_only) > 2.5 * len(nodes)


def test_frames_without_fix_are_never_nodes_and_nan_heading_falls_back_to_travel(tmp_path: Path) -> None:
    en = polyline([(0, 0), (0, 20)])  # driving north
    t = trajectory_table("t", en, heading_nan=True, no_fix=[0, 1, 2, 20, 21])
    ds = write_dataset(tmp_path / "d", [t], grass_reward=False)
    nodes = select_nodes(_frames(ds), GraphConfig(spacing_m=3.0))
    assert not set(nodes.step.tolist()) & {0, 1, 2, 20, 21}
    assert nodes.step[0] == 3
    assert set(nodes.heading_source) == {"travel"}
    np.testing.assert_allclose(nodes.heading, np.pi / 2, atol=1e-6)


def test_candidate_pairs_are_exactly_the_pairs_under_the_radius() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 60, (300, 2))
    pairs = candidate_pairs(pts[:, 0], pts[:, 1], 7.5)
    dist = cdist(pts, pts)
    expected = np.argwhere((dist < 7.5) & ~np.eye(len(pts), dtype=bool))
    assert sorted(map(tuple, pairs.tolist())) == sorted(map(tuple, expected.tolist()))


def _build(ds, run=None, **config):
    run = run or ClosedFormRun()
    return build_from_dataset(ds, run, None, GraphConfig(**config))


def test_edges_follow_the_thresholds_and_costs_are_d_times_the_source_cost(two_route_dataset) -> None:
    run = ClosedFormRun(max_training_rho=8.0)
    result = _build(two_route_dataset, run, prune=False)
    nodes = result.nodes
    assert result.radius_m == pytest.approx(12.0)  # min(eta 100, 1.5 x 8)
    grass = result.edges["grass"]
    learned = grass.kind == KIND_LEARNED
    gap = np.hypot(nodes.east[grass.dst] - nodes.east[grass.src], nodes.north[grass.dst] - nodes.north[grass.src])
    assert np.all(gap[learned] < 12.0)
    assert np.all(grass.d[learned] < 50.0)
    # every learned candidate pair with d < tau is there, in both directions separately
    goals = pair_goals(nodes, grass.src[learned], grass.dst[learned])
    np.testing.assert_allclose(grass.d[learned], run.steps(None, goals), rtol=1e-5)
    # undiscounted cost: d x (per-step cost of the source frame) = 1 or 0.25 per step here
    feats = result.features[grass.src[learned]]
    moving = grass.d[learned] >= 1.0
    expected = grass.d[learned] * run.per_step_cost(feats)
    np.testing.assert_allclose(grass.cost[learned][moving], expected[moving], rtol=1e-4)
    # coincident nodes (d ~ 0): one step at the floor 0.5 x k_min
    np.testing.assert_allclose(grass.cost[learned][~moving], 0.5 * 0.25)
    assert np.all(grass.cost > 0) and np.all(result.edges["distance"].cost > 0)
    # temporal edges: the recorded cost from the dataset's reward set (sum of -r over the frames between)
    temporal = grass.kind == KIND_TEMPORAL
    assert temporal.sum() == len(nodes.temporal)
    assert result.stats["graphs"]["grass"]["temporal_cost_source"] == "reward set"
    reward = two_route_dataset.read_column_set("rewards", "grass").column("reward").to_numpy()
    recorded = {
        (i, j): -reward[f:g].sum()
        for (i, j), (f, g) in zip(nodes.temporal.tolist(), nodes.temporal_frames, strict=True)
    }
    got = {
        (int(s), int(d)): c
        for s, d, c in zip(grass.src[temporal], grass.dst[temporal], grass.cost[temporal], strict=True)
    }
    assert got.keys() == recorded.keys()
    np.testing.assert_allclose([got[k] for k in recorded], list(recorded.values()), rtol=1e-5)
    # directed: where source images differ, i->j and j->i cost differently
    key = {(int(s), int(d)): c for s, d, c in zip(grass.src, grass.dst, grass.cost, strict=True)}
    assert any(abs(c - key[(d, s)]) > 1e-6 for (s, d), c in key.items() if (d, s) in key)


def test_tau_and_radius_bound_the_learned_edges(two_route_dataset) -> None:
    tight = _build(two_route_dataset, ClosedFormRun(max_training_rho=100.0), prune=False, tau_steps=10.0)
    learned = tight.edges["distance"].kind == KIND_LEARNED
    assert np.all(tight.edges["distance"].d[learned] < 10.0)
    assert tight.radius_m == pytest.approx(100.0)  # eta caps 1.5 x 100


def test_pruning_keeps_shortest_path_costs_of_a_built_graph(two_route_dataset) -> None:
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    full = _build(two_route_dataset, prune=False)
    pruned = _build(two_route_dataset, prune=True)
    n = len(full.nodes)
    for r in ("grass", "distance"):
        a, b = full.edges[r], pruned.edges[r]
        assert len(b) < len(a)
        da = dijkstra(csr_matrix((a.cost, (a.src, a.dst)), shape=(n, n)))
        db = dijkstra(csr_matrix((b.cost, (b.src, b.dst)), shape=(n, n)))
        np.testing.assert_allclose(db, da, rtol=1e-9)
        g = pruned.stats["graphs"][r]
        assert g["edges_before_pruning"] == len(a) and g["edges_after_pruning"] == len(b)


def test_features_once_per_node(two_route_dataset) -> None:
    run = ClosedFormRun()
    result = _build(two_route_dataset, run)
    assert run.encoded_frames == len(result.nodes)
    assert result.features.shape == (len(result.nodes), 2)


def test_neg_v_mode_uses_minus_v(two_route_dataset) -> None:
    run = ClosedFormRun()
    result = _build(two_route_dataset, run, prune=False, edge_cost="neg-v")
    e = result.edges["grass"]
    goals = pair_goals(result.nodes, e.src, e.dst)
    expected = -run.value(result.features[e.src], goals, "grass")
    floor = 0.5 * 0.25 * np.maximum(run.steps(None, goals), 1.0)
    np.testing.assert_allclose(e.cost, np.maximum(expected, floor), rtol=1e-5)
    assert result.stats["graphs"]["grass"]["temporal_cost_source"] == "model"


def test_edge_cost_floor_and_positivity() -> None:
    d = np.array([0.0, 10.0, 10.0])
    vd = np.array([-0.5, -9.5, -9.5])
    vr = np.array([-0.01, -0.1, np.nan])
    cost = edge_costs(d, vr, vd, k_min=0.25, mode="undiscounted")
    np.testing.assert_allclose(cost, [0.125, 1.25, 1.25])  # d clipped to 1; floors 0.5 x 0.25 x d


def test_unknown_reward_and_missing_floor_are_one_line_errors(two_route_dataset, tmp_path: Path) -> None:
    with pytest.raises(GraphError, match="no value head"):
        build_from_dataset(two_route_dataset, ClosedFormRun(), ["sunny"])
    ds = write_dataset(tmp_path / "nolabels", [trajectory_table("t", polyline([(0, 0), (9, 0)]))], grass_reward=False)
    with pytest.raises(GraphError, match="k_min"):
        build_from_dataset(ds, ClosedFormRun(), ["grass"])
    result = build_from_dataset(ds, ClosedFormRun(), ["grass"], k_min={"grass": 0.25})
    assert result.stats["graphs"]["grass"]["temporal_cost_source"] == "model"


def test_write_and_load_round_trip(two_route_dataset, tmp_path: Path) -> None:
    result = _build(two_route_dataset)
    out = tmp_path / "graph"
    write_graph(result, out, origin=two_route_dataset.origin, run=RunLink(fingerprint="x"))
    with pytest.raises(OutputExistsError):
        write_graph(result, out, origin=two_route_dataset.origin)
    g = load_graph(out)
    assert g.rewards == ["grass", "distance"]
    assert g.num_nodes == len(result.nodes)
    for r in g.rewards:
        es = result.edges[r]
        coo = g.graphs[r].csr.tocoo()
        got = sorted(zip(coo.row.tolist(), coo.col.tolist(), coo.data.tolist(), strict=True))
        want = sorted(zip(es.src.tolist(), es.dst.tolist(), es.cost.tolist(), strict=True))
        assert got == want
    np.testing.assert_array_equal(np.asarray(g.features), result.features)
    meta = g.meta
    assert meta.thresholds.tau_steps == 50.0 and meta.run.fingerprint == "x"
    assert meta.stats["graphs"]["grass"]["edges_after_pruning"] == g.graphs["grass"].num_edges


def test_load_refuses_a_broken_graph_dir(two_route_dataset, tmp_path: Path) -> None:
    with pytest.raises(GraphError, match="graph.json"):
        load_graph(tmp_path)
    out = tmp_path / "g"
    write_graph(_build(two_route_dataset), out, origin=two_route_dataset.origin)
    (out / "edges.parquet").unlink()
    with pytest.raises(GraphError, match="missing"):
        load_graph(out)


def test_node_frames_come_from_an_existing_frames_cache(two_route_dataset, monkeypatch) -> None:
    frames_cache = pytest.importorskip("planner.iql.frames_cache")
    run = ClosedFormRun()

    def no_decoding(jpegs):
        raise AssertionError("decoded JPEGs although the frames cache exists")

    frames_cache.frames_for(two_route_dataset, size=run.image_size)
    monkeypatch.setattr(run, "preprocess", no_decoding)
    result = _build(two_route_dataset, run)
    assert run.encoded_frames == len(result.nodes)
    assert np.all(result.features[:, 0] >= 0)
