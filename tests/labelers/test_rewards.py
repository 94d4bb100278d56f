"""Reward specs (parsing, safety bound, NaN fills) and reward sets on label sets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from datatools.dataset import Dataset
from labelers import hsv
from labelers.errors import LabelSetError, RewardSpecError
from labelers.rewards import load_reward, run_reward
from labelers.specs import RewardSpec, parse_fill_options, parse_spec
from tests.labelers.helpers import grass_pattern_dataset


def write_labels(ds: Dataset, name: str, values: np.ndarray) -> None:
    w = ds.column_set_writer("labels", name, {"labeler": "test", "values": values.tolist()})
    offsets = ds.shard_offsets()
    for i in range(ds.num_shards):
        w.write_shard(i, pa.table({"value": pa.array(values[offsets[i] : offsets[i + 1]], pa.float32())}))
    w.commit({"labeler": "test"})


@pytest.fixture()
def ds(tmp_path: Path) -> Dataset:
    ds, _ = grass_pattern_dataset(tmp_path / "ds", num_traj=2, steps=15)
    hsv.run_hsv(ds, "grass", hsv.preset("grass"), workers=1, progress=False)
    return ds


def test_inline_spec_reward_values_and_meta(ds: Dataset) -> None:
    spec = parse_spec("-1 + 0.75*grass")
    assert spec.labels == ["grass"] and spec.bounds() == (-1.0, -0.25)
    result = run_reward(ds, "grass", spec, progress=False)
    r = ds.read_column_set("rewards", "grass").column("reward").to_numpy()
    g = ds.read_column_set("labels", "grass").column("value").to_numpy()
    np.testing.assert_allclose(r, -1 + 0.75 * g)
    assert r.dtype == np.float32 and np.all(r < 0)
    info = load_reward(ds, "grass")
    assert info.spec.expression == "-1 + 0.75*grass" and info.bounds == (-1.0, -0.25)
    assert info.k_min == pytest.approx(0.25) and info.k_max == pytest.approx(1.0)
    assert info.labels["grass"]["key"] == ds.column_set("labels", "grass").meta["key"]
    assert result.meta["spec"]["expression"] == "-1 + 0.75*grass"
    assert ds.info()["rewards"]["grass"] == {"kind": "-1 + 0.75*grass", "fresh": True}
    assert run_reward(ds, "grass", spec, progress=False).skipped
    # A relabelled input makes the reward stale: the same command recomputes it.
    hsv.run_hsv(ds, "grass", hsv.preset("grass", fraction=0.9), workers=1, progress=False)
    assert not run_reward(ds, "grass", spec, progress=False).skipped


def test_toml_spec_with_fill_and_functions(ds: Dataset, tmp_path: Path) -> None:
    n = ds.num_frames
    partial = np.full(n, np.nan, np.float32)
    partial[:5] = 1.0
    write_labels(ds, "sidewalk", partial)
    toml = tmp_path / "spec.toml"
    toml.write_text(
        'expression = "-1 + 0.5*max(grass, label(\\"sidewalk\\")) - 0.25*sidewalk"\n'
        'description = "test"\n[fill]\nsidewalk = 0.0\n'
    )
    spec = parse_spec(toml)
    assert spec.fill == {"sidewalk": 0.0} and spec.source == str(toml)
    run_reward(ds, "mix", spec, progress=False)
    r = ds.read_column_set("rewards", "mix").column("reward").to_numpy()
    g = ds.read_column_set("labels", "grass").column("value").to_numpy()
    s = np.nan_to_num(partial, nan=0.0)
    np.testing.assert_allclose(r, -1 + 0.5 * np.maximum(g, s) - 0.25 * s, rtol=1e-6)


def test_nan_labels_need_a_fill(ds: Dataset) -> None:
    partial = np.full(ds.num_frames, np.nan, np.float32)
    partial[3] = 0.0
    write_labels(ds, "sidewalk", partial)
    with pytest.raises(RewardSpecError, match=r"NaN on 29 of 30 frames \(first: traj00 step 0\)") as err:
        run_reward(ds, "s", parse_spec("-1 + 0.5*sidewalk"), progress=False)
    assert err.value.field == "fill.sidewalk" and "--fill sidewalk=0" in err.value.hint
    assert "s" not in ds.rewards()
    run_reward(ds, "s", parse_spec("-1 + 0.5*sidewalk", fill=parse_fill_options(["sidewalk=1"])), progress=False)
    r = ds.read_column_set("rewards", "s").column("reward").to_numpy()
    assert r[3] == -1.0 and np.all(np.delete(r, 3) == -0.5)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("-1 + 1.0*grass", "reaches 0 >= 0 at grass=1"),
        ("-0.5 + grass + sunny", "reaches 1.5 >= 0 at grass=1, sunny=1"),
        ("-1 + 2*grass - grass", "reaches 0 >= 0 at grass=1"),
        ("-0.6 + grass - grass", "cannot show the step reward stays < 0"),
        ("1", "reaches 1 >= 0 at every frame"),
        ("-1 / grass", "divides by an expression that can be 0"),
        ("__import__('os')", "unknown function"),
        ("grass.value", "Attribute is not allowed"),
        ("-1 + 0.75*", "does not parse"),
        ("-1 + grass**0.5", "exponent"),
        ("-1 + 'a'", "not a number"),
        ("", "empty"),
        ("min(grass)", "min() takes 2+ arguments"),
    ],
)
def test_bad_specs_are_refused_with_the_reason(text: str, message: str) -> None:
    with pytest.raises(RewardSpecError, match=message.replace("(", r"\(").replace(")", r"\)").replace("+", r"\+")):
        parse_spec(text)


def test_safe_nonlinear_specs_pass() -> None:
    assert parse_spec("-1 + 0.5*grass*sunny").bounds() == (-1.0, -0.5)
    assert parse_spec("-(1 + grass)**2").bounds() == (-4.0, -1.0)
    assert parse_spec("-2 + clip(grass + sunny, 0, 1)").bounds() == (-2.0, -1.0)
    assert parse_spec("-1 - abs(grass - 0.5)").bounds() == (-1.5, -1.0)
    assert parse_spec("-1 / (1 + grass)").bounds() == (-1.0, -0.5)


def test_spec_file_and_fill_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("expression = -1\n")
    with pytest.raises(RewardSpecError) as err:
        parse_spec(bad)
    assert err.value.field == "expression" and err.value.path == str(bad)
    bad.write_text('expression = "-1 + 0.5*grass"\nfil = 1\n')
    with pytest.raises(RewardSpecError, match="unknown key 'fil'"):
        parse_spec(bad)
    bad.write_text('expression = "-1 + 0.5*grass"\n[fill]\ngrass = 2\n')
    with pytest.raises(RewardSpecError, match=r"not a number in \[0, 1\]") as err:
        parse_spec(bad)
    assert err.value.field == "fill.grass"
    bad.write_text("expression = [\n")
    with pytest.raises(RewardSpecError, match="invalid TOML"):
        parse_spec(bad)
    with pytest.raises(RewardSpecError, match="no such spec file"):
        parse_spec(tmp_path / "missing.toml")
    with pytest.raises(RewardSpecError, match="NAME=VALUE"):
        parse_fill_options(["grass"])
    with pytest.raises(RewardSpecError, match="does not use"):
        parse_spec("-1 + 0.5*grass", fill={"sunny": 0.0})


def test_unknown_and_stale_labels(ds: Dataset, tmp_path: Path) -> None:
    with pytest.raises(RewardSpecError, match=r"unknown label 'sunny' \(have: grass\)"):
        run_reward(ds, "x", parse_spec("-1 + 0.5*sunny"), progress=False)
    # Make the grass label stale: pretend it was made from other frames.
    meta_path = ds.column_set_dir("labels", "grass") / "meta.json"
    meta_path.write_text(meta_path.read_text().replace(ds.fingerprint, "0" * 64))
    with pytest.raises(LabelSetError, match="fingerprint differs"):
        run_reward(ds, "x", parse_spec("-1 + 0.5*grass"), progress=False)


def test_spec_json_round_trip() -> None:
    spec = parse_spec("-1 + 0.75*grass", fill={"grass": 0.0})
    assert RewardSpec.from_json(spec.to_json()) == spec


def test_the_paper_rewards_are_valid_specs() -> None:
    from datatools.paper_rewards import PAPER_REWARDS

    for reward in PAPER_REWARDS.values():
        spec = parse_spec(reward.expression)
        assert spec.labels == [label for label, _ in reward.weights]
        assert spec.bounds()[1] == reward.base + sum(max(w, 0.0) for _, w in reward.weights) < 0
