"""Reading a recording back (entity -> components -> values, and the default blueprint's views), for tests
and notebooks."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from datatools.viz.streams import FRAME_TIMELINE


@dataclass
class EntityData:
    """One entity of a recording read back: its temporal rows (per-timeline indices, per-component values)
    and its static components."""

    path: str
    rows: int = 0
    timelines: dict[str, list[Any]] = field(default_factory=dict)
    components: dict[str, list[Any]] = field(default_factory=dict)
    static: dict[str, list[Any]] = field(default_factory=dict)
    """Static component -> its rows (the viewer shows the last)."""

    def values(self, component: str) -> list[Any]:
        """Row values of a temporal ``component`` (e.g. ``"Scalars:scalars"``), each row's batch as a list."""
        return self.components[component]

    def flat(self, component: str) -> list[Any]:
        """All instances of a temporal ``component`` over all rows, in row order."""
        return [v for row in self.components[component] if row is not None for v in row]

    def static_value(self, component: str) -> list[Any]:
        """The instances of a static ``component`` (its last row)."""
        return self.static[component][-1]


def read_recording(path: str | Path) -> dict[str, EntityData]:
    """Entity path -> :class:`EntityData` of the first recording in an .rrd; temporal rows are sorted by the
    ``frame`` timeline where an entity has it."""
    from rerun.chunk import RrdReader

    out: dict[str, EntityData] = {}
    for chunk in RrdReader(str(path)).store().stream():
        batch = chunk.to_record_batch()
        ent = out.setdefault(chunk.entity_path, EntityData(chunk.entity_path))
        if not chunk.is_static:
            ent.rows += batch.num_rows
        for f, col in zip(batch.schema, batch.columns, strict=True):
            md = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
            kind = md.get("rerun:kind")
            if kind == "index":
                if pa.types.is_timestamp(f.type) or pa.types.is_duration(f.type):
                    col = pa.array(col.cast(pa.int64()).to_numpy(zero_copy_only=False) / 1e9)  # seconds
                ent.timelines.setdefault(f.name, []).extend(col.to_pylist())
            elif kind == "data":
                target = ent.static if chunk.is_static else ent.components
                target.setdefault(md.get("rerun:component", f.name), []).extend(col.to_pylist())
    for ent in out.values():
        frames = ent.timelines.get(FRAME_TIMELINE)
        if frames and len(frames) == ent.rows and frames != sorted(frames):
            order = np.argsort(frames, kind="stable")
            ent.timelines = {k: [v[i] for i in order] for k, v in ent.timelines.items()}
            ent.components = {k: [v[i] for i in order] for k, v in ent.components.items()}
    return out


@dataclass
class BlueprintView:
    kind: str
    """The view class: ``"Map"``, ``"2D"``, ``"3D"``, ``"TimeSeries"``, ``"Graph"``, ``"TextDocument"``."""
    name: str
    origin: str
    properties: dict[str, Any] = field(default_factory=dict)
    """View properties by ``"<Archetype>:<component>"`` (e.g. ``"MapZoom:zoom"``, ``"ScalarAxis:range"``,
    ``"ViewContents:query"``): the instances of its last row."""


def read_blueprint_views(path: str | Path) -> list[BlueprintView]:
    """The views of the default blueprint stored in an .rrd (sorted by name), with their properties."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    views: dict[str, BlueprintView] = {}
    properties: dict[str, dict[str, Any]] = {}
    for store in reader.blueprints():
        for chunk in reader.store(store=store).stream():
            parts = chunk.entity_path.strip("/").split("/")
            if len(parts) < 2 or parts[0] != "view":
                continue
            batch = chunk.to_record_batch()
            row: dict[str, Any] = {}
            for name in batch.schema.names:
                if ":" not in name:
                    continue
                values = [v for v in batch.column(name).to_pylist() if v is not None]
                if values:
                    row[name] = values[-1] if isinstance(values[-1], list) else [values[-1]]
            if len(parts) == 2:
                kind, display_name, origin = (
                    str((row.get(f"ViewBlueprint:{k}") or [""])[0])
                    for k in ("class_identifier", "display_name", "space_origin")
                )
                views[parts[1]] = BlueprintView(kind, display_name, origin)
            else:
                properties.setdefault(parts[1], {}).update(row)
    for view_id, view in views.items():
        view.properties = properties.get(view_id, {})
    return sorted(views.values(), key=lambda v: v.name)
