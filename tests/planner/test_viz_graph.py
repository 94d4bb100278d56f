"""Graph recordings and the ``revind viz`` commands, read back from the .rrd.

The graph is drawn in the test on a hand-made synthetic world (north half grass, west half sunny): a
straight pavement route A -> B along y = 5 m and a longer detour over the lawn. Under ``distance`` the
straight route is shorter; under ``grass`` (per-step cost 0.25 on grass, 1 elsewhere) the detour is
cheaper, so the two rewards' routes differ and their true grass fractions are known.
"""

from __future__ import annotations

import json
import socket
import time
import urllib.request
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from datatools.cli import bundled_recon_sample
from datatools.dataset import DatasetWriter
from datatools.geo import latlon_to_en
from datatools.images import decode, encode_jpeg
from datatools.recon import convert_recon
from datatools.synth.world import GRASS, PAVEMENT, World
from datatools.viz import read_blueprint_views, read_recording, stop_viewer, view_recording, web_viewer_url
from planner.viz import log_graphs
from planner.viz.layout import MAP_PANEL_PX
from planner.viz.log import EDGE_COLORMAP_START, GRAPH_VIEW_SCALE, NODE_RADIUS_PX, edge_colors
from planner.viz.routes import ROUTE_COLORS
from revind.cli import main

SIZE_M = 40.0
CELL_M = 0.25
STEP_M = 0.28
A, B = (5.0, 5.0), (35.0, 5.0)
STRAIGHT = [A, (10.0, 5.0), (15.0, 5.0), (20.0, 5.0), (25.0, 5.0), (30.0, 5.0), B]
DETOUR = [(5.0, 12.0), (12.0, 14.0), (20.0, 15.0), (28.0, 14.0), (35.0, 12.0)]


def make_world() -> World:
    n = int(SIZE_M / CELL_M)
    terrain = np.full((n, n), PAVEMENT, np.uint8)
    terrain[int(10 / CELL_M) :] = GRASS  # y >= 10 m (rows count from the south)
    sunny = np.zeros((n, n), bool)
    sunny[:, : int(20 / CELL_M)] = True  # x < 20 m
    zeros = np.zeros((n, n), np.float32)
    return World(
        world_id="viz-test",
        seed=3,
        m_per_cell=CELL_M,
        terrain=terrain,
        solid_height=zeros.copy(),
        canopy_bottom=zeros.copy(),
        canopy_top=zeros.copy(),
        sunny=sunny,
        markings=np.zeros((n, n), bool),
        solid_bgr=np.zeros((n, n, 3), np.uint8),
        canopy_bgr=np.zeros((n, n, 3), np.uint8),
        sun_azimuth=0.5,
        sun_elevation=0.8,
    )


def node_xy() -> np.ndarray:
    return np.array(STRAIGHT + DETOUR, dtype=np.float64)


def grass_k(world: World, xy: np.ndarray, a: int, b: int) -> float:
    on_grass = world.terrain_at(xy[[a, b]]) == GRASS
    return 0.25 if on_grass.all() else 1.0


