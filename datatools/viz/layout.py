"""The default blueprint of a dataset recording: one plot per label concept with its truth, the other
plots, their ranges and time window, and the GPS map framed on the track.

What the default blueprint shows, and why:

- Every time series has an empty row (no scalar) before each trajectory's first point, where the viewer
  ends the line, so a plot never draws a line across the gap between two drives (rather than one entity
  per trajectory: thousands of entities make the web viewer slow to load). The viewer opens on the
  ``frame`` timeline, paused at the first frame, and each plot's x axis shows a window of a few
  trajectories (:data:`PLOT_WINDOW_TRAJECTORIES`), a fifth of it before the time cursor and the rest
  after; it follows the cursor, and zooming out shows everything.
- One plot per label concept (the name up to the first ``_``, ``-`` or ``.``): its label sets and the
  truth about that concept (camera footprint, under the robot). A source has one colour in every plot
  (:data:`SOURCE_COLORS`: HSV, manual, classifier label; footprint truth; under-robot truth). Each
  plot's y range leaves headroom above the data for its legend, which sits in the top-left corner.
- The GPS map opens framed on the track: its zoom is computed from the data for the panel the layout
  gives it (the viewer's own framing opened far out), and it reads without map tiles. Its title names
  the colouring (:data:`LABEL_RAMP`, blue 0 to yellow 1: both read on an empty dark map and on tiles).
  Collisions are small red dots; the robot is a white disc with a black rim, a colour no track run has.
- The blueprint and selection panels start collapsed and the time panel compact, so the views get the
  window.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun.blueprint as rrb

from datatools.viz.colors import SOURCE_COLORS, lighter
from datatools.viz.streams import (
    FRAME_TIMELINE,
    LABEL_WIDTH_PX,
    TRUTH_WIDTH_PX,
    SeriesStyle,
    entity_part,
    trajectory_slices,
)

SOURCE_TITLES = {
    "hsv": "HSV label",
    "manual": "manual label",
    "classifier": "classifier label",
    "label": "label",
    "footprint": "footprint truth",
    "under": "under-robot truth",
    "truth": "truth",
}
PLOT_WINDOW_TRAJECTORIES = 5
"""The time series open on this many median-length trajectories around the time cursor."""
MAP_PANEL_PX = (620, 700)
"""The GPS map's size in a 1920x1080 window with the default layout (width, height), for its zoom."""
MAX_MAP_ZOOM = 19.0
"""The deepest zoom of the map view's default tile provider."""


def fit_map_zoom(lat: np.ndarray, lon: np.ndarray, panel_px: tuple[float, float], margin: float = 0.8) -> float:
    """The web-map zoom level (256-pixel tiles) at which the points fill ``margin`` of a panel of
    ``panel_px`` (width, height) pixels; :data:`MAX_MAP_ZOOM` for a single point or no points."""
    lat = np.asarray(lat, dtype=np.float64)
    lon = np.asarray(lon, dtype=np.float64)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        return MAX_MAP_ZOOM
    x = lon[ok] / 360.0
    y = np.log(np.tan(np.pi / 4 + np.radians(np.clip(lat[ok], -85.0, 85.0)) / 2)) / (2 * np.pi)
    dx, dy = float(np.ptp(x)), float(np.ptp(y))
    fits = [margin * px / (256.0 * d) for px, d in zip(panel_px, (dx, dy), strict=True) if d > 0]
    if not fits:
        return MAX_MAP_ZOOM
    return float(np.clip(np.log2(min(fits)), 1.0, MAX_MAP_ZOOM))


def label_concept(name: str) -> str:
    """The concept a label set is about: its name up to the first ``_``, ``-`` or ``.`` (``grass_hsv``,
    ``grass-manual`` and ``grass`` are all ``grass``), so the sets of one concept share a plot."""
    return re.split(r"[_.\-]", name, maxsplit=1)[0] or name


def truth_of_concept(concept: str, truth: Sequence[str]) -> list[str]:
    """Ground-truth columns about a concept: the camera-footprint and under-robot fractions (synth:
    ``fp_grass``, ``under_grass``; ``paved`` is ``fp_pavement``, ``under_pavement``); a column named as the
    concept only where neither exists (the synth's binary ``grass`` is ``fp_grass`` thresholded)."""
    stems = {"paved", "pavement"} if concept in ("paved", "pavement") else {concept}
    fractions = [c for c in truth if any(c in (f"fp_{t}", f"under_{t}") for t in stems)]
    return fractions or [c for c in truth if c in stems]


def truth_source(column: str) -> str:
    """The :data:`SOURCE_COLORS` key of a ground-truth column."""
    if column.startswith("fp_"):
        return "footprint"
    if column.startswith("under_"):
        return "under"
    return "truth"


def label_source(meta: dict[str, Any]) -> str:
    """The :data:`SOURCE_COLORS` key of a label set, from its meta.json (``labeler``)."""
    kind = str(meta.get("labeler", ""))
    return kind if kind in ("hsv", "manual", "classifier") else "label"


@dataclass
class ConceptPlot:
    """One plot of the default blueprint: a concept's label sets and its truth columns."""

    concept: str
    labels: list[str] = field(default_factory=list)
    truth: list[str] = field(default_factory=list)

    def entities(self) -> list[str]:
        return [f"labels/{entity_part(n)}" for n in self.labels] + [
            f"ground_truth/{entity_part(c)}" for c in self.truth
        ]

    @property
    def num_series(self) -> int:
        return len(self.labels) + len(self.truth)


