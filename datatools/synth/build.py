"""``revind synth``: generate worlds, drive them, write RECON HDF5 files and the ground truth.

The output directory and its manifest are :class:`datatools.synth.output.SynthOutput` (written
atomically: a crash leaves no half directory).

``ground_truth.parquet`` columns: ``source_file`` (HDF5 basename, as the RECON converter keeps it),
``traj_id`` (the file stem: the converter's trajectory id), ``step`` (row index in the file: the
converter's step), ``world_id``, ``split``, ``kind``, ``timestamp``, true ``x``, ``y`` (world metres
east/north of the world's south-west corner), ``yaw`` (ENU radians), noise-free ``lat``, ``lon``;
under the robot (fractions of its 0.3 m disc) ``under_grass``, ``under_sunny``, ``under_pavement``,
``under_parking``; in the camera footprint (the ground the image's bottom-middle ninth sees)
``fp_grass``, ``fp_sunny``, ``fp_pavement``, ``fp_parking``, ``fp_visible``; binary labels with the
HSV labeller's "> 1/3" rule ``grass``, ``sunny``, ``paved`` (pavement or parking) from the footprint
and ``under_grass_label``, ``under_sunny_label``; ``collision`` (any collision flag of that row).
"""

from __future__ import annotations

import datetime as dt
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from datatools.atomic import atomic_dir, atomic_write_json
from datatools.engines import completed_calls
from datatools.synth.camera import Camera, Exposure
from datatools.synth.collect import Drive, RoutePlanner, explore, traverse
from datatools.synth.errors import OutputExistsError, SynthInputError
from datatools.synth.output import GROUND_TRUTH_FILE, HDF5_DIR, MANIFEST_FILE, SynthManifest, SynthOutput, WorldEntry
from datatools.synth.output import DriveEntry as ManifestDrive
from datatools.synth.presets import SynthConfig
from datatools.synth.robot import ray_ranges, sensor_readings
from datatools.synth.world import GRASS, PARKING, PAVEMENT, World

T_BASE = 1.9e9  # 2030-03-17: far from the real RECON dates, so names never clash with real files
LIDAR_ANGLES = np.radians(np.arange(360.0))
LIDAR_RANGE_M = 20.0
FOOTPRINT_COLUMNS = ("fp_grass", "fp_sunny", "fp_pavement", "fp_parking", "fp_visible")
UNDER_ROBOT_COLUMNS = ("under_grass", "under_sunny", "under_pavement", "under_parking")

# Worker state: worlds, cameras and route planners are made in the parent and inherited by fork.
_WORLDS: dict[str, World] = {}
_CAMERAS: dict[tuple[int, int], Camera] = {}
_PLANNERS: dict[str, RoutePlanner] = {}
_CONFIG: SynthConfig | None = None
_OUT_DIR: str = ""


def world_specs(cfg: SynthConfig) -> list[dict]:
    specs = []
    for i in range(cfg.train_worlds):
        specs.append({"world_id": f"s{cfg.seed}-train{i}", "split": "train", "seed": cfg.seed * 1000 + i})
    for j in range(cfg.heldout_worlds):
        specs.append({"world_id": f"s{cfg.seed}-heldout{j}", "split": "heldout", "seed": cfg.seed * 1000 + 500 + j})
    for k, s in enumerate(specs):
        s["index"] = k
        s["gps_origin"] = (cfg.gps_origin[0] + 0.02 * k, cfg.gps_origin[1])
        s["time0"] = T_BASE + ((cfg.seed % 20000) * 16 + k) * 86400.0
    return specs


def _drive_name(time0: float, k: int) -> str:
    stamp = dt.datetime.fromtimestamp(time0, tz=dt.UTC).strftime("%Y-%m-%d-%H-%M-%S")
    return f"jackal_{stamp}_{k}_r01"


def under_robot_offsets(radius: float, spacing: float = 0.1) -> np.ndarray:
    g = np.arange(-radius, radius + 1e-9, spacing)
    xx, yy = np.meshgrid(g, g)
    keep = xx**2 + yy**2 <= radius**2 + 1e-9
    return np.stack([xx[keep], yy[keep]], axis=1)


# ------------------------------------------------------------------------------------------ one drive


