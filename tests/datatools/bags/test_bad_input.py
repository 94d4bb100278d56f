"""Bad input through the command line: one clear line, non-zero exit, nothing at -o. Several bags."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from datatools.bags.convert import BagOptions, convert_bags
from datatools.dataset import Dataset
from revind.cli import main
from tests.datatools.bags.bagfiles import IMAGE_TOPIC, Drive, Msg, bag_path, make_drive, sample_jpeg, write_bag

ENTRY = "import sys; from revind.cli import main; sys.exit(main(sys.argv[1:]))"


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def fails_cleanly(argv: list[str], capsys, out: Path, *needles: str) -> str:
    code, _stdout, err = run(argv, capsys)
    assert code != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")]  # no debris either
    return lines[0]


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("good")
    return write_bag(make_drive(3.0), bag_path(tmp, "rosbag1"), "rosbag1")


def test_cli_converts_and_reports_json(good_bag, tmp_path, capsys):
    out = tmp_path / "ds"
    code, stdout, _ = run(["convert", "bag", str(good_bag), "-o", str(out), "--json"], capsys)
    assert code == 0
    report = json.loads(stdout)
    assert report["frames"] == 13 and report["bags"][0]["topics"]["gps"] == "/navsat/fix"
    assert Dataset(out).check() == []
    # the output exists now: refused, and left alone
    code, _, err = run(["convert", "bag", str(good_bag), "-o", str(out)], capsys)
    assert code != 0 and "output exists" in err and Dataset(out).num_frames == 13


def test_truncated_bag_through_the_console_script(good_bag, tmp_path):
    broken = tmp_path / "cut.bag"
    data = good_bag.read_bytes()
    broken.write_bytes(data[: len(data) // 2])
    out = tmp_path / "ds"
    proc = subprocess.run(
        [sys.executable, "-c", ENTRY, "convert", "bag", str(broken), "-o", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode != 0
    assert len(proc.stderr.strip().splitlines()) == 1 and "cut.bag" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_missing_topic_lists_what_is_there(good_bag, tmp_path, capsys):
    out = tmp_path / "ds"
    fails_cleanly(
        ["convert", "bag", str(good_bag), "-o", str(out), "--odom-topic", "/odom"],
        capsys,
        out,
        "no topic '/odom'",
        "/odometry/filtered (nav_msgs/msg/Odometry, 151)",
        "--odom-topic",
    )


def test_unknown_message_type_for_a_role(good_bag, tmp_path, capsys):
    out = tmp_path / "ds"
    fails_cleanly(
        ["convert", "bag", str(good_bag), "-o", str(out), "--image-topic", "/navsat/fix"],
        capsys,
        out,
        "/navsat/fix is sensor_msgs/msg/NavSatFix, not a known image type",
    )


def _with_images(drive: Drive, change) -> Drive:
    msgs, k = [], 0
    for m in drive.messages:
        if m.topic == IMAGE_TOPIC:
            m = change(k, m)
            k += 1
        msgs.append(m)
    return Drive(msgs)


def test_image_stamps_out_of_order(tmp_path, capsys):
    def swap(k: int, m: Msg) -> Msg:
        if k == 12:  # stamped 0.15 s before the previous image, logged in order
            h = {**m.fields["header"], "stamp": m.fields["header"]["stamp"] - 250_000_000}
            return Msg(m.topic, m.msgtype, m.log_ns, {**m.fields, "header": h})
        return m

    src = write_bag(_with_images(make_drive(3.0), swap), bag_path(tmp_path, "rosbag2-sqlite3"), "rosbag2-sqlite3")
    out = tmp_path / "ds"
    fails_cleanly(
        ["convert", "bag", str(src), "-o", str(out)],
        capsys,
        out,
        f"{src}: {IMAGE_TOPIC}: image stamps go back in time at image 13",
        "--clock log",
    )
    code, _, _ = run(["convert", "bag", str(src), "-o", str(out), "--clock", "log"], capsys)
    assert code == 0 and Dataset(out).num_frames > 0


def test_duplicate_image_stamps_are_skipped(tmp_path):
    def dup(k: int, m: Msg) -> Msg:
        if k == 5:
            h = {**m.fields["header"], "stamp": m.fields["header"]["stamp"] - 100_000_000}
            return Msg(m.topic, m.msgtype, m.log_ns, {**m.fields, "header": h})
        return m

    src = write_bag(_with_images(make_drive(2.0), dup), bag_path(tmp_path, "rosbag1"), "rosbag1")
    report = convert_bags([src], tmp_path / "ds", progress=False)
    assert report.bags[0].sync.duplicate_stamps == 1


def test_images_of_changing_size(tmp_path, capsys):
    def grow(k: int, m: Msg) -> Msg:
        if k >= 15:
            return Msg(m.topic, m.msgtype, m.log_ns, {**m.fields, "data": sample_jpeg(k, (80, 60))})
        return m

    src = write_bag(_with_images(make_drive(3.0), grow), bag_path(tmp_path, "mcap-ros1"), "mcap-ros1")
    out = tmp_path / "ds"
    fails_cleanly(["convert", "bag", str(src), "-o", str(out)], capsys, out, "image size changes from 64x48 to 80x60")


def test_several_bags_sorted_by_name_workers_and_skip(tmp_path):
    srcs = []
    for stem, container in (("b_second", "rosbag2-mcap"), ("a_first", "rosbag1")):
        srcs.append(write_bag(make_drive(2.0), bag_path(tmp_path / stem, container, stem), container))
    one = convert_bags(srcs, tmp_path / "w1", progress=False)
    two = convert_bags(srcs, tmp_path / "w2", workers=2, progress=False)
    a, b = Dataset(tmp_path / "w1"), Dataset(tmp_path / "w2")
    assert a.fingerprint == b.fingerprint and one.trajectories == two.trajectories == 2
    for col in ("east", "north", "heading", "lat"):
        ca, cb = (np.asarray(d.read_columns([col]).column(col).to_pylist(), float) for d in (a, b))
        assert np.array_equal(ca, cb, equal_nan=True) and np.isfinite(ca).any() == (col != "heading")
    assert a.origin == b.origin is not None
    trajs = a.read_columns(["traj_id"]).column("traj_id").to_pylist()
    assert trajs[0] == "a_first_s0000" and trajs[-1] == "b_second_s0000"
    # a broken bag among good ones: --on-error skip leaves it out entirely
    bad = tmp_path / "c_bad.bag"
    bad.write_bytes(b"garbage" * 100)
    report = convert_bags([*srcs, bad], tmp_path / "skip", on_error="skip", workers=1, progress=False)
    assert [s for s, _ in report.skipped] == [str(bad)]
    assert Dataset(tmp_path / "skip").fingerprint == a.fingerprint
    with pytest.raises(Exception, match="c_bad.bag"):
        convert_bags([*srcs, bad], tmp_path / "fail", progress=False)
    assert not (tmp_path / "fail").exists()


def test_long_trajectories_are_cut_at_max_segment_frames(tmp_path):
    src = write_bag(make_drive(5.0), bag_path(tmp_path, "rosbag1"), "rosbag1")
    from datatools.bags.sync import SyncConfig

    convert_bags([src], tmp_path / "ds", BagOptions(sync=SyncConfig(max_frames=8)), progress=False)
    t = Dataset(tmp_path / "ds").read_columns(["traj_id"]).column("traj_id").to_pylist()
    assert [t.count(x) for x in sorted(set(t))] == [8, 8, 5]


def test_a_bag_failing_half_way_is_skipped_without_leaving_shards(tmp_path):
    from datatools.bags.sync import SyncConfig

    good = write_bag(make_drive(2.0), bag_path(tmp_path / "a", "rosbag1", "a_good"), "rosbag1")

    def grow(k: int, m: Msg) -> Msg:
        if k >= 30:  # after the first trajectories (8 frames each) have been written
            return Msg(m.topic, m.msgtype, m.log_ns, {**m.fields, "data": sample_jpeg(k, (80, 60))})
        return m

    bad = write_bag(_with_images(make_drive(4.0), grow), bag_path(tmp_path / "b", "rosbag1", "b_bad"), "rosbag1")
    options = BagOptions(sync=SyncConfig(max_frames=8))
    for workers in (1, 2):
        out = tmp_path / f"skip{workers}"
        report = convert_bags([good, bad], out, options, on_error="skip", workers=workers, progress=False)
        assert [s for s, _ in report.skipped] == [str(bad)] and "image size changes" in report.skipped[0][1]
        alone = convert_bags([good], tmp_path / f"alone{workers}", options, progress=False)
        ds = Dataset(out)
        assert ds.fingerprint == Dataset(alone.output).fingerprint and ds.check() == []
        assert sorted(p.name for p in (out / "frames").iterdir()) == ds.meta.shards


def test_odometry_on_another_clock_needs_the_log_clock(tmp_path, capsys):
    msgs = []
    for m in make_drive(3.0).messages:
        if m.topic == "/odometry/filtered":  # stamped by a computer whose clock is 1000 s behind
            h = {**m.fields["header"], "stamp": m.fields["header"]["stamp"] - 1000 * 10**9}
            m = Msg(m.topic, m.msgtype, m.log_ns, {**m.fields, "header": h})
        msgs.append(m)
    src = write_bag(Drive(msgs), bag_path(tmp_path, "rosbag1"), "rosbag1")
    out = tmp_path / "ds"
    fails_cleanly(["convert", "bag", str(src), "-o", str(out)], capsys, out, "31 without odometry", "--clock log")
    code, _, _ = run(["convert", "bag", str(src), "-o", str(out), "--clock", "log"], capsys)
    assert code == 0 and Dataset(out).num_frames == 13
