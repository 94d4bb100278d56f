"""Benchmark: `revind convert bag` against the floor, and peak RSS for a bag and one twice as long.

The bag: CompressedImage ~50 KB at 10 Hz, odometry at 50 Hz, GPS at 5 Hz, commands at 10 Hz, written with
rosbags' ROS1 writer (and optionally the rosbag2 mcap writer) into /tmp. The floor: rosbags iterating and
deserialising the same messages (every message of the four topics), nothing else (for ros1-profile MCAP,
which rosbags does not read: the mcap reader with mcap-ros1-support's decoder). Our figure: the whole
conversion to a dataset (defaults: 4 Hz frames). Target: <= 1.5x the floor.

Peak RSS: each measurement is a fresh subprocess reporting its VmHWM (/proc/self/status) at the end, for the
bag and for one twice as long; flat means the 2N figure is about the N one. (Not ``getrusage`` maxrss: Linux
carries the parent's high-water mark across fork+exec into it.)

    python tests/benchmarks/bench_bags.py [--images 5000] [--containers rosbag1,rosbag2-mcap] [--repeat 3]

``--one-trajectory``: peak RSS of ``revind convert bag`` on bags that are ONE trajectory of N, 2N and 4N frames
(``--max-segment-frames`` above the length), beside the floor's, as ratios, and what ours holds above the
floor against that at N (the floor's own growth, e.g. a reader's message index, is not ours to cut); for
ROS1 also the floor of the reader the conversion uses (iterating and deserialising with
:class:`~datatools.bags.containers.Ros1BagContainer`, which keeps no message index).
Targets: ours(4N) <= 1.05 ours(N); ours <= 2 floor + 100 MB.

    python tests/benchmarks/bench_bags.py --one-trajectory [--frames 2000] [--containers rosbag1]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests.datatools.bags.bagfiles import (  # noqa: E402
    CMD_TOPIC,
    GPS_TOPIC,
    IMAGE_TOPIC,
    ODOM_TOPIC,
    make_drive,
    sample_jpeg,
    write_bag,
)

WORK = Path("/tmp/revind-bench-bags")
TOPICS = (IMAGE_TOPIC, ODOM_TOPIC, GPS_TOPIC, CMD_TOPIC)


def camera_jpegs(count: int = 40) -> list[bytes]:
    """Distinct 640x480 JPEGs of about 50 KB (blurred noise at quality 40)."""
    return [sample_jpeg(i, (640, 480), quality=40, noise=True) for i in range(count)]


def make_bag(images: int, container: str, jpegs: list[bytes]) -> Path:
    suffix = {"rosbag1": ".bag", "mcap-ros2": ".mcap", "mcap-ros1": ".mcap"}.get(container, "")
    path = WORK / f"{container}-{images}" / f"drive{suffix}"
    if path.exists():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    drive = make_drive((images - 1) / 10.0, image_hz=10, odom_hz=50, gps_hz=5, cmd_hz=10, jpegs=jpegs, turn=0.02)
    write_bag(drive, path, container)
    return path


FLOOR = """
import sys, time
from pathlib import Path
from rosbags.highlevel import AnyReader
topics = set(sys.argv[2].split(','))
t = time.perf_counter()
c = time.process_time()
n = 0
with AnyReader([Path(sys.argv[1])]) as r:
    conns = [c for c in r.connections if c.topic in topics]
    for conn, ts, raw in r.messages(connections=conns):
        r.deserialize(raw, conn.msgtype)
        n += 1
hwm = next(line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(time.perf_counter() - t, time.process_time() - c, hwm, n)
"""

# rosbags does not read ros1-profile MCAP: its floor is the mcap reader with mcap-ros1-support's decoder
FLOOR_MCAP_ROS1 = """
import sys, time
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory
topics = sys.argv[2].split(',')
t = time.perf_counter()
c = time.process_time()
n = 0
with open(sys.argv[1], 'rb') as f:
    for _s, _c, _m, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=topics):
        n += 1
