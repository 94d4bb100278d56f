"""``log_dataset``: a whole dataset recording (what is in it: :mod:`datatools.viz`; its layout:
:mod:`datatools.viz.layout`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from datatools.dataset import Dataset
from datatools.errors import DatasetError, InputError
from datatools.viz.layout import (
    MAP_PANEL_PX,
    DatasetLayout,
    dataset_blueprint,
    finite_range,
    fit_map_zoom,
    label_source,
    plan_concept_plots,
    plot_window_frames,
    series_styles,
)
from datatools.viz.log import (
    log_collisions_and_velocity,
    log_gps,
    log_ground_truth,
    log_images,
    log_labels,
    log_odometry,
    log_rewards,
)
from datatools.viz.provenance import GROUND_TRUTH_POSE, ground_truth_path, read_ground_truth
from datatools.viz.streams import recording_file
from datatools.viz.view import column_set_values, dataset_view


@dataclass
class DatasetRecordingSummary:
    """What :func:`log_dataset` wrote."""

    path: Path
    frames: int
    images: int
    trajectories: int
    labels: list[str]
    rewards: list[str]
    ground_truth: list[str]
    ground_truth_path: Path | None
    collisions: int
    color_by: str | None


def _pick_sets(available: list[str], wanted: Sequence[str] | None) -> list[str]:
    return list(available) if wanted is None else [w for w in wanted if w]


def log_dataset(
    dataset: Dataset | str | Path,
    path_rrd: str | Path,
    *,
    labels: Sequence[str] | None = None,
    rewards: Sequence[str] | None = None,
    traj: Sequence[str] | None = None,
    every: int = 1,
    ground_truth: str | Path | None = "auto",
    color_by: str | None = None,
    overwrite: bool = False,
) -> DatasetRecordingSummary:
    """Write a recording of ``dataset`` to ``path_rrd`` (see the module docstring for what is in it).

    ``labels``/``rewards``: the sets to show (None: all of them; unknown or stale names raise
    DatasetError). ``traj``: only these trajectories. ``every``: one camera image per ``every`` steps (0: no
    images). ``ground_truth``: a synthetic world's ground_truth.parquet; ``"auto"`` (default) finds it when
    the dataset was converted from a ``revind synth`` output; None: none. ``color_by``: the label that
    colours the GPS track (default: the first label shown).
    """
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    if every < 0:
        raise InputError(f"--every must be >= 0, got {every}", field="--every")
    label_names = _pick_sets(ds.labels(), labels)
    reward_names = _pick_sets(ds.rewards(), rewards)
    for kind, names in (("labels", label_names), ("rewards", reward_names)):
        for name in names:
            ds.column_set(kind, name)  # fail before anything is written
    if color_by is not None and color_by not in label_names:
        raise DatasetError(
            f"--color-by {color_by!r} is not one of the labels shown ({', '.join(label_names) or 'none'})",
            path=ds.path,
            field="--color-by",
        )
    view = dataset_view(ds, traj)
    truth_path = ground_truth_path(ds, ground_truth)
    truth = read_ground_truth(truth_path, view, keep_pose=True) if truth_path is not None else {}
    plots = plan_concept_plots(label_names, [c for c in truth if c not in GROUND_TRUTH_POSE])
    label_styles, truth_styles = series_styles(
        plots, {n: label_source(ds.column_set("labels", n).meta) for n in label_names}
    )
    color_by = color_by or (label_names[0] if label_names else None)
    layout = DatasetLayout(
        plots=plots,
        rewards=reward_names,
        reward_range=finite_range(
            *(column_set_values(view, "rewards", r, "reward") for r in reward_names), default=(-1.0, 0.0)
        ),
        motion_range=finite_range(view["linear_velocity"], view["angular_velocity"], default=(-1.0, 1.0)),
        window_frames=plot_window_frames(view["traj_id"]),
        map_zoom=fit_map_zoom(view["lat"], view["lon"], MAP_PANEL_PX),
        color_by=color_by,
    )
    with recording_file(path_rrd, overwrite=overwrite) as rec:
        rec.send_blueprint(dataset_blueprint(layout))
        label_values = log_labels(rec, view, label_names, label_styles)
        log_rewards(rec, view, reward_names)
        truth_series = log_ground_truth(rec, view, truth, truth_styles)
        log_gps(rec, view, label_values.get(color_by) if color_by else None)
        trajectories = log_odometry(rec, view)
        collisions = log_collisions_and_velocity(rec, view)
        images = log_images(rec, view, every)
    return DatasetRecordingSummary(
        path=Path(path_rrd),
        frames=view.num_frames,
        images=images,
        trajectories=trajectories,
        labels=label_names,
        rewards=reward_names,
        ground_truth=truth_series,
        ground_truth_path=truth_path,
        collisions=collisions,
        color_by=color_by,
    )
