"""One ``log_*`` function per stream of a dataset recording (camera, labels, rewards, ground truth, GPS map,
odometry, collisions and velocities), each sent in bulk; the entity layout is in :mod:`datatools.viz`."""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np
import rerun as rr
from tqdm import tqdm

from datatools.viz.colors import COLLISION_RGBA, ROBOT_RGBA, SERIES_COLORS, SOURCE_COLORS, colored_runs
from datatools.viz.provenance import GROUND_TRUTH_POSE
from datatools.viz.streams import (
    TRUTH_WIDTH_PX,
    SeriesStyle,
    entity_part,
    send_geo_positions,
    send_series,
    time_columns,
)
from datatools.viz.view import DatasetView, column_set_values

ROBOT_RADII_PX = (9.0, 6.0)
COLLISION_RADIUS_PX = 3.0


def log_images(rec: rr.RecordingStream, view: DatasetView, every: int = 1, *, batch: int = 256) -> int:
    """The camera JPEGs as ``EncodedImage`` (passed through, not re-encoded), every ``every``-th step."""
    if every <= 0:
        return 0
    pick = np.flatnonzero(view["step"] % every == 0)
    sent = 0
    bar = tqdm(total=len(pick), desc="images", unit="img", disable=not sys.stderr.isatty(), leave=False)
    for lo in range(0, len(pick), batch):
        idx = pick[lo : lo + batch]
        jpegs = view.dataset.read_images(view.rows[idx])
        rec.send_columns(
            "camera",
            indexes=time_columns(view.rows[idx], view.timestamps[idx]),
            columns=rr.EncodedImage.columns(blob=jpegs, media_type=["image/jpeg"] * len(jpegs)),
        )
        sent += len(idx)
        bar.update(len(idx))
    bar.close()
    return sent


def log_labels(
    rec: rr.RecordingStream,
    view: DatasetView,
    names: Sequence[str],
    styles: dict[str, SeriesStyle] | None = None,
) -> dict[str, np.ndarray]:
    """Each label set as a time series ``labels/<name>``; returns the values (aligned with the view)."""
    out: dict[str, np.ndarray] = {}
    for name in names:
        values = column_set_values(view, "labels", name, "value")
        style = (styles or {}).get(name) or SeriesStyle(name, SOURCE_COLORS["label"])
        send_series(rec, f"labels/{entity_part(name)}", view, values, style)
        out[name] = values
    return out


def log_rewards(rec: rr.RecordingStream, view: DatasetView, names: Sequence[str]) -> dict[str, np.ndarray]:
    """Each reward set as a time series ``rewards/<name>``, a colour each."""
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(names):
        values = column_set_values(view, "rewards", name, "reward")
        style = SeriesStyle(f"reward {name}", SERIES_COLORS[i % len(SERIES_COLORS)], 2.0)
        send_series(rec, f"rewards/{entity_part(name)}", view, values, style)
        out[name] = values
    return out


def log_ground_truth(
    rec: rr.RecordingStream,
    view: DatasetView,
    truth: dict[str, np.ndarray],
    styles: dict[str, SeriesStyle] | None = None,
) -> list[str]:
    """The ground-truth columns of ``styles`` (default: every column but the pose) as series
    ``ground_truth/<column>``; the true (noise-free) track on the map as ``map/true_track`` when the
    truth has lat/lon. Returns the series logged."""
    if styles is None:
        styles = {c: SeriesStyle(f"truth {c}", SOURCE_COLORS["truth"], TRUTH_WIDTH_PX) for c in truth}
    series = [name for name in truth if name not in GROUND_TRUTH_POSE and name in styles]
    for name in series:
        send_series(rec, f"ground_truth/{entity_part(name)}", view, truth[name], styles[name])
    if "lat" in truth and "lon" in truth:
        strips, _ = colored_runs(truth["lat"], truth["lon"], view["traj_id"], None)
        if strips:
            rec.log(
                "map/true_track",
                rr.GeoLineStrings(lat_lon=strips, colors=[(255, 255, 255, 160)], radii=-1.0),
                static=True,
            )
    return series


MOTION_STYLES = {
    "collision": SeriesStyle("collision", COLLISION_RGBA, 2.0),
    "velocity/linear": SeriesStyle("linear m/s", SERIES_COLORS[0]),
    "velocity/angular": SeriesStyle("angular rad/s", SERIES_COLORS[3]),
}


def log_collisions_and_velocity(rec: rr.RecordingStream, view: DatasetView) -> int:
    """``collision`` (0/1) and the commanded velocities as time series; collision spots
    on the map as small red dots. Returns the number of collision frames."""
    hit = view["collision"].astype(bool)
    send_series(rec, "collision", view, hit.astype(np.float64), MOTION_STYLES["collision"])
    send_series(rec, "velocity/linear", view, view["linear_velocity"], MOTION_STYLES["velocity/linear"])
    send_series(rec, "velocity/angular", view, view["angular_velocity"], MOTION_STYLES["velocity/angular"])
    lat, lon = view["lat"], view["lon"]
    spots = hit & np.isfinite(lat) & np.isfinite(lon)
    if spots.any():
        rec.log(
            "map/collisions",
            rr.GeoPoints(
                lat_lon=np.column_stack([lat[spots], lon[spots]]), radii=-COLLISION_RADIUS_PX, colors=[COLLISION_RGBA]
            ),
            static=True,
        )
    return int(hit.sum())


def log_gps(rec: rr.RecordingStream, view: DatasetView, color_values: np.ndarray | None) -> int:
    """The GPS track (static line strings, coloured by a label) and the robot's position per frame (a white
    disc on a black rim)."""
    lat, lon = view["lat"].astype(np.float64), view["lon"].astype(np.float64)
    strips, rgba = colored_runs(lat, lon, view["traj_id"], color_values)
    if strips:
        rec.log("map/track", rr.GeoLineStrings(lat_lon=strips, colors=rgba, radii=-2.0), static=True)
    return send_geo_positions(
        rec, "map/robot", view.rows, lat, lon, view.timestamps, colors=np.array(ROBOT_RGBA), radius_px=ROBOT_RADII_PX
    )


def log_odometry(rec: rr.RecordingStream, view: DatasetView) -> int:
    """Per trajectory: its odometry path (static) and the robot on it per frame (its own frame each)."""
    traj = view["traj_id"]
    x, y = view["x"].astype(np.float64), view["y"].astype(np.float64)
    hit = view["collision"].astype(bool)
    count = 0
    bounds = np.flatnonzero(np.r_[True, traj[1:] != traj[:-1], True])
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        base = f"odometry/{entity_part(traj[lo])}"
        pts = np.column_stack([x[lo:hi], y[lo:hi], np.zeros(hi - lo)])
        rec.log(f"{base}/path", rr.LineStrips3D([pts], colors=[(60, 120, 230)], radii=0.05), static=True)
        colors = np.where(hit[lo:hi, None], np.array(COLLISION_RGBA[:3]), np.array([240, 200, 40])).astype(np.uint8)
        rec.send_columns(
            f"{base}/robot",
            indexes=time_columns(view.rows[lo:hi], view.timestamps[lo:hi]),
            columns=rr.Points3D.columns(positions=pts, colors=colors, radii=np.full(hi - lo, 0.2, np.float32)),
        )
        count += 1
    return count
