"""HSV labeler: agreement with an independent ReViND-style detector, options, and the bulk engine."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from datatools.cli import bundled_recon_sample
from datatools.dataset import Dataset
from datatools.recon import convert_recon
from labelers import hsv
from labelers.errors import LabelInputError
from tests.labelers.helpers import grass_pattern_dataset


@pytest.fixture(scope="module")
def recon(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    out = tmp_path_factory.mktemp("recon") / "ds"
    convert_recon([bundled_recon_sample()], out, workers=1, progress=False)
    return Dataset(out)


def reference_detector(jpeg: bytes, low: tuple[int, int, int], high: tuple[int, int, int]) -> float:
    """Written from the paper's description, the ReViND code's masking style, our stated corrections:
    full decode, INTER_AREA to 64x48, BGR->HSV, zero all but rows >= 2h/3 and columns w/3..2w/3,
    1 when more than a third of the region's pixels are in range."""
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    img = cv2.resize(img, (64, 48), interpolation=cv2.INTER_AREA)
    mask = cv2.inRange(cv2.cvtColor(img, cv2.COLOR_BGR2HSV), np.array(low), np.array(high))
    h, w = mask.shape
    mask[: int(h * 2.0 / 3), :] = 0
    mask[:, : int(w * 1.0 / 3)] = 0
    mask[:, int(w * 2.0 / 3) :] = 0
    region_size = (h - int(h * 2.0 / 3)) * (int(w * 2.0 / 3) - int(w * 1.0 / 3))
    return float(np.count_nonzero(mask) * 3 > region_size)


@pytest.mark.parametrize(
    ("preset", "low", "high"), [("grass", (28, 50, 0), (86, 255, 255)), ("sunny", (0, 0, 100), (179, 255, 255))]
)
def test_recon_labels_equal_independent_detector(recon: Dataset, preset: str, low: tuple, high: tuple) -> None:
    result = hsv.run_hsv(recon, preset, hsv.preset(preset), workers=1, progress=False)
    ours = recon.read_column_set("labels", preset).column("value").to_numpy()
    jpegs = recon.read_columns(["image"]).column("image").to_pylist()
    ref = np.array([reference_detector(j, low, high) for j in jpegs], np.float32)
    np.testing.assert_array_equal(ours, ref)
    # Both classes occur on the real sample, so the comparison means something.
    assert 0 < ref.sum() < len(ref)
    assert result.meta["decode_used"] == "reduced 1/8, full near the threshold" and result.meta["labeler"] == "hsv"
    # Plain reduced decoding is not exact on real frames; the threshold check is what makes ``auto`` so.
    agreement = hsv.decode_agreement(jpegs, hsv.preset(preset), recon.image_size)
    assert agreement["auto_label_agreement"] == 1.0 and agreement["max_count_diff_fraction"] < 0.1
    # The same answer with full decoding (reduced decoding is used where it agrees).
    full = hsv.label_jpegs(jpegs, hsv.preset(preset, decode="full"), recon.image_size)
    np.testing.assert_array_equal(full, ref)


def test_region_pixels_follow_revind_integer_rule() -> None:
    assert hsv.PRESETS["grass"].region_pixels() == (32, 48, 21, 42)
    assert hsv.preset("grass", size=(160, 120)).region_pixels() == (80, 120, 53, 106)


def test_presets_describe_their_bounds() -> None:
    assert hsv.PRESETS["grass"].describe_bounds() == "H 28..86, S >= 50"
    assert hsv.PRESETS["sunny"].describe_bounds() == "V >= 100"
    assert hsv.HsvConfig(lower=(0, 0, 0), upper=(179, 255, 200)).describe_bounds() == "V <= 200"


def test_options_and_fraction_output(tmp_path: Path) -> None:
    ds, truth = grass_pattern_dataset(tmp_path / "ds", num_traj=2, steps=20)
    res = hsv.run_hsv(ds, "g", hsv.preset("grass"), workers=1, progress=False)
    values = ds.read_column_set("labels", "g").column("value").to_numpy()
    keys = sorted(truth)
    np.testing.assert_array_equal(values, np.array([truth[k] for k in keys], np.float32))
    assert res.meta["decode_used"] == "reduced 1/2, full near the threshold"
    frac = hsv.run_hsv(ds, "gf", hsv.preset("grass", output="fraction"), workers=1, progress=False)
    f = ds.read_column_set("labels", "gf").column("value").to_numpy()
    assert frac.meta["params"]["config"]["output"] == "fraction" and frac.meta["decode_used"] == "full"
    assert np.all((f > 1 / 3) == (values > 0.5)) and f.min() >= 0 and f.max() <= 1
    # A custom detector: V >= 250 matches nothing on these frames.
    hsv.run_hsv(ds, "white", hsv.HsvConfig(lower=(0, 0, 250), upper=(179, 255, 255)), workers=1, progress=False)
    assert ds.read_column_set("labels", "white").column("value").to_numpy().sum() == 0


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"lower": (0, 0, 300)}, "lower"),
        ({"lower": (90, 0, 0), "upper": (80, 255, 255)}, "lower"),
        ({"region": (0.5, 0.4, 0, 1)}, "region"),
        ({"fraction": 1.5}, "fraction"),
        ({"interpolation": "bogus"}, "interpolation"),
        ({"size": (1, 1)}, "region"),
    ],
)
def test_bad_config_is_refused(change: dict, field: str) -> None:
    with pytest.raises(LabelInputError) as err:
        hsv.preset("grass", **change)
    assert err.value.field == field