def write_graph_dir(
    path: Path, world: World, dataset: Path | None = None
) -> dict[str, list[tuple[int, int, float, float]]]:
    """graph.json, nodes.parquet and edges.parquet in the documented layout; returns the edges per reward."""
    xy = node_xy()
    latlon = world.world_to_latlon(xy)
    origin = world.gps_origin
    east, north = latlon_to_en(latlon[:, 0], latlon[:, 1], origin)
    n = len(xy)
    straight = list(range(len(STRAIGHT)))
    detour = [0] + list(range(len(STRAIGHT), n)) + [len(STRAIGHT) - 1]
    pairs = []
    for chain in (straight, detour):
        for a, b in zip(chain[:-1], chain[1:], strict=True):
            pairs += [(a, b), (b, a)]
    pairs.sort()
    edges: dict[str, list[tuple[int, int, float, float]]] = {"distance": [], "grass": []}
    for a, b in pairs:
        d = float(np.hypot(*(xy[b] - xy[a]))) / STEP_M
        edges["distance"].append((a, b, d, d))
        edges["grass"].append((a, b, d * grass_k(world, xy, a, b), d))
    path.mkdir(parents=True)
    pq.write_table(
        pa.table(
            {
                "node": pa.array(np.arange(n), pa.int32()),
                "row": pa.array(np.arange(n), pa.int64()),
                "traj_id": ["t"] * n,
                "step": pa.array(np.arange(n), pa.int32()),
                "timestamp": 1.6e9 + np.arange(n, dtype=float),
                "lat": latlon[:, 0],
                "lon": latlon[:, 1],
                "east": east,
                "north": north,
                "heading": np.zeros(n),
                "heading_source": ["gps_fit"] * n,
            }
        ),
        path / "nodes.parquet",
    )
    rows = [(r, a, b, c, d) for r, es in edges.items() for a, b, c, d in es]
    pq.write_table(
        pa.table(
            {
                "reward": [r[0] for r in rows],
                "src": pa.array([r[1] for r in rows], pa.int32()),
                "dst": pa.array([r[2] for r in rows], pa.int32()),
                "cost": [r[3] for r in rows],
                "kind": ["temporal"] * len(rows),
                "d": pa.array([r[4] for r in rows], pa.float32()),
            }
        ),
        path / "edges.parquet",
    )
    meta = {
        "format": "revind-graph",
        "version": 1,
        "name": "lawn",
        "rewards": ["distance", "grass"],
        "num_nodes": n,
        "origin": list(origin),
        "thresholds": {"tau_steps": 50.0, "radius_m": 30.0, "eta_m": 100.0, "gap_s": 1.0, "spacing_m": 3.0},
        "edge_cost": "undiscounted",
        "k_min": {"distance": 1.0, "grass": 0.25},
        "dataset": {"path": str(dataset)} if dataset is not None else {},
    }
    (path / "graph.json").write_text(json.dumps(meta))
    return edges


@pytest.fixture(scope="module")
def lawn(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, World, dict]:
    tmp = tmp_path_factory.mktemp("vizgraph")
    world = make_world()
    world.save(tmp / "world.npz")
    edges = write_graph_dir(tmp / "graph", world)
    return tmp / "graph", tmp / "world.npz", world, edges


def _latlon(world: World, xy: tuple[float, float]) -> tuple[float, float]:
    lat, lon = world.world_to_latlon(np.array(xy))
    return float(lat), float(lon)


