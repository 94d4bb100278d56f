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
    FRAME_TIMELINE,
    TIME_TIMELINE,
    colored_runs,
    colormap,
    entity_part,
    label_concept,
    log_dataset,
    read_blueprint_views,
    read_recording,
    truth_of_concept,
)

SCALARS = "Scalars:scalars"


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
    for name, values in (("grass_hsv", hsv), ("grass_manual", manual)):
        w = ds.column_set_writer("labels", name, {"test": name})
        w.write_shard(0, pa.table({"value": pa.array(values, pa.float32())}))
        w.commit({"labeler": "test"})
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

    for name in ("grass_hsv", "grass_manual"):
        values = _labels(sample, name)
        ent = rec[f"/labels/{name}"]
        labelled = np.flatnonzero(np.isfinite(values))
        assert ent.rows == len(labelled)  # NaN = not labelled: no point
        assert ent.timelines[FRAME_TIMELINE] == labelled.tolist()
        np.testing.assert_allclose(ent.flat(SCALARS), values[labelled], rtol=1e-6)
        np.testing.assert_allclose(ent.timelines[TIME_TIMELINE], f["timestamp"][labelled], atol=1e-6)
        assert ent.static_value("SeriesLines:names") == [name]
    assert rec["/labels/grass_manual"].rows < n

    reward = rec["/rewards/grass"]
    assert reward.rows == n
    np.testing.assert_allclose(reward.flat(SCALARS), -1 + 0.75 * _labels(sample, "grass_hsv"), rtol=1e-6)

    camera = rec["/camera"]
    picked = np.flatnonzero(f["step"] % 2 == 0)
    assert camera.rows == summary.images == len(picked)
    assert camera.timelines[FRAME_TIMELINE] == picked.tolist()
    blobs = [bytes(b) for b in camera.flat("EncodedImage:blob")]
    assert blobs == [f["image"][i] for i in picked]  # the recorded JPEGs, byte-exact
    assert set(camera.flat("EncodedImage:media_type")) == {"image/jpeg"}

    robot = rec["/map/robot"]
    assert robot.rows == n
    np.testing.assert_allclose(np.array(robot.flat("GeoPoints:positions")), np.column_stack([f["lat"], f["lon"]]))
    # the robot's colour is the colouring label's colour at that frame
    expected = colormap(_labels(sample, "grass_hsv"))
    packed = [int.from_bytes(bytes(c), "big") for c in expected]
    assert robot.flat("GeoPoints:colors") == packed

    collision = rec["/collision"]
    assert collision.flat(SCALARS) == f["collision"].astype(float).tolist()
    hits = np.flatnonzero(f["collision"])
    spots = rec["/map/collisions"].static_value("GeoPoints:positions")
    np.testing.assert_allclose(np.array(spots), np.column_stack([f["lat"][hits], f["lon"][hits]]))
    assert summary.collisions == len(hits) > 0

    for traj in np.unique(f["traj_id"]):
        sel = np.flatnonzero(f["traj_id"] == traj)
        base = f"/odometry/{entity_part(traj)}"
        strip = rec[f"{base}/path"].static_value("LineStrips3D:strips")[0]
        np.testing.assert_allclose(np.array(strip)[:, :2], np.column_stack([f["x"][sel], f["y"][sel]]), rtol=1e-6)
        assert rec[f"{base}/robot"].timelines[FRAME_TIMELINE] == sel.tolist()

    # the track covers every frame: consecutive strips share their joining point
    strips = rec["/map/track"].static_value("GeoLineStrings:line_strings")
    points = sum(len(s) for s in strips)
    assert points == n + len(strips) - 3  # one shared point per break inside a trajectory
    assert RrdReader(str(out)).blueprints(), "a default blueprint is part of the file"
    views = {(v.kind, v.origin) for v in read_blueprint_views(out)}
    assert {("2D", "camera"), ("Map", "map"), ("TimeSeries", "rewards"), ("3D", "odometry")} <= views
    # the two label sets of one concept share one plot
    assert {v.name for v in read_blueprint_views(out) if v.kind == "TimeSeries"} >= {"labels: grass", "rewards"}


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
    assert rec["/labels/grass_manual"].timelines[FRAME_TIMELINE] == labelled.tolist()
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
            "grass_fraction": grass[rows],
            "sunny": pa.array(np.arange(sample.num_frames)[rows] % 2 == 0),
            "note": ["x"] * len(rows),
        }
    )
    pq.write_table(gt, tmp_path / "ground_truth.parquet")
    out = tmp_path / "gt.rrd"
    s = log_dataset(sample, out, every=0, ground_truth=tmp_path / "ground_truth.parquet")
    assert s.ground_truth == ["grass_fraction", "sunny"]
    rec = read_recording(out)
    ent = rec["/ground_truth/grass_fraction"]
    assert ent.timelines[FRAME_TIMELINE] == np.flatnonzero(keep).tolist()
    np.testing.assert_allclose(ent.flat(SCALARS), grass[keep])
    assert rec["/ground_truth/sunny"].flat(SCALARS) == (np.flatnonzero(keep) % 2 == 0).astype(float).tolist()
    assert "/ground_truth/note" not in rec

    # keyed by the source file instead (the synthetic world names its HDF5 episodes)
    src = sample.read_columns(["source_file"]).column("source_file").to_pylist()
    by_file = gt.drop_columns(["traj_id"]).append_column("source_file", pa.array([src[i] for i in rows]))
    pq.write_table(by_file, tmp_path / "by_file.parquet")
    log_dataset(sample, tmp_path / "by_file.rrd", every=0, ground_truth=tmp_path / "by_file.parquet")
    again = read_recording(tmp_path / "by_file.rrd")["/ground_truth/grass_fraction"]
    assert again.timelines[FRAME_TIMELINE] == np.flatnonzero(keep).tolist()
    np.testing.assert_allclose(again.flat(SCALARS), grass[keep])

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
    s = log_dataset(ds, tmp_path / "auto.rrd", every=0)
    assert s.ground_truth_path == synth / "ground_truth.parquet"
    assert s.ground_truth == ["fp_grass"]  # the true pose is not plotted as series ...
    rec = read_recording(tmp_path / "auto.rrd")
    np.testing.assert_allclose(rec["/ground_truth/fp_grass"].flat(SCALARS), np.linspace(0, 1, n))
    assert "/ground_truth/x" not in rec
    true_track = rec["/map/true_track"].static_value("GeoLineStrings:line_strings")  # ... but drawn on the map
    assert sum(len(strip) for strip in true_track) == n
    np.testing.assert_allclose(true_track[0][0], [t.column("lat")[0].as_py() + 1e-5, t.column("lon")[0].as_py()])
    truth_view = [v for v in read_blueprint_views(tmp_path / "auto.rrd") if v.name == "ground truth"]
    assert truth_view and truth_view[0].origin == "ground_truth"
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
    truth = ["fp_grass", "under_grass", "grass", "sunny", "fp_visible", "paved", "fp_pavement"]
    assert truth_of_concept("grass", truth) == ["fp_grass", "under_grass", "grass"]
    assert truth_of_concept("paved", truth) == ["paved", "fp_pavement"]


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
    assert (rgba[0] == colormap(np.array([0.05]))[0]).all()
    assert (rgba[1] == colormap(np.array([0.95]))[0]).all()
    assert len(rgba) == len(strips)