@dataclass
class _FrameRecord:
    """What the camera, the lidar and the truth rasters give along one drive's poses."""

    jpegs: list[bytes]
    truth: dict[str, np.ndarray]
    """The footprint and under-robot fractions (:data:`FOOTPRINT_COLUMNS`, :data:`UNDER_ROBOT_COLUMNS`)."""
    lidar: np.ndarray
    close: np.ndarray
    """Within the robot's radius plus its close margin of an obstacle (RECON's ``collision/close``)."""


def _simulate(world: World, spec: dict, kind: str, k: int, rng: np.random.Generator) -> tuple[Drive, float]:
    """Drive ``k`` of one kind in a world, and the time its first frame is stamped with."""
    assert _CONFIG is not None
    if kind == "exploration":
        return explore(world, rng, _CONFIG.exploration, _CONFIG.robot), spec["time0"] + 60.0 * k
    drive = traverse(world, rng, _PLANNERS[spec["world_id"]], _CONFIG.robot, index=k)
    return drive, spec["time0"] + 43200.0 + 1200.0 * k


def _record_frames(
    world: World, poses: np.ndarray, camera: Camera, exposure: Exposure, cfg: SynthConfig
) -> _FrameRecord:
    """Render each pose and measure the ground truth there (camera footprint, under the robot, lidar)."""
    offsets = under_robot_offsets(cfg.robot.radius_m)
    n = len(poses)
    cols = {name: np.zeros(n) for name in (*UNDER_ROBOT_COLUMNS, *FOOTPRINT_COLUMNS)}
    jpegs: list[bytes] = []
    lidar = np.zeros((n, 360))
    obstacle_dist = world.obstacle_distance()
    close = np.zeros(n, bool)
    for i, pose in enumerate(poses):
        jpegs.append(camera.render_jpeg(world, pose, exposure))
        fp = camera.footprint(world, pose)
        cols["fp_grass"][i], cols["fp_sunny"][i] = fp.grass, fp.sunny
        cols["fp_pavement"][i], cols["fp_parking"][i], cols["fp_visible"][i] = fp.pavement, fp.parking, fp.visible
        c, s = math.cos(pose[2]), math.sin(pose[2])
        pts = pose[:2] + offsets @ np.array([[c, s], [-s, c]])
        terr = world.terrain_at(pts)
        cols["under_grass"][i] = np.mean(terr == GRASS)
        cols["under_pavement"][i] = np.mean(terr == PAVEMENT)
        cols["under_parking"][i] = np.mean(terr == PARKING)
        cols["under_sunny"][i] = np.mean(world.sunny_at(pts))
        lidar[i] = ray_ranges(world, pose, LIDAR_ANGLES, LIDAR_RANGE_M, step=0.25)
        rc = world.world_to_cell(pose[:2])
        if 0 <= rc[0] < world.shape[0] and 0 <= rc[1] < world.shape[1]:
            close[i] = obstacle_dist[rc[0], rc[1]] <= cfg.robot.radius_m + cfg.robot.close_margin_m
    return _FrameRecord(jpegs, cols, lidar, close)


def _ground_truth_columns(
    stem: str, spec: dict, kind: str, times: np.ndarray, poses: np.ndarray, latlon: np.ndarray,
    cols: dict[str, np.ndarray], collision: np.ndarray,
) -> dict[str, np.ndarray]:  # fmt: skip
    """One drive's rows of ground_truth.parquet (the columns the module docstring lists)."""
    n = len(poses)
    third = 1.0 / 3.0
    return {
        "source_file": np.array([f"{stem}.hdf5"] * n, dtype=object),
        "traj_id": np.array([stem] * n, dtype=object),
        "step": np.arange(n, dtype=np.int32),
        "world_id": np.array([spec["world_id"]] * n, dtype=object),
        "split": np.array([spec["split"]] * n, dtype=object),
        "kind": np.array([kind] * n, dtype=object),
        "timestamp": times,
        "x": poses[:, 0],
        "y": poses[:, 1],
        "yaw": poses[:, 2],
        "lat": latlon[:, 0],
        "lon": latlon[:, 1],
        **cols,
        "grass": cols["fp_grass"] > third,
        "sunny": cols["fp_sunny"] > third,
        "paved": (cols["fp_pavement"] + cols["fp_parking"]) > third,
        "under_grass_label": cols["under_grass"] > third,
        "under_sunny_label": cols["under_sunny"] > third,
        "collision": collision,
    }