def test_nodes_edges_by_cost_and_routes_per_reward(lawn, tmp_path: Path) -> None:
    graph_dir, _, world, edges = lawn
    out = tmp_path / "g.rrd"
    plan = (_latlon(world, A), _latlon(world, B))
    s = log_graphs([graph_dir], out, plans=[plan], world=world)
    rec = read_recording(out)
    xy = node_xy()
    latlon = world.world_to_latlon(xy)
    n = len(xy)

    nodes = rec["/map/lawn/nodes"]
    np.testing.assert_allclose(np.array(nodes.static_value("GeoPoints:positions")), latlon)
    assert nodes.static_value("GeoPoints:radii") == [-NODE_RADIUS_PX]  # small: routes and edges stay visible
    for reward in ("distance", "grass"):
        g = rec[f"/graph/lawn/{reward}"]
        assert g.static_value("GraphNodes:node_ids") == [str(i) for i in range(n)]
        assert g.static_value("GraphNodes:show_labels") == [False]  # no id labels by default
        assert "GraphNodes:labels" not in g.static
        np.testing.assert_allclose(
            np.array(g.static_value("GraphNodes:positions"))[:, 0] / GRAPH_VIEW_SCALE,
            latlon_to_en(latlon[:, 0], latlon[:, 1], world.gps_origin)[0],
            atol=1e-6,
        )
        pairs = [(e["first"], e["second"]) for e in g.static_value("GraphEdges:edges")]
        assert pairs == [(str(a), str(b)) for a, b, _, _ in edges[reward]]
        assert g.static_value("GraphEdges:graph_type") == [2]  # directed
        strips = rec[f"/map/lawn/{reward}/edges"].static_value("GeoLineStrings:line_strings")
        assert len(strips) == len(edges[reward]) == s.edges["lawn"][reward]
    # colour = cost per step (cost / d, d stored as float32) over the reward's range, from viridis' blue end
    per_step = np.array([c / float(np.float32(d)) for _, _, c, d in edges["grass"]])
    colors = rec["/map/lawn/grass/edges"].static_value("GeoLineStrings:colors")
    want = edge_colors(per_step, per_step.min(), per_step.max())
    assert colors == [int.from_bytes(bytes(c), "big") for c in want]
    assert len(set(colors)) == 2  # lawn edges and pavement edges
    assert len(set(rec["/map/lawn/distance/edges"].static_value("GeoLineStrings:colors"))) == 1
    assert EDGE_COLORMAP_START > 0

    routes = {r.reward: r for r in s.routes}
    straight = list(range(len(STRAIGHT)))
    detour = [0] + list(range(len(STRAIGHT), n)) + [len(STRAIGHT) - 1]
    assert routes["distance"].nodes == straight
    assert routes["grass"].nodes == detour
    red = int.from_bytes(bytes(ROUTE_COLORS[0][1]), "big")
    for reward, chain in (("distance", straight), ("grass", detour)):
        assert routes[reward].route_id == "R1"  # one pair: one id and one colour under every reward
        route = rec[f"/map/lawn/{reward}/routes/R1"]
        line = route.static_value("GeoLineStrings:line_strings")
        assert len(line) == 1 and route.static_value("GeoLineStrings:colors") == [red]
        np.testing.assert_allclose(np.array(line[0]), latlon[chain])
        overhead = rec[f"/overhead/lawn/{reward}/routes"]
        pixels = overhead.static_value("LineStrips2D:strips")[0]
        want_px = np.column_stack([xy[chain, 0], SIZE_M - xy[chain, 1]]) / CELL_M
        np.testing.assert_allclose(np.array(pixels), want_px, atol=0.05)
        assert overhead.static_value("LineStrips2D:labels") == ["R1"]
        assert overhead.static_value("LineStrips2D:colors") == [red]
    # true fractions on the world's rasters: the straight route is all pavement, half of it sunny
    assert routes["distance"].true_grass == 0.0
    assert routes["distance"].true_sunny == pytest.approx(0.5, abs=0.02)
    assert routes["grass"].true_grass > 0.6
    assert routes["grass"].length_m > routes["distance"].length_m
    table = rec["/routes"].static_value("TextDocument:text")[0]
    assert "| R1 (red) | grass |" in table and f"{routes['grass'].true_grass:.2f}" in table
    assert "| graph |" not in table.splitlines()[0]  # one graph: no graph column

    views = read_blueprint_views(out)
    maps = [v for v in views if v.kind == "Map"]
    assert [v.name for v in maps] == [  # side by side, one per reward, the cost scale in the title
        "distance: edges (one cost per step, 1.00) and routes",
        f"grass: edges by cost per step, blue {per_step.min():.2f} to yellow {per_step.max():.2f}; routes",
    ]
    from datatools.viz import fit_map_zoom

    for view in maps:  # framed on the graph
        assert view.properties["MapZoom:zoom"] == [
            pytest.approx(fit_map_zoom(latlon[:, 0], latlon[:, 1], MAP_PANEL_PX))
        ]
    assert [v.name for v in views if v.kind == "2D"] == ["distance: overhead", "grass: overhead"]
    graph_views = [v for v in views if v.kind == "Graph"]
    assert {v.origin for v in graph_views} == {"graph/lawn/distance", "graph/lawn/grass"}
    east = latlon_to_en(latlon[:, 0], latlon[:, 1], world.gps_origin)[0] * GRAPH_VIEW_SCALE
    for view in graph_views:  # framed on the nodes
        (x_lo, x_hi) = view.properties["VisualBounds2D:range"][0]["x_range"]
        assert x_lo < east.min() < east.max() < x_hi

    image = decode(bytes(rec["/overhead/lawn/image"].static_value("EncodedImage:blob")[0]))
    assert image.shape[:2] == (160, 160)
    top, bottom = image[:40].astype(float), image[-20:].astype(float)

    def greenness(bgr: np.ndarray) -> float:
        return float((bgr[..., 1] - bgr[..., [0, 2]].mean(axis=-1)).mean())

    assert greenness(top) > greenness(bottom) + 20  # north (the lawn) is up


