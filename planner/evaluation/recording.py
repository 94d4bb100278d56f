"""The evaluation's rerun recording: per reward, one overhead map per method, its driven paths drawn on it.

As the paper's Figures 4-5: the same start/goal pairs, each method's path side by side. The first
``record_pairs_per_bin`` pairs of every bin are drawn, each in its own colour in every view, with the
start (circle) and the goal (cross).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from datatools.viz import entity_part, recording_file
from planner.evaluation.methods import METHODS, episodes_for
from planner.viz.overhead import overhead_map
from planner.viz.routes import ROUTE_COLORS


def chosen_pairs(pairs: Sequence[dict[str, Any]], per_bin: int) -> list[int]:
    out: list[int] = []
    for b in dict.fromkeys(p["bin"] for p in pairs):
        out += [int(p["pair"]) for p in pairs if p["bin"] == b][:per_bin]
    return out


def write_recording(
    path: str | Path,
    records: Sequence[dict[str, Any]],
    worlds: Sequence[Any],
    site_pairs: Sequence[Sequence[dict[str, Any]]],
    settings: Any,
) -> Path:
    """Write ``path`` (.rrd) from the episode records; returns it."""
    combos = episodes_for(list(settings.methods), list(settings.rewards))
    rewards = list(dict.fromkeys(r for _, r in combos))
    by_key = {(r["site"], r["method"], r["reward"], r["pair"]): r for r in records}
    rows = []
    with recording_file(path, overwrite=True) as rec:
        for site, (world, pairs) in enumerate(zip(worlds, site_pairs, strict=True)):
            over = overhead_map(world)
            chosen = chosen_pairs(pairs, settings.record_pairs_per_bin)
            base = f"site{site}"
            rec.log(f"{base}/map", rr.EncodedImage(contents=over.jpeg, media_type="image/jpeg"), static=True)
            for k, p in enumerate(pairs):
                if int(p["pair"]) not in chosen:
                    continue
                _, color = ROUTE_COLORS[k % len(ROUTE_COLORS)]
                ends = over.to_px(np.array([p["start_pose"][:2], p["goal_xy"]]))
                rec.log(
                    f"{base}/pairs/{p['pair']}",
                    rr.Points2D(ends, colors=[color], radii=-6.0, labels=[f"start {p['pair']}", f"goal {p['pair']}"]),
                    static=True,
                )
            for reward in rewards:
                views = []
                for method in settings.methods:
                    if (method, reward) not in combos:
                        continue
                    entity = f"{base}/{entity_part(reward)}/{entity_part(method)}"
                    for k, p in enumerate(pairs):
                        r = by_key.get((site, method, reward, int(p["pair"])))
                        if int(p["pair"]) not in chosen or r is None or len(r["trail"]) < 2:
                            continue
                        rec.log(
                            f"{entity}/pair{p['pair']}",
                            rr.LineStrips2D(
                                [over.to_px(np.asarray(r["trail"]))],
                                colors=[ROUTE_COLORS[k % len(ROUTE_COLORS)][1]],
                                radii=-2.0,
                                labels=[f"{'reached' if r['success'] else r['reason']}"],
                            ),
                            static=True,
                        )
                    views.append(
                        rrb.Spatial2DView(
                            origin=base,
                            contents=[f"{base}/map", f"{base}/pairs/**", f"{entity}/**"],
                            name=f"{METHODS[method].name} / R_{reward}",
                        )
                    )
                rows.append(rrb.Horizontal(*views))
        rec.send_blueprint(rrb.Blueprint(rrb.Vertical(*rows), collapse_panels=False))
    return Path(path)