def _record_drive(task: tuple[str, str, int]) -> dict | None:
    """Simulate one drive, write its HDF5 file, return its ground-truth columns and summary."""
    from datatools.synth.recon_writer import write_recon_hdf5

    world_id, kind, k = task
    assert _CONFIG is not None
    cfg = _CONFIG
    world = _WORLDS[world_id]
    spec = next(s for s in world_specs(cfg) if s["world_id"] == world_id)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, spec["index"], 0 if kind == "exploration" else 1, k]))
    drive, time0 = _simulate(world, spec, kind, k, rng)
    if len(drive) < 2:
        return None
    stem = _drive_name(time0, k)
    poses = np.asarray(drive.poses)
    dts = np.asarray(drive.dts)
    times = time0 + np.concatenate([[0.0], np.cumsum(dts[:-1])])
    lin = np.asarray(drive.linear)
    ang = np.asarray(drive.angular)
    sensors = sensor_readings(world, poses, lin, ang, times, rng, cfg.sensors)
    frames = _record_frames(world, poses, _CAMERAS[cfg.image_size], Exposure.random(rng), cfg)
    physical = np.asarray(drive.collision, bool)
    outside = np.asarray(drive.outside, bool)
    write_recon_hdf5(
        Path(_OUT_DIR) / HDF5_DIR / f"{stem}.hdf5",
        jpegs=frames.jpegs,
        times=times,
        sensors=sensors,
        commands_linear=lin,
        commands_angular=ang,
        collision_physical=physical,
        collision_close=frames.close,
        outside=outside,
        lidar=frames.lidar,
        bag_name=f"/synth/{world_id}/{stem.rsplit('_r', 1)[0]}.bag",
        rollout_number=1,
        end_time=float(times[-1] + dts[-1]),
    )
    latlon = world.world_to_latlon(poses[:, :2])
    collision = physical | frames.close | outside
    return {
        "world_id": world_id,
        "kind": kind,
        "k": k,
        "file": f"{stem}.hdf5",
        "traj_id": stem,
        "frames": len(poses),
        "collided": bool(physical[-1]),
        "gt": _ground_truth_columns(stem, spec, kind, times, poses, latlon, frames.truth, collision),
    }


# ------------------------------------------------------------------------------------------ the run


def _check_request(out_dir: Path, cfg: SynthConfig, workers: int, overwrite: bool) -> None:
    if out_dir.exists() and not overwrite:
        raise OutputExistsError("output exists", path=out_dir, hint="choose a new OUT_DIR or pass --overwrite")
    if workers < 1:
        raise SynthInputError(f"--workers {workers} must be >= 1", field="--workers")
    if min(cfg.episodes_per_world, cfg.traversals_per_world, cfg.heldout_episodes_per_world) < 0:
        raise SynthInputError("episode and traversal counts must be >= 0", field="--episodes")


def _make_worlds(tmp: Path, specs: list[dict], cfg: SynthConfig, show: bool) -> None:
    """Generate and save every world; keep it (with its caches and route planner) for the drives."""
    _WORLDS.clear()
    _PLANNERS.clear()
    for s in tqdm(specs, desc="worlds", disable=not show):
        world = World.generate(s["seed"], config=cfg.world, world_id=s["world_id"], gps_origin=tuple(s["gps_origin"]))
        world.texture()
        world.obstacle_distance()
        world.blocked(cfg.robot.radius_m)
        _WORLDS[s["world_id"]] = world
        if s["split"] == "heldout" and cfg.traversals_per_world > 0:
            _PLANNERS[s["world_id"]] = RoutePlanner(world, cfg.traversal, cfg.robot)
        path = tmp / SynthOutput.world_file_name(s["world_id"])
        path.parent.mkdir(parents=True)
        world.save(path)


def _drive_tasks(specs: list[dict], cfg: SynthConfig) -> list[tuple[str, str, int]]:
    """(world_id, kind, k) of every drive: exploration in training worlds; traversals, then exploration,
    in held-out worlds."""
    tasks = []
    for s in specs:
        if s["split"] == "train":
            tasks += [(s["world_id"], "exploration", k) for k in range(cfg.episodes_per_world)]
        else:
            tasks += [(s["world_id"], "traversal", k) for k in range(cfg.traversals_per_world)]
            tasks += [(s["world_id"], "exploration", k) for k in range(cfg.heldout_episodes_per_world)]
    return tasks