def test_two_graph_dirs_one_reward_and_a_query_off_the_map(lawn, tmp_path: Path) -> None:
    graph_dir, _, world, _ = lawn
    out = tmp_path / "two.rrd"
    far = _latlon(world, (500.0, 500.0))
    plans = [(_latlon(world, A), _latlon(world, B)), (_latlon(world, A), far)]
    s = log_graphs([graph_dir, graph_dir], out, plans=plans, rewards=["grass"])
    assert s.graphs == ["lawn", "lawn_2"]
    rec = read_recording(out)
    assert "/map/lawn_2/grass/routes/R1" in rec and "/map/lawn/distance/edges" not in rec
    assert not [p for p in rec if p.startswith("/overhead")]  # no world given, none found
    failed = [r for r in s.routes if r.error]
    assert len(failed) == 2 and all("nearest graph node" in r.error for r in failed)
    assert {r.route_id for r in failed} == {"R2"}
    assert [p for p in rec if p.startswith("/map/lawn/grass/routes/")] == ["/map/lawn/grass/routes/R1"]
    table = rec["/routes"].static_value("TextDocument:text")[0]
    assert table.splitlines()[0].startswith("| route | graph | reward |")  # two graphs: a graph column
    assert "| R2 (white) | lawn_2 | grass |" in table


def test_the_world_of_a_graph_built_from_synth_data_is_found(lawn, tmp_path: Path) -> None:
    """graph.json -> its dataset -> the synth output of its sources -> the world of the nodes' drives."""
    _, world_file, world, _ = lawn
    synth = tmp_path / "synth"
    (synth / "worlds" / "w").mkdir(parents=True)
    (synth / "worlds" / "w" / "world.npz").write_bytes(world_file.read_bytes())
    manifest = {
        "format": "revind-synth",
        "version": 1,
        "worlds": [{"world_id": "w", "world_file": "worlds/w/world.npz", "files": [{"traj_id": "t"}]}],
    }
    (synth / "synth.json").write_text(json.dumps(manifest))
    jpeg = encode_jpeg(np.zeros((48, 64, 3), np.uint8))
    with DatasetWriter(tmp_path / "ds", sources=[str(synth / "hdf5" / "t.hdf5")]) as w:
        w.add_trajectory(
            pa.table(
                {
                    "traj_id": ["t"] * 2,
                    "step": pa.array([0, 1], pa.int32()),
                    "timestamp": [1.6e9, 1.6e9 + 0.28],
                    "image": pa.array([jpeg, jpeg], pa.binary()),
                    **{c: [0.0, 0.0] for c in ("lat", "lon", "x", "y", "yaw")},
                    "linear_velocity": pa.array([0.0, 0.0], pa.float32()),
                    "angular_velocity": pa.array([0.0, 0.0], pa.float32()),
                    "collision": [False, False],
                }
            )
        )
    write_graph_dir(tmp_path / "graph", world, dataset=tmp_path / "ds")
    plan = [(_latlon(world, A), _latlon(world, B))]
    s = log_graphs([tmp_path / "graph"], tmp_path / "auto.rrd", plans=plan)
    rec = read_recording(tmp_path / "auto.rrd")
    assert "/overhead/lawn/image" in rec and "/overhead/lawn/grass/routes" in rec
    assert {r.reward: r.true_grass for r in s.routes}["distance"] == 0.0  # no ground truth: through GPS

    # With a ground truth the routes are measured and drawn through the nodes' true positions: here the
    # GPS of the straight route was 6 m south of where the robot really drove, on the lawn (y >= 10 m).
    xy = node_xy()
    true = xy + np.where(np.arange(len(xy)) < len(STRAIGHT), 6.0, 0.0)[:, None] * np.array([0.0, 1.0])
    gt = {"traj_id": ["t"] * len(xy), "step": pa.array(np.arange(len(xy)), pa.int32()), "x": true[:, 0]}
    pq.write_table(pa.table({**gt, "y": true[:, 1]}), synth / "ground_truth.parquet")
    s = log_graphs([tmp_path / "graph"], tmp_path / "truth.rrd", plans=plan)
    distance = next(r for r in s.routes if r.reward == "distance")
    assert distance.true_grass == 1.0
    np.testing.assert_allclose(distance.true_xy, true[: len(STRAIGHT)])
    pixels = read_recording(tmp_path / "truth.rrd")["/overhead/lawn/distance/routes"].static_value(
        "LineStrips2D:strips"
    )
    np.testing.assert_allclose(np.array(pixels[0])[:, 1], np.full(len(STRAIGHT), (SIZE_M - 11.0) / CELL_M), atol=0.05)
    s = log_graphs([tmp_path / "graph"], tmp_path / "off.rrd", plans=[], world=None)
    assert not [p for p in read_recording(tmp_path / "off.rrd") if p.startswith("/overhead")]


