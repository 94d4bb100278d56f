"""Benchmark of bulk logging: scalars and GPS of N frames via send_columns against per-row rr.log.

Per frame: three time series (a label, a second label, a reward), the collision flag, and the robot's GPS
position, on two timelines (frame, time), written to an .rrd file.

- ours: the functions :func:`datatools.viz.log_dataset` uses (``send_scalars``, ``send_geo_positions``):
  one ``send_columns`` call per entity;
- the baseline: ``set_time`` + one ``rr.log`` per entity per frame.

Both files are read back and compared (same entities, rows and values) before the ratio is printed.
Target: ours >= 20x faster (wall time, including flushing the file). A third line times a whole
``log_dataset`` of a dataset of N frames without images, for scale.

    python tests/benchmarks/bench_viz.py [--frames 10000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from datatools.viz import read_recording, recording_file  # noqa: E402
from datatools.viz.streams import send_geo_positions, send_scalars  # noqa: E402

SERIES = ("labels/grass_hsv", "labels/grass_manual", "rewards/grass", "collision")


def make_frames(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    grass = (rng.random(n) > 0.5).astype(np.float64)
    return {
        "frame": np.arange(n, dtype=np.int64),
        "time": 1.6e9 + 0.28 * np.arange(n),
        "labels/grass_hsv": grass,
        "labels/grass_manual": np.where(rng.random(n) > 0.1, grass, 1 - grass),
        "rewards/grass": -1 + 0.75 * grass,
        "collision": (rng.random(n) < 0.01).astype(np.float64),
        "lat": 37.915 + np.cumsum(rng.normal(0, 2e-6, n)),
        "lon": -122.335 + np.cumsum(rng.normal(0, 2e-6, n)),
    }


def ours(path: Path, f: dict[str, np.ndarray]) -> None:
    with recording_file(path, overwrite=True) as rec:
        for entity in SERIES:
            send_scalars(rec, entity, f["frame"], f[entity], f["time"])
        send_geo_positions(rec, "map/robot", f["frame"], f["lat"], f["lon"], f["time"])


def per_row(path: Path, f: dict[str, np.ndarray]) -> None:
    with recording_file(path, overwrite=True) as rec:
        for i in range(len(f["frame"])):
            rec.set_time("frame", sequence=int(f["frame"][i]))
            rec.set_time("time", timestamp=float(f["time"][i]))
            for entity in SERIES:
                rec.log(entity, rr.Scalars(float(f[entity][i])))
            rec.log("map/robot", rr.GeoPoints(lat_lon=[[f["lat"][i], f["lon"][i]]], radii=-6.0))


def timed(fn, *args, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best


def same_content(a: Path, b: Path, f: dict[str, np.ndarray]) -> None:
    ra, rb = read_recording(a), read_recording(b)
    for entity in SERIES:
        ea, eb = ra[f"/{entity}"], rb[f"/{entity}"]
        assert ea.rows == eb.rows == len(f["frame"]), (entity, ea.rows, eb.rows)
        assert ea.timelines["frame"] == eb.timelines["frame"]
        np.testing.assert_allclose(ea.flat("Scalars:scalars"), eb.flat("Scalars:scalars"))
        np.testing.assert_allclose(ea.flat("Scalars:scalars"), f[entity])
    pa_, pb = ra["/map/robot"], rb["/map/robot"]
    np.testing.assert_allclose(pa_.flat("GeoPoints:positions"), pb.flat("GeoPoints:positions"))
    assert pa_.timelines["frame"] == pb.timelines["frame"]


def whole_dataset(folder: Path, n: int) -> float:
    """log_dataset (labels, reward, GPS, odometry, collisions; no images) over a dataset of n frames."""
    import pyarrow as pa

    from datatools.dataset import Dataset, DatasetWriter
    from datatools.images import encode_jpeg
    from datatools.viz import log_dataset

    jpeg = encode_jpeg(np.full((48, 64, 3), 120, np.uint8))
    per_traj = 500
    with DatasetWriter(folder / "ds") as w:
        for t in range(max(1, n // per_traj)):
            steps = np.arange(per_traj)
            w.add_trajectory(
                pa.table(
                    {
                        "traj_id": [f"t{t:04d}"] * per_traj,
                        "step": pa.array(steps, pa.int32()),
                        "timestamp": 1.6e9 + 1000 * t + 0.28 * steps,
                        "image": pa.array([jpeg] * per_traj, pa.binary()),
                        "lat": 37.915 + 1e-6 * steps,
                        "lon": -122.335 + 1e-6 * t + np.zeros(per_traj),
                        "x": 0.3 * steps.astype(float),
                        "y": np.zeros(per_traj),
                        "yaw": np.zeros(per_traj),
                        "linear_velocity": pa.array(np.ones(per_traj), pa.float32()),
                        "angular_velocity": pa.array(np.zeros(per_traj), pa.float32()),
                        "collision": steps % 97 == 0,
                    }
                )
            )
    ds = Dataset(folder / "ds")
    values = (np.arange(ds.num_frames) % 7 < 3).astype(np.float32)
    for kind, name, col, v in (
        ("labels", "grass", "value", values),
        ("rewards", "grass", "reward", -1 + 0.75 * values),
    ):
        w = ds.column_set_writer(kind, name, {})
        offsets = ds.shard_offsets()
        for i in range(ds.num_shards):
            w.write_shard(i, pa.table({col: pa.array(v[offsets[i] : offsets[i + 1]], pa.float32())}))
        w.commit({})
    t0 = time.perf_counter()
    log_dataset(ds, folder / "ds.rrd", every=0)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=3, help="best of this many runs each")
    args = parser.parse_args()
    f = make_frames(args.frames)
    with tempfile.TemporaryDirectory(prefix="bench-viz-") as tmp:
        tmp_path = Path(tmp)
        t_ours = timed(ours, tmp_path / "ours.rrd", f, repeat=args.repeat)
        t_rows = timed(per_row, tmp_path / "rows.rrd", f, repeat=args.repeat)
        same_content(tmp_path / "ours.rrd", tmp_path / "rows.rrd", f)
        sizes = ((tmp_path / "ours.rrd").stat().st_size, (tmp_path / "rows.rrd").stat().st_size)
        t_all = whole_dataset(tmp_path, args.frames)
    n = args.frames
    print(
        f"{n} frames x ({len(SERIES)} scalar series + GPS), 2 timelines, best of {args.repeat}; same content read back"
    )
    print(
        f"  ours (send_columns)     {t_ours * 1e3:9.1f} ms  {n / t_ours:12,.0f} frames/s  file {sizes[0] / 1e6:.2f} MB"
    )
    print(
        f"  baseline (per-row log)  {t_rows * 1e3:9.1f} ms  {n / t_rows:12,.0f} frames/s  file {sizes[1] / 1e6:.2f} MB"
    )
    print(f"  ratio                   {t_rows / t_ours:9.1f}x  (target >= 20x)")
    print(f"  whole log_dataset, {n} frames without images: {t_all * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
