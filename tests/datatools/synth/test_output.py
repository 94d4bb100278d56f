"""What `revind synth` writes: RECON layout, converter compatibility, ground-truth alignment, pictures."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import cv2
import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest

from datatools.errors import OutputExistsError, RevindError
from datatools.synth.errors import SynthFormatError, SynthWorldError
from datatools.synth.output import SynthOutput
from datatools.synth.world import World

REAL_SAMPLE = Path(__file__).resolve().parents[3] / "datatools" / "data" / "recon_sample"


def _layout(path: Path) -> tuple[dict[str, tuple], dict[str, tuple]]:
    """Datasets as {key: (dtype kind, trailing shape)} and root attributes as {name: (kind, ndim)}."""
    keys: dict[str, tuple] = {}
    with h5py.File(path, "r") as f:

        def visit(name: str, obj: object) -> None:
            if isinstance(obj, h5py.Dataset):
                dt = obj.dtype
                # fixed-length bytes: the length depends on the longest JPEG, the kind must match
                keys[name] = (dt.kind, dt.itemsize if dt.kind != "S" else "S", obj.shape[1:])

        f.visititems(visit)
        attrs = {k: (np.asarray(v).dtype.kind, np.asarray(v).ndim) for k, v in f.attrs.items()}
    return keys, attrs


def test_hdf5_layout_matches_real_sample(tiny_out: Path) -> None:
    real = [_layout(p) for p in sorted(REAL_SAMPLE.glob("*.hdf5"))]
    assert real and all(r == real[0] for r in real)
    files = sorted((tiny_out / "hdf5").glob("*.hdf5"))
    assert len(files) >= 20
    for p in files:
        keys, attrs = _layout(p)
        assert keys == real[0][0], p.name
        assert attrs == real[0][1], p.name
        with h5py.File(p, "r") as f:
            t_len = f["images/rgb_left"].shape[0]
            assert f.attrs["aligning_times"].shape == (t_len + 2,)
            assert np.all(np.diff(f.attrs["aligning_times"]) > 0)
            jpg = bytes(f["images/rgb_left"][0])
            assert jpg[:2] == b"\xff\xd8" and jpg[-2:] == b"\xff\xd9"
            im = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
            assert im.shape == (120, 160, 3)
            dt = np.diff(f.attrs["aligning_times"][1 : t_len + 1])
            assert 3.3 < 1.0 / dt.mean() < 3.9


def test_file_names_are_recon_style_and_unique(tiny_out: Path) -> None:
    manifest = json.loads((tiny_out / "synth.json").read_text())
    names = [f["file"] for w in manifest["worlds"] for f in w["files"]]
    assert len(names) == len(set(names))
    for n in names:
        parts = Path(n).stem.split("_")
        assert parts[0] == "jackal" and parts[-1].startswith("r") and len(parts[1].split("-")) == 6


def test_converter_reads_synth_files_like_the_real_sample(tiny_out: Path, tmp_path: Path) -> None:
    recon = pytest.importorskip("datatools.recon")
    from datatools.dataset import Dataset

    recon.convert_recon([REAL_SAMPLE], tmp_path / "real", workers=1, progress=False)
    recon.convert_recon([tiny_out / "hdf5"], tmp_path / "synth", workers=1, progress=False)
    real, synth = Dataset(tmp_path / "real"), Dataset(tmp_path / "synth")
    real_schema = real.read_shard(0).schema
    synth_schema = synth.read_shard(0).schema
    assert [(f.name, f.type) for f in real_schema] == [(f.name, f.type) for f in synth_schema]

    # Ground truth joins the converted frames by (source_file, step) and by (traj_id, step).
    gt = pq.read_table(tiny_out / "ground_truth.parquet").to_pydict()
    frames = synth.read_columns(["traj_id", "step", "source_file", "timestamp", "lat", "lon", "heading"]).to_pydict()
    assert synth.num_frames == len(gt["traj_id"])
    key_gt = {(s, k): i for i, (s, k) in enumerate(zip(gt["source_file"], gt["step"], strict=True))}
    errs_m, head_err = [], []
    for i, (src, step, traj) in enumerate(zip(frames["source_file"], frames["step"], frames["traj_id"], strict=True)):
        j = key_gt[(src, step)]
        assert gt["traj_id"][j] == traj
        assert gt["timestamp"][j] == pytest.approx(frames["timestamp"][i], abs=1e-6)
        if not math.isnan(frames["lat"][i]):
            dn = (frames["lat"][i] - gt["lat"][j]) * 111_320.0
            de = (frames["lon"][i] - gt["lon"][j]) * 111_320.0 * math.cos(math.radians(gt["lat"][j]))
            errs_m.append(math.hypot(dn, de))
        if not math.isnan(frames["heading"][i]):
            d = (frames["heading"][i] - gt["yaw"][j] + math.pi) % (2 * math.pi) - math.pi
            head_err.append(abs(d))
    assert np.median(errs_m) < 4.0  # GPS noise ~0.8 m white + ~1.5 m bias
    assert len(head_err) > 0.5 * len(frames["traj_id"])
    assert np.median(head_err) < 0.2


def test_ground_truth_aligns_with_frames(tiny_out: Path) -> None:
    gt = pq.read_table(tiny_out / "ground_truth.parquet").to_pydict()
    manifest = json.loads((tiny_out / "synth.json").read_text())
    traj = np.asarray(gt["traj_id"], dtype=object)
    assert list(zip(gt["traj_id"], gt["step"], strict=True)) == sorted(zip(gt["traj_id"], gt["step"], strict=True))
    for w in manifest["worlds"]:
        world = World.load(tiny_out / w["world_file"])
        assert world.sun_azimuth == w["sun_azimuth_rad"]
        for f in w["files"]:
            rows = np.flatnonzero(traj == f["traj_id"])
            with h5py.File(tiny_out / "hdf5" / f["file"], "r") as h:
                t_len = h["images/rgb_left"].shape[0]
                times = h.attrs["aligning_times"][1 : t_len + 1]
                coll = h["collision/any"][()]
                latlong = h["gps/latlong"][()]
            assert len(rows) == t_len == f["frames"]
            assert np.array_equal(np.asarray(gt["step"])[rows], np.arange(t_len))
            assert np.allclose(np.asarray(gt["timestamp"])[rows], times)
            assert np.array_equal(np.asarray(gt["collision"])[rows], coll)
            assert set(np.asarray(gt["world_id"])[rows]) == {w["world_id"]}
            xy = np.stack([np.asarray(gt["x"])[rows], np.asarray(gt["y"])[rows]], axis=1)
            assert np.allclose(
                world.world_to_latlon(xy), np.stack([np.asarray(gt["lat"])[rows], np.asarray(gt["lon"])[rows]], 1)
            )
            fixed = ~np.isnan(latlong[:, 0])
            noisy = world.latlon_to_world(latlong[fixed])
            assert np.median(np.linalg.norm(noisy - xy[fixed], axis=1)) < 6.0
            assert not world.blocked(0.3)[tuple(world.world_to_cell(xy).T)].any()  # never inside an obstacle


def test_manifest_records_splits_and_sun(tiny_out: Path) -> None:
    m = json.loads((tiny_out / "synth.json").read_text())
    assert m["format"] == "revind-synth" and m["version"] == 1
    assert m["image_size"] == [160, 120] and m["m_per_cell"] <= 0.25
    assert m["splits"]["train"] and m["splits"]["heldout"]
    assert not set(m["splits"]["train"]) & set(m["splits"]["heldout"])
    for w in m["worlds"]:
        kinds = {f["kind"] for f in w["files"]}
        assert kinds == ({"exploration"} if w["split"] == "train" else {"traversal"})
        assert 0 < w["sun_elevation_rad"] < math.pi / 2
    origins = [tuple(w["gps_origin"]) for w in m["worlds"]]
    assert len(set(origins)) == len(origins)
    # drive_files reads the same manifest: every file once, under its split and kind, and on disk.
    output = SynthOutput.load(tiny_out)
    by_key = {
        (split, kind): output.drive_files(split, kind)
        for split in ("train", "heldout")
        for kind in ("exploration", "traversal")
    }
    listed = sorted(f["file"] for w in m["worlds"] for f in w["files"])
    assert sorted(p.name for files in by_key.values() for p in files) == listed
    assert by_key[("train", "exploration")] and by_key[("heldout", "traversal")]
    assert not by_key[("train", "traversal")] and not by_key[("heldout", "exploration")]
    assert all(p.is_file() for files in by_key.values() for p in files)


def test_saved_world_recreates_the_generated_one(tiny_out: Path) -> None:
    from datatools.synth.presets import PRESETS

    m = json.loads((tiny_out / "synth.json").read_text())
    w = m["worlds"][0]
    loaded = World.load(tiny_out / w["world_file"])
    fresh = World.generate(
        w["seed"], config=PRESETS["tiny"].world, world_id=w["world_id"], gps_origin=tuple(w["gps_origin"])
    )
    for name in ("terrain", "solid_height", "canopy_top", "sunny", "solid_bgr"):
        assert np.array_equal(getattr(loaded, name), getattr(fresh, name)), name
    assert np.array_equal(loaded.texture().bgr, fresh.texture().bgr)


def _detector(jpg: bytes) -> tuple[bool, bool]:
    """Reference copy of the paper's HSV presets (ReViND code; BGR decode, 64x48 INTER_AREA)."""
    im = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
    im = cv2.resize(im, (64, 48), interpolation=cv2.INTER_AREA)
    hsv = cv2.cvtColor(im, cv2.COLOR_BGR2HSV)
    h, w = hsv.shape[:2]
    region = hsv[2 * h // 3 :, w // 3 : 2 * w // 3]
    grass = (region[..., 0] >= 28) & (region[..., 0] <= 86) & (region[..., 1] >= 50)
    sunny = region[..., 2] >= 100
    return bool(grass.mean() > 1 / 3), bool(sunny.mean() > 1 / 3)


def test_hsv_detector_agrees_with_footprint_truth_but_not_perfectly(tiny_out: Path) -> None:
    gt = pq.read_table(tiny_out / "ground_truth.parquet").to_pydict()
    key = {(t, s): i for i, (t, s) in enumerate(zip(gt["traj_id"], gt["step"], strict=True))}
    agree_g, agree_s = [], []
    for p in sorted((tiny_out / "hdf5").glob("*.hdf5")):
        with h5py.File(p, "r") as h:
            jpgs = h["images/rgb_left"][()]
        for step, jpg in enumerate(jpgs):
            g, s = _detector(bytes(jpg))
            i = key[(p.stem, step)]
            agree_g.append(g == gt["grass"][i])
            agree_s.append(s == gt["sunny"][i])
    grass, sunny = float(np.mean(agree_g)), float(np.mean(agree_s))
    assert len(agree_g) > 1000
    assert 0.85 <= grass <= 0.97, grass
    assert 0.85 <= sunny <= 0.97, sunny


def test_preview_pictures(tiny_out: Path) -> None:
    pngs = sorted((tiny_out / "preview").glob("*.png"))
    names = {p.name for p in pngs}
    assert "frames.png" in names and sum(n.startswith("map_") for n in names) == 2
    for p in pngs:
        im = cv2.imread(str(p))
        assert im is not None and im.shape[0] > 100 and im.std() > 10


def _parser() -> argparse.ArgumentParser:
    from revind.cli import build_parser

    return build_parser()


def test_cli_errors_are_one_line_revind_errors(tiny_out: Path, tmp_path: Path) -> None:
    args = _parser().parse_args(["synth", str(tiny_out), "--preset", "tiny"])
    with pytest.raises(OutputExistsError):
        args.func(args)
    args = _parser().parse_args(["synth", str(tmp_path / "x"), "--image-size", "640by480"])
    with pytest.raises(RevindError) as err:
        args.func(args)
    assert "\n" not in str(err.value) and "--image-size" in str(err.value)
    assert not (tmp_path / "x").exists()


def test_cli_runs_and_prints_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    args = _parser().parse_args(
        [
            "synth",
            str(out),
            "--preset",
            "tiny",
            "--episodes",
            "2",
            "--traversals",
            "0",
            "--image-size",
            "64x48",
            "--json",
        ]
    )
    assert args.func(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["exploration_episodes"] == 2 and summary["traversals"] == 0
    with h5py.File(next((out / "hdf5").glob("*.hdf5")), "r") as h:
        im = cv2.imdecode(np.frombuffer(bytes(h["images/rgb_left"][0]), np.uint8), cv2.IMREAD_COLOR)
    assert im.shape == (48, 64, 3)


def test_heldout_episodes_explore_the_heldout_world_beside_its_traversals(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o"
    argv = ["synth", str(out), "--preset", "tiny", "--episodes", "1", "--traversals", "1", "--heldout-episodes", "3"]
    args = _parser().parse_args([*argv, "--image-size", "64x48", "--json"])
    assert args.func(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["exploration_episodes"] == 4 and summary["traversals"] == 1
    manifest = json.loads((out / "synth.json").read_text())
    heldout = next(w for w in manifest["worlds"] if w["split"] == "heldout")
    kinds = [f["kind"] for f in heldout["files"]]
    assert kinds.count("exploration") == 3 and kinds.count("traversal") == 1
    assert len({f["traj_id"] for w in manifest["worlds"] for f in w["files"]}) == 5


def test_typed_manifest_reads_what_synth_writes_and_writes_it_back(tiny_out: Path) -> None:
    raw = json.loads((tiny_out / "synth.json").read_text())
    output = SynthOutput.load(tiny_out)
    assert output.manifest.to_json() == raw
    assert output.image_size == (160, 120) and output.hfov_deg == raw["camera"]["hfov_deg"]
    heldout = next(w for w in raw["worlds"] if w["split"] == "heldout")
    assert output.heldout_world() == tiny_out / heldout["world_file"]
    assert output.world_paths()[heldout["world_id"]] == tiny_out / heldout["world_file"]
    traj_world = output.world_files()
    assert {f["traj_id"] for w in raw["worlds"] for f in w["files"]} == set(traj_world)
    assert all(p.is_file() for p in traj_world.values())


@pytest.mark.parametrize(
    ("change", "field"),
    [({"version": 99}, "version"), ({"version": None}, "version"), ({"format": "revind-graph"}, "format")],
)
def test_a_manifest_of_another_format_or_version_is_refused_in_one_line(
    tmp_path: Path, change: dict, field: str
) -> None:
    manifest = {"format": "revind-synth", "version": 1, "worlds": []} | change
    (tmp_path / "synth.json").write_text(json.dumps(manifest))
    with pytest.raises(SynthFormatError) as err:
        SynthOutput.load(tmp_path)
    assert str(tmp_path / "synth.json") in str(err.value) and f": {field}: " in str(err.value)
    assert "\n" not in str(err.value)


def test_a_folder_without_manifest_is_not_a_synth_output(tmp_path: Path) -> None:
    assert not SynthOutput.is_output(tmp_path)
    with pytest.raises(SynthWorldError, match="no synth.json"):
        SynthOutput.load(tmp_path)