hwm = next(line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(time.perf_counter() - t, time.process_time() - c, hwm, n)
"""

# ROS1 bags as the conversion reads them: the index-free reader (rosbags' reader indexes every message)
FLOOR_ROS1_OWN = """
import sys, time
from pathlib import Path
from datatools.bags.containers import Ros1BagContainer
topics = sys.argv[2].split(',')
t = time.perf_counter()
c = time.process_time()
n = 0
with Ros1BagContainer(Path(sys.argv[1])) as bag:
    assert bag.kind == "rosbag1", bag.kind
    for topic, _log, raw in bag.messages(topics):
        bag.deserialize(topic, raw)
        n += 1
hwm = next(line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(time.perf_counter() - t, time.process_time() - c, hwm, n)
"""

OURS = """
import sys, time, shutil
from pathlib import Path
from datatools.bags.convert import convert_bags
out = Path(sys.argv[2])
shutil.rmtree(out, ignore_errors=True)
t = time.perf_counter()
c = time.process_time()
report = convert_bags([Path(sys.argv[1])], out, progress=False)
hwm = next(line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(time.perf_counter() - t, time.process_time() - c, hwm, report.frames)
"""


CLI = """
import resource, sys, time
t = time.perf_counter()
from revind.cli import main
code = main(sys.argv[1:])
hwm = next(line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM"))
use = resource.getrusage(resource.RUSAGE_SELF)
print(time.perf_counter() - t, use.ru_utime + use.ru_stime, hwm, code or 0)
"""


def measure(code: str, *args: str) -> tuple[float, float, float, int]:
    """(wall s, CPU s, peak RSS MiB, count) of one fresh subprocess."""
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, check=True, cwd=ROOT)
    wall, cpu, hwm_kb, count = proc.stdout.splitlines()[-1].split()
    return float(wall), float(cpu), int(hwm_kb) / 1024, int(count)


def interleaved(repeat: int, bag: Path, container: str) -> tuple[list, list]:
    """Floor and ours alternately, so both see the same load on a shared machine."""
    floors, ours = [], []
    floor = FLOOR_MCAP_ROS1 if container == "mcap-ros1" else FLOOR
    for _ in range(repeat):
        floors.append(measure(floor, str(bag), ",".join(TOPICS)))
        ours.append(measure(OURS, str(bag), str(WORK / "out")))
    return floors, ours


def one_trajectory(frames: int, containers: list[str], jpegs: list[bytes]) -> list[dict]:
    """Peak RSS of ``revind convert bag`` and of the floor on one-trajectory bags of N, 2N, 4N frames."""
    rows = []
    for container in containers:
        for k in (1, 2, 4):
            images = round(k * frames * 10 / 4) + 1  # 10 Hz images, 4 Hz frames
            bag = make_bag(images, container, jpegs)
            floor = FLOOR_MCAP_ROS1 if container == "mcap-ros1" else FLOOR
            floor_rss = measure(floor, str(bag), ",".join(TOPICS))[2]
            own = measure(FLOOR_ROS1_OWN, str(bag), ",".join(TOPICS))[2] if container == "rosbag1" else None
            out = WORK / "out-one"
            shutil.rmtree(out, ignore_errors=True)
            argv = ["convert", "bag", str(bag), "-o", str(out), "--max-segment-frames", str(10 * images)]
            _w, ours_cpu, ours_rss, code = measure(CLI, *argv)
            meta = json.loads((out / "dataset.json").read_text())
            if code != 0 or meta["num_trajectories"] != 1:
                raise SystemExit(f"{bag}: exit {code}, {meta['num_trajectories']} trajectories (expected one)")
            rows.append(
                {
                    "container": container,
                    "frames": meta["num_frames"],
                    "floor_peak_rss_mb": round(floor_rss, 1),
                    "ours_peak_rss_mb": round(ours_rss, 1),
                    "ours_over_floor": round(ours_rss / floor_rss, 2),
                    "ours_cpu_s": round(ours_cpu, 2),
                    "own_reader_floor_peak_rss_mb": None if own is None else round(own, 1),
                    "target_mb": round(2 * floor_rss + 100, 1),
                }
            )
            first = next(r for r in rows if r["container"] == container)
            above_n = first["ours_peak_rss_mb"] - first["floor_peak_rss_mb"]
            print(
                f"{container:<14} one trajectory of {meta['num_frames']:>5} frames ({k}N): peak RSS ours "
                f"{ours_rss:6.1f} MB, floor {floor_rss:5.1f} MB = {ours_rss / floor_rss:4.2f}x "
                f"(target <= 2x + 100 MB = {2 * floor_rss + 100:5.1f} MB); ours/ours(N) "
                f"{ours_rss / first['ours_peak_rss_mb']:.3f}, floor/floor(N) "
                f"{floor_rss / first['floor_peak_rss_mb']:.3f} (target <= 1.05); ours above the floor "
                f"{ours_rss - floor_rss:5.1f} MB = {(ours_rss - floor_rss) / above_n:.3f}x at N; CPU ours "
                f"{ours_cpu:5.2f} s (imports included)"
                + ("" if own is None else f"; the index-free reader's floor {own:5.1f} MB"),
                flush=True,
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=5000)
    parser.add_argument("--containers", default="rosbag1")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--keep", action="store_true", help="keep the generated bags in /tmp")
    parser.add_argument("--one-trajectory", action="store_true", help="peak RSS at N, 2N, 4N frames, one trajectory")
    parser.add_argument("--frames", type=int, default=2000, help="N for --one-trajectory")
    args = parser.parse_args()
    WORK.mkdir(parents=True, exist_ok=True)
    jpegs = camera_jpegs()
    if args.one_trajectory:
        print(json.dumps(one_trajectory(args.frames, args.containers.split(","), jpegs), indent=1))
        if not args.keep:
            shutil.rmtree(WORK, ignore_errors=True)
        return
    mean_kb = sum(map(len, jpegs)) / len(jpegs) / 1024
    results = []
    for container in args.containers.split(","):
        for images in (args.images, 2 * args.images):
            t0 = time.perf_counter()
            bag = make_bag(images, container, jpegs)
            made = time.perf_counter() - t0
            size_mb = sum(f.stat().st_size for f in ([bag] if bag.is_file() else bag.iterdir())) / 2**20
            floors, ours = interleaved(args.repeat, bag, container)
            floor_s, floor_cpu = min(r[0] for r in floors), min(r[1] for r in floors)
            ours_s, ours_cpu = min(r[0] for r in ours), min(r[1] for r in ours)
            floor_rss, ours_rss = max(r[2] for r in floors), max(r[2] for r in ours)
            messages, frames = floors[0][3], ours[0][3]
            row = {
                "container": container,
                "images": images,
                "messages": messages,
                "bag_mb": round(size_mb, 1),
                "jpeg_kb": round(mean_kb, 1),
                "frames_written": frames,
                "floor_wall_s": round(floor_s, 3),
                "ours_wall_s": round(ours_s, 3),
                "wall_ratio": round(ours_s / floor_s, 3),
                "floor_cpu_s": round(floor_cpu, 3),
                "ours_cpu_s": round(ours_cpu, 3),
                "cpu_ratio": round(ours_cpu / floor_cpu, 3),
                "floor_peak_rss_mb": round(floor_rss, 1),
                "ours_peak_rss_mb": round(ours_rss, 1),
                "bag_written_in_s": round(made, 1),
            }
            results.append(row)
            print(
                f"{container:<14} {images:>6} images {size_mb:6.1f} MB -> {frames} frames: "
                f"wall ours {ours_s:5.2f} s floor {floor_s:5.2f} s = {ours_s / floor_s:4.2f}x; "
                f"CPU ours {ours_cpu:5.2f} s floor {floor_cpu:5.2f} s = {ours_cpu / floor_cpu:4.2f}x "
                f"(target <= 1.5x); peak RSS ours {ours_rss:5.1f} MB floor {floor_rss:5.1f} MB",
                flush=True,
            )
        n, n2 = results[-2], results[-1]
        print(
            f"{container:<14} peak RSS 2N/N: ours {n2['ours_peak_rss_mb'] / n['ours_peak_rss_mb']:.2f}  "
            f"floor {n2['floor_peak_rss_mb'] / n['floor_peak_rss_mb']:.2f}  (flat = 1.0)"
        )
    print(json.dumps(results, indent=1))
    if not args.keep:
        shutil.rmtree(WORK, ignore_errors=True)


if __name__ == "__main__":
    main()
