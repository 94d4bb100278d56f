"""Label Studio round trip: export frames as image-classification tasks, and suggest which to label next.

``export_tasks`` writes a folder (atomically)::

    DIR/images/<row>.jpg          the frames' JPEGs, byte for byte
    DIR/tasks.json                Label Studio import file: one task per frame, data.traj_id/step/row
    DIR/labeling_config.xml       an image-classification project: Choices yes / no / unsure
    DIR/README.txt                how to import, label and bring the labels back

Images are referenced as Label Studio local files (``/data/local-files/?d=images/<row>.jpg``, serve
with ``LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED=true`` and ``LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT=DIR``)
or under any URL prefix (``image_url``). The export (JSON or JSON-MIN) comes back with
``revind label manual DATASET --name NAME --from export.json``.

``suggest`` is active learning for rewards: it ranks the frames that no person has labelled by the
classifier's uncertainty (``1 - |2p - 1|``, 1 at p = 0.5) and keeps picks at least ``min_gap`` steps
apart within a trajectory, since neighbouring frames are near-identical and labelling both teaches
little more than labelling one.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from datatools.atomic import atomic_dir, atomic_write_bytes, atomic_write_json
from datatools.dataset import Dataset
from datatools.errors import OutputExistsError
from labelers.errors import LabelSetError
from labelers.frames import FrameIndex
from labelers.manual import CONTROL_NAME

LOCAL_FILES_PREFIX = "/data/local-files/?d="

LABELING_CONFIG = """<View>
  <Header value="Is this frame {name}? (the ground a few metres ahead of the robot)"/>
  <Image name="image" value="$image" zoom="true"/>
  <Choices name="{control}" toName="image" choice="single" showInline="true" required="true">
    <Choice value="yes" hotkey="1"/>
    <Choice value="no" hotkey="2"/>
    <Choice value="unsure" hotkey="3"/>
  </Choices>
</View>
"""

README = """Label Studio tasks for label {name!r} of dataset {dataset} ({count} frames).

1. Start Label Studio so that it serves this folder:
     LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED=true \\
     LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT={root} label-studio
2. Create a project; Settings > Labeling Interface > Code: paste labeling_config.xml.
3. Import tasks.json. Label: yes / no / unsure (unsure leaves the frame unlabelled).
4. Export as JSON (or JSON-MIN) and bring the labels back:
     revind label manual {dataset} --name {name} --from EXPORT.json
"""


@dataclass(frozen=True)
class ExportResult:
    path: Path
    tasks: int


def export_tasks(
    dataset: Dataset,
    name: str,
    out_dir: str | Path,
    rows: NDArray[np.int64],
    *,
    image_url: str | None = None,
    predictions: dict[int, float] | None = None,
    overwrite: bool = False,
    model_version: str = "",
) -> ExportResult:
    """Write Label Studio tasks for the frames at global ``rows`` (see the module docstring).

    ``predictions`` (row -> probability of yes) become pre-annotations that a person only confirms.
    """
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise OutputExistsError("output exists", path=out, hint="choose another -o or pass --overwrite")
    index = FrameIndex.of(dataset)
    rows = np.asarray(rows, dtype=np.int64)
    trajs, steps = index.traj_and_step(rows)
    prefix = LOCAL_FILES_PREFIX if image_url is None else image_url.rstrip("/") + "/"
    tasks: list[dict[str, Any]] = []
    with atomic_dir(out, replace=overwrite) as tmp:
        (tmp / "images").mkdir()
        batch = 256
        for lo in range(0, len(rows), batch):
            chunk = rows[lo : lo + batch]
            for k, (row, jpeg) in enumerate(zip(chunk, dataset.read_images(chunk), strict=True)):
                fname = f"images/{int(row):08d}.jpg"
                atomic_write_bytes(tmp / fname, jpeg)
                task: dict[str, Any] = {
                    "data": {
                        "image": prefix + fname,
                        "traj_id": trajs[lo + k],
                        "step": int(steps[lo + k]),
                        "row": int(row),
                        "dataset": dataset.fingerprint[:16],
                    }
                }
                if predictions is not None and int(row) in predictions:
                    p = float(predictions[int(row)])
                    task["predictions"] = [
                        {
                            "model_version": model_version,
                            "score": max(p, 1 - p),
                            "result": [
                                {
                                    "from_name": CONTROL_NAME,
                                    "to_name": "image",
                                    "type": "choices",
                                    "value": {"choices": ["yes" if p >= 0.5 else "no"]},
                                }
                            ],
                        }
                    ]
                tasks.append(task)
        atomic_write_json(tmp / "tasks.json", tasks)
        (tmp / "labeling_config.xml").write_text(LABELING_CONFIG.format(name=name, control=CONTROL_NAME))
        (tmp / "README.txt").write_text(
            README.format(name=name, dataset=dataset.path, count=len(tasks), root=out.resolve())
        )
    return ExportResult(out, len(tasks))


@dataclass(frozen=True)
class Suggestion:
    row: int
    traj_id: str
    step: int
    probability: float
    uncertainty: float


def suggest(dataset: Dataset, name: str, k: int, *, min_gap: int = 5) -> list[Suggestion]:
    """The ``k`` most uncertain frames of classifier label set ``name`` that no person has labelled."""
    meta = dataset.column_set("labels", name).meta
    if meta.get("labeler") != "classifier":
        raise LabelSetError(
            f"is a {meta.get('labeler')!r} label set, not a classifier's",
            path=dataset.column_set_dir("labels", name),
            field="labeler",
            hint="run `revind label classifier DATASET --name NAME --train-on LABEL` first",
        )
    p = dataset.read_column_set("labels", name, ["value"]).column("value").to_numpy().astype(np.float64)
    train_on = meta.get("train_on")  # None for a set re-scored with another set's weights
    labelled = np.zeros(len(p), bool)
    if train_on in dataset.labels():
        train = dataset.read_column_set("labels", train_on, ["value"]).column("value").to_numpy()
        labelled = np.isfinite(train)
    uncertainty = 1 - np.abs(2 * p - 1)
    candidates = np.nonzero(~labelled & np.isfinite(p))[0]
    # Most uncertain first; ties broken by row so the ranking is deterministic.
    order = candidates[np.lexsort((candidates, -uncertainty[candidates]))]
    index = FrameIndex.of(dataset)
    traj_pos = index.traj_of_rows()
    taken: dict[int, list[int]] = {}
    picks: list[int] = []
    for row in order:
        if len(picks) >= k:
            break
        t = int(traj_pos[row])
        step = int(row - index.starts[t])
        if any(abs(step - s) < min_gap for s in taken.get(t, [])):
            continue
        taken.setdefault(t, []).append(step)
        picks.append(int(row))
    trajs, steps = index.traj_and_step(np.array(picks, dtype=np.int64))
    return [
        Suggestion(r, tj, int(st), float(p[r]), float(uncertainty[r]))
        for r, tj, st in zip(picks, trajs, steps, strict=True)
    ]


def suggestions_csv(suggestions: list[Suggestion]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["traj_id", "step", "row", "probability", "uncertainty"])
    for s in suggestions:
        w.writerow([s.traj_id, s.step, s.row, f"{s.probability:.4f}", f"{s.uncertainty:.4f}"])
    return buf.getvalue()
