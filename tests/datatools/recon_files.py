"""RECON-layout HDF5 files for tests and benchmarks, built from the real sample's images and keys."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from datatools.cli import bundled_recon_sample

SAMPLE = bundled_recon_sample()
SAMPLE_FILES = sorted(SAMPLE.glob("*.hdf5"))


def sample_jpegs() -> list[bytes]:
    """All left-camera JPEGs of the real sample (42 frames)."""
    out: list[bytes] = []
    for f in SAMPLE_FILES:
        with h5py.File(f, "r") as h:
            out += [bytes(b) for b in h["images/rgb_left"][()]]
    return out


def write_recon_file(
    path: Path,
    num_steps: int,
    *,
    seed: int = 0,
    jpegs: list[bytes] | None = None,
    start_time: float = 1.5e9,
    drop: tuple[str, ...] = (),
    lengths: dict[str, int] | None = None,
    image_override: dict[int, bytes] | None = None,
) -> Path:
    """Write a RECON-layout file with ``num_steps`` steps: real JPEGs, a smooth drive, GPS about Richmond.

    ``drop`` leaves keys out; ``lengths`` gives some keys another length (both for bad-input tests).
    """
    rng = np.random.default_rng(seed)
    jpegs = jpegs or sample_jpegs()
    lengths = lengths or {}
    n = num_steps
    dt = rng.choice([0.25, 0.3], size=n)
    t = start_time + np.concatenate([[0.0], np.cumsum(dt)])[:n] + 0.15
    yaw = np.cumsum(rng.normal(0, 0.05, n))
    speed = rng.uniform(0.6, 1.0, n)
    x = np.cumsum(speed * dt * np.cos(yaw))
    y = np.cumsum(speed * dt * np.sin(yaw))
    rot = 0.7
    east = np.cos(rot) * x - np.sin(rot) * y
    north = np.sin(rot) * x + np.cos(rot) * y
    lat = 37.915 + north / 111_000.0
    lon = -122.334 + east / (111_000.0 * np.cos(np.radians(37.915)))
    imgs = [jpegs[i % len(jpegs)] for i in range(n)]
    if image_override:
        for i, b in image_override.items():
            imgs[i] = b
    maxlen = max(len(b) for b in imgs) if imgs else 1
    data: dict[str, np.ndarray] = {
        "images/rgb_left": np.array(imgs, dtype=f"S{maxlen}"),
        "images/rgb_right": np.array(imgs, dtype=f"S{maxlen}"),
        "images/thermal": np.zeros((n, 32, 32)),
        "gps/latlong": np.stack([lat, lon], axis=1),
        "gps/is_fixed": np.ones(n, dtype=bool),
        "gps/altitude": np.full(n, -30.0),
        "gps/velocity": np.zeros((n, 3)),
        "jackal/position": np.stack([x, y, np.zeros(n)], axis=1),
        "jackal/yaw": yaw,
        "jackal/linear_velocity": speed,
        "jackal/angular_velocity": np.zeros(n),
        "jackal/imu/angular_velocity": np.zeros((n, 3)),
        "jackal/imu/linear_acceleration": np.zeros((n, 3)),
        "commands/linear_velocity": speed,
        "commands/angular_velocity": np.zeros(n),
        "imu/compass_bearing": np.pi / 2 - (yaw + rot),
        "imu/angular_velocity": np.zeros((n, 3)),
        "imu/linear_acceleration": np.zeros((n, 3)),
        "imu/magnetometer": np.zeros((n, 3)),
        "android/illuminance": np.full(n, np.nan),
        "lidar": np.full((n, 360), np.inf),
    }
    for k in ("any", "physical", "close", "flipped", "stuck", "outside_geofence"):
        data[f"collision/{k}"] = np.zeros(n, dtype=bool)
    with h5py.File(path, "w") as h:
        for key, value in data.items():
            if key in drop:
                continue
            if key in lengths:
                value = value[: lengths[key]]
            h.create_dataset(key, data=value)
        aligning = np.concatenate([[t[0] - 0.0006], t, [t[-1] + 0.15]]) if n else np.array([start_time] * 2)
        h.attrs["aligning_times"] = aligning
        h.attrs["start_times"] = np.array([start_time])
        h.attrs["end_times"] = np.array([start_time + float(dt.sum()) + 0.5])
        h.attrs["inorder_rosbag_fnames"] = np.array([f"/data/{path.stem}.bag".encode()])
        h.attrs["rollout_number"] = 1
    return path