def test_rerun_is_noop_unless_force_or_params_change(tmp_path: Path) -> None:
    ds, _ = grass_pattern_dataset(tmp_path / "ds", num_traj=2, steps=10)
    first = hsv.run_hsv(ds, "g", hsv.preset("grass"), workers=1, progress=False)
    assert not first.skipped and first.computed == [0]
    again = hsv.run_hsv(ds, "g", hsv.preset("grass"), workers=1, progress=False)
    assert again.skipped and again.computed == []
    forced = hsv.run_hsv(ds, "g", hsv.preset("grass"), workers=1, force=True, progress=False)
    assert not forced.skipped and forced.computed == [0]
    other = hsv.run_hsv(ds, "g", hsv.preset("grass", fraction=0.5), workers=1, progress=False)
    assert not other.skipped
    assert ds.column_set("labels", "g").meta["params"]["config"]["fraction"] == 0.5


def test_process_pool_matches_inline(tmp_path: Path) -> None:
    # Shards of 1024 and 176 rows: the pool cuts the first into two row-group pieces.
    ds, _ = grass_pattern_dataset(tmp_path / "ds", num_traj=3, steps=400, max_shard_rows=1024, size=(64, 48))
    assert ds.meta.shard_rows == [1024, 176]
    hsv.run_hsv(ds, "inline", hsv.preset("grass"), workers=1, progress=False)
    pooled = hsv.run_hsv(ds, "pool", hsv.preset("grass"), workers=2, progress=False)
    assert sorted(pooled.computed) == [0, 1]
    a = ds.read_column_set("labels", "inline").column("value").to_numpy()
    b = ds.read_column_set("labels", "pool").column("value").to_numpy()
    np.testing.assert_array_equal(a, b)
    assert ds.check() == []


def test_fraction_output_on_real_frames(recon: Dataset) -> None:
    hsv.run_hsv(recon, "grass_fraction", hsv.preset("grass", output="fraction"), workers=1, progress=False)
    f = recon.read_column_set("labels", "grass_fraction").column("value").to_numpy()
    assert np.any((f > 0) & (f < 1)) and f.min() >= 0 and f.max() <= 1


def test_undecodable_frame_is_one_clear_error(tmp_path: Path) -> None:
    from datatools.errors import DatasetError
    from tests.labelers.helpers import frame_jpeg, make_dataset

    good = frame_jpeg((40, 160, 60), size=(64, 48))
    broken = good[:200] + b"\x00" * 50  # a JPEG header, then garbage
    ds = make_dataset(tmp_path / "ds", {"a": [good, good, broken]})
    with pytest.raises(DatasetError, match="frame at row 2 does not decode") as err:
        hsv.run_hsv(ds, "g", hsv.preset("grass"), workers=1, progress=False)
    assert err.value.field == "image"


def test_resume_uses_staged_shards_and_force_discards_them(tmp_path: Path) -> None:
    import pyarrow as pa

    ds, truth = grass_pattern_dataset(tmp_path / "ds", num_traj=2, steps=300, max_shard_rows=512, size=(64, 48))
    assert ds.meta.shard_rows == [512, 88]
    config = hsv.preset("grass")
    writer = ds.column_set_writer("labels", "g", hsv.job_params(config))
    # What an interrupted run left: shard 0 staged (here with a marker value no detector gives).
    writer.write_shard(0, pa.table({"value": pa.array(np.full(512, 0.5), pa.float32())}))
    resumed = hsv.run_hsv(ds, "g", config, workers=1, progress=False)
    assert resumed.resumed == [0] and resumed.computed == [1]
    assert np.all(ds.read_column_set("labels", "g", shard=0).column("value").to_numpy() == 0.5)
    writer.write_shard(0, pa.table({"value": pa.array(np.full(512, 0.5), pa.float32())}))
    forced = hsv.run_hsv(ds, "g", config, workers=1, force=True, progress=False)
    assert forced.resumed == [] and forced.computed == [0, 1]
    values = ds.read_column_set("labels", "g").column("value").to_numpy()
    np.testing.assert_array_equal(values, np.array([truth[k] for k in sorted(truth)], np.float32))