def plan_concept_plots(labels: Sequence[str], truth: Sequence[str]) -> list[ConceptPlot]:
    """One :class:`ConceptPlot` per label concept, in the labels' order, with the truth about it."""
    plots: dict[str, ConceptPlot] = {}
    for name in labels:
        concept = label_concept(name)
        plots.setdefault(concept, ConceptPlot(concept, truth=truth_of_concept(concept, truth))).labels.append(name)
    return list(plots.values())


def series_styles(
    plots: Sequence[ConceptPlot], label_sources: dict[str, str]
) -> tuple[dict[str, SeriesStyle], dict[str, SeriesStyle]]:
    """(label styles, truth styles): a colour per source (:data:`SOURCE_COLORS`), lighter for a second set
    of the same source in one plot; legend names say the source."""
    labels: dict[str, SeriesStyle] = {}
    truth: dict[str, SeriesStyle] = {}
    for plot in plots:
        seen: dict[str, int] = {}
        for name in plot.labels:
            source = label_sources.get(name, "label")
            color = lighter(SOURCE_COLORS[source], seen.get(source, 0))
            seen[source] = seen.get(source, 0) + 1
            labels[name] = SeriesStyle(f"{SOURCE_TITLES[source]} {name}", color, LABEL_WIDTH_PX)
        for column in plot.truth:
            source = truth_source(column)
            truth[column] = SeriesStyle(f"{SOURCE_TITLES[source]} {column}", SOURCE_COLORS[source], TRUTH_WIDTH_PX)
    return labels, truth


def headroom_range(lo: float, hi: float, legend_entries: int) -> tuple[float, float]:
    """A y range that shows ``[lo, hi]`` in its lower part and leaves the top for a legend of
    ``legend_entries`` rows (each about a tenth of a plot's height)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        lo, hi = 0.0, 1.0
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    legend = min(0.6, 0.04 + 0.1 * legend_entries)
    bottom = lo - 0.05 * span
    return bottom, bottom + 1.1 * span / (1.0 - legend)


@dataclass
class DatasetLayout:
    """What :func:`dataset_blueprint` lays out: the concept plots, the other plots' series and ranges, the
    time window and the map framing."""

    plots: list[ConceptPlot]
    rewards: list[str]
    reward_range: tuple[float, float] = (-1.0, 0.0)
    motion_range: tuple[float, float] = (-1.0, 1.0)
    window_frames: int = 300
    map_zoom: float | None = None
    color_by: str | None = None


def plot_window_frames(traj: np.ndarray) -> int:
    """The x span of the plots: :data:`PLOT_WINDOW_TRAJECTORIES` median trajectories, at most everything."""
    lengths = [hi - lo for lo, hi in trajectory_slices(traj)]
    if not lengths:
        return 1
    return int(min(sum(lengths), max(10, PLOT_WINDOW_TRAJECTORIES * float(np.median(lengths)))))


def finite_range(*arrays: np.ndarray, default: tuple[float, float]) -> tuple[float, float]:
    parts = [np.asarray(a, dtype=np.float64) for a in arrays]
    values = np.concatenate([a[np.isfinite(a)] for a in parts]) if parts else np.zeros(0)
    return (float(values.min()), float(values.max())) if len(values) else default


def _time_series_view(name: str, contents: list[str], y: tuple[float, float], window: int) -> rrb.TimeSeriesView:
    window = max(window, 5)
    return rrb.TimeSeriesView(
        origin="/",
        contents=contents,
        name=name,
        axis_y=rrb.ScalarAxis(range=y),
        axis_x=rrb.TimeAxis(
            view_range=rrb.TimeRange(
                start=rrb.TimeRangeBoundary.cursor_relative(seq=-(window // 5)),
                end=rrb.TimeRangeBoundary.cursor_relative(seq=window - window // 5),
            )
        ),
        plot_legend=rrb.PlotLegend(corner="LeftTop", visible=True),
    )


def dataset_blueprint(layout: DatasetLayout) -> rrb.Blueprint:
    """Camera and odometry on the left, the GPS map in the middle, the time series on the right: one plot
    per label concept (its label sets and its truth), rewards, collisions and velocities. The rules are
    in the module docstring."""
    series: list[Any] = [
        _time_series_view(
            f"labels: {plot.concept}",
            plot.entities(),
            headroom_range(0.0, 1.0, plot.num_series),
            layout.window_frames,
        )
        for plot in layout.plots
    ]
    if len(series) > 3:
        series = [rrb.Tabs(*series)]
    if layout.rewards:
        lo, hi = layout.reward_range
        series.append(
            _time_series_view(
                "rewards",
                [f"rewards/{entity_part(r)}" for r in layout.rewards],
                headroom_range(min(lo, -1.0), max(hi, 0.0), len(layout.rewards)),
                layout.window_frames,
            )
        )
    lo, hi = layout.motion_range
    series.append(
        _time_series_view(
            "collisions, velocity",
            ["collision", "velocity/**"],
            headroom_range(min(lo, 0.0), max(hi, 1.0), 3),
            layout.window_frames,
        )
    )
    map_name = "GPS"
    if layout.color_by:
        map_name = f"GPS: track by {layout.color_by} (blue 0, yellow 1), red: collision, white: robot"
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera", name="camera"), rrb.Spatial3DView(origin="odometry", name="odometry")
            ),
            rrb.MapView(origin="map", name=map_name, zoom=layout.map_zoom),
            rrb.Vertical(*series),
            column_shares=[1, 1.2, 1.2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=FRAME_TIMELINE, play_state="paused"),
    )
