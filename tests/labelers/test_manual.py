"""Manual labels (interval CSV, per-frame CSV, Label Studio JSON), frame selections and task export."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from datatools.dataset import Dataset
from datatools.errors import OutputExistsError
from labelers.errors import LabelInputError
from labelers.frames import FrameIndex, selected_rows
from labelers.label_studio import export_tasks
from labelers.manual import run_manual
from tests.labelers.helpers import grass_pattern_dataset


@pytest.fixture(scope="module")
def ds(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    ds, _ = grass_pattern_dataset(tmp_path_factory.mktemp("m") / "ds", num_traj=3, steps=12, size=(64, 48))
    return ds


def labels(ds: Dataset, name: str) -> np.ndarray:
    return ds.read_column_set("labels", name, ["value"]).column("value").to_numpy()


def test_interval_csv(ds: Dataset, tmp_path: Path) -> None:
    f = tmp_path / "side.csv"
    f.write_text("traj_id,start_step,end_step,value\ntraj00,0,3,1\ntraj00,4,5,0\n\ntraj02,10,11,0.5\n")
    res = run_manual(ds, "side_iv", f, progress=False)
    v = labels(ds, "side_iv")
    expect = np.full(36, np.nan, np.float32)
    expect[0:4], expect[4:6], expect[34:36] = 1, 0, 0.5
    np.testing.assert_array_equal(v, expect)  # NaN where unlabelled, never 0
    assert res.meta["labelled_frames"] == 8 and res.meta["format"] == "interval-csv"
    assert run_manual(ds, "side_iv", f, progress=False).skipped
    f.write_text("traj_id,start_step,end_step,value\ntraj00,0,3,1\n")
    assert not run_manual(ds, "side_iv", f, progress=False).skipped  # a changed file is new input


def test_per_frame_csv_any_column_order(ds: Dataset, tmp_path: Path) -> None:
    f = tmp_path / "pf.csv"
    f.write_text("value,step,traj_id,note\n1,2,traj01,x\n0,3,traj01,\n1,2,traj01,duplicate with same value\n")
    run_manual(ds, "pf", f, progress=False)
    v = labels(ds, "pf")
    assert v[12 + 2] == 1 and v[12 + 3] == 0 and np.isnan(v).sum() == 34


@pytest.mark.parametrize(
    ("content", "field", "message"),
    [
        ("a,b\n1,2\n", "line 1", "neither interval nor per-frame"),
        ("traj_id,step,value\ntraj00,1,1\ntraj00,x,1\n", "line 3: step", "'x' is not a step"),
        ("traj_id,step,value\ntraj00,1,2\n", "line 2: value", "'2' is not a number in [0, 1]"),
        ("traj_id,step,value\ntraj00,1,\n", "line 2: value", "empty"),
        ("traj_id,step,value\ntraj00,1\n", "line 2", "2 fields, the header has 3"),
        ("traj_id,step,value\nnope,1,1\n", "line 2: traj_id", "unknown trajectory 'nope'"),
        ("traj_id,step,value\ntraj00,12,1\n", "line 2: step", "past the end of 'traj00' (steps 0..11)"),
        ("traj_id,start_step,end_step,value\ntraj00,5,3,1\n", "line 2: end_step", "end_step 3 < start_step 5"),
        ("traj_id,start_step,end_step,value\ntraj00,0,5,1\ntraj00,5,6,0\n", "line 3: value", "is 1 on line 2 and 0"),
        ("", "line 1", "empty file"),
    ],
)
def test_malformed_csv_names_line_and_field(
    ds: Dataset, tmp_path: Path, content: str, field: str, message: str
) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(content)
    with pytest.raises(LabelInputError) as err:
        run_manual(ds, "bad", f, progress=False)
    assert err.value.field == field and message in err.value.problem and err.value.path == str(f)
    assert "bad" not in ds.labels()


def ls_task(traj: str, step: int, choice: str | None, *, cancelled: bool = False) -> dict:
    result = (
        []
        if choice is None
        else [{"from_name": "choice", "to_name": "image", "type": "choices", "value": {"choices": [choice]}}]
    )
    return {
        "id": step,
        "data": {"image": f"/data/local-files/?d=images/{step:08d}.jpg", "traj_id": traj, "step": step},
        "annotations": [{"id": 1, "result": result, "was_cancelled": cancelled}],
    }


def test_label_studio_full_and_min_exports(ds: Dataset, tmp_path: Path) -> None:
    tasks = [
        ls_task("traj00", 0, "yes"),
        ls_task("traj00", 1, "no"),
        ls_task("traj00", 2, "unsure"),
        ls_task("traj00", 3, "yes", cancelled=True),
        ls_task("traj01", 4, "sidewalk"),
        ls_task("traj01", 5, "not sidewalk"),
    ]
    two = ls_task("traj02", 0, "yes")
    two["annotations"].append({"result": [{"type": "choices", "value": {"choices": ["no"]}}]})
    tasks.append(two)
    f = tmp_path / "export.json"
    f.write_text(json.dumps(tasks, indent=2))
    run_manual(ds, "sidewalk", f, progress=False)
    v = labels(ds, "sidewalk")
    assert (v[0], v[1], v[16], v[17], v[24]) == (1, 0, 1, 0, 0.5)
    assert np.isnan(v[2]) and np.isnan(v[3]) and np.isfinite(v).sum() == 5
    mini = [
        {"image": "x.jpg", "traj_id": "traj00", "step": 7, "choice": "yes", "id": 3},
        {"image": "y.jpg", "traj_id": "traj00", "step": 8, "choice": "no", "id": 4},
    ]
    f2 = tmp_path / "min.json"
    f2.write_text(json.dumps(mini))
    run_manual(ds, "mini", f2, progress=False)
    v = labels(ds, "mini")
    assert v[7] == 1 and v[8] == 0 and np.isfinite(v).sum() == 2


@pytest.mark.parametrize(
    ("mutate", "field", "message"),
    [
        (lambda t: t[1]["data"].pop("traj_id"), "line {L} (task 1): data.traj_id", "missing"),
        (
            lambda t: t[1]["annotations"][0]["result"][0]["value"].update(choices=["maybe"]),
            "line {L} (task 1): annotations[0].result[0].value.choices",
            "neither yes nor no",
        ),
        (
            lambda t: t[1]["annotations"][0]["result"][0].pop("value"),
            "line {L} (task 1): annotations[0].result[0].value",
            "missing",
        ),
        (lambda t: t[1]["data"].update(step=-1), "line {L} (task 1): data.step", "is not a step"),
    ],
)
def test_malformed_label_studio_names_line_and_field(
    ds: Dataset, tmp_path: Path, mutate: object, field: str, message: str
) -> None:
    tasks = [ls_task("traj00", 0, "yes"), ls_task("traj00", 1, "no")]
    mutate(tasks)  # type: ignore[operator]
    f = tmp_path / "bad.json"
    text = json.dumps(tasks, indent=2)
    f.write_text(text)
    second_task_line = [i + 1 for i, line in enumerate(text.splitlines()) if line == "  {"][1]
    with pytest.raises(LabelInputError) as err:
        run_manual(ds, "bad", f, progress=False)
    assert err.value.field == field.format(L=second_task_line) and message in err.value.problem


def test_broken_json_names_its_line(ds: Dataset, tmp_path: Path) -> None:
    f = tmp_path / "bad.json"
    f.write_text('[\n {"data": {"traj_id": "traj00", "step": 0}},\n {"data": {"traj_id": "traj00" "step": 1}}\n]')
    with pytest.raises(LabelInputError) as err:
        run_manual(ds, "bad", f, progress=False)
    assert err.value.field == "line 3" and "invalid JSON" in err.value.problem
    f.write_text('{"data": 1}')
    with pytest.raises(LabelInputError, match="not a JSON array"):
        run_manual(ds, "bad", f, progress=False)


def test_frame_selections(ds: Dataset, tmp_path: Path) -> None:
    index = FrameIndex.of(ds)
    assert selected_rows(index, None).tolist() == list(range(36))
    assert selected_rows(index, "traj01:2-4").tolist() == [14, 15, 16]
    assert selected_rows(index, "every:5").tolist() == [0, 5, 10, 12, 17, 22, 24, 29, 34]
    assert selected_rows(index, "traj02,traj00:0-0").tolist() == [0, *range(24, 36)]
    r = selected_rows(index, "random:10:3")
    assert len(r) == 10 and r.tolist() == selected_rows(index, "random:10:3").tolist()
    csv_file = tmp_path / "sel.csv"
    csv_file.write_text("traj_id,step,probability\ntraj02,1,0.5\ntraj00,11,0.4\n")
    assert selected_rows(index, f"@{csv_file}").tolist() == [11, 25]
    for bad in ("nope", "every:0", "traj00:3", "traj00:5-20", "random:x"):
        with pytest.raises(LabelInputError) as err:
            selected_rows(index, bad)
        assert err.value.field == "frames"


def test_export_tasks_round_trip(ds: Dataset, tmp_path: Path) -> None:
    index = FrameIndex.of(ds)
    rows = selected_rows(index, "every:4")
    out = tmp_path / "tasks"
    res = export_tasks(ds, "sidewalk", out, rows)
    assert res.tasks == len(rows) == 9
    tasks = json.loads((out / "tasks.json").read_text())
    jpegs = ds.read_images(rows)
    for task, row, jpeg in zip(tasks, rows, jpegs, strict=True):
        d = task["data"]
        assert index.row(d["traj_id"], d["step"]) == row == d["row"]
        assert d["image"].startswith("/data/local-files/?d=images/")
        assert (out / d["image"].split("?d=")[1]).read_bytes() == jpeg  # byte for byte
    assert 'name="choice"' in (out / "labeling_config.xml").read_text()
    with pytest.raises(OutputExistsError):
        export_tasks(ds, "sidewalk", out, rows)
    # A person labels them in Label Studio; its export comes back through `label manual`.
    for k, task in enumerate(tasks):
        task["annotations"] = [{"result": [{"type": "choices", "value": {"choices": ["yes" if k % 2 else "no"]}}]}]
    export = tmp_path / "export.json"
    export.write_text(json.dumps(tasks))
    run_manual(ds, "sidewalk_ls", export, progress=False)
    v = labels(ds, "sidewalk_ls")
    np.testing.assert_array_equal(v[rows], (np.arange(9) % 2).astype(np.float32))
    assert np.isnan(np.delete(v, rows)).all()