def _run_drives(tasks: list[tuple[str, str, int]], workers: int, show: bool) -> list[dict]:
    """Every drive's result (drives too short to keep dropped), sorted by trajectory id."""
    results: list[dict] = []
    bar = tqdm(total=len(tasks), desc="drives", disable=not show)
    for _, r in completed_calls(_record_drive, [(task,) for task in tasks], workers):
        if r is not None:
            results.append(r)
        bar.update()
    bar.close()
    results.sort(key=lambda r: r["traj_id"])
    return results


def _write_ground_truth(path: Path, results: list[dict]) -> None:
    gt_cols = {key: np.concatenate([r["gt"][key] for r in results]) for key in results[0]["gt"]} if results else {}
    table = pa.table(gt_cols) if gt_cols else pa.table({"traj_id": pa.array([], pa.string())})
    pq.write_table(table, path, row_group_size=4096)


def _manifest(cfg: SynthConfig, specs: list[dict], results: list[dict]) -> SynthManifest:
    worlds = []
    for s in specs:
        w = _WORLDS[s["world_id"]]
        files = tuple(
            ManifestDrive(r["traj_id"], r["file"], r["kind"], r["frames"], r["collided"])
            for r in results
            if r["world_id"] == s["world_id"]
        )
        worlds.append(
            WorldEntry(
                world_id=s["world_id"],
                world_file=SynthOutput.world_file_name(s["world_id"]),
                split=s["split"],
                seed=s["seed"],
                sun_azimuth_rad=w.sun_azimuth,
                sun_elevation_rad=w.sun_elevation,
                gps_origin=w.gps_origin,
                files=files,
            )
        )
    return SynthManifest(
        worlds=tuple(worlds),
        seed=cfg.seed,
        preset=cfg.preset,
        image_size=cfg.image_size,
        m_per_cell=cfg.world.m_per_cell,
        world_size_m=cfg.world.size_m,
        step_hz=1.0 / float(np.mean(cfg.robot.step_dt)),
        robot_radius_m=cfg.robot.radius_m,
        camera=asdict(cfg.camera),
        splits={split: [s["world_id"] for s in specs if s["split"] == split] for split in ("train", "heldout")},
    )


def _summary(out_dir: Path, specs: list[dict], results: list[dict], timings: dict[str, float]) -> dict:
    n_explore = sum(r["kind"] == "exploration" for r in results)
    return {
        "out_dir": str(out_dir),
        "worlds": len(specs),
        "files": len(results),
        "exploration_episodes": n_explore,
        "traversals": len(results) - n_explore,
        "frames": int(sum(r["frames"] for r in results)),
        "collision_rate": float(np.mean([r["collided"] for r in results if r["kind"] == "exploration"]))
        if n_explore
        else float("nan"),
        "seconds_worlds": round(timings["worlds"], 2),
        "seconds_drives": round(timings["drives"], 2),
        "seconds_total": round(timings["total"], 2),
        "episodes_per_min": round(60.0 * len(results) / max(timings["drives"], 1e-9), 1),
    }


def run_synth(
    out_dir: Path,
    cfg: SynthConfig,
    *,
    workers: int = 1,
    overwrite: bool = False,
    preview: bool = False,
    progress: bool | None = None,
) -> dict:
    """Make a synth output directory; returns a summary (counts, timings)."""
    global _CONFIG, _OUT_DIR
    out_dir = Path(out_dir)
    _check_request(out_dir, cfg, workers, overwrite)
    t_start = time.perf_counter()
    show = progress if progress is not None else os.isatty(2)
    specs = world_specs(cfg)
    with atomic_dir(out_dir, replace=overwrite) as tmp:
        (tmp / HDF5_DIR).mkdir()
        _make_worlds(tmp, specs, cfg, show)
        t_worlds = time.perf_counter() - t_start
        _CAMERAS[cfg.image_size] = Camera(cfg.image_size, cfg.camera)
        _CONFIG = cfg
        _OUT_DIR = str(tmp)
        t_drive = time.perf_counter()
        results = _run_drives(_drive_tasks(specs, cfg), workers, show)
        t_drive = time.perf_counter() - t_drive
        _write_ground_truth(tmp / GROUND_TRUTH_FILE, results)
        atomic_write_json(tmp / MANIFEST_FILE, _manifest(cfg, specs, results).to_json())
        if preview:
            from datatools.synth.preview import write_previews

            write_previews(tmp, worlds=_WORLDS)
    timings = {"worlds": t_worlds, "drives": t_drive, "total": time.perf_counter() - t_start}
    return _summary(out_dir, specs, results, timings)
