"""Dataset recordings, read back from the .rrd: entity paths, row counts, timelines and values."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from rerun.chunk import RrdReader

from datatools.cli import bundled_recon_sample
from datatools.dataset import Dataset, DatasetWriter
from datatools.errors import DatasetError, InputError, OutputExistsError
from datatools.recon import convert_recon, read_trajectory
from datatools.viz import (
    EntityData,
    entity_part,
    fit_map_zoom,
    label_colors,
    log_dataset,
    read_blueprint_views,
    read_recording,
)
from datatools.viz.colors import ROBOT_RGBA, SOURCE_COLORS, colored_runs
from datatools.viz.layout import (
    MAP_PANEL_PX,
    headroom_range,
    label_concept,
    plan_concept_plots,
    series_styles,
    truth_of_concept,
)
from datatools.viz.log import COLLISION_RADIUS_PX, ROBOT_RADII_PX
from datatools.viz.streams import FRAME_TIMELINE, TIME_TIMELINE

SCALARS = "Scalars:scalars"


def packed(rgba: tuple[int, ...] | np.ndarray) -> int:
    """A colour as the recording stores it (0xRRGGBBAA)."""
    return int.from_bytes(bytes(np.asarray(rgba, dtype=np.uint8)), "big")


def points(ent: EntityData) -> tuple[list[int], list[float]]:
    """(frames, values) of the rows of a series that hold a value, in frame order."""
    rows = [(f, v) for f, v in zip(ent.timelines[FRAME_TIMELINE], ent.values(SCALARS), strict=True) if v]
    return [f for f, _ in rows], [v[0] for _, v in rows]


def breaks(ent: EntityData, timeline: str = FRAME_TIMELINE) -> list[float]:
    """Where a series' line is broken: its rows with no value (on ``timeline``)."""
    return [t for t, v in zip(ent.timelines[timeline], ent.values(SCALARS), strict=True) if not v]


def check_breaks(ent: EntityData, f: dict[str, np.ndarray], rows: np.ndarray) -> None:
    """The series has a break before the first of ``rows`` of every trajectory but the first, in the
    gap between the two drives on the ``time`` timeline, and nowhere else."""
    traj = f["traj_id"][rows]
    starts = np.flatnonzero(traj[1:] != traj[:-1]) + 1
    assert breaks(ent) == rows[starts].tolist()
    gaps = breaks(ent, TIME_TIMELINE)
    assert len(gaps) == len(starts)
    for t, first in zip(gaps, starts, strict=True):
        assert f["timestamp"][rows[first - 1]] < t < f["timestamp"][rows[first]]


