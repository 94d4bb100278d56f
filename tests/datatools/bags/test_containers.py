"""Every container gives the same dataset; the rosbag2 zero-message fallback; broken containers."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from datatools.bags.containers import open_container
from datatools.bags.convert import BagOptions, convert_bags
from datatools.bags.errors import BagError
from datatools.dataset import Dataset
from tests.datatools.bags.bagfiles import (
    CONTAINERS,
    IMAGE_TOPIC,
    ODOM_TOPIC,
    bag_path,
    make_drive,
    write_bag,
)

QOS = """offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline: {sec: 0, nsec: 0}
        lifespan: {sec: 0, nsec: 0}
        liveliness: automatic
        liveliness_lease_duration: {sec: 0, nsec: 0}
        avoid_ros_namespace_conventions: false"""


@pytest.fixture(scope="module")
def drive():
    return make_drive(4.0, imu_hz=50, gps_no_fix=((1.0, 1.5),))


@pytest.fixture(scope="module")
def bags(tmp_path_factory, drive) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("bags")
    return {c: write_bag(drive, bag_path(tmp, c), c) for c in CONTAINERS}


def _table(path: Path) -> pa.Table:
    ds = Dataset(path)
    assert ds.check() == []
    return ds.read_columns([c for c in ds.columns() if c != "source_file"])


def _convert(src: Path, out: Path, **kw) -> Dataset:
    convert_bags([src], out, BagOptions(**kw), progress=False)
    return Dataset(out)


def test_every_container_gives_the_same_dataset(bags, tmp_path, drive):
    reference = None
    fingerprints = set()
    for container, src in bags.items():
        out = tmp_path / container
        ds = _convert(src, out)
        fingerprints.add(ds.fingerprint)
        table = _table(out)
        if reference is None:
            reference = table
            continue
        assert table.schema == reference.schema, container
        for name in reference.column_names:
            a = reference.column(name).to_pylist()
            b = table.column(name).to_pylist()
            assert np.array_equal(np.array(a, dtype=object), np.array(b, dtype=object)) or _nan_equal(a, b), (
                container,
                name,
            )
    assert len(fingerprints) == 1
    # and the frames are the drive's images, byte-exact (JPEG CompressedImage passes through)
    jpegs = {m.fields["header"]["stamp"]: m.fields["data"] for m in drive.messages if m.topic == IMAGE_TOPIC}
    stamps = np.round(np.asarray(reference.column("timestamp").to_pylist()) * 1e9).astype(np.int64)
    for stamp, img in zip(stamps, reference.column("image").to_pylist(), strict=True):
        near = min(jpegs, key=lambda s: abs(s - stamp))
        assert abs(near - stamp) < 1000 and jpegs[near] == img


def _nan_equal(a: list, b: list) -> bool:
    fa = np.array(a, dtype=np.float64)
    fb = np.array(b, dtype=np.float64)
    return fa.shape == fb.shape and bool(np.all((fa == fb) | (np.isnan(fa) & np.isnan(fb))))


def test_bare_db3_and_folder_agree(bags, tmp_path):
    db3 = next(bags["rosbag2-sqlite3"].glob("*.db3"))
    assert db3.stem == bags["rosbag2-sqlite3"].name  # same stem, so the same trajectory ids
    a = _convert(bags["rosbag2-sqlite3"], tmp_path / "folder")
    b = _convert(db3, tmp_path / "bare")
    assert a.fingerprint == b.fingerprint


def test_ros1_mcap_is_valid_for_mcap_ros1_support(bags):
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory

    with open(bags["mcap-ros1"], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros1"
        decoded = [msg for _s, _c, _m, msg in reader.iter_decoded_messages(topics=[ODOM_TOPIC])]
    with open_container(bags["mcap-ros1"]) as c:
        ours = [msg for _t, _l, msg in c.decoded([ODOM_TOPIC])]
    assert len(decoded) == len(ours) > 0
    assert [d.pose.pose.position.x for d in decoded] == [o.pose.pose.position.x for o in ours]


@pytest.mark.parametrize("storage", ["rosbag2-sqlite3", "rosbag2-mcap"])
def test_rosbag2_folder_that_rosbags_reads_as_empty_falls_back_to_the_storage_files(bags, tmp_path, storage):
    from rosbags.highlevel import AnyReader

    broken = tmp_path / "x" / bags[storage].name
    shutil.copytree(bags[storage], broken)
    meta = broken / "metadata.yaml"
    meta.write_text(meta.read_text().replace("offered_qos_profiles: []", QOS))
    with AnyReader([broken]) as r:  # the rosbags behaviour this guards against
        conns = [c for c in r.connections if c.topic == ODOM_TOPIC]
        assert conns[0].msgcount > 0 and sum(1 for _ in r.messages(connections=conns)) == 0
    fixed = _convert(broken, tmp_path / "fixed")
    good = _convert(bags[storage], tmp_path / "good")
    assert fixed.fingerprint == good.fingerprint
    assert fixed.meta.converter["bags"][0]["fallback_used"] is True
    assert good.meta.converter["bags"][0]["fallback_used"] is False


def test_zero_messages_where_metadata_promises_some(bags, tmp_path):
    import sqlite3

    broken = tmp_path / "x" / bags["rosbag2-sqlite3"].name
    shutil.copytree(bags["rosbag2-sqlite3"], broken)
    db = sqlite3.connect(next(broken.glob("*.db3")))
    db.execute("DELETE FROM messages WHERE topic_id = (SELECT id FROM topics WHERE name = ?)", (ODOM_TOPIC,))
    db.commit()
    db.close()
    out = tmp_path / "out"
    with pytest.raises(BagError, match=r"promises \d+ messages on /odometry/filtered, reading yields 0"):
        _convert(broken, out)
    assert not out.exists()


@pytest.mark.parametrize("container", ["rosbag1", "mcap-ros2", "mcap-ros1", "rosbag2-mcap"])
def test_truncated_container_is_one_clear_error(bags, tmp_path, container):
    src = bags[container]
    broken = tmp_path / "t" / src.name
    if src.is_dir():
        shutil.copytree(src, broken)
        target = next(broken.glob("*.mcap"))
    else:
        broken.parent.mkdir()
        shutil.copy(src, broken)
        target = broken
    data = target.read_bytes()
    target.write_bytes(data[: len(data) * 2 // 3])
    out = tmp_path / "out"
    with pytest.raises(BagError) as err:
        _convert(broken, out)
    line = str(err.value)
    assert "\n" not in line and str(broken) in line
    assert not out.exists()


def test_garbage_file_is_one_clear_error(tmp_path):
    for name in ("junk.bag", "junk.mcap", "junk.db3"):
        p = tmp_path / name
        p.write_bytes(b"this is not a bag at all" * 10)
        with pytest.raises(BagError) as err:
            _convert(p, tmp_path / f"out-{name}")
        assert str(p) in str(err.value)
        assert not (tmp_path / f"out-{name}").exists()


def test_folder_without_metadata_is_refused(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="no metadata.yaml"):
        open_container(tmp_path / "empty")


def test_bag_without_message_definitions_uses_the_default_types(bags, tmp_path):
    import sqlite3

    db3 = tmp_path / "x" / "drive.db3"
    db3.parent.mkdir()
    shutil.copy(next(bags["rosbag2-sqlite3"].glob("*.db3")), db3)
    db = sqlite3.connect(db3)
    db.execute("DELETE FROM message_definitions")
    db.commit()
    db.close()
    reference = _convert(bags["rosbag2-sqlite3"], tmp_path / "ref")
    assert _convert(db3, tmp_path / "out").fingerprint == reference.fingerprint


def test_split_and_side_by_side_bags_merge_into_the_recording(drive, tmp_path):
    from tests.datatools.bags.bagfiles import Drive

    (tmp_path / "whole").mkdir()
    whole = write_bag(drive, tmp_path / "whole" / "drive_0.bag", "rosbag1")
    reference = _convert(whole, tmp_path / "ref")
    half = sorted(m.log_ns for m in drive.messages)[len(drive.messages) // 2]
    split = tmp_path / "split"
    split.mkdir()
    parts = [
        write_bag(Drive([m for m in drive.messages if m.log_ns < half]), split / "drive_0.bag", "rosbag1"),
        write_bag(Drive([m for m in drive.messages if m.log_ns >= half]), split / "drive_1.bag", "rosbag1"),
    ]
    convert_bags(parts, tmp_path / "merged", merge=True, progress=False)
    assert Dataset(tmp_path / "merged").fingerprint == reference.fingerprint
    side = tmp_path / "side"
    side.mkdir()
    cams = [m for m in drive.messages if m.topic == IMAGE_TOPIC]
    rest = [m for m in drive.messages if m.topic != IMAGE_TOPIC]
    parts = [
        write_bag(Drive(cams), side / "drive_0.bag", "rosbag1"),
        write_bag(Drive(rest), side / "drive_1.bag", "rosbag1"),
    ]
    convert_bags(parts, tmp_path / "side-out", merge=True, progress=False)
    assert Dataset(tmp_path / "side-out").fingerprint == reference.fingerprint
    # one topic in ROS1 in one part and CDR in the other cannot be one recording
    mixed = tmp_path / "mixed"
    ros2 = write_bag(Drive(rest), bag_path(mixed, "mcap-ros2", "drive_1"), "mcap-ros2")
    ros1 = write_bag(Drive(rest), mixed / "drive_0.bag", "rosbag1")
    with pytest.raises(BagError, match="merge only parts of one recording"):
        convert_bags([ros1, ros2], tmp_path / "mixed-out", merge=True, progress=False)
