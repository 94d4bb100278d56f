"""Pictures of a synth output: an overhead map per world with the drives on it, and a contact sheet.

``preview/map_<world_id>.png``: north up; grass green, pavement grey, parking light grey, shade
darker, buildings dark red, trunks/shrubs/hedges red, crowns outlined dark green; exploration
episodes in orange (a red dot where one ended in a collision), traversals in blue (start white).
``preview/frames.png``: egocentric frames from several drives with their footprint truth
(G = grass, S = sunny, from the ground truth's > 1/3 rule) written on each.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import h5py
import numpy as np
import pyarrow.parquet as pq

from datatools import images
from datatools.synth.output import SynthOutput
from datatools.synth.world import GRASS, PARKING, PAVEMENT, World


def overhead_image(world: World, max_px: int = 1000) -> tuple[np.ndarray, float]:
    """BGR overhead picture (north up) and its pixels per metre."""
    img = np.zeros(world.shape + (3,), np.uint8)
    img[world.terrain == GRASS] = (60, 165, 70)
    img[world.terrain == PAVEMENT] = (160, 160, 160)
    img[world.terrain == PARKING] = (210, 210, 205)
    img[world.markings] = (250, 250, 250)
    img[~world.sunny] = (img[~world.sunny] * 0.55).astype(np.uint8)
    crown = world.canopy_top > 0
    edge = crown & ~cv2.erode(crown.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    img[edge] = (20, 70, 20)
    solid = world.solid_height > 0
    img[solid & (world.solid_height >= 3.5)] = (40, 40, 140)
    img[solid & (world.solid_height < 3.5)] = (30, 30, 220)
    scale = min(1.0, max_px / max(world.shape))
    small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return small[::-1].copy(), scale / world.m_per_cell


def _to_px(xy: np.ndarray, px_per_m: float, height: int) -> np.ndarray:
    return np.stack([xy[:, 0] * px_per_m, height - 1 - xy[:, 1] * px_per_m], axis=1).round().astype(np.int32)


def write_previews(out_dir: Path, worlds: dict[str, World] | None = None, sheet_frames: int = 24) -> list[Path]:
    output = SynthOutput.load(out_dir)
    gt = pq.read_table(output.ground_truth).to_pydict()
    pdir = output.preview_dir
    pdir.mkdir(exist_ok=True)
    written = []
    traj = np.asarray(gt["traj_id"], dtype=object)
    xs, ys = np.asarray(gt["x"]), np.asarray(gt["y"])
    for w in output.worlds:
        world = (worlds or {}).get(w.world_id) or World.load(output.world_path(w))
        img, ppm = overhead_image(world)
        thick = 2 if ppm > 1.5 else 1
        for f in w.files:
            sel = traj == f.traj_id
            pts = _to_px(np.stack([xs[sel], ys[sel]], axis=1), ppm, img.shape[0])
            colour = (0, 140, 255) if f.kind == "exploration" else (255, 60, 0)
            cv2.polylines(img, [pts], False, colour, thick, cv2.LINE_AA)
            if f.kind == "traversal":
                cv2.circle(img, tuple(int(v) for v in pts[0]), 4, (255, 255, 255), -1)
            if f.collided:
                cv2.circle(img, tuple(int(v) for v in pts[-1]), 3, (0, 0, 255), -1)
        cv2.putText(img, f"{w.world_id} ({w.split})", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 2)
        path = pdir / f"map_{w.world_id}.png"
        cv2.imwrite(str(path), img)
        written.append(path)

    files = [f for w in output.worlds for f in w.files]
    if files:
        rng = np.random.default_rng(0)
        pick = rng.choice(len(files), size=min(sheet_frames, len(files)), replace=len(files) < sheet_frames)
        tiles = []
        grass = np.asarray(gt["grass"])
        sunny = np.asarray(gt["sunny"])
        steps = np.asarray(gt["step"])
        for i in pick:
            f = files[int(i)]
            with h5py.File(output.hdf5_dir / f.file, "r") as h:
                n = h["images/rgb_left"].shape[0]
                step = int(rng.integers(n))
                jpg = h["images/rgb_left"][step]
            im = cv2.resize(images.decode(jpg), (240, 180), interpolation=cv2.INTER_AREA)
            row = np.flatnonzero((traj == f.traj_id) & (steps == step))
            tag = f"{f.kind[:4]} G{int(grass[row[0]])} S{int(sunny[row[0]])}" if len(row) else f.kind
            h_, w_ = im.shape[:2]
            cv2.rectangle(im, (w_ // 3, 2 * h_ // 3), (2 * w_ // 3, h_ - 1), (255, 255, 255), 1)
            cv2.putText(im, tag, (5, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 2)
            cv2.putText(im, tag, (5, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
            tiles.append(im)
        while len(tiles) % 6:
            tiles.append(np.zeros_like(tiles[0]))
        rows = [np.hstack(tiles[r : r + 6]) for r in range(0, len(tiles), 6)]
        path = pdir / "frames.png"
        cv2.imwrite(str(path), np.vstack(rows))
        written.append(path)
    return written