@pytest.fixture(scope="module")
def sample(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    """The real RECON sample (3 trajectories, 42 frames) with two label sets of one concept and a reward."""
    out = tmp_path_factory.mktemp("viz") / "recon"
    convert_recon([bundled_recon_sample()], out, workers=1, progress=False)
    ds = Dataset(out)
    n = ds.num_frames
    rng = np.random.default_rng(0)
    hsv = (rng.random(n) > 0.5).astype(np.float32)
    manual = np.full(n, np.nan, np.float32)
    manual[::3] = hsv[::3]
    manual[1::7] = 1 - hsv[1::7]
    for name, values, kind in (("grass_hsv", hsv, "hsv"), ("grass_manual", manual, "manual")):
        w = ds.column_set_writer("labels", name, {"test": name})
        w.write_shard(0, pa.table({"value": pa.array(values, pa.float32())}))
        w.commit({"labeler": kind})
    w = ds.column_set_writer("rewards", "grass", {"test": 1})
    w.write_shard(0, pa.table({"reward": pa.array(-1 + 0.75 * hsv, pa.float32())}))
    w.commit({"spec": {"expression": "-1 + 0.75 * grass_hsv"}})
    return ds


def _frames(ds: Dataset) -> dict[str, np.ndarray]:
    t = ds.read_columns(["traj_id", "step", "timestamp", "lat", "lon", "x", "y", "collision", "image"])
    out = {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names if c not in ("traj_id", "image")}
    out["traj_id"] = np.asarray(t.column("traj_id").to_pylist(), dtype=object)
    out["image"] = t.column("image").to_pylist()
    return out


def _labels(ds: Dataset, name: str) -> np.ndarray:
    return ds.read_column_set("labels", name, ["value"]).column("value").to_numpy(zero_copy_only=False)


def test_everything_of_a_dataset_is_in_the_recording(sample: Dataset, tmp_path: Path) -> None:
    out = tmp_path / "all.rrd"
    summary = log_dataset(sample, out, every=2)
    rec = read_recording(out)
    f = _frames(sample)
    n = sample.num_frames
    assert summary.frames == n and summary.trajectories == 3
    assert summary.labels == ["grass_hsv", "grass_manual"] and summary.rewards == ["grass"]

    colors = {"grass_hsv": SOURCE_COLORS["hsv"], "grass_manual": SOURCE_COLORS["manual"]}
    for name, title in (("grass_hsv", "HSV label grass_hsv"), ("grass_manual", "manual label grass_manual")):
        values = _labels(sample, name)
        ent = rec[f"/labels/{name}"]
        labelled = np.flatnonzero(np.isfinite(values))  # NaN = not labelled: no point
        frames, got = points(ent)
        assert frames == labelled.tolist()
        np.testing.assert_allclose(got, values[labelled], rtol=1e-6)
        times = [t for t, v in zip(ent.timelines[TIME_TIMELINE], ent.values(SCALARS), strict=True) if v]
        np.testing.assert_allclose(times, f["timestamp"][labelled], atol=1e-6)
        check_breaks(ent, f, labelled)  # no line joins two drives
        assert ent.static_value("SeriesLines:names") == [title]  # the source in the legend
        assert ent.static_value("SeriesLines:colors") == [packed(colors[name])]
    assert len(points(rec["/labels/grass_manual"])[0]) < n

    reward = rec["/rewards/grass"]
    assert points(reward)[0] == list(range(n))
    np.testing.assert_allclose(points(reward)[1], -1 + 0.75 * _labels(sample, "grass_hsv"), rtol=1e-6)
    check_breaks(reward, f, np.arange(n))
    assert len(breaks(reward)) == 2  # three trajectories

    camera = rec["/camera"]
    picked = np.flatnonzero(f["step"] % 2 == 0)
    assert camera.rows == summary.images == len(picked)
    assert camera.timelines[FRAME_TIMELINE] == picked.tolist()
    blobs = [bytes(b) for b in camera.flat("EncodedImage:blob")]
    assert blobs == [f["image"][i] for i in picked]  # the recorded JPEGs, byte-exact
    assert set(camera.flat("EncodedImage:media_type")) == {"image/jpeg"}

    robot = rec["/map/robot"]  # per frame: a black rim under a white disc
    assert robot.rows == n
    positions = np.array(robot.flat("GeoPoints:positions"))
    np.testing.assert_allclose(positions[0::2], np.column_stack([f["lat"], f["lon"]]))
    np.testing.assert_allclose(positions[1::2], positions[0::2])
    assert robot.flat("GeoPoints:colors") == [packed(c) for c in ROBOT_RGBA] * n
    assert robot.flat("GeoPoints:radii") == [-r for r in ROBOT_RADII_PX] * n

    frames, hits = points(rec["/collision"])
    assert frames == list(range(n)) and hits == f["collision"].astype(float).tolist()
    check_breaks(rec["/collision"], f, np.arange(n))
    hit = np.flatnonzero(f["collision"])
    spots = rec["/map/collisions"]
    np.testing.assert_allclose(
        np.array(spots.static_value("GeoPoints:positions")), np.column_stack([f["lat"][hit], f["lon"][hit]])
    )
    assert spots.static_value("GeoPoints:radii") == [-COLLISION_RADIUS_PX]  # small marks
    assert summary.collisions == len(hit) > 0
    assert points(rec["/velocity/linear"])[0] == list(range(n))
    check_breaks(rec["/velocity/angular"], f, np.arange(n))

    for traj in np.unique(f["traj_id"]):
        sel = np.flatnonzero(f["traj_id"] == traj)
        base = f"/odometry/{entity_part(traj)}"
        strip = rec[f"{base}/path"].static_value("LineStrips3D:strips")[0]
        np.testing.assert_allclose(np.array(strip)[:, :2], np.column_stack([f["x"][sel], f["y"][sel]]), rtol=1e-6)
        assert rec[f"{base}/robot"].timelines[FRAME_TIMELINE] == sel.tolist()

    # the track covers every frame: consecutive strips share their joining point; coloured by the label
    track = rec["/map/track"]
    strips = track.static_value("GeoLineStrings:line_strings")
    assert sum(len(s) for s in strips) == n + len(strips) - 3  # one shared point per break inside a trajectory
    assert set(track.static_value("GeoLineStrings:colors")) <= {
        packed(c) for c in label_colors((np.arange(10) + 0.5) / 10)
    }

    assert RrdReader(str(out)).blueprints(), "a default blueprint is part of the file"
    views = {v.name: v for v in read_blueprint_views(out)}
    assert {(v.kind, v.origin) for v in views.values()} >= {("2D", "camera"), ("Map", "map"), ("3D", "odometry")}
    # the two label sets of one concept share one plot; no catch-all ground-truth plot
    concept = views["labels: grass"]
    assert concept.properties["ViewContents:query"] == ["labels/grass_hsv", "labels/grass_manual"]
    assert "ground truth" not in views
    for name in ("labels: grass", "rewards", "collisions, velocity"):
        props = views[name].properties
        lo, hi = props["ScalarAxis:range"][0]
        assert props["PlotLegend:corner"] == [1]  # top left, over the headroom the range leaves
        window = props["TimeAxis:view_range"][0]
        assert window["start"] < 0 < window["end"]  # a window around the time cursor ...
        assert window["end"] - window["start"] <= n  # ... of at most everything
    lo, hi = views["labels: grass"].properties["ScalarAxis:range"][0]
    assert lo < 0 and hi > 1.3  # the labels fill the lower part, the legend the upper
    lo, hi = views["rewards"].properties["ScalarAxis:range"][0]
    assert lo < -1 and hi > 0  # ticks on both sides of the rewards
    gps = next(v for v in views.values() if v.kind == "Map")
    assert "grass_hsv" in gps.name and "blue 0, yellow 1" in gps.name  # the colouring is named
    zoom = gps.properties["MapZoom:zoom"][0]
    assert zoom == pytest.approx(fit_map_zoom(f["lat"], f["lon"], MAP_PANEL_PX))


def test_traj_every_and_set_selection(sample: Dataset, tmp_path: Path) -> None:
    f = _frames(sample)
    traj = sorted(set(f["traj_id"]))[1]
    sel = np.flatnonzero(f["traj_id"] == traj)
    out = tmp_path / "one.rrd"
    s = log_dataset(sample, out, labels=["grass_manual"], rewards=[], traj=[traj], every=5)
    rec = read_recording(out)
    assert s.frames == len(sel) and s.trajectories == 1
    assert "/rewards/grass" not in rec and "/labels/grass_hsv" not in rec
    assert rec["/camera"].timelines[FRAME_TIMELINE] == [int(i) for i in sel if f["step"][i] % 5 == 0]
    assert rec["/map/robot"].timelines[FRAME_TIMELINE] == sel.tolist()  # global rows, not 0..k
    manual = _labels(sample, "grass_manual")
    labelled = sel[np.isfinite(manual[sel])]
    assert points(rec["/labels/grass_manual"])[0] == labelled.tolist()
    assert breaks(rec["/labels/grass_manual"]) == []  # one trajectory: nothing to break
    assert {p for p in rec if p.startswith("/odometry/")} == {
        f"/odometry/{entity_part(traj)}/robot",
        f"/odometry/{entity_part(traj)}/path",
    }

    no_images = tmp_path / "none.rrd"
    assert log_dataset(sample, no_images, every=0).images == 0
    assert "/camera" not in read_recording(no_images)


def test_ground_truth_is_joined_by_traj_and_step(sample: Dataset, tmp_path: Path) -> None:
    f = _frames(sample)
    keep = np.arange(sample.num_frames) % 4 != 1  # the truth misses some frames
    rows = np.flatnonzero(keep)[::-1]  # and comes in another order
    grass = np.linspace(0, 1, sample.num_frames)
    gt = pa.table(
        {
            "traj_id": [f["traj_id"][i] for i in rows],
            "step": pa.array(f["step"][rows], pa.int32()),
            "fp_grass": grass[rows],
            "under_grass": pa.array(np.arange(sample.num_frames)[rows] % 2 == 0),
            "grass": pa.array(grass[rows] > 0.5),  # the thresholded footprint: not plotted beside it
            "fp_pavement": 1 - grass[rows],  # no label is about pavement: left out
            "note": ["x"] * len(rows),
        }
    )
    pq.write_table(gt, tmp_path / "ground_truth.parquet")
    out = tmp_path / "gt.rrd"
    s = log_dataset(sample, out, every=0, ground_truth=tmp_path / "ground_truth.parquet")
    assert s.ground_truth == ["fp_grass", "under_grass"]
    rec = read_recording(out)
    frames, values = points(rec["/ground_truth/fp_grass"])
    assert frames == np.flatnonzero(keep).tolist()
    np.testing.assert_allclose(values, grass[keep])
    check_breaks(rec["/ground_truth/fp_grass"], f, np.flatnonzero(keep))
    assert points(rec["/ground_truth/under_grass"])[1] == (np.flatnonzero(keep) % 2 == 0).astype(float).tolist()
    assert not {"/ground_truth/note", "/ground_truth/grass", "/ground_truth/fp_pavement"} & set(rec)
    footprint = rec["/ground_truth/fp_grass"]
    assert footprint.static_value("SeriesLines:names") == ["footprint truth fp_grass"]
    assert footprint.static_value("SeriesLines:colors") == [packed(SOURCE_COLORS["footprint"])]
    assert rec["/ground_truth/under_grass"].static_value("SeriesLines:colors") == [packed(SOURCE_COLORS["under"])]
    views = {v.name: v for v in read_blueprint_views(out)}
    assert views["labels: grass"].properties["ViewContents:query"][-2:] == [
        "ground_truth/fp_grass",
        "ground_truth/under_grass",
    ]

    # keyed by the source file instead (the synthetic world names its HDF5 episodes)
    src = sample.read_columns(["source_file"]).column("source_file").to_pylist()
    by_file = gt.drop_columns(["traj_id"]).append_column("source_file", pa.array([src[i] for i in rows]))
    pq.write_table(by_file, tmp_path / "by_file.parquet")
    log_dataset(sample, tmp_path / "by_file.rrd", every=0, ground_truth=tmp_path / "by_file.parquet")
    frames, values = points(read_recording(tmp_path / "by_file.rrd")["/ground_truth/fp_grass"])
    assert frames == np.flatnonzero(keep).tolist()
    np.testing.assert_allclose(values, grass[keep])

    other = tmp_path / "other.parquet"
    pq.write_table(pa.table({"traj_id": ["nope"], "step": pa.array([0], pa.int32()), "g": [1.0]}), other)
    with pytest.raises(InputError, match="no row matches"):
        log_dataset(sample, tmp_path / "bad.rrd", ground_truth=other)
    assert not (tmp_path / "bad.rrd").exists()


def test_ground_truth_of_a_synth_output_is_found_from_the_sources(tmp_path: Path) -> None:
    """A dataset converted from ``OUT/hdf5/*.hdf5`` next to ``OUT/synth.json`` gets OUT's ground truth."""
    synth = tmp_path / "synth"
    (synth / "hdf5").mkdir(parents=True)
    files = sorted(bundled_recon_sample().glob("*.hdf5"))
    (synth / "synth.json").write_text(json.dumps({"format": "revind-synth", "version": 1, "worlds": []}))
    with DatasetWriter(tmp_path / "ds", sources=[str(synth / "hdf5" / f.name) for f in files]) as w:
        for f in files:
            table, summary, _ = read_trajectory(f)
            w.add_trajectory(table, summary)
    ds = Dataset(tmp_path / "ds")
    t = ds.read_columns(["traj_id", "step", "lat", "lon"])
    n = ds.num_frames
    truth = pa.table(
        {
            "traj_id": t.column("traj_id"),
            "step": t.column("step"),
            "lat": pa.array(t.column("lat").to_numpy() + 1e-5),
            "lon": t.column("lon"),
            "x": np.arange(n, dtype=float),
            "fp_grass": np.linspace(0, 1, n),
        }
    )
    pq.write_table(truth, synth / "ground_truth.parquet")
    w = ds.column_set_writer("labels", "grass", {"test": 1})
    w.write_shard(0, pa.table({"value": pa.array(np.zeros(n), pa.float32())}))
    w.commit({"labeler": "hsv"})
    s = log_dataset(ds, tmp_path / "auto.rrd", every=0)
    assert s.ground_truth_path == synth / "ground_truth.parquet"
    assert s.ground_truth == ["fp_grass"]  # the true pose is not plotted as series ...
    rec = read_recording(tmp_path / "auto.rrd")
    np.testing.assert_allclose(points(rec["/ground_truth/fp_grass"])[1], np.linspace(0, 1, n))
    assert "/ground_truth/x" not in rec
    true_track = rec["/map/true_track"].static_value("GeoLineStrings:line_strings")  # ... but drawn on the map
    assert sum(len(strip) for strip in true_track) == n
    np.testing.assert_allclose(true_track[0][0], [t.column("lat")[0].as_py() + 1e-5, t.column("lon")[0].as_py()])
    truth_view = [v for v in read_blueprint_views(tmp_path / "auto.rrd") if v.name == "labels: grass"]
    assert truth_view and "ground_truth/fp_grass" in truth_view[0].properties["ViewContents:query"]
    assert log_dataset(ds, tmp_path / "off.rrd", every=0, ground_truth=None).ground_truth == []


def test_user_errors_are_one_line_and_leave_no_file(sample: Dataset, tmp_path: Path) -> None:
    out = tmp_path / "x.rrd"
    with pytest.raises(DatasetError, match="no label set named 'sunny'"):
        log_dataset(sample, out, labels=["sunny"])
    with pytest.raises(InputError, match="no trajectory 'nope'"):
        log_dataset(sample, out, traj=["nope"])
    with pytest.raises(DatasetError, match="--color-by"):
        log_dataset(sample, out, labels=["grass_hsv"], color_by="grass_manual")
    with pytest.raises(InputError, match=r"\.rrd"):
        log_dataset(sample, tmp_path / "x.txt")
    assert not out.exists() and not list(tmp_path.iterdir())
    log_dataset(sample, out, every=0)
    with pytest.raises(OutputExistsError):
        log_dataset(sample, out, every=0)
    log_dataset(sample, out, every=0, labels=["grass_manual"], overwrite=True)
    assert "/labels/grass_hsv" not in read_recording(out)
    assert [p.name for p in tmp_path.iterdir()] == ["x.rrd"]  # no temporary siblings left


def test_label_sets_of_one_concept_are_plotted_together_with_their_truth() -> None:
    assert [label_concept(n) for n in ("grass_hsv", "grass-manual", "grass", "sunny.v2")] == [
        "grass",
        "grass",
        "grass",
        "sunny",
    ]
    truth = ["fp_grass", "under_grass", "grass", "sunny", "fp_visible", "paved", "fp_pavement", "under_grass_label"]
    assert truth_of_concept("grass", truth) == ["fp_grass", "under_grass"]  # not the thresholded copies
    assert truth_of_concept("sunny", truth) == ["sunny"]  # a plain column where there is no fraction
    assert truth_of_concept("paved", truth) == ["fp_pavement"]
    assert truth_of_concept("shade", truth) == []


def test_a_source_has_one_colour_in_every_plot() -> None:
    truth = ["fp_grass", "under_grass", "fp_sunny", "under_sunny"]
    plots = plan_concept_plots(["grass", "grass_manual", "sunny", "sunny_clf", "sunny_hsv2"], truth)
    assert [(p.concept, p.labels, p.truth) for p in plots] == [
        ("grass", ["grass", "grass_manual"], ["fp_grass", "under_grass"]),
        ("sunny", ["sunny", "sunny_clf", "sunny_hsv2"], ["fp_sunny", "under_sunny"]),
    ]
    sources = {"grass": "hsv", "grass_manual": "manual", "sunny": "hsv", "sunny_clf": "classifier", "sunny_hsv2": "hsv"}
    labels, truths = series_styles(plots, sources)
    assert labels["grass"].color == labels["sunny"].color == SOURCE_COLORS["hsv"]
    assert labels["grass_manual"].color == SOURCE_COLORS["manual"]
    assert labels["sunny_clf"].color == SOURCE_COLORS["classifier"]
    assert labels["sunny_hsv2"].color not in SOURCE_COLORS.values()  # a second HSV set in one plot: lighter
    assert truths["fp_grass"].color == truths["fp_sunny"].color == SOURCE_COLORS["footprint"]
    assert truths["under_grass"].color == truths["under_sunny"].color == SOURCE_COLORS["under"]
    assert len({c for c in SOURCE_COLORS.values()}) == len(SOURCE_COLORS)
    assert truths["under_sunny"].width > labels["sunny"].width  # truth under, labels on top


def test_map_zoom_frames_the_track_and_legends_get_headroom() -> None:
    # 1 km east-west at the equator: 256 * 2**z pixels span 360 degrees
    lon = np.array([0.0, 1000.0 / 111_319.49])
    zoom = fit_map_zoom(np.zeros(2), lon, (500, 500), margin=0.8)
    metres_per_px = 40_075_016.7 / (256 * 2**zoom)
    assert 1000.0 / metres_per_px == pytest.approx(400.0, rel=1e-3)  # 80% of the panel
    assert fit_map_zoom(np.array([1.0]), np.array([2.0]), (500, 500)) == 19.0  # one point: the deepest zoom
    assert fit_map_zoom(np.array([np.nan]), np.array([np.nan]), (500, 500)) == 19.0
    assert fit_map_zoom(np.array([-10.0, 10.0]), np.array([-20.0, 20.0]), (500, 500)) < 5
    lo, hi = headroom_range(0.0, 1.0, 4)
    assert lo < 0 and (1.0 - lo) / (hi - lo) < 1 - 0.4  # four legend rows stay above the data
    assert headroom_range(0.0, 1.0, 1)[1] < hi


def test_colored_runs_break_at_colour_trajectory_and_missing_fix() -> None:
    lat = np.arange(10, dtype=float)
    lon = -np.arange(10, dtype=float)
    lat[6] = np.nan
    traj = np.array(["a"] * 4 + ["b"] * 6, dtype=object)
    values = np.array([0, 0, 1, 1, 1, 1, 1, 0.5, 0.5, np.nan])
    strips, rgba = colored_runs(lat, lon, traj, values)
    starts = [s[0, 0] for s in strips]
    ends = [s[-1, 0] for s in strips]
    # a: [0,1]+join 2 | [2,3] ; b: [4,5] (fix lost at 6) | [7,8]+join 9 ; 9 alone is a single point: dropped
    assert starts == [0, 2, 4, 7] and ends == [2, 3, 5, 9]
    assert (rgba[0] == label_colors(np.array([0.05]))[0]).all()
    assert (rgba[1] == label_colors(np.array([0.95]))[0]).all()
    assert len(rgba) == len(strips)