def test_viz_commands(lawn, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    graph_dir, world_file, world, _ = lawn
    out = tmp_path / "cli.rrd"
    a, b = (",".join(f"{v:.9f}" for v in _latlon(world, p)) for p in (A, B))
    args = ["viz", "graph", str(graph_dir), "-o", str(out), "--plan", a, b, "--world", str(world_file)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "| R1 (red) | distance |" in printed and "| R1 (red) | grass |" in printed
    assert "/overhead/lawn/image" in read_recording(out)

    assert main(args) == 1
    assert "output exists" in capsys.readouterr().err
    assert main([*args[:5], "--reward", "sunny", "--overwrite"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no graph has reward 'sunny'" in err

    ds = tmp_path / "recon"
    convert_recon([bundled_recon_sample()], ds, workers=1, progress=False)
    rrd = tmp_path / "ds.rrd"
    assert main(["viz", "dataset", str(ds), "-o", str(rrd), "--every", "7"]) == 0
    assert "42 frames of 3 trajectories, 7 images" in capsys.readouterr().out
    assert read_recording(rrd)["/camera"].rows == 7  # steps 0 | 0, 7, 14, 21 | 0, 7
    assert main(["viz", "dataset", str(ds), "-o", str(tmp_path / "x.rrd"), "--labels", "grass"]) == 1
    assert "no label set named 'grass'" in capsys.readouterr().err


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_hosts_a_finished_recording(lawn, tmp_path: Path) -> None:
    graph_dir, _, _, _ = lawn
    out = tmp_path / "serve.rrd"
    log_graphs([graph_dir], out)
    grpc_port, web_port = _free_port(), _free_port()
    proc = view_recording(out, serve=True, port=grpc_port, web_port=web_port)
    try:
        deadline = time.monotonic() + 60
        up = False
        while time.monotonic() < deadline and proc.poll() is None and not up:
            up = all(_listening(p) for p in (grpc_port, web_port))
            time.sleep(0.2)
        assert up, f"rerun --serve-web did not listen on {grpc_port} and {web_port} (exit {proc.poll()})"
        with urllib.request.urlopen(web_viewer_url(grpc_port, web_port), timeout=10) as page:
            assert b"web viewer" in page.read(4096)
    finally:
        stop_viewer(proc)
